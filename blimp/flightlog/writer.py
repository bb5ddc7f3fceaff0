"""The flight-log writer: zenoh samples, byte for byte, into a chunked, indexed MCAP stream.

Sans-I/O, built like ``mcap.writer.Writer`` (which it wraps): it writes to any binary stream the caller
hands it and every time comes from the caller. Nothing here opens a file, reads a clock or subscribes.

Channels and schemas (the on-disk format every log of this project has):

* One channel per zenoh key: topic = the key, message encoding ``json``, the message = the payload
  exactly as it was on the wire.
* Its schema is the ``blimp.wire`` JSON schema of the message type, registered once per
  ``(type, version)`` (name = the type's ``_type``, encoding ``jsonschema``). The type is read from the
  payload's envelope (``{"_type":"ImuSample","_v":1,...}``) or, when that is missing, from the key's
  topic suffix.
* A key may carry a *well-known* schema instead (``well_known``: topic suffix -> schema name and JSON
  schema, e.g. Foxglove's ``foxglove.PoseInFrame`` for payloads without an envelope).
* Unknown types (or versions) are recorded under a permissive schema (any JSON object) and counted;
  a payload that is not JSON at all goes to a channel of message encoding
  ``application/octet-stream`` without a schema.
* A sample a replay published (zenoh attachment ``replay=1``) goes to its own channel on the same
  topic with channel metadata ``{"replay": "1"}``; :meth:`FlightLogWriter.record` decides from the
  attachment, and ``replayed="skip"`` drops such samples instead.
* *View* channels sit beside the wire channels (:meth:`FlightLogWriter.write_view`): messages derived
  from the wire for a viewer (Foxglove's own schemas, ``gcs.foxglove_view``), on topics that are not
  zenoh keys, with channel metadata ``{"view": NAME}``. They are never wire bytes: the reader
  (``read_log``: replay, the dashboard, the re-simulation) skips them, so a log with or without them
  replays the same.

Times: ``log_time`` is the caller's receive time (ns); ``publish_time`` the publisher's when known,
else the log time. A message's own ``stamp_ns`` stays inside the payload.

:meth:`FlightLogWriter.maybe_flush` closes the chunk in progress and flushes the stream once per flush
interval of the caller's monotonic clock, so a crash loses at most about that interval
(:func:`blimp.flightlog.salvage` recovers the rest); :meth:`FlightLogWriter.close` writes the summary
and the indexes.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import IO, Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from blimp import wire
from blimp.flightlog.reader import VIEW_KEY
from blimp.zenoh_session import is_replay

log = logging.getLogger(__name__)

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
RAW_MESSAGE_ENCODING = "application/octet-stream"
"""Message encoding of a channel whose first payload was not JSON (recorded as is, without a schema)."""
LIBRARY = f"blimp-gcs recorder; {LIBRARY_IDENTIFIER}"
"""The MCAP header's library field of every log this project writes."""
REPLAY_METADATA = {"replay": "1"}
"""Channel metadata of a channel holding replayed samples."""
REPLAYED_POLICIES = ("mark", "skip")
_ENVELOPE = b'{"_type":"'
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

WellKnown = Mapping[str, tuple[str, Mapping[str, Any]]]
"""Topic suffix (the key after ``blimp/<id>/``) -> (schema name, JSON schema) for payloads without envelope."""


def type_for_topic(topic: str) -> type | None:
    """The ``blimp.wire`` type published on ``topic`` (the key after ``blimp/<id>/``), if any."""
    for cls in wire.MESSAGE_TYPES.values():
        if topic == cls.TOPIC:  # type: ignore[attr-defined]
            return cls
    return None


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
class WriterStats:
    """What a writer has written so far."""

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
    skipped_replayed: int = 0
    """Replayed samples dropped by :meth:`FlightLogWriter.record` (``replayed="skip"``)."""
    other_attachments: int = 0
    """Samples recorded whose attachment was something other than the replay mark (recorded as live)."""
    view_messages: int = 0
    """Messages written on view channels (not counted in ``messages``, ``bytes``, ``channels``)."""

    def line(self) -> str:
        return (f"messages={self.messages} bytes={self.bytes} channels={self.channels} schemas={self.schemas} "
                f"unknown_type={self.unknown_type_messages} replayed={self.replayed_messages} "
                f"flushes={self.flushes} view={self.view_messages}")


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


