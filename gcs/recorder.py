"""The flight recorder: every sample of a vehicle's key space into one chunked, indexed MCAP file.

Two parts, as everywhere in this project:

* :class:`McapRecorder`, sans-I/O: a ``mcap.writer.Writer`` over a caller's stream, timestamps
  supplied by the caller. One channel per zenoh key (topic = the key, message encoding ``json``),
  its schema the ``blimp.wire`` JSON schema of the message type, registered once per type (name =
  the type's ``_type``, encoding ``jsonschema``). The type is read from the payload's envelope
  (``{"_type":"ImuSample","_v":1,...}``) or, when that is missing, from the key's topic suffix.
  Unknown types are recorded too, under a permissive schema, and counted. Keys of
  ``gcs.foxglove.TOPICS`` (no envelope) get their Foxglove schema name (``foxglove.PoseInFrame``, ...),
  so Foxglove shows the flight in 3-D without set-up. Samples a replay
  published (``blimp.zenoh_session.REPLAY_ATTACHMENT``) go to their own channel on the same topic
  with channel metadata ``replay=1``. :meth:`McapRecorder.maybe_flush` closes the chunk in progress
  and flushes the stream once per flush interval, so a crash loses at most about that interval
  (``blimp log salvage`` recovers the rest); :meth:`McapRecorder.close` writes the summary and indexes.
* :func:`run_recorder`, the thin process loop: a zenoh subscriber on ``blimp/<vehicle_id>/**`` whose
  callback only queues ``(key, payload, attachment, receive time)``; the main thread writes, flushes
  (and fsyncs) on a timer, logs counts once per status period, and closes the file cleanly on
  SIGINT/SIGTERM or after the duration.

Times: ``log_time`` is the receive time, ns since the UNIX epoch (wall clock: the recorder is the one
place that stamps arrival); ``publish_time`` is the publisher's time when the caller knows it, else
the log time. The message's own ``stamp_ns`` (simulated time in lockstep runs) stays in the payload.
"""

from __future__ import annotations

import collections
import json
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

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from blimp import wire
from blimp.zenoh_session import is_replay, open_session
from gcs import foxglove

log = logging.getLogger(__name__)

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
RAW_MESSAGE_ENCODING = "application/octet-stream"
"""Message encoding of a channel whose first payload was not JSON (recorded as is, without a schema)."""
LIBRARY = f"blimp-gcs recorder; {LIBRARY_IDENTIFIER}"
REPLAY_METADATA = {"replay": "1"}
_ENVELOPE = b'{"_type":"'
_TOPIC_TYPES: dict[str, type] = {}


def _type_for_topic(topic: str) -> type | None:
    if not _TOPIC_TYPES:
        _TOPIC_TYPES.update({cls.TOPIC: cls for cls in wire.MESSAGE_TYPES.values()})  # type: ignore[attr-defined]
    return _TOPIC_TYPES.get(topic)


def permissive_schema(type_name: str) -> dict[str, Any]:
    """Schema registered for a message type this build does not know: any JSON object."""
    return {"title": type_name, "description": "message type unknown to this build; recorded as received",
            "type": "object"}


def _fast_envelope(payload: bytes) -> tuple[str, int, int] | None:
    """``(_type, _v, n)`` when ``payload`` starts with the ``blimp.wire.encode`` envelope; ``payload[:n]``
    is the envelope up to and including the character after the version."""
    if not payload.startswith(_ENVELOPE):
        return None
    end = payload.find(b'"', len(_ENVELOPE))
    if end < 0 or not payload.startswith(b',"_v":', end + 1):
        return None
    start_v = stop_v = end + 7
    while stop_v < len(payload) and 48 <= payload[stop_v] <= 57:
        stop_v += 1
    if stop_v == start_v or stop_v >= len(payload) or payload[stop_v] not in b",}":
        return None
    return payload[len(_ENVELOPE):end].decode("utf-8", "replace"), int(payload[start_v:stop_v]), stop_v + 1


