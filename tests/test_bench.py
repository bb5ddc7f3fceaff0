"""The emulator benchmark runs end to end and reports every figure (no timing assertions: CI is noisy)."""

from __future__ import annotations

import json
from pathlib import Path

from commands import main


def test_bench_emulator_quick_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "emulator", "--quick", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["single_vehicle_rtf_control_period_0.1s"]["median"] > 0
    assert r["single_vehicle_rtf_control_period_0.1s"]["sensor_messages"] > 0
    assert r["batch"]["vehicle_seconds_per_second"] > 0
    assert 0 < r["linearization_ms"]["median"] < r["linearization_ms"]["interpreted_peer_median"]
    assert set(r["targets"]) == {"single_vehicle_rtf>=1000", "batch64_vehicle_s_per_s>=10000", "linearization<1ms"}


def test_bench_controllers_quick_reports_step_against_solve_and_both_solvers(tmp_path: Path) -> None:
    import importlib.util

    out = tmp_path / "bench_controllers.json"
    assert main(["bench", "controllers", "--quick", "--no-peer", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    for name in ("mpc", "tvmpc"):
        c = r["controllers"][name]
        assert c["ok_fraction"] == 1.0
        assert c["step_ms"]["median"] > c["solver_ms"]["median"] > 0
        assert c["step_over_solve"]["median"] == c["step_ms"]["median"] / c["solver_ms"]["median"]
    assert "mpc_step<=3x_solve" in r["targets"]
    assert r["daqp_installed"] == (importlib.util.find_spec("daqp") is not None)
    if r["daqp_installed"]:
        for name in ("mpc", "tvmpc"):
            cmp_ = r["qp_solvers"][name]
            assert cmp_["qps"] == r["controllers"][name]["steps"]
            assert cmp_["solvers"]["osqp"]["not_ok"] == 0 and cmp_["solvers"]["daqp"]["not_ok"] == 0
            assert cmp_["solvers"]["daqp"]["vs_osqp"]["max_first_move_difference_n"] < 1e-2  # OSQP's tolerance
        assert r["controllers"]["mpc_daqp"]["ok_fraction"] == 1.0
