"""Config files with missing, unknown, mistyped or out-of-range keys: a clear message naming the key.

Covers ``blimp.config`` (the typed loader every process uses) and the emulator's config
(``plant_emulator.config.EmulatorConfig`` through ``blimp emulator --config``). The ground station's
config arrives with the ground station.
"""

from __future__ import annotations

import argparse
import math
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import REPO_ROOT, blimp_command

from blimp.config import ConfigError, load, load_toml
from plant_emulator.cli import add_parser, build_config
from plant_emulator.config import EmulatorConfig


def emulator_args(config: Path | None = None, *argv: str) -> argparse.Namespace:
    """``blimp emulator [--config FILE] ARGV...`` parsed by the emulator's own parser."""
    parser = argparse.ArgumentParser(prog="blimp")
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["emulator", *(["--config", str(config)] if config is not None else []), *argv])


def emulator_error(tmp_path: Path, toml: str) -> str:
    path = tmp_path / "emulator.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        build_config(emulator_args(path))
    return str(exc.value)


@pytest.mark.parametrize(("toml", "expected"), [
    # unknown keys, at every depth, with the known ones listed
    ("[emulator]\ncomand_timeout_s = 1.0\n",
     r"unknown key 'comand_timeout_s' in emulator; known keys: .*command_timeout_s"),
    ("[emulator.plant]\nphysics_rate = 100.0\n",
     r"unknown key 'physics_rate' in emulator\.plant; known keys: .*physics_rate_hz"),
    ("[emulator.plant.wind]\nsteady = [1.0, 0.0, 0.0]\n", r"unknown key 'steady' in emulator\.plant\.wind"),
    ("[emulator.airship]\nmass = 4.0\n", r"unknown key 'mass' in emulator\.airship"),
    ("[emulator.telemetry]\nheartbeat = 2.0\n", r"unknown key 'heartbeat' in emulator\.telemetry"),
    # out of range
    ("[emulator]\ncommand_timeout_s = 100.0\n", r"emulator: command_timeout_s must be in \[0\.05, 10\], got 100\.0"),
    ("[emulator]\nsystem_id = 0\n", r"system_id must be in \[1, 255\], got 0"),
    ("[emulator]\nsystem_id = 9223372036854775807\n", r"system_id must be in \[1, 255\]"),
    ("[emulator.plant]\nphysics_rate_hz = -5.0\n", r"emulator\.plant: physics_rate_hz must be in"),
    ("[emulator.plant.wind]\nturbulence_sigma_m_s = -1.0\n",
     r"emulator\.plant\.wind: turbulence_sigma_m_s must be >= 0"),
    ("[emulator.plant.home]\nlat_deg = 100.0\n", r"emulator\.plant\.home: lat_deg must be in"),
    ("[emulator.airship]\nmass_kg = -1.0\n", r"emulator\.airship: .*mass_kg must be > 0"),
    ("[emulator.airship]\nforce_limit_n = [5.0, -5.0, 5.0]\n", r"emulator\.airship: .*force_limit_n"),
    ("[emulator.telemetry]\nheartbeat_hz = 5000.0\n", r"emulator\.telemetry: heartbeat_hz must be in \[0, 1000\]"),
    ("[emulator]\nlink_url = \"ftp:1.2.3.4:5\"\n", r"link_url: link URL 'ftp:1\.2\.3\.4:5'"),
    ("[emulator]\nzenoh_connect = [\"127.0.0.1:7447\"]\n", r"zenoh_connect: zenoh endpoint '127\.0\.0\.1:7447'"),
    ("[emulator]\nclock = \"sometimes\"\n", r"clock must be one of realtime, lockstep, got 'sometimes'"),
    ("[emulator]\nvehicle_id = \"a/b\"\n", r"vehicle_id must be non-empty"),
    # NaN and infinities (TOML has nan and inf literals)
    ("[emulator]\ncommand_timeout_s = nan\n", r"emulator\.command_timeout_s: NaN is not a valid value"),
    ("[emulator.plant]\ninitial_altitude_m = inf\n", r"plant\.initial_altitude_m must be finite, got inf"),
    ("[emulator.plant.wind]\nsteady_ned_m_s = [-inf, 0.0, 0.0]\n",
     r"emulator\.plant\.wind: steady_ned_m_s must be three finite numbers"),
    ("[emulator.plant.home]\nalt_m = -inf\n", r"emulator\.plant\.home: alt_m must be finite"),
    # wrong types and shapes
    ("[emulator]\nsystem_id = \"1\"\n", r"emulator\.system_id: expected an integer, got '1'"),
    ("[emulator]\nsystem_id = 1.0\n", r"emulator\.system_id: expected an integer, got 1\.0"),
    ("[emulator]\ncommand_timeout_s = true\n", r"emulator\.command_timeout_s: expected a number, got True"),
    ("[emulator]\nzenoh_enabled = 1\n", r"emulator\.zenoh_enabled: expected true or false"),
    ("[emulator]\nplant = 5\n", r"emulator\.plant: expected a table, got int"),
    ("[emulator]\nzenoh_connect = \"tcp/127.0.0.1:7447\"\n", r"emulator\.zenoh_connect: expected a list"),
    ("[emulator]\nzenoh_connect = [7447]\n", r"emulator\.zenoh_connect\[0\]: expected a string"),
    ("[emulator.airship]\nforce_limit_n = [5.0, 5.0]\n", r"emulator\.airship\.force_limit_n: expected 3 items, got 2"),
    ("[emulator.plant.wind]\nsteady_ned_m_s = [1.0, \"x\", 0.0]\n", r"emulator\.plant\.wind\.steady_ned_m_s\[1\]"),
    # not TOML at all
    ("[emulator\nclock = 1\n", r"is not valid TOML: .*line 1"),
    ("\x00\x01binary", r"is not valid TOML"),
])
def test_emulator_config_errors_name_the_key(tmp_path: Path, toml: str, expected: str) -> None:
    import re

    message = emulator_error(tmp_path, toml)
    assert re.search(expected, message), message


