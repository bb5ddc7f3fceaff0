"""``[gcs.<controller>]`` tables: laid over the registry's preset, checked at load, flown by the ground
station and by ``blimp scenario --gcs-config``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import pytest

from blimp.config import ConfigError
from controllers.pid import PidConfig
from controllers.registry import REGISTRY, controller_config
from controllers.smc import SmcConfig
from gcs.station import GcsConfig, build_runner, load_config
from studies import scenario_cli

REPO_CONFIG = Path(__file__).resolve().parents[1] / "config" / "gcs.toml"


def _file(tmp_path: Path, text: str) -> str:
    path = tmp_path / "gcs.toml"
    path.write_text(text)
    return str(path)


def test_a_table_overrides_a_preset_field_and_the_built_controller_flies_it(tmp_path: Path) -> None:
    cfg = load_config(_file(tmp_path, """
[gcs]
controllers = ["pid", "smc"]
[gcs.pid]
derivative_filter_s = 0.2
[gcs.pid.lateral]
kp = 2.5
[gcs.smc]
lambda_position_1_s = 0.3
"""))
    assert cfg.controller_settings == {"pid": {"derivative_filter_s": 0.2, "lateral": {"kp": 2.5}},
                                       "smc": {"lambda_position_1_s": 0.3}}
    runner = build_runner(cfg)
    pid: Any = runner.controllers["pid"]
    smc: Any = runner.controllers["smc"]
    preset = PidConfig()
    assert pid.config == dataclasses.replace(preset, derivative_filter_s=0.2,
                                             lateral=dataclasses.replace(preset.lateral, kp=2.5))
    assert smc.config == dataclasses.replace(SmcConfig.tuned(), lambda_position_1_s=0.3)
    # without tables: the presets, as before
    plain: Any = build_runner(GcsConfig(controllers=("pid",))).controllers["pid"]
    assert plain.config == preset


@pytest.mark.parametrize(("text", "message"), [
    ("[gcs.pid]\nkp_x = 1.0\n", r"unknown key 'kp_x' in gcs\.pid; known keys: .*lateral"),
    ("[gcs.pid.lateral]\nkq = 1.0\n", r"unknown key 'kq' in gcs\.pid\.lateral"),
    ("[gcs.pid.lateral]\nkp = \"fast\"\n", r"gcs\.pid\.lateral\.kp: expected a number"),
    ("[gcs.mpc]\nprediction_horizon = 2.5\n", r"gcs\.mpc\.prediction_horizon: expected an integer"),
    ("[gcs]\npid = 3\n", r"gcs\.pid: expected a table"),
    ("[gcs.lqr]\nq = 1\n", r"unknown table \[gcs\.lqr\]: .*nor a controller \(pid, smc, mpc, tvmpc"),
])
def test_a_bad_table_is_refused_at_load_naming_the_key(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(_file(tmp_path, text))


def test_the_repo_config_has_a_table_per_ground_station_controller() -> None:
    import tomllib

    tables = tomllib.loads(REPO_CONFIG.read_text())["gcs"]
    assert {"pid", "smc", "mpc", "tvmpc"} <= set(tables) and {"pid", "smc", "mpc", "tvmpc"} <= set(REGISTRY)
    # empty (commented examples): the presets, and the file loads to the defaults
    assert load_config(str(REPO_CONFIG)).controller_settings == {}
    assert controller_config("pid", settings=tables["pid"]) == PidConfig()


def test_scenario_gcs_config_builds_the_controller_from_the_same_tables(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, Any] = {}

    def fake_run_named(scenario: str, controller: str, **kw: Any) -> Any:
        seen.update(scenario=scenario, controller=controller, settings=kw.get("settings"))
        raise RuntimeError("stop here")  # the flight itself is the harness's business (tests/test_harness.py)

    monkeypatch.setattr(scenario_cli, "run_named", fake_run_named)
    parser = argparse.ArgumentParser()
    scenario_cli.add_parser(parser.add_subparsers(dest="command"))
    path = _file(tmp_path, "[gcs.pid.lateral]\nkp = 2.5\n")
    args = parser.parse_args(["scenario", "hover", "-c", "pid", "--gcs-config", path, "--out", str(tmp_path / "o")])
    with pytest.raises(RuntimeError, match="stop here"):
        scenario_cli.run(args, print_fn=lambda line: None)
    assert seen == {"scenario": "hover", "controller": "pid", "settings": {"lateral": {"kp": 2.5}}}
    lines: list[str] = []
    bad = parser.parse_args(["scenario", "hover", "--gcs-config", _file(tmp_path, "[gcs.pid]\nkp_x = 1\n")])
    assert scenario_cli.run(bad, print_fn=lines.append) == 2
    assert "unknown key 'kp_x' in gcs.pid" in lines[-1]
