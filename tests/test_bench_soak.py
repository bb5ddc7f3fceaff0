"""``blimp bench soak`` as a CI smoke run: 60 simulated seconds of the whole stack in lockstep.

Asserts that the figures exist and are finite and that memory stays bounded (no process grows by
more than 150 MB over the run, none above 1.5 GB); speed is not asserted (the machine is shared).
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
from conftest import blimp_command

from studies.bench_soak import first_last_median, slope_per_hour

PROCESSES = {"router", "recorder", "bridge", "gcs", "emulator"}


def test_slope_and_first_last_median() -> None:
    assert slope_per_hour([0.0, 1.0, 2.0, 3.0], [10.0, 11.0, 12.0, 13.0]) == pytest.approx(3600.0)
    assert slope_per_hour([0.0, 1800.0, 3600.0], [5.0, math.nan, 7.0]) != slope_per_hour([0.0], [1.0])
    assert math.isnan(slope_per_hour([0.0, 1.0], [1.0, 2.0]))
    assert first_last_median(list(range(100))) == (4.5, 94.5)
    assert all(math.isnan(v) for v in first_last_median([]))


@pytest.mark.e2e
def test_soak_smoke_60_simulated_seconds(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    res = subprocess.run([*blimp_command(), "bench", "soak", "--sim-seconds", "60", "--out", str(out)],
                         capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "MB/sim-h" in res.stdout and "command latency" in res.stdout
    assert "simulated s after" in res.stderr  # progress while it runs
    r = json.loads(out.read_text())
    assert r["sim_seconds_flown"] >= 60.0
    assert set(r["memory"]) == PROCESSES and set(r["exit_codes"].values()) == {0}
    for name, m in r["memory"].items():
        assert all(math.isfinite(m[k]) for k in ("rss_first_mb", "rss_last_mb", "growth_mb_per_sim_h")), (name, m)
        assert m["rss_last_mb"] - m["rss_first_mb"] < 150.0, (name, m)
        assert m["rss_max_mb"] < 1500.0, (name, m)
    c = r["command_latency_ms"]
    assert c["n"] > 1000 and math.isfinite(c["first_10pct_median"]) and math.isfinite(c["last_10pct_median"])
    assert r["solve_time_ms"]["n"] > 0 and r["gcs_step_time_ms"]["pid"]["steps"] > 1000
