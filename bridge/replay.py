"""MCAP → zenoh replay: a recorded flight played back onto the keys it was recorded from.

Contract (docs/architecture.md, "Decisions"): the replay publishes **exactly the recorded bytes on the
recorded keys**, and every sample carries the zenoh attachment ``blimp.zenoh_session.REPLAY_ATTACHMENT``
(``b"replay=1"``). Consumers may treat a replayed sample like a live one, with one exception: **a
bridge that owns a link to a real vehicle must never forward a sample marked as replay** (a replayed
``gcs/force_cmd``, arm or e-stop must not command a real blimp), and the recorder files replayed samples
on separate ``replay=1`` channels (or drops them). Payloads keep their own ``stamp_ns``: a replay does
not rewrite time, so a consumer that needs "now" uses its own clock.

A thin loop: the log is read by :func:`blimp.flightlog.load_log` (a truncated or damaged log is refused
with a text saying what is wrong and to salvage it), and :class:`blimp.flightlog.ReplayPlan` says what is
due when (pacing, pause, seek, speed, loop, operator commands: :func:`blimp.flightlog.apply_command`).
:func:`run_replay` adds the zenoh session, one publisher per key with blocking congestion control so an
as-fast-as-possible replay drops nothing, and a progress line per second.
"""

from __future__ import annotations

import logging
import select
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

from blimp.flightlog import (
    FlightLogError,
    RecordedLog,
    ReplayClock,
    ReplayPlan,
    apply_command,
    check_speed,
    load_log,
)
from blimp.zenoh_session import REPLAY_ATTACHMENT, open_session

log = logging.getLogger(__name__)
DRAIN_S = 0.5
"""After the last put, wait this long before closing the session (zenoh has no flush), s."""

LogReadError = FlightLogError
"""The log cannot be replayed (missing, not MCAP, truncated, damaged, foreign); the text says what to do."""

__all__ = ["REPLAY_ATTACHMENT", "LogReadError", "RecordedLog", "ReplayClock", "ReplayPlan", "ReplayStats",
           "apply_command", "load_log", "run_replay", "stdin_controls"]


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

    check_speed(speed)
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
        if sent:  # let zenoh's queues drain: a close right after the last put dropped the tail of a fast replay
            # (229 of 762 samples inside the full test suite: the last ones, all of them)
            time.sleep(DRAIN_S)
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