def test_shipped_config_and_top_level_keys_still_load(tmp_path: Path) -> None:
    cfg = build_config(emulator_args(REPO_ROOT / "config" / "emulator.toml"))
    assert cfg.command_timeout_s == 0.5 and cfg.plant.physics_rate_hz == 100.0
    flat = tmp_path / "flat.toml"
    flat.write_text("command_timeout_s = 0.8\n[plant]\nseed = 4\n")
    cfg = build_config(emulator_args(flat))
    assert cfg.command_timeout_s == 0.8 and cfg.plant.seed == 4
    with pytest.raises(ConfigError, match=r"^plant\.wind: turbulence_sigma_m_s"):  # flat file: no section prefix
        flat.write_text("[plant.wind]\nturbulence_sigma_m_s = -2.0\n")
        build_config(emulator_args(flat))


def test_missing_config_file_and_bad_overrides(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"config file .*nope\.toml does not exist"):
        build_config(emulator_args(tmp_path / "nope.toml"))
    with pytest.raises(ConfigError, match=r"link_url: link URL 'udpout:host': expected"):
        build_config(emulator_args(None, "--mavlink", "udpout:host"))
    with pytest.raises(ConfigError, match=r"duration_s must be > 0, got -1"):
        build_config(emulator_args(None, "--duration", "-1"))
    with pytest.raises(ConfigError, match=r"system_id must be in \[1, 255\], got 300"):
        build_config(emulator_args(None, "--system-id", "300"))


def test_emulator_process_refuses_a_bad_config_with_exit_2_naming_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[emulator.plant.wind]\nturbulance_sigma_m_s = 0.3\n")
    p = subprocess.run([*blimp_command(), "emulator", "--config", str(bad), "--no-zenoh"], capture_output=True,
                       text=True, timeout=60, cwd=REPO_ROOT)
    assert p.returncode == 2
    assert "unknown key 'turbulance_sigma_m_s' in emulator.plant.wind" in p.stdout + p.stderr


# ------------------------------------------------------------------------------------------------
# the generic loader


@dataclass(frozen=True)
class Limits:
    rate_hz: float = 10.0
    slew_n_s: float = math.inf
    """inf: no slew limit (so inf is allowed here)."""


@dataclass(frozen=True)
class Proc:
    port: int
    name: str
    limits: Limits = field(default_factory=Limits)
    weights: tuple[float, ...] = (1.0,)


def test_missing_required_keys_are_named_at_any_depth(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="missing required key 'port'"):
        load(Proc, {"name": "x"})
    with pytest.raises(ConfigError, match=r"missing required key 'gcs\.name'"):
        load(Proc, {"port": 1}, "gcs")
    path = tmp_path / "p.toml"
    path.write_text("[gcs]\nport = 1\n")
    with pytest.raises(ConfigError, match=r"missing required key 'gcs\.name'"):
        load_toml(Proc, path, "gcs")
    with pytest.raises(ConfigError, match=r"has no \[other\] table"):
        load_toml(Proc, path, "other")


def test_inf_passes_the_loader_where_it_means_off_nan_never_does() -> None:
    cfg = load(Proc, {"port": 1, "name": "a", "limits": {"slew_n_s": math.inf}})
    assert cfg.limits.slew_n_s == math.inf  # e.g. PidConfig.tracking_time_s = inf: anti-windup off
    with pytest.raises(ConfigError, match=r"weights\[1\]: NaN"):
        load(Proc, {"port": 1, "name": "a", "weights": [1.0, math.nan]})


def test_every_emulator_field_rejects_a_wrong_type() -> None:
    """Each top-level key of EmulatorConfig, given a value of the wrong kind, is named in the error."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(EmulatorConfig)
    for f in dataclasses.fields(EmulatorConfig):
        tp = hints[f.name]
        bad: object = {"nested": "table"} if not dataclasses.is_dataclass(tp) else 5
        with pytest.raises(ConfigError, match=rf"^{f.name}\b") as exc:
            load(EmulatorConfig, {f.name: bad})
        assert f.name in str(exc.value)
