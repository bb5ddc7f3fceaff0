"""The README's main job: ``blimp demo`` starts the emulator and flies a scripted hover."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import Processes, blimp_command


@pytest.mark.e2e
def test_demo_takes_off_and_hovers(processes: Processes, tmp_path: Path) -> None:
    proc = processes.start([*blimp_command(), "demo", "--duration", "30", "--altitude", "2",
                            "--log-dir", str(tmp_path)], name="demo")
    assert proc.wait(timeout=90) == 0, processes.log_text(proc)
    out = processes.log_text(proc)
    lines = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(lines) >= 25, out  # live telemetry, one line per second
    assert any("ARMED" in ln for ln in lines)
    summary = re.search(r"final altitude ([-\d.]+) m, max position error over the last 10 s ([\d.]+) m", out)
    assert summary, out
    assert abs(float(summary.group(1)) - 2.0) < 0.3
    assert float(summary.group(2)) < 0.4
    emulator_log = (tmp_path / "demo-emulator.log").read_text()
    assert "emulator stopped" in emulator_log  # stopped cleanly by PID, not orphaned
