"""The attitude guard: the roll-pumping part of a side-force command is scaled down, a damping one passes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from blimp.config import ConfigError
from blimp.params import THESIS_BLIMP
from gcs.attitude_guard import AttitudeGuard, AttitudeGuardConfig
from gcs.station import GcsConfig, load_config

DEG = math.pi / 180.0


def guard(**kw: object) -> AttitudeGuard:
    return AttitudeGuard(AttitudeGuardConfig(**kw), THESIS_BLIMP)  # type: ignore[arg-type]


def test_the_roll_pendulum_figures_come_from_the_airframe() -> None:
    g = guard()
    assert g.tail_arm_z_m == pytest.approx(0.561, abs=1e-3)  # the tail thruster 0.56 m below the CV
    assert 2 * math.pi / g.roll_omega_rad_s == pytest.approx(2.95, abs=0.05)  # a 3 s roll period


def test_a_small_swing_is_left_alone() -> None:
    g = guard()
    f = np.array([1.0, 5.0, -2.0])
    out = g.apply(f, (15 * DEG, 0.0, 0.0), (-0.1, 0.0, 0.0))  # amplitude just over 15° < 20°
    assert np.array_equal(out, f) and out is not f and g.scaled == 0


def test_a_side_force_that_pumps_the_swing_is_scaled_down_to_nothing_at_the_hard_limit() -> None:
    g = guard(roll_soft_deg=20.0, roll_hard_deg=45.0)
    # rolling negative (p < 0): a positive side force (moment -0.56 F_y < 0) pushes the same way: pumps
    out = g.apply(np.array([1.0, 4.0, -2.0]), (-32.5 * DEG, 0.0, 0.0), (-1e-9, 0.0, 0.0))
    assert out[1] == pytest.approx(2.0, rel=1e-6)  # halfway between 20° and 45°: half the side force
    assert (out[0], out[2]) == (1.0, -2.0)  # forward and vertical untouched
    at_hard = g.apply(np.array([0.0, 4.0, 0.0]), (-50 * DEG, 0.0, 0.0), (-0.2, 0.0, 0.0))
    assert at_hard[1] == 0.0
    # the rate counts as amplitude: level but swinging at p = omega * 40°
    swinging = g.apply(np.array([0.0, -4.0, 0.0]), (0.0, 0.0, 0.0), (g.roll_omega_rad_s * 40 * DEG, 0.0, 0.0))
    assert swinging[1] == pytest.approx(-4.0 * (45 - 40) / 25, rel=1e-6)
    assert g.scaled == 3


def test_a_side_force_that_damps_the_swing_passes_untouched() -> None:
    g = guard()
    f = np.array([0.0, -5.0, 0.0])  # moment +2.8 N m against a negative roll rate: damps
    assert np.array_equal(g.apply(f, (-60 * DEG, 0.0, 0.0), (-0.5, 0.0, 0.0)), f)
    assert g.scaled == 0


def test_no_attitude_or_disabled_sends_the_command_as_it_is() -> None:
    f = np.array([0.0, 4.0, 0.0])
    assert np.array_equal(guard().apply(f, (math.nan, 0.0, 0.0), (-1.0, 0.0, 0.0)), f)
    assert np.array_equal(guard(enabled=False).apply(f, (-60 * DEG, 0.0, 0.0), (-1.0, 0.0, 0.0)), f)


def test_bad_limits_are_refused_with_their_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="roll_soft_deg < roll_hard_deg"):
        guard(roll_soft_deg=30.0, roll_hard_deg=20.0)
    assert GcsConfig().attitude_guard == AttitudeGuardConfig()
    p = tmp_path / "gcs.toml"
    p.write_text("[gcs.attitude_guard]\nroll_soft_deg = 25.0\nroll_hard_deg = 50.0\n")
    assert load_config(str(p)).attitude_guard.roll_hard_deg == 50.0
    p.write_text("[gcs.attitude_guard]\nroll_soft = 25.0\n")
    with pytest.raises(ConfigError, match="roll_soft"):
        load_config(str(p))
