"""MCAP → zenoh replay: a recorded flight played back onto the keys it was recorded from.

Contract (docs/architecture.md, "Decisions"): the replay publishes **exactly the recorded bytes on the
recorded keys**, and every sample carries the zenoh attachment ``blimp.zenoh_session.REPLAY_ATTACHMENT``
(``b"replay=1"``). Consumers may treat a replayed sample like a live one, with one exception: **a
bridge that owns a link to a real vehicle must never forward a sample marked as replay** (a replayed
``gcs/force_cmd``, arm or e-stop must not command a real blimp), and the recorder files replayed samples
on separate ``replay=1`` channels (or drops them). Payloads keep their own ``stamp_ns``: a replay does
not rewrite time, so a consumer that needs "now" uses its own clock.

Pure parts (no sockets, no clock, tested with a fake time):

* :class:`ReplayClock` maps wall time (any monotonic seconds of the caller) to replay time (the log's
  ns): ``replay = anchor_log + (now - anchor_wall) · speed``; pause freezes it, seek re-anchors it.
  Speed 0 means as fast as possible.
* :class:`ReplayPlan` holds the recorded messages' log times (sorted) and a cursor; :meth:`ReplayPlan.due`
  says which messages are due at a wall time, :meth:`ReplayPlan.next_due_s` when the next one is.
* :func:`apply_command` turns an operator's line (``pause``, ``resume``, ``seek 12.5``, ``speed 4``,
  ``max``, ``quit``) into plan calls.

I/O part: :func:`load_log` (MCAP file → keys, payloads, log times in log-time order) and
:func:`run_replay` (zenoh session, one publisher per key with blocking congestion control so an
as-fast-as-possible replay drops nothing, a progress line per second).
"""

from __future__ import annotations

import bisect
import itertools
import logging
import select
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

from blimp.zenoh_session import REPLAY_ATTACHMENT, open_session

log = logging.getLogger(__name__)

__all__ = ["REPLAY_ATTACHMENT", "RecordedLog", "ReplayClock", "ReplayPlan", "ReplayStats", "apply_command",
           "load_log", "run_replay"]


class ReplayClock:
    """Replay time (log ns) as a function of wall time (seconds, the caller's monotonic clock).

    ``speed`` > 0 plays at that factor of real time; ``speed == 0`` means as fast as possible, in which
    case :meth:`replay_time_ns` is unbounded (``None``: everything is due).
    """

    def __init__(self, start_log_ns: int, now_s: float, speed: float = 1.0, paused: bool = False) -> None:
        _check_speed(speed)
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
        _check_speed(speed)
        current = self.replay_time_ns(now_s)
        if current is None:
            if at_log_ns is None:
                raise ValueError("leaving as-fast-as-possible needs the position (at_log_ns)")
            current = at_log_ns
        self._anchor_log_ns, self._anchor_wall_s, self._speed = current, now_s, float(speed)


def _check_speed(speed: float) -> None:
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


# ----------------------------------------------------------------------------------------------
# I/O


class LogReadError(ValueError):
    """The log cannot be replayed (missing, not MCAP, truncated); the text says what to do."""


@dataclass
class RecordedLog:
    """A log in memory, in log-time order: ``keys[key_index[i]]`` carried ``payloads[i]`` at ``log_times_ns[i]``."""

    keys: list[str]
    key_index: list[int]
    payloads: list[bytes]
    log_times_ns: list[int]

    def __len__(self) -> int:
        return len(self.payloads)


def load_log(path: str | Path) -> RecordedLog:
    """Read every message of a complete MCAP file, in log-time order (file order among equal times)."""
    from mcap.reader import SeekingReader

    p = Path(path)
    if not p.is_file():
        raise LogReadError(f"{p}: no such file")
    size = p.stat().st_size
    if size == 0:
        raise LogReadError(f"{p}: empty file, not an MCAP log")
    keys: list[str] = []
    index_of: dict[str, int] = {}
    key_index: list[int] = []
    payloads: list[bytes] = []
    times: list[int] = []
    with p.open("rb") as f:
        try:
            reader = SeekingReader(f, record_size_limit=size, validate_crcs=True)  # never replay a corrupt chunk
            if reader.get_summary() is None:
                raise LogReadError(f"{p}: has no summary section; run 'blimp log salvage {p} OUT.mcap' first")
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                k = index_of.get(channel.topic)
                if k is None:
                    _check_topic(p, channel.topic)
                    k = index_of[channel.topic] = len(keys)
                    keys.append(channel.topic)
                key_index.append(k)
                payloads.append(message.data)
                times.append(message.log_time)
        except LogReadError:
            raise
        except Exception as exc:
            raise LogReadError(f"{p}: cannot be read as a complete MCAP file ({type(exc).__name__}: {exc}); "
                               f"if it is truncated or damaged, run 'blimp log salvage {p} OUT.mcap' and replay OUT"
                               ) from None
    order = sorted(range(len(times)), key=times.__getitem__)  # stable: the reader's order among equal times
    if any(order[i] != i for i in range(len(order))):
        key_index = [key_index[i] for i in order]
        payloads = [payloads[i] for i in order]
        times = [times[i] for i in order]
    return RecordedLog(keys, key_index, payloads, times)


