"""The recorder process: every sample of a vehicle's key space into one chunked, indexed MCAP file.

A thin loop over :class:`blimp.flightlog.FlightLogWriter`, which owns the log format (one JSON-schema
channel per zenoh key, the payload exactly as on the wire, replayed samples on ``replay=1`` channels,
flushes bounded by an interval). What this module adds:

* :class:`McapRecorder`: the writer with the ground station's well-known schemas (the keys of
  ``gcs.foxglove.TOPICS``, no wire envelope, get their Foxglove schema name) and, given a
  :class:`gcs.foxglove_view.FoxgloveView`, Foxglove's own channels beside the wire channels (view
  channels: derived from each live sample, stamped with its log time; docs/foxglove.md).
* :func:`run_recorder`: a zenoh subscriber on ``blimp/<vehicle_id>/**`` whose callback only queues
  ``(key, payload, attachment, receive time)``; the main thread hands the samples to the writer,
  flushes (and fsyncs) on a timer, logs counts once per status period, and closes the file cleanly on
  SIGINT/SIGTERM or after the duration.

Times: ``log_time`` is the receive time, ns since the UNIX epoch (wall clock: the recorder is the one
place that stamps arrival). The message's own ``stamp_ns`` (simulated time in lockstep runs) stays in
the payload.
"""

from __future__ import annotations

import collections
import datetime as dt
import logging
import os
import signal
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

from blimp import wire
from blimp.flightlog import FlightLogWriter, WellKnown, WriterStats, envelope
from blimp.flightlog.writer import REPLAYED_POLICIES
from blimp.zenoh_session import open_session
from gcs import foxglove
from gcs.foxglove_view import VIEW_NAME, FoxgloveView

log = logging.getLogger(__name__)

RecorderStats = WriterStats
"""What the recorder has written so far (:class:`blimp.flightlog.WriterStats`)."""

__all__ = ["McapRecorder", "RecordResult", "RecorderStats", "envelope", "foxglove_schemas", "run_recorder",
           "timestamped_path"]


def timestamped_path(directory: str | os.PathLike[str], now: dt.datetime | None = None) -> Path:
    """``DIR/flight-YYYYmmdd-HHMMSS.mcap`` (UTC start time; ``-2``, ``-3``... when that name is taken).

    ``blimp log record --out-dir DIR``: every recorder start gets a new file, so a restarted recorder
    (a compose service, a crash) never writes over the last flight. ``DIR`` is created if missing.
    The name is only the first free one: :func:`run_recorder` still creates the file exclusively.
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise FileExistsError(f"{d} is not a directory (--out-dir)")
    d.mkdir(parents=True, exist_ok=True)
    stem = f"flight-{(now or dt.datetime.now(dt.UTC)).strftime('%Y%m%d-%H%M%S')}"
    path, n = d / f"{stem}.mcap", 1
    while path.exists():
        n += 1
        path = d / f"{stem}-{n}.mcap"
    return path


def foxglove_schemas() -> WellKnown:
    """Topic -> (Foxglove schema name, JSON schema) for the writer's ``well_known``."""
    return {topic: (name, foxglove.json_schema(name)) for topic, name in foxglove.TOPICS.items()}


class McapRecorder(FlightLogWriter):
    """:class:`blimp.flightlog.FlightLogWriter` with the Foxglove topics' schemas (``well_known``) and an
    optional Foxglove view: each live (not replayed) sample written is also fed to ``view`` and what it
    makes goes to view channels at the same log time. The wire channels are the same with or without it,
    and a view that fails on a sample costs that sample's view only (logged once, counted in
    ``view_errors``): the wire is recorded regardless."""

    def __init__(self, stream: IO[bytes], *, view: FoxgloveView | None = None, **options: Any) -> None:
        options.setdefault("well_known", foxglove_schemas())
        super().__init__(stream, **options)
        self.view = view
        self.view_errors = 0

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None, *,
              replay: bool = False, message: Any = None) -> None:
        """Record ``payload`` on ``key``; ``message``: the payload already decoded (the view skips decoding it)."""
        super().write(key, payload, log_time_ns, publish_time_ns, replay=replay)
        if self.view is not None and not replay:
            try:
                out = (self.view.feed(message, log_time_ns) if message is not None and self.view.wants(key)
                       else self.view.feed_payload(key, payload, log_time_ns))
            except Exception:
                self.view_errors += 1
                if self.view_errors == 1:
                    log.exception("Foxglove view failed on a sample of %s (the wire channels are recorded "
                                  "regardless; further failures are only counted)", key)
                return
            for m in out:
                c = m.channel
                self.write_view(c.topic, (c.schema_name, c.schema_encoding, c.schema_data), c.message_encoding,
                                m.data, m.log_time_ns, VIEW_NAME)


