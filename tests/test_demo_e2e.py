"""The README's main job: ``blimp demo`` starts the whole stack as processes and flies a mission."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import Processes, blimp_command
from mcap.reader import SeekingReader

from gcs.missions import LEGS_NED_M


@pytest.mark.e2e
def test_headless_demo_flies_two_targets_and_lands(processes: Processes, tmp_path: Path) -> None:
    proc = processes.start([*blimp_command(), "demo", "--headless", "--scenario", "two_targets",
                            "--log-dir", str(tmp_path)], name="demo")
    assert proc.wait(timeout=240) == 0, processes.log_text(proc)[-4000:]
    out = processes.log_text(proc)
    for name in ("router", "emulator", "bridge", "gcs", "recorder"):
        assert re.search(rf"^{name}\s+pid\s+\d+\s+log ", out, re.M), name
    assert "web" not in re.findall(r"^(\w+)\s+pid", out, re.M)  # headless
    lines = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(lines) >= 20 and any("ARMED" in ln for ln in lines)  # live telemetry, once a second
    assert "mission 'two_targets' complete" in out
    assert "-> landed: " in out.split("supervisor transitions:")[1]
    final = re.search(r"final estimate: N ([-\d.]+) E ([-\d.]+) alt ([-\d.]+) m", out)
    assert final and float(final.group(3)) < 0.6
    north, east, _ = LEGS_NED_M[-1]  # landed below the last target
    assert abs(float(final.group(1)) - north) < 1.0 and abs(float(final.group(2)) - east) < 1.0
    for name in ("emulator", "bridge", "gcs", "recorder"):
        log = (tmp_path / f"{name}.log").read_text()
        assert "Traceback" not in log, (name, log[-2000:])
    with (tmp_path / "flight.mcap").open("rb") as f:  # closed and indexed by a clean stop
        summary = SeekingReader(f).get_summary()
    assert summary is not None and summary.statistics is not None and summary.statistics.message_count > 1000
