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