# ----------------------------------------------------------------------------------------------
# the process loop


class _SampleQueue:
    """What the zenoh callback hands to the writing thread (a deque: append and popleft are atomic)."""

    def __init__(self) -> None:
        self.items: collections.deque[tuple[str, bytes, int, bytes | None]] = collections.deque()
        """``(key, payload, receive time ns, attachment)``: the arguments of ``FlightLogWriter.record``."""
        self.received = 0

    def on_sample(self, sample: Any) -> None:
        att = sample.attachment
        self.items.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns(),
                           None if att is None else att.to_bytes()))
        self.received += 1


@dataclass
class RecordResult:
    """Summary of one recording run."""

    path: str
    stats: RecorderStats
    skipped_replayed: int
    other_attachments: int
    duration_s: float


def run_recorder(vehicle_id: str, out_path: str | os.PathLike[str], *, mode: str = "peer",
                 connect: Iterable[str] = (), listen: Iterable[str] = (), duration_s: float | None = None,
                 flush_interval_s: float = 1.0, replayed: str = "mark", status_period_s: float = 1.0,
                 overwrite: bool = False, fsync: bool = True, stop: threading.Event | None = None,
                 zenoh_config: str | None = None, view: FoxgloveView | None = None) -> RecordResult:
    """Record ``blimp/<vehicle_id>/**`` to ``out_path`` until the duration, SIGINT/SIGTERM or ``stop``.

    ``replayed``: ``"mark"`` records replayed samples on ``replay=1`` channels, ``"skip"`` drops them.
    Signal handlers are installed only when called from the main thread. ``zenoh_config``: a zenoh JSON5
    config file under the session (TLS, credentials; :func:`blimp.zenoh_session.session_config`).
    ``view``: also write Foxglove's channels (:class:`McapRecorder`).
    """
    if replayed not in REPLAYED_POLICIES:
        raise ValueError(f"replayed must be 'mark' or 'skip', got {replayed!r}")
    key_expr = wire.key(vehicle_id, "**")
    path = Path(out_path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; choose another --out or pass --force")
    stop = stop or threading.Event()
    queue = _SampleQueue()
    old_handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("signal %d: stopping the recorder", signum)
            stop.set()

        old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    session = None
    t_start = time.monotonic()
    try:  # "xb": not even a file made since the check above is overwritten
        stream = path.open("wb" if overwrite else "xb")
    except FileExistsError:
        raise FileExistsError(f"{path} exists; choose another --out or pass --force") from None
    with stream as f:
        rec = McapRecorder(f, flush_interval_s=flush_interval_s, replayed=replayed, view=view)
        try:
            session = open_session(mode, connect, listen, zenoh_config)
            sub = session.declare_subscriber(key_expr, queue.on_sample)
            log.info("recording %s to %s (flush every %g s)", key_expr, path, flush_interval_s)
            t_start = time.monotonic()
            next_status = t_start + status_period_s
            rec.maybe_flush(time.monotonic_ns())
            draining = False
            while True:
                items = queue.items
                while items:
                    rec.record(*items.popleft())
                if draining:
                    break
                now = time.monotonic()
                if rec.maybe_flush(time.monotonic_ns()) and fsync:
                    os.fsync(f.fileno())
                if status_period_s > 0 and now >= next_status:
                    next_status = now + status_period_s
                    log.info("recorder: %s", rec.stats.line())
                if stop.is_set() or (duration_s is not None and now - t_start >= duration_s):
                    sub.undeclare()
                    draining = True
                    continue
                if not items:
                    stop.wait(0.005)
        finally:
            rec.close()
            if fsync:
                f.flush()
                os.fsync(f.fileno())
            if session is not None:
                session.close()
            for s, h in old_handlers.items():
                signal.signal(s, h)
    stats = rec.stats
    result = RecordResult(str(path), stats, stats.skipped_replayed, stats.other_attachments,
                          time.monotonic() - t_start)
    log.info("recorder stopped: %s skipped_replayed=%d other_attachments=%d in %.1f s; %s closed and indexed",
             stats.line(), stats.skipped_replayed, stats.other_attachments, result.duration_s, path)
    return result