def envelope(payload: bytes) -> tuple[str, int | None] | None:
    """``(_type, _v)`` of a payload in the wire envelope, or None if it has none (not ``blimp.wire`` JSON).

    Fast path for ``blimp.wire.encode`` output, whose first two fields are ``_type`` and ``_v``; other
    JSON objects are parsed.
    """
    fast = _fast_envelope(payload)
    if fast is not None:
        return fast[0], fast[1]
    try:
        body = json.loads(payload)
    except (UnicodeDecodeError, ValueError):
        return None
    if isinstance(body, dict) and isinstance(body.get("_type"), str):
        v = body.get("_v")
        return body["_type"], v if isinstance(v, int) and not isinstance(v, bool) else None
    return None


def _is_json(payload: bytes) -> bool:
    try:
        json.loads(payload)
    except (UnicodeDecodeError, ValueError):
        return False
    return True


@dataclass
class RecorderStats:
    """What the recorder has written so far."""

    messages: int = 0
    bytes: int = 0
    """Payload bytes written."""
    channels: int = 0
    schemas: int = 0
    unknown_type_messages: int = 0
    """Messages recorded under a permissive schema (type unknown to this build, or no type at all)."""
    replayed_messages: int = 0
    """Messages recorded on a ``replay=1`` channel."""
    flushes: int = 0

    def line(self) -> str:
        return (f"messages={self.messages} bytes={self.bytes} channels={self.channels} schemas={self.schemas} "
                f"unknown_type={self.unknown_type_messages} replayed={self.replayed_messages} "
                f"flushes={self.flushes}")


class _Channel:
    __slots__ = ("id", "messages", "prefix", "replay", "sequence", "topic", "unknown")

    def __init__(self, channel_id: int, topic: str, prefix: bytes | None, unknown: bool, replay: bool) -> None:
        self.id = channel_id
        self.replay = replay
        self.topic = topic
        self.prefix = prefix
        self.sequence = 0
        self.messages = 0
        self.unknown = unknown