def _check_topic(path: Path, topic: str) -> None:
    """A recorded topic must be a plain zenoh key (no wildcards): a foreign log (ROS topics) is refused."""
    import zenoh

    problem = None
    if any(c in topic for c in "*$?#"):
        problem = "contains zenoh wildcard or reserved characters"
    else:
        try:
            zenoh.KeyExpr(topic)
        except Exception as exc:
            problem = f"is not a zenoh key expression ({str(exc).split(' at ')[0]})"
    if problem is not None:
        raise LogReadError(f"{path}: channel topic {topic!r} {problem}; not a log recorded by 'blimp log "
                           f"record' (topics blimp/<vehicle-id>/...)")


@dataclass
class ReplayStats:
    """Summary of one replay run."""

    sent: int
    keys: int
    wall_s: float
    span_s: float
    """Log time covered by the messages sent."""
    loops: int
    publish_errors: int

    @property
    def rate_msg_s(self) -> float:
        return self.sent / self.wall_s if self.wall_s > 0 else 0.0


class _LineReader:
    """Lines typed on an interactive stdin, read without blocking (None when there is no line)."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream

    def poll(self) -> str | None:
        readable, _, _ = select.select([self.stream], [], [], 0)
        if not readable:
            return None
        line = self.stream.readline()
        return "quit" if line == "" else line


def run_replay(path: str | Path, *, speed: float = 1.0, mode: str = "peer", connect: Iterable[str] = (),
               listen: Iterable[str] = (), start_s: float = 0.0, loop: bool = False,
               wait_subscribers_s: float = 1.0, status_period_s: float = 1.0, controls: IO[str] | None = None,
               stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic,
               zenoh_config: str | None = None) -> ReplayStats:
    """Publish the log at ``path`` on zenoh: recorded bytes, recorded keys, attachment ``replay=1``.

    ``start_s``: seconds after the first message. ``wait_subscribers_s``: before the first message, wait
    up to this long until every key has a matching subscriber (so a consumer started just before
    misses nothing). ``controls``: a text stream of operator commands (see :func:`apply_command`), e.g.
    an interactive stdin. ``zenoh_config``: a zenoh JSON5 file (TLS, credentials) merged under the options.
    Stops at the end (unless ``loop``), on SIGINT/SIGTERM or when ``stop`` is set.
    """
    import zenoh

    _check_speed(speed)
    recorded = load_log(path)
    stop = stop or threading.Event()
    if not len(recorded):
        log.warning("%s holds no messages: nothing to replay", path)
        return ReplayStats(0, 0, 0.0, 0.0, 0, 0)
    old_handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("signal %d: stopping the replay", signum)
            stop.set()

        old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    reader = _LineReader(controls) if controls is not None else None
    session = open_session(mode, connect, listen, zenoh_config)
    sent = errors = 0
    first_sent_ns: int | None = None
    last_sent_ns: int | None = None
    t_begin = clock()
    try:
        pubs = [session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK) for k in recorded.keys]
        deadline = clock() + wait_subscribers_s
        while clock() < deadline and not stop.is_set() and not all(p.matching_status for p in pubs):
            stop.wait(0.01)
        matched = sum(1 for p in pubs if p.matching_status)
        log.info("replaying %s: %d messages on %d keys (%d with a subscriber), %s, from %.3f s%s", path,
                 len(recorded), len(recorded.keys), matched, "as fast as possible" if speed == 0 else f"{speed:g}×",
                 start_s, ", looping" if loop else "")
        times, key_index, payloads = recorded.log_times_ns, recorded.key_index, recorded.payloads
        t_begin = now = clock()
        plan = ReplayPlan(times, now, speed, start_ns=times[0] + round(start_s * 1e9), loop=loop)
        next_status = now + status_period_s
        while not stop.is_set():
            if reader is not None:
                line = reader.poll()
                if line is not None:
                    what = apply_command(plan, line, clock())
                    if what == "quit":
                        break
                    if what:
                        log.info("replay: %s", what)
            for i in plan.due(clock(), max_count=1000):
                try:
                    pubs[key_index[i]].put(payloads[i], attachment=REPLAY_ATTACHMENT)
                except Exception as exc:  # one failed put must not end the replay
                    errors += 1
                    if errors == 1:
                        log.warning("zenoh put failed: %s (further failures are only counted)", exc)
                    continue
                sent += 1
                if first_sent_ns is None:
                    first_sent_ns = times[i]
                last_sent_ns = times[i]
            now = clock()
            if status_period_s > 0 and now >= next_status:
                next_status = now + status_period_s
                log.info("replay t=%.3f/%.3f s sent=%d%s", (plan.replay_time_ns(now) - plan.first_ns) * 1e-9,
                         (plan.last_ns - plan.first_ns) * 1e-9, sent, " (paused)" if plan.clock.paused else "")
            if plan.done:
                break
            nxt = plan.next_due_s(now)
            wake = next_status if nxt is None else min(nxt, next_status)
            if reader is not None:
                wake = min(wake, now + 0.1)
            if wake > now:
                stop.wait(min(wake - now, 0.5))
    finally:
        session.close()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    wall = clock() - t_begin
    span = 0.0 if first_sent_ns is None or last_sent_ns is None else (last_sent_ns - first_sent_ns) * 1e-9
    stats = ReplayStats(sent, len(recorded.keys), wall, span, plan.loops, errors)
    log.info("replay finished: sent=%d messages on %d keys in %.3f s (%.0f msg/s), %.3f s of log, errors=%d",
             sent, stats.keys, wall, stats.rate_msg_s, span, errors)
    return stats


def stdin_controls() -> IO[str] | None:
    """stdin if it is an interactive terminal (operator commands), else None."""
    try:
        return sys.stdin if sys.stdin is not None and sys.stdin.isatty() else None
    except (AttributeError, ValueError):
        return None
