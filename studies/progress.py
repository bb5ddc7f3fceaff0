"""One progress line for long lab work: done/total, elapsed, ETA, and a note (the campaign's style).

On a terminal the line is rewritten in place (``\\r``) at every step; otherwise (a log file, CI) a full
line is written at most every ``every_s`` seconds and at the end, so logs stay short. It goes to stderr,
so stdout keeps only a command's results: the campaign's line (:class:`studies.campaign.engine.Progress`:
flights and their success rate). Commands that already print one result line per step (``blimp tune
pid`` per swarm iteration, ``blimp scenario compare`` and ``energy`` per run, ``blimp bench soak`` per
period) append :meth:`ProgressLine.timing` to it instead, so a log keeps one line per step, with its ETA.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import TextIO


def clock(s: float) -> str:
    """``12m05s`` (``?`` when not finite)."""
    return "?" if not math.isfinite(s) else f"{int(s) // 60}m{int(s) % 60:02d}s"


@dataclass
class ProgressLine:
    """``label: done/total unit, note, elapsed 1m02s, ETA 3m10s`` (ETA from the mean rate so far)."""

    total: float
    label: str = "progress"
    unit: str = ""
    stream: TextIO = field(default_factory=lambda: sys.stderr)
    every_s: float = 10.0
    done: float = 0
    note: str = ""
    t0: float = field(default_factory=time.monotonic)
    _last: float = -math.inf

    def counts(self) -> str:
        fmt = (lambda v: f"{v:.0f}") if not (float(self.total).is_integer() and float(self.done).is_integer()) \
            else (lambda v: f"{int(v)}")
        return f"{fmt(self.done)}/{fmt(self.total)}" + (f" {self.unit}" if self.unit else "")

    def timing(self, done: float | None = None) -> str:
        """``elapsed 1m02s, ETA 3m10s`` with ``done`` (default :attr:`done`) of :attr:`total` finished; for
        commands that print their own line per step and append this to it."""
        if done is not None:
            self.done = done
        el = time.monotonic() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done > 0 else math.nan
        return f"elapsed {clock(el)}, ETA {clock(max(eta, 0.0))}"

    def line(self) -> str:
        note = f", {self.note}" if self.note else ""
        return f"{self.label}: {self.counts()}{note}, {self.timing()}"

    def advance(self, n: float = 1, note: str | None = None) -> None:
        """``n`` more done (``note`` replaces the note); writes the line."""
        self.set(self.done + n, note)

    def set(self, done: float, note: str | None = None) -> None:
        """``done`` so far (``note`` replaces the note); writes the line."""
        self.done = done
        if note is not None:
            self.note = note
        finished = self.done >= self.total
        now = time.monotonic()
        if self.stream.isatty():
            self.stream.write("\r\x1b[2K" + self.line() + ("\n" if finished else ""))
        elif now - self._last >= self.every_s or finished:
            self.stream.write(self.line() + "\n")
            self._last = now
        self.stream.flush()
