"""``blimp bench startup``: the demo's output parsed into start-up figures, and one real warm run (e2e)."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
from conftest import blimp_command

from studies.bench_startup import DemoWatch, format_report

DEMO_OUTPUT = """\
router    pid   1001  log out/demo/router.log
recorder  pid   1002  log out/demo/recorder.log
gcs       pid   1005  log out/demo/gcs.log
web       pid   1006  log out/demo/web.log
web UI: http://127.0.0.1:8080   zenoh router: tcp/127.0.0.1:7447   flight log: out/demo/flight.mcap
flying mission 'hover' with mpc; Ctrl-C stops everything
mission: step 1/7: take_lock
mission: step 2/7: wait for the vehicle link and a healthy estimate
mission: step 3/7: arm
mission: step 4/7: wait for supervisor state armed
"""


def test_the_watch_reads_ready_lines_and_mission_steps_with_the_time_first_seen() -> None:
    w = DemoWatch()
    w.feed(DEMO_OUTPUT[:60], 0.5)  # a line cut in the middle is read once complete
    assert w.ready_s == {"router": 0.5}
    w.feed(DEMO_OUTPUT, 2.0)
    assert w.ready_s == {"router": 0.5, "recorder": 2.0, "gcs": 2.0, "web": 2.0}
    assert w.pids["gcs"] == 1005
    assert math.isnan(w.after("wait for supervisor state armed"))  # the next step has not begun
    more = (DEMO_OUTPUT + "mission: step 5/7: targets (0, 0, alt 2)\n"
            "mission: step 6/7: arrive within 0.3 m of (0, 0, alt 2)\n")
    w.feed(more, 3.0)
    assert w.after("wait for supervisor state armed") == 3.0
    assert math.isnan(w.after("arrive within"))
    w.feed(more + "mission: step 7/7: fly 10 s\n", 9.5)
    assert w.after("arrive within") == 9.5 and w.ready_s["router"] == 0.5


def test_the_report_names_every_figure() -> None:
    run = {"cold": False, "controller": "mpc", "process_ready_s": {"router": 0.9, "web": 4.1}, "page_served_s": 4.2,
           "armed_s": 4.3, "hover_s": 11.0, "rss_at_hover_mb": {"gcs": 309.0}, "failure": "",
           "load_average_before": [1.0, 1.0, 1.0], "load_average_after": [1.5, 1.0, 1.0]}
    text = format_report({"runs": [run], "target_warm_page_s": 5.0, "warm_page_served_s_best": 4.2,
                          "target_met": True})
    assert "page served 4.2 s, armed 4.3 s, hover 11.0 s" in text and "gcs 309" in text and "PASS" in text


@pytest.mark.e2e
def test_a_warm_start_serves_the_page_and_hovers(tmp_path: Path) -> None:
    """``--quick``: one demo on this environment's caches (the session's warm-up compiled the kernels)."""
    out = tmp_path / "startup.json"
    res = subprocess.run([*blimp_command(), "bench", "startup", "--quick", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    r = json.loads(out.read_text())
    (run,) = r["runs"]
    assert not run["failure"] and run["demo_exit_code"] == 0, run["failure"]
    assert 0 < run["page_served_s"] < run["hover_s"] and run["armed_s"] < run["hover_s"]
    assert {"router", "emulator", "bridge", "gcs", "web"} <= set(run["process_ready_s"])
    assert run["rss_at_hover_mb"]["gcs"] > 0  # speed is not asserted: the machine is shared
