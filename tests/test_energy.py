"""Energy at equal tracking error (``studies.energy``, ``blimp scenario energy``)."""

from __future__ import annotations

import json
import math
from itertools import pairwise
from pathlib import Path

import pytest

from blimp.params import THESIS_BLIMP
from studies.energy import FrontPoint, compare_at_equal_error, front, least_energy, mpc_designs, smc_designs
from studies.scenario_cli import energy
from studies.scenario_cli import main as scenario_main


def _p(c: str, e: float, energy: float, failures: int = 0, label: str = "") -> FrontPoint:
    return FrontPoint(c, label or f"{c} {e}", e, energy, failures)


def test_front_keeps_the_designs_nothing_beats_and_skips_failures() -> None:
    pts = [_p("a", 0.1, 300.0), _p("a", 0.2, 250.0), _p("a", 0.3, 260.0), _p("a", 0.05, 200.0, failures=3),
           _p("a", 0.4, 240.0), _p("a", math.nan, 100.0)]
    assert [(p.error, p.energy_n_s) for p in front(pts)] == [(0.1, 300.0), (0.2, 250.0), (0.4, 240.0)]
    assert least_energy(pts, 0.25).energy_n_s == 250.0  # type: ignore[union-attr]
    assert least_energy(pts, 0.39).energy_n_s == 250.0  # type: ignore[union-attr]
    assert least_energy(pts, 0.09) is None  # the failing design tracks "better" but does not count


def test_compare_at_equal_error_starts_at_the_best_error_both_reach() -> None:
    pts = [_p("mpc", 0.3, 280.0), _p("mpc", 0.35, 250.0), _p("smc", 0.1, 265.0), _p("smc", 0.32, 259.0)]
    rows = compare_at_equal_error(pts, "mpc", "smc")
    assert [r["error_max"] for r in rows] == [0.3, 0.32, 0.35]
    assert rows[0]["mpc"] == 280.0 and rows[0]["smc"] == 265.0 and rows[0]["ratio"] == pytest.approx(280 / 265)
    assert rows[-1]["mpc"] == 250.0 and rows[-1]["smc"] == 259.0 and rows[-1]["smc_error"] == 0.32
    assert compare_at_equal_error([_p("mpc", 0.3, 1.0, failures=1), *pts[2:]], "mpc", "smc") == []


def test_design_sweeps_vary_what_they_say() -> None:
    m = mpc_designs(THESIS_BLIMP, move_scales=(1.0, 3.0), input_weights=(0.0,))
    s = smc_designs(THESIS_BLIMP, gain_scales=(0.5,), layer_scales=(1.0, 4.0))
    assert [d.label for d in m] == ["move x1, input 0", "move x3, input 0"]
    assert [d.label for d in s] == ["gain x0.5, layer x1", "gain x0.5, layer x4"]
    m0, m1 = (d.build(THESIS_BLIMP) for d in m)
    s0, s1 = (d.build(THESIS_BLIMP) for d in s)
    assert m1.config.move_weights == tuple(3 * w for w in m0.config.move_weights)  # type: ignore[attr-defined]
    assert s1.config.boundary_layer_position == 4 * s0.config.boundary_layer_position  # type: ignore[attr-defined]


def test_blimp_scenario_energy_in_forward_flight_the_mpc_spends_less_at_equal_error(tmp_path: Path) -> None:
    """The whole command on the thesis's forward flight (VICON estimate in the loop, 16 closed-loop runs).

    Flown by the ground station (its slew limit, supervisor and fallback in the loop): the SMC's designs
    track within 0.080-0.083 m at 521-536 N s; the MPC's fail-free designs within 0.100-0.282 m at
    486-501 N s (one design fails: max iterations, the station holds and falls back, 15 m off), so at
    equal error (0.100-0.135) the MPC spends 0.93-0.96 of the SMC's energy.
    """
    lines: list[str] = []
    rc = energy("mpc", "smc", ["forward"], tmp_path, print_fn=lines.append)
    assert rc == 0
    report = json.loads((tmp_path / "energy.json").read_text())
    fwd = report["scenarios"]["forward"]
    assert len(fwd["points"]) == 16
    assert all(p["error"] < 0.3 for p in fwd["points"] if p["failures"] == 0)
    for c in ("mpc", "smc"):  # a front only ever trades error for energy
        f = fwd["fronts"][c]
        assert all(q["error"] >= p["error"] and q["energy_n_s"] < p["energy_n_s"] for p, q in pairwise(f))
    rows = fwd["rows"]
    assert rows and all(r["ratio"] < 1.05 for r in rows), rows
    assert rows[-1]["ratio"] < 0.97, rows[-1]  # where both are free to track looser, the MPC is cheaper
    assert (tmp_path / "energy_forward.png").stat().st_size > 10_000
    assert "| error ≤ |" in (tmp_path / "energy.md").read_text()
    assert any(line.startswith("[16/16] forward smc") for line in lines)


def test_blimp_scenario_energy_refuses_what_it_cannot_compare(capsys: pytest.CaptureFixture[str]) -> None:
    assert scenario_main(["energy", "--controllers", "mpc,pid"]) == 2
    assert "energy compares two of mpc, smc, got mpc,pid" in capsys.readouterr().out
    assert scenario_main(["energy", "--scenarios", "station_wind"]) == 2
    assert "energy needs single scenarios, 'station_wind' is a family" in capsys.readouterr().out
    assert scenario_main(["energy", "--scenarios", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().out