class FlightLogWriter:
    """Sans-I/O flight-log writer: :meth:`write` / :meth:`record` samples with caller timestamps,
    :meth:`maybe_flush`, :meth:`close`.

    ``stream`` is any binary stream (a file, ``BytesIO``); it is not closed by :meth:`close`.
    ``flush_interval_s`` bounds what a crash can lose; ``chunk_size`` (bytes, uncompressed) closes a
    chunk early when a burst fills it; ``compression`` is ``zstd``, ``lz4`` or ``none``. ``well_known``:
    schemas for keys whose payloads have no wire envelope (see the module docstring). ``replayed``:
    what :meth:`record` does with a sample marked as replay, ``"mark"`` (its own ``replay=1`` channel)
    or ``"skip"``.
    """

    def __init__(self, stream: IO[bytes], *, flush_interval_s: float = 1.0, chunk_size: int = 1024 * 1024,
                 compression: str = "zstd", well_known: WellKnown | None = None, replayed: str = "mark",
                 library: str = LIBRARY) -> None:
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if chunk_size < 1024:
            raise ValueError(f"chunk_size must be at least 1024 bytes, got {chunk_size!r}")
        comp = _COMPRESSION.get(compression)
        if comp is None:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        if replayed not in REPLAYED_POLICIES:
            raise ValueError(f"replayed must be 'mark' or 'skip', got {replayed!r}")
        self.flush_interval_ns = round(flush_interval_s * 1e9)
        self.replayed = replayed
        self._well_known = dict(well_known or {})
        self._writer = Writer(stream, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="", library=library)
        self._live: dict[str, _Channel] = {}
        self._replayed: dict[str, _Channel] = {}
        self._by_type: dict[tuple[str, str | None, int | None, bool], _Channel] = {}
        self._schemas: dict[tuple[str, int | None], int] = {}
        self._last_flush_ns: int | None = None
        self._dirty = False
        self._closed = False
        self._messages = self._bytes = self._flushes = 0
        self._skipped_replayed = self._other_attachments = 0
        self._views: dict[str, tuple[int, str]] = {}  # topic -> (channel id, message encoding)
        self._view_schemas: dict[tuple[str, str, bytes], int] = {}
        self._view_messages = 0

    # -- writing

    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None, *,
              replay: bool = False) -> None:
        """Record one sample: ``payload`` exactly as received on zenoh key ``key`` (``replay``: on the
        key's ``replay=1`` channel)."""
        if self._closed:
            raise ValueError("flight log writer is closed")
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

    def record(self, key: str, payload: bytes, log_time_ns: int, attachment: bytes | None = None,
               publish_time_ns: int | None = None) -> bool:
        """Record a zenoh sample with its attachment: marked as replay (``blimp.zenoh_session.is_replay``)
        it goes to the ``replay=1`` channel, or is dropped under ``replayed="skip"``; any other attachment
        is recorded as live and counted. Returns whether the sample was written."""
        replay = False
        if attachment is not None:
            if is_replay(attachment):
                if self.replayed == "skip":
                    self._skipped_replayed += 1
                    return False
                replay = True
            else:
                self._other_attachments += 1
        self.write(key, payload, log_time_ns, publish_time_ns, replay=replay)
        return True

    def write_view(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str, data: bytes,
                   log_time_ns: int, view: str = "foxglove") -> None:
        """Record one message on a view channel: ``topic`` (not a zenoh key), ``schema`` = (name, encoding,
        bytes) registered once, channel metadata ``{"view": view}``. A topic keeps its first schema and
        message encoding; another one for the same topic is refused (``ValueError``)."""
        if self._closed:
            raise ValueError("flight log writer is closed")
        ch = self._views.get(topic)
        if ch is None:
            sid = self._view_schemas.get(schema)
            if sid is None:
                sid = self._view_schemas[schema] = self._writer.register_schema(*schema)
            ch = self._views[topic] = (self._writer.register_channel(topic, message_encoding, sid, {VIEW_KEY: view}),
                                       message_encoding)
        elif ch[1] != message_encoding:
            raise ValueError(f"view channel {topic}: message encoding {message_encoding!r}, registered {ch[1]!r}")
        self._writer.add_message(ch[0], log_time_ns, data, log_time_ns, 0)
        self._view_messages += 1
        self._dirty = True

    @property
    def stats(self) -> WriterStats:
        """Counts so far (computed on demand: the write path only bumps two integers)."""
        chans = self._all_channels()
        return WriterStats(
            messages=self._messages, bytes=self._bytes, channels=len(chans), schemas=len(self._schemas),
            unknown_type_messages=sum(c.messages for c in chans if c.unknown),
            replayed_messages=sum(c.messages for c in chans if c.replay), flushes=self._flushes,
            skipped_replayed=self._skipped_replayed, other_attachments=self._other_attachments,
            view_messages=self._view_messages)

    def per_topic(self) -> dict[str, int]:
        """Messages written per topic (zenoh key), replayed channels included."""
        out: dict[str, int] = {}
        for ch in self._all_channels():
            out[ch.topic] = out.get(ch.topic, 0) + ch.messages
        return out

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
        topic = key.split("/", 2)[2] if key.count("/") >= 2 else None
        cls = wire.MESSAGE_TYPES.get(type_name) if type_name is not None else None
        if type_name is None:
            cls = type_for_topic(topic if topic is not None else key)
            if cls is not None:
                version = cls.VERSION  # type: ignore[attr-defined]
        known = cls is not None and version == cls.VERSION  # type: ignore[attr-defined]
        encoding = MESSAGE_ENCODING
        special = self._well_known.get(topic) if type_name is None and topic is not None else None
        schema_id: int
        if special is not None:  # a well-known schema (no wire envelope): viewers know it by name
            known = True
            name, schema = special
            schema_id = self._schema_id((name, None), lambda: schema)
        elif known:
            assert cls is not None
            schema_id = self._schema_id((cls.__name__, version), lambda: wire.json_schema(cls))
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

    def _schema_id(self, schema_key: tuple[str, int | None], build: Callable[[], Mapping[str, Any]]) -> int:
        sid = self._schemas.get(schema_key)
        if sid is None:
            data = json.dumps(build(), separators=(",", ":"), ensure_ascii=False).encode()
            sid = self._schemas[schema_key] = self._writer.register_schema(schema_key[0], SCHEMA_ENCODING, data)
        return sid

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

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics) and the indexes."""
        if self._closed:
            return
        self._writer.finish()
        self._closed = True

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
