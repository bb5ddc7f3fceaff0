"""Typed configuration: clear messages naming the key."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from blimp.config import ConfigError, load, load_toml, require


@dataclass(frozen=True)
class Inner:
    rate_hz: float = 10.0
    names: tuple[str, ...] = ("a",)

    def validate(self) -> None:
        require(self.rate_hz > 0, f"rate_hz must be > 0, got {self.rate_hz}")


@dataclass(frozen=True)
class Outer:
    port: int
    inner: Inner = field(default_factory=Inner)
    vec: tuple[float, float, float] = (0.0, 0.0, 0.0)


def test_loads_nested_values() -> None:
    cfg = load(Outer, {"port": 5, "inner": {"rate_hz": 2}, "vec": [1, 2, 3]})
    assert cfg == Outer(5, Inner(2.0), (1.0, 2.0, 3.0))


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "missing required key 'port'"),
        ({"port": 1, "prot": 2}, "unknown key 'prot'"),
        ({"port": 1, "inner": {"rate": 2}}, "unknown key 'rate' in inner"),
        ({"port": "x"}, "port: expected an integer"),
        ({"port": 1, "inner": {"rate_hz": -1}}, "inner: rate_hz must be > 0, got -1.0"),
        ({"port": 1, "vec": [1, 2]}, r"vec: expected 3 items, got 2"),
        ({"port": 1, "inner": {"rate_hz": float("nan")}}, "inner.rate_hz: NaN"),
        ({"port": True}, "port: expected an integer"),
    ],
)
def test_bad_config_names_the_key(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load(Outer, data)


def test_toml_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_toml(Outer, tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("port = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(Outer, bad)
    good = tmp_path / "good.toml"
    good.write_text("[x]\nport = 3\n[x.inner]\nrate_hz = 4.5\n")
    assert load_toml(Outer, good, "x").inner.rate_hz == 4.5
    with pytest.raises(ConfigError, match=r"no \[y\] table"):
        load_toml(Outer, good, "y")


def test_shipped_emulator_config_loads() -> None:
    from plant_emulator.config import EmulatorConfig

    cfg = load_toml(EmulatorConfig, Path(__file__).resolve().parents[1] / "config" / "emulator.toml", "emulator")
    assert cfg.vehicle_id == "blimp1" and cfg.command_timeout_s == 0.5
    assert cfg.airship.force_limit_n == (5.0, 5.0, 5.0)
    assert cfg.plant.home.lat_deg == 47.397742