class McapRecorder:
    """Sans-I/O MCAP recorder: ``write`` samples with caller timestamps, ``maybe_flush``, ``close``.

    ``stream`` is any binary stream (a file, ``BytesIO``); it is not closed by :meth:`close`.
    ``flush_interval_s`` bounds what a crash can lose; ``chunk_size`` (bytes, uncompressed) closes a
    chunk early when a burst fills it. Chunks are zstd compressed.
    """

    def __init__(self, stream: IO[bytes], *, flush_interval_s: float = 1.0, chunk_size: int = 1024 * 1024,
                 compression: str = "zstd") -> None:
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if chunk_size < 1024:
            raise ValueError(f"chunk_size must be at least 1024 bytes, got {chunk_size!r}")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        self.flush_interval_ns = round(flush_interval_s * 1e9)
        self._writer = Writer(stream, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="", library=LIBRARY)
        self._live: dict[str, _Channel] = {}
        self._replayed: dict[str, _Channel] = {}
        self._by_type: dict[tuple[str, str | None, int | None, bool], _Channel] = {}
        self._schemas: dict[tuple[str, int | None], int] = {}
        self._last_flush_ns: int | None = None
        self._dirty = False
        self._closed = False
        self._messages = self._bytes = self._flushes = 0

    # -- writing

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None, *,
              replay: bool = False) -> None:
        """Record one sample: ``payload`` exactly as received on zenoh key ``key``."""
        if self._closed:
            raise ValueError("recorder is closed")
        ch = (self._replayed if replay else self._live).get(key)
        if ch is None or (not payload.startswith(ch.prefix) if ch.prefix is not None
                          else payload.startswith(_ENVELOPE)):
            ch = self._channel_for(key, payload, replay)
        seq = ch.sequence = (ch.sequence + 1) & 0xFFFFFFFF
        self._writer.add_message(ch.id, log_time_ns, payload,
                                 log_time_ns if publish_time_ns is None else publish_time_ns, seq)
        ch.messages += 1
        self._messages += 1
        self._bytes += len(payload)
        self._dirty = True

    @property
    def stats(self) -> RecorderStats:
        """Counts so far (computed on demand: the write path only bumps two integers)."""
        chans = self._all_channels()
        return RecorderStats(
            messages=self._messages, bytes=self._bytes, channels=len(chans), schemas=len(self._schemas),
            unknown_type_messages=sum(c.messages for c in chans if c.unknown),
            replayed_messages=sum(c.messages for c in chans if c.replay), flushes=self._flushes)

    def _all_channels(self) -> list[_Channel]:
        return list({id(c): c for c in self._by_type.values()}.values())

    def _channel_for(self, key: str, payload: bytes, replay: bool) -> _Channel:
        env = envelope(payload)
        type_name, version = env if env is not None else (None, None)
        ch = self._by_type.get((key, type_name, version, replay))
        if ch is None:
            ch = self._register(key, payload, type_name, version, replay)
            self._by_type[(key, type_name, version, replay)] = ch
        (self._replayed if replay else self._live)[key] = ch
        return ch

    def _register(self, key: str, payload: bytes, type_name: str | None, version: int | None,
                  replay: bool) -> _Channel:
        cls = wire.MESSAGE_TYPES.get(type_name) if type_name is not None else None
        if type_name is None:
            topic = key.split("/", 2)[2] if key.count("/") >= 2 else key
            cls = _type_for_topic(topic)
            if cls is not None:
                version = cls.VERSION  # type: ignore[attr-defined]
        known = cls is not None and version == cls.VERSION  # type: ignore[attr-defined]
        encoding = MESSAGE_ENCODING
        fox = foxglove.TOPICS.get(key.split("/", 2)[2]) if type_name is None and key.count("/") >= 2 else None
        if fox is not None:  # a Foxglove well-known schema (no wire envelope): Foxglove knows it by name
            known = True
            schema_id = self._schema_id((fox, None), lambda: foxglove.json_schema(fox))
        elif known:
            assert cls is not None
            schema_key: tuple[str, int | None] = (cls.__name__, version)
            schema_id = self._schema_id(schema_key, lambda: wire.json_schema(cls))
        elif type_name is not None or _is_json(payload):
            name = type_name if type_name is not None else "unknown"
            schema_id = self._schema_id((name, version), lambda: permissive_schema(name))
        else:
            schema_id, encoding = 0, RAW_MESSAGE_ENCODING
        metadata = dict(REPLAY_METADATA) if replay else {}
        channel_id = self._writer.register_channel(key, encoding, schema_id, metadata)
        fast = _fast_envelope(payload)
        prefix = payload[:fast[2]] if fast is not None else None  # later samples of the key: one startswith
        log.debug("channel %d: %s (%s%s)", channel_id, key, type_name, ", replay" if replay else "")
        return _Channel(channel_id, key, prefix, unknown=not known, replay=replay)

    def _schema_id(self, schema_key: tuple[str, int | None], build: Any) -> int:
        sid = self._schemas.get(schema_key)
        if sid is None:
            data = json.dumps(build(), separators=(",", ":"), ensure_ascii=False).encode()
            sid = self._schemas[schema_key] = self._writer.register_schema(schema_key[0], SCHEMA_ENCODING, data)
        return sid

    def per_topic(self) -> dict[str, int]:
        """Messages written per topic (zenoh key), replayed channels included."""
        out: dict[str, int] = {}
        for ch in self._all_channels():
            out[ch.topic] = out.get(ch.topic, 0) + ch.messages
        return out

    # -- flushing and closing

    def maybe_flush(self, now_ns: int) -> bool:
        """Close the chunk and flush the stream if ``flush_interval_s`` has passed since the last flush.

        ``now_ns`` is any monotonic clock of the caller (the first call starts the interval). Returns
        whether it flushed.
        """
        if self._last_flush_ns is None:
            self._last_flush_ns = now_ns
            return False
        if now_ns - self._last_flush_ns < self.flush_interval_ns:
            return False
        self._last_flush_ns = now_ns
        self.flush()
        return True

    def flush(self) -> None:
        """Close the chunk in progress (if any) and flush the stream now."""
        if self._closed:
            return
        if self._dirty:
            self._writer.flush()
            self._flushes += 1
            self._dirty = False

    def close(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics) and the indexes."""
        if self._closed:
            return
        self._writer.finish()
        self._closed = True

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------
# the process loop


class _SampleQueue:
    """What the zenoh callback hands to the writing thread (a deque: append and popleft are atomic)."""

    def __init__(self) -> None:
        self.items: collections.deque[tuple[str, bytes, bytes | None, int]] = collections.deque()
        self.received = 0

    def on_sample(self, sample: Any) -> None:
        att = sample.attachment
        self.items.append((str(sample.key_expr), sample.payload.to_bytes(),
                           None if att is None else att.to_bytes(), time.time_ns()))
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
                 zenoh_config: str | None = None) -> RecordResult:
    """Record ``blimp/<vehicle_id>/**`` to ``out_path`` until the duration, SIGINT/SIGTERM or ``stop``.

    ``replayed``: ``"mark"`` records replayed samples on ``replay=1`` channels, ``"skip"`` drops them.
    Signal handlers are installed only when called from the main thread. ``zenoh_config``: a zenoh JSON5
    config file under the session (TLS, credentials; :func:`blimp.zenoh_session.session_config`).
    """
    if replayed not in ("mark", "skip"):
        raise ValueError(f"replayed must be 'mark' or 'skip', got {replayed!r}")
    key_expr = wire.key(vehicle_id, "**")
    path = Path(out_path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; choose another --out or pass --force")
    stop = stop or threading.Event()
    queue = _SampleQueue()
    skipped = others = 0
    old_handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("signal %d: stopping the recorder", signum)
            stop.set()

        old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    session = None
    t_start = time.monotonic()
    with path.open("wb") as f:
        rec = McapRecorder(f, flush_interval_s=flush_interval_s)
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
                    key, payload, att, t_ns = items.popleft()
                    replay = False
                    if att is not None:
                        if is_replay(att):
                            if replayed == "skip":
                                skipped += 1
                                continue
                            replay = True
                        else:
                            others += 1
                    rec.write(key, payload, t_ns, replay=replay)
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
    result = RecordResult(str(path), rec.stats, skipped, others, time.monotonic() - t_start)
    log.info("recorder stopped: %s skipped_replayed=%d other_attachments=%d in %.1f s; %s closed and indexed",
             rec.stats.line(), skipped, others, result.duration_s, path)
    return result


# ----------------------------------------------------------------------------------------------
# throughput (issue 4 target: at least 50k messages/s written)


def measure_throughput(n_messages: int = 200_000, payload_bytes: int = 200, n_keys: int = 8,
                       repeats: int = 3) -> dict[str, float]:
    """Messages/s written into ``BytesIO`` by :class:`McapRecorder` and by a bare ``mcap`` Writer (the peer).

    Pre-encoded ``ForceCommand`` payloads padded to ``payload_bytes`` on ``n_keys`` keys, 10 kHz of log
    time, a flush every simulated second; best of ``repeats`` runs each.
    """
    import io

    base = wire.encode(wire.ForceCommand(0, (0.5, 0.1, -1.8), "", True))
    pad = max(0, payload_bytes - len(base))
    payload = wire.encode(wire.ForceCommand(0, (0.5, 0.1, -1.8), "x" * pad, True))
    keys = [f"blimp/bench/gcs/force_cmd{k}" for k in range(n_keys)]
    step_ns = 100_000

    def recorder_run() -> float:
        rec = McapRecorder(io.BytesIO())
        t0 = time.perf_counter()
        for i in range(n_messages):
            t = i * step_ns
            rec.write(keys[i % n_keys], payload, t)
            if i % 64 == 0:
                rec.maybe_flush(t)
        rec.close()
        return n_messages / (time.perf_counter() - t0)

    def writer_run() -> float:
        w = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("ForceCommand", SCHEMA_ENCODING, b"{}")
        ids = [w.register_channel(k, MESSAGE_ENCODING, sid) for k in keys]
        per_second = 1_000_000_000 // step_ns
        t0 = time.perf_counter()
        for i in range(n_messages):
            t = i * step_ns
            w.add_message(ids[i % n_keys], t, payload, t, i)
            if i % per_second == 0:
                w.flush()
        w.finish()
        return n_messages / (time.perf_counter() - t0)

    rec_rate = max(recorder_run() for _ in range(repeats))
    writer_rate = max(writer_run() for _ in range(repeats))
    return {"recorder_msg_s": rec_rate, "mcap_writer_msg_s": writer_rate, "payload_bytes": float(len(payload)),
            "messages": float(n_messages)}
