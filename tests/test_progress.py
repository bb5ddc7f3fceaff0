"""The lab's one progress line (studies.progress): counts, ETA from the mean rate, in place on a TTY."""

from __future__ import annotations

import io
import time

from studies.campaign.engine import Progress
from studies.progress import ProgressLine, clock


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_eta_is_the_mean_rate_so_far_and_the_line_is_throttled_in_a_log() -> None:
    log = io.StringIO()
    p = ProgressLine(8, label="compare", unit="runs", stream=log, every_s=3600.0)
    p.t0 = time.monotonic() - 20.2  # 20 s for the first 4 runs: 5 s each, 4 left
    assert p.timing(4) == "elapsed 0m20s, ETA 0m20s"
    p.set(4, "forward with pid")
    p.set(5)
    p.set(8)
    lines = log.getvalue().splitlines()
    assert len(lines) == 2  # the first and the last; the rest within every_s
    assert lines[0] == "compare: 4/8 runs, forward with pid, elapsed 0m20s, ETA 0m20s"
    assert lines[1].startswith("compare: 8/8 runs, forward with pid, elapsed") and lines[1].endswith("ETA 0m00s")
    assert clock(float("nan")) == "?" and clock(3725.0) == "62m05s"
    assert ProgressLine(60.0, unit="simulated s").timing(0.0).endswith("ETA ?")


def test_on_a_terminal_one_line_is_rewritten_and_the_campaign_keeps_its_words() -> None:
    tty = _Tty()
    p = Progress(3, stream=tty, every_s=3600.0)
    for rec in ({"success": True}, {"status": "error"}, {"success": True}):
        p.update(rec)
    text = tty.getvalue()
    assert text.count("\r\x1b[2K") == 3 and text.endswith("\n") and text.count("\n") == 1
    assert "campaign: 3/3 flights, success 2/3 (67%), 1 error(s), elapsed 0m00s, ETA 0m00s" in text
