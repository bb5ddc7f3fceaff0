"""The replay plan: which recorded messages are due when. Pure arithmetic: no sockets, no clock.

Every time is handed in by the caller (``now_s``: any monotonic seconds of the caller's; log times in
ns), so pacing, pause, seek, speed and loop are tested with a fake time and the same plan drives
``blimp replay`` (publishing into zenoh) and the dashboard's in-process replay.

* :class:`ReplayClock` maps wall time to replay time (the log's ns):
  ``replay = anchor_log + (now - anchor_wall) · speed``; pause freezes it, seek re-anchors it.
  Speed 0 means as fast as possible.
* :class:`ReplayPlan` holds the recorded messages' log times (sorted) and a cursor; :meth:`ReplayPlan.due`
  says which messages are due at a wall time, :meth:`ReplayPlan.next_due_s` when the next one is.
* :func:`apply_command` turns an operator's line (``pause``, ``resume``, ``seek 12.5``, ``speed 4``,
  ``max``, ``quit``) into plan calls.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Sequence


class ReplayClock:
    """Replay time (log ns) as a function of wall time (seconds, the caller's monotonic clock).

    ``speed`` > 0 plays at that factor of real time; ``speed == 0`` means as fast as possible, in which
    case :meth:`replay_time_ns` is unbounded (``None``: everything is due).
    """

    def __init__(self, start_log_ns: int, now_s: float, speed: float = 1.0, paused: bool = False) -> None:
        check_speed(speed)
        self._anchor_log_ns = int(start_log_ns)
        self._anchor_wall_s = float(now_s)
        self._speed = float(speed)
        self._paused = paused

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def paused(self) -> bool:
        return self._paused

    def replay_time_ns(self, now_s: float) -> int | None:
        """The log time that is "now" in the replay; None when playing as fast as possible."""
        if self._paused:
            return self._anchor_log_ns
        if self._speed == 0.0:
            return None
        return self._anchor_log_ns + round((now_s - self._anchor_wall_s) * self._speed * 1e9)

    def wall_time_s(self, log_ns: int, now_s: float) -> float | None:
        """Wall time at which ``log_ns`` becomes due (``now_s`` if already due); None while paused."""
        if self._paused:
            return None
        if self._speed == 0.0:
            return now_s
        t = self._anchor_wall_s + (log_ns - self._anchor_log_ns) * 1e-9 / self._speed
        return max(t, now_s)

    def pause(self, now_s: float, at_log_ns: int | None = None) -> None:
        """Freeze replay time (at speed 0 it freezes at ``at_log_ns``, the position the caller reached)."""
        if self._paused:
            return
        current = self.replay_time_ns(now_s)
        if current is None:
            if at_log_ns is None:
                raise ValueError("pausing an as-fast-as-possible replay needs the position (at_log_ns)")
            current = at_log_ns
        self._anchor_log_ns, self._anchor_wall_s, self._paused = current, now_s, True

    def resume(self, now_s: float) -> None:
        if self._paused:
            self._anchor_wall_s = now_s
            self._paused = False

    def seek(self, log_ns: int, now_s: float) -> None:
        """Jump to ``log_ns`` (paused stays paused)."""
        self._anchor_log_ns = int(log_ns)
        self._anchor_wall_s = now_s

    def set_speed(self, speed: float, now_s: float, at_log_ns: int | None = None) -> None:
        """Change the speed without a jump in replay time (``at_log_ns``: the position when leaving speed 0)."""
        check_speed(speed)
        current = self.replay_time_ns(now_s)
        if current is None:
            if at_log_ns is None:
                raise ValueError("leaving as-fast-as-possible needs the position (at_log_ns)")
            current = at_log_ns
        self._anchor_log_ns, self._anchor_wall_s, self._speed = current, now_s, float(speed)


def check_speed(speed: float) -> None:
    """Raise ValueError unless ``speed`` is a finite number >= 0 (0: as fast as possible)."""
    if not (speed >= 0.0 and speed < float("inf")):
        raise ValueError(f"replay speed must be a finite number >= 0 (0: as fast as possible), got {speed!r}")


class ReplayPlan:
    """Which recorded messages are due when: sorted log times, a cursor and a :class:`ReplayClock`.

    ``start_ns`` (default: the first message) is where playback starts and where ``loop`` returns to.
    """

    def __init__(self, log_times_ns: Sequence[int], now_s: float, speed: float = 1.0, start_ns: int | None = None,
                 loop: bool = False) -> None:
        if any(b < a for a, b in itertools.pairwise(log_times_ns)):
            raise ValueError("log times must be sorted (load the log in log-time order)")
        self.times = log_times_ns
        self.first_ns = log_times_ns[0] if log_times_ns else 0
        self.last_ns = log_times_ns[-1] if log_times_ns else 0
        self.start_ns = self.first_ns if start_ns is None else int(start_ns)
        self.loop = loop
        self.loops = 0
        self.cursor = bisect.bisect_left(self.times, self.start_ns)
        self.clock = ReplayClock(self.start_ns, now_s, speed)

    @property
    def done(self) -> bool:
        return self.cursor >= len(self.times) and not (self.loop and self._loopable)

    @property
    def _loopable(self) -> bool:
        return bisect.bisect_left(self.times, self.start_ns) < len(self.times)

    def replay_time_ns(self, now_s: float) -> int:
        """Replay time now, for progress lines (speed 0: the last message sent)."""
        t = self.clock.replay_time_ns(now_s)
        if t is None:
            return self.times[self.cursor - 1] if self.cursor > 0 else self.start_ns
        return min(t, self.last_ns) if self.cursor >= len(self.times) else t

    def due(self, now_s: float, max_count: int | None = None) -> range:
        """Indices of the messages due at ``now_s`` (at most ``max_count``); advances the cursor past them."""
        if self.cursor >= len(self.times):
            if not (self.loop and self._loopable):
                return range(self.cursor, self.cursor)
            self.loops += 1
            self.cursor = bisect.bisect_left(self.times, self.start_ns)
            self.clock.seek(self.start_ns, now_s)
        if self.clock.paused:
            return range(self.cursor, self.cursor)
        t = self.clock.replay_time_ns(now_s)
        end = len(self.times) if t is None else bisect.bisect_right(self.times, t, lo=self.cursor)
        if max_count is not None:
            end = min(end, self.cursor + max_count)
        out = range(self.cursor, end)
        self.cursor = end
        return out

    def next_due_s(self, now_s: float) -> float | None:
        """Wall time when the next message is due (``now_s`` if one is due); None if paused or finished."""
        if self.cursor >= len(self.times):
            return now_s if self.loop and self._loopable else None
        return self.clock.wall_time_s(self.times[self.cursor], now_s)

    def pause(self, now_s: float) -> None:
        self.clock.pause(now_s, at_log_ns=self.replay_time_ns(now_s))

    def resume(self, now_s: float) -> None:
        self.clock.resume(now_s)

    def seek(self, log_ns: int, now_s: float) -> None:
        """Continue from the first message at or after ``log_ns`` (clamped to the log)."""
        log_ns = min(max(int(log_ns), self.first_ns), self.last_ns + 1)
        self.cursor = bisect.bisect_left(self.times, log_ns)
        self.clock.seek(log_ns, now_s)

    def seek_offset(self, offset_s: float, now_s: float) -> None:
        """:meth:`seek` to ``offset_s`` seconds after the first message of the log."""
        self.seek(self.first_ns + round(offset_s * 1e9), now_s)

    def set_speed(self, speed: float, now_s: float) -> None:
        self.clock.set_speed(speed, now_s, at_log_ns=self.replay_time_ns(now_s))


def apply_command(plan: ReplayPlan, line: str, now_s: float) -> str:
    """Apply an operator command to ``plan``; returns what was done, ``"quit"`` to stop, or an error text."""
    words = line.strip().lower().split()
    if not words:
        return ""
    cmd, args = words[0], words[1:]
    try:
        if cmd in ("p", "pause"):
            plan.pause(now_s)
            return "paused"
        if cmd in ("r", "resume", "play"):
            plan.resume(now_s)
            return "resumed"
        if cmd in ("s", "seek") and len(args) == 1:
            plan.seek_offset(float(args[0]), now_s)
            return f"seek to {float(args[0]):.3f} s"
        if cmd == "speed" and len(args) == 1:
            plan.set_speed(float(args[0]), now_s)
            return f"speed {float(args[0]):g}"
        if cmd == "max":
            plan.set_speed(0.0, now_s)
            return "speed max"
        if cmd in ("q", "quit", "exit"):
            return "quit"
    except ValueError as exc:
        return f"error: {exc}"
    return f"error: unknown command {line.strip()!r} (pause, resume, seek S, speed N, max, quit)"
