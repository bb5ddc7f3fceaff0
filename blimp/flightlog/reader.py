"""Reading flight logs: records, summaries, the messages of a log, and salvage of a truncated one.

Sans-I/O like ``mcap``'s readers (which it uses): every function takes an open binary stream, reads it
from its current position, and never opens a file or waits for input. A stream is read to its footer
or to its first broken record, never further; record lengths are bounded by the stream's size, so a
corrupt length never allocates.

* :func:`iter_records` - every complete record in file order, chunks opened and CRC-checked; a damaged
  chunk (intact framing, failed CRC or decompression) is skipped and counted. This is ``mcap``'s
  non-seeking ``StreamReader``: on a truncated file (a crash, no summary, no footer) it still yields
  everything before the cut.
* :func:`summarize` - :class:`LogInfo`: from the summary section of a complete file without reading
  the data, else by :func:`scan` (a stream read).
* :func:`read_log` - :class:`RecordedLog`: keys, log times and payloads of every wire message in
  log-time order (file order among equal times; view channels, metadata ``view``, are
  skipped). Only a complete, undamaged log is read; anything else raises
  :class:`FlightLogError` saying what is wrong and how much :func:`salvage` would recover.
* :func:`salvage` - every complete record of a (possibly truncated or damaged) log into a new, chunked,
  indexed log: nothing recoverable is lost, and :class:`SalvageResult` says what could not be read.
* :func:`add_views` - a complete log copied with view channels derived from its wire messages (Foxglove's
  channels for a log recorded without them).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import IO, Any

from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, Writer

log = logging.getLogger(__name__)

VIEW_KEY = "view"
"""Channel metadata key of a view channel (value: the view's name, e.g. ``foxglove``): messages derived from
the wire for a viewer, written by ``FlightLogWriter.write_view``; :func:`read_log` skips them."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
SALVAGE_HINT = "run 'blimp log salvage {name} OUT.mcap'"


class FlightLogError(ValueError):
    """A log cannot be read (missing, empty, not MCAP, truncated, damaged); the text says what and why."""


def _label(name: str) -> str:
    return f"{name}: " if name else ""


def stream_size(stream: IO[bytes]) -> int:
    """Bytes from the stream's position to its end (the position is kept)."""
    pos = stream.tell()
    end = stream.seek(0, 2)
    stream.seek(pos)
    return end - pos


def check_head(stream: IO[bytes], size: int | None = None, name: str = "") -> int:
    """Check that the stream (from its position) is non-empty and starts with the MCAP magic; returns its
    size. The position is kept. Raises :class:`FlightLogError` naming what is wrong."""
    size = stream_size(stream) if size is None else size
    if size == 0:
        raise FlightLogError(f"{_label(name)}empty file (0 bytes), not an MCAP log")
    pos = stream.tell()
    head = stream.read(len(MCAP_MAGIC))
    stream.seek(pos)
    if head != MCAP_MAGIC[:len(head)]:
        raise FlightLogError(f"{_label(name)}not an MCAP file (starts with {head!r}, expected {MCAP_MAGIC!r})")
    if len(head) < len(MCAP_MAGIC):
        raise FlightLogError(f"{_label(name)}only {size} bytes, cut inside the MCAP magic: nothing to read")
    return size


# ----------------------------------------------------------------------------------------------
# records


@dataclass
class StreamRead:
    """The outcome of :func:`iter_records` once its iterator is exhausted."""

    complete: bool = False
    """The footer was reached."""
    readable_bytes: int = 0
    """Bytes up to the end of the last complete record (the whole stream when complete)."""
    stopped_because: str | None = None
    """Why the read stopped before the footer."""
    chunks: int = 0
    damaged_chunks: int = 0
    """Chunks whose framing was intact but whose content failed its CRC or decompression (skipped)."""
    damage: list[str] = field(default_factory=list)
    """One line per damaged chunk: where it ended and what failed."""


def iter_records(stream: IO[bytes], size: int, result: StreamRead) -> Iterator[Any]:
    """Every complete record of an MCAP stream of ``size`` bytes in file order, chunks opened and CRC-checked.

    Stops at the footer, or where a record is cut off or its framing is unreadable; ``result`` then
    says where and why. A chunk that is complete but fails its CRC is skipped and counted.
    """
    start = stream.tell()
    reader = StreamReader(stream, validate_crcs=True, emit_chunks=True, record_size_limit=max(size, 1))
    records = reader.records
    result.readable_bytes = len(MCAP_MAGIC)
    while True:
        try:
            record = next(records)
        except StopIteration:
            result.complete = True
            result.readable_bytes = size
            return
        except (EndOfFile, struct.error, RecordLengthLimitExceeded):  # a record longer than what is left
            cut = size - result.readable_bytes
            result.stopped_because = ("the file ends without a footer" if cut == 0 else
                                      f"the file ends inside a record: the last {cut} bytes are incomplete")
            return
        except Exception as exc:  # any other damage ends the readable part; say what it was
            result.stopped_because = (f"unreadable record after byte {result.readable_bytes}: "
                                      f"{type(exc).__name__}: {exc}")
            return
        result.readable_bytes = stream.tell() - start
        if isinstance(record, Chunk):
            result.chunks += 1
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception as exc:
                result.damaged_chunks += 1
                what = f"chunk ending at byte {result.readable_bytes}: {type(exc).__name__}: {exc}"
                result.damage.append(what)
                log.warning("%s skipped", what)
                continue
            yield from inner
            continue
        yield record
        if isinstance(record, Footer):  # only the closing magic follows
            result.complete = True
            result.readable_bytes = size
            return


# ----------------------------------------------------------------------------------------------
# summaries


@dataclass
class ChannelInfo:
    """One channel of a log."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    metadata: dict[str, str]
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass
class LogInfo:
    """A log's summary (what ``blimp log info`` reports)."""

    path: str
    size_bytes: int
    complete: bool
    """The footer was reached (the writer closed the file)."""
    source: str
    """"summary" (read from the summary section) or "stream" (every record read in file order)."""
    library: str = ""
    profile: str = ""
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    chunks: int = 0
    damaged_chunks: int = 0
    schemas: int = 0
    readable_bytes: int = 0
    """Bytes up to the end of the last complete record (the whole file when complete)."""
    stopped_because: str | None = None
    """Why a stream read stopped before the footer (truncated files)."""
    channels: list[ChannelInfo] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9


def scan(stream: IO[bytes], size: int | None = None, name: str = "") -> LogInfo:
    """Summarise an MCAP stream by reading every record (works on truncated files)."""
    size = check_head(stream, size, name)
    res = StreamRead()
    info = LogInfo(path=name, size_bytes=size, complete=False, source="stream")
    schemas: dict[int, Any] = {}
    channels: dict[int, ChannelInfo] = {}
    for rec in iter_records(stream, size, res):
        if isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue
            ch.messages += 1
            t = rec.log_time
            ch.first_ns = t if ch.first_ns is None else min(ch.first_ns, t)
            ch.last_ns = t if ch.last_ns is None else max(ch.last_ns, t)
        elif isinstance(rec, Channel):
            if rec.id not in channels:
                sch = schemas.get(rec.schema_id)
                channels[rec.id] = ChannelInfo(rec.id, rec.topic, rec.message_encoding,
                                               "" if sch is None else sch.name, "" if sch is None else sch.encoding,
                                               dict(rec.metadata))
        elif isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Header):
            info.library, info.profile = rec.library, rec.profile
    info.chunks = res.chunks
    info.damaged_chunks = res.damaged_chunks
    info.complete = res.complete
    info.readable_bytes = res.readable_bytes
    info.stopped_because = res.stopped_because
    info.schemas = len(schemas)
    info.channels = sorted(channels.values(), key=lambda c: (c.topic, c.id))
    info.messages = sum(c.messages for c in info.channels)
    firsts = [c.first_ns for c in info.channels if c.first_ns is not None]
    lasts = [c.last_ns for c in info.channels if c.last_ns is not None]
    info.start_ns = min(firsts) if firsts else None
    info.end_ns = max(lasts) if lasts else None
    return info


def summarize(stream: IO[bytes], size: int | None = None, name: str = "") -> LogInfo:
    """Summary of an MCAP stream: from its summary section when complete, else by :func:`scan`."""
    from mcap.reader import SeekingReader

    start = stream.tell()
    size = check_head(stream, size, name)
    summary = header = None
    try:
        reader = SeekingReader(stream, record_size_limit=size)
        summary = reader.get_summary()
        header = reader.get_header()
    except Exception as exc:  # no footer / summary: a truncated file, read it as a stream
        log.debug("%sseeking read failed (%s: %s); reading as a stream", _label(name), type(exc).__name__, exc)
        summary = None
    if summary is None or summary.statistics is None:
        stream.seek(start)
        return scan(stream, size, name)
    stats = summary.statistics
    info = LogInfo(path=name, size_bytes=size, complete=True, source="summary", readable_bytes=size,
                   library=header.library if header else "", profile=header.profile if header else "",
                   messages=stats.message_count, chunks=stats.chunk_count, schemas=len(summary.schemas))
    if stats.message_count:
        info.start_ns, info.end_ns = stats.message_start_time, stats.message_end_time
    for cid, ch in summary.channels.items():
        sch = summary.schemas.get(ch.schema_id)
        info.channels.append(ChannelInfo(cid, ch.topic, ch.message_encoding, "" if sch is None else sch.name,
                                         "" if sch is None else sch.encoding, dict(ch.metadata),
                                         stats.channel_message_counts.get(cid, 0)))
    info.channels.sort(key=lambda c: (c.topic, c.id))
    return info


# ----------------------------------------------------------------------------------------------
# the messages of a log


@dataclass
class RecordedLog:
    """A log in memory, in log-time order: ``keys[key_index[i]]`` carried ``payloads[i]`` at ``log_times_ns[i]``."""

    keys: list[str]
    key_index: list[int]
    payloads: list[bytes]
    log_times_ns: list[int]

    def __len__(self) -> int:
        return len(self.payloads)

    def key(self, i: int) -> str:
        """The zenoh key of message ``i``."""
        return self.keys[self.key_index[i]]

    def __iter__(self) -> Iterator[tuple[str, int, bytes]]:
        """``(key, log_time_ns, payload)`` of every message, in log-time order."""
        keys = self.keys
        for k, t, p in zip(self.key_index, self.log_times_ns, self.payloads, strict=True):
            yield keys[k], t, p


def zenoh_key_problem(topic: str) -> str | None:
    """Why a channel topic is not a plain zenoh key (wildcards, invalid syntax), or None if it is one."""
    if any(c in topic for c in "*$?#"):
        return "contains zenoh wildcard or reserved characters"
    import zenoh  # only the key-expression validator; no session

    try:
        zenoh.KeyExpr(topic)
    except Exception as exc:
        return f"is not a zenoh key expression ({str(exc).split(' at ')[0]})"
    return None


def read_log(stream: IO[bytes], size: int | None = None, name: str = "", *, check_keys: bool = True) -> RecordedLog:
    """Every message of a complete, undamaged MCAP stream, in log-time order (file order among equal times).

    ``check_keys``: every channel topic must be a plain zenoh key (no wildcards), as in a log written by
    :class:`blimp.flightlog.FlightLogWriter`; a foreign log (ROS topics) is refused. View channels (channel
    metadata ``view``: Foxglove's messages beside the wire, :meth:`FlightLogWriter.write_view`) are not
    wire samples and are skipped, with their messages. A truncated or
    damaged log raises :class:`FlightLogError` that says where it breaks and how many messages before
    that :func:`salvage` recovers.
    """
    size = check_head(stream, size, name)
    res = StreamRead()
    keys: list[str] = []
    index_of: dict[str, int] = {}
    channel_key: dict[int, int] = {}
    key_index: list[int] = []
    payloads: list[bytes] = []
    times: list[int] = []
    orphans = 0
    views: set[int] = set()
    for rec in iter_records(stream, size, res):
        if isinstance(rec, Message):
            k = channel_key.get(rec.channel_id)
            if k is None:
                if rec.channel_id not in views:
                    orphans += 1
                continue
            key_index.append(k)
            payloads.append(rec.data)
            times.append(rec.log_time)
        elif isinstance(rec, Channel) and rec.metadata.get(VIEW_KEY):
            views.add(rec.id)
        elif isinstance(rec, Channel) and rec.id not in channel_key:
            k = index_of.get(rec.topic)
            if k is None:
                problem = zenoh_key_problem(rec.topic) if check_keys else None
                if problem is not None:
                    raise FlightLogError(f"{_label(name)}channel topic {rec.topic!r} {problem}; not a log recorded "
                                         f"by 'blimp log record' (topics blimp/<vehicle-id>/...)")
                k = index_of[rec.topic] = len(keys)
                keys.append(rec.topic)
            channel_key[rec.id] = k
    hint = SALVAGE_HINT.format(name=name or "LOG.mcap")
    if not res.complete:
        what = (f"the {len(payloads)} complete messages before it are recoverable: {hint} and replay OUT" if payloads
                else "no complete message precedes it: nothing to recover")
        raise FlightLogError(f"{_label(name)}cannot be read as a complete MCAP file: truncated or damaged after byte "
                             f"{res.readable_bytes} of {size} ({res.stopped_because}); {what}")
    if res.damaged_chunks:
        raise FlightLogError(f"{_label(name)}{res.damaged_chunks} damaged chunk(s), {res.damage[0]}; the other "
                             f"{len(payloads)} messages are intact: {hint} (it skips damaged chunks) and replay OUT")
    if orphans:
        raise FlightLogError(f"{_label(name)}{orphans} messages refer to a channel never defined; {hint} to keep the "
                             f"{len(payloads)} others")
    order = sorted(range(len(times)), key=times.__getitem__)  # stable: file order among equal times
    if any(order[i] != i for i in range(len(order))):
        key_index = [key_index[i] for i in order]
        payloads = [payloads[i] for i in order]
        times = [times[i] for i in order]
    return RecordedLog(keys, key_index, payloads, times)


# ----------------------------------------------------------------------------------------------
# salvage


@dataclass
class SalvageResult:
    """What :func:`salvage` recovered, and what it could not."""

    messages: int
    channels: int
    schemas: int
    start_ns: int | None
    end_ns: int | None
    input_complete: bool
    readable_bytes: int
    input_bytes: int
    stopped_because: str | None
    skipped_messages: int = 0
    """Messages that referred to a channel never defined in the readable part (not copied)."""
    damaged_chunks: int = 0
    """Complete chunks that failed their CRC or decompression (skipped)."""

    @property
    def span_s(self) -> float:
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) * 1e-9

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last complete record (unreadable)."""
        return self.input_bytes - self.readable_bytes


def salvage(src: IO[bytes], dst: IO[bytes], size: int | None = None, name: str = "") -> SalvageResult:
    """Copy every complete record of ``src`` (possibly truncated or damaged) into a new, indexed MCAP on ``dst``.

    Schemas, channels (with their metadata: ``replay=1`` survives), messages (log and publish times,
    sequence), metadata and attachment records are copied as they are; chunks are written anew.
    """
    size = check_head(src, size, name)
    res = StreamRead()
    writer = Writer(dst)
    started = False
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    n = skipped = 0
    t0: int | None = None
    t1: int | None = None

    def start(profile: str = "", library: str = "") -> None:
        nonlocal started
        if not started:
            writer.start(profile=profile, library=f"blimp log salvage ({LIBRARY_IDENTIFIER}) of: {library}")
            started = True

    for rec in iter_records(src, size, res):
        if isinstance(rec, Message):
            cid = channel_ids.get(rec.channel_id)
            if cid is None:
                skipped += 1
                continue
            writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            n += 1
            t0 = rec.log_time if t0 is None else min(t0, rec.log_time)
            t1 = rec.log_time if t1 is None else max(t1, rec.log_time)
            continue
        if isinstance(rec, Header):
            start(rec.profile, rec.library)
            continue
        start()
        if isinstance(rec, Schema):
            if rec.id not in schema_ids:
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in channel_ids:
                channel_ids[rec.id] = writer.register_channel(rec.topic, rec.message_encoding,
                                                              schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
        elif isinstance(rec, Metadata):
            writer.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
    start()
    writer.finish()
    return SalvageResult(n, len(channel_ids), len(schema_ids), t0, t1, res.complete, res.readable_bytes, size,
                         res.stopped_because, skipped, res.damaged_chunks)


# ----------------------------------------------------------------------------------------------
# views added to a log


ViewRecord = tuple[str, tuple[str, str, bytes], str, bytes, int]
"""One view message: (topic, (schema name, schema encoding, schema bytes), message encoding, data, log time ns)."""


@dataclass
class AddViewsResult:
    """What :func:`add_views` wrote."""

    messages: int
    """Messages copied as they were (every channel but the input's own view channels)."""
    view_messages: int
    """Messages written on the new view channels."""
    replaced_view_messages: int = 0
    """Messages of view channels the input already had (left out: the view is derived again)."""


def add_views(src: IO[bytes], dst: IO[bytes], derive: Callable[[str, bytes, int], Iterable[ViewRecord]],
              size: int | None = None, name: str = "", view: str = "foxglove") -> AddViewsResult:
    """Copy a complete, undamaged log to ``dst`` with view channels (metadata ``{"view": view}``) derived from it.

    Every schema, channel (with its metadata), message (log and publish time, sequence), metadata and attachment
    record is copied as it is, except the input's own view channels, which are left out and derived anew.
    ``derive(key, payload, log_time_ns)`` is called for each message of a live wire channel (not ``replay=1``)
    in file order (the recorder's arrival order), as the recorder would have called its view. A truncated
    or damaged log raises :class:`FlightLogError` (salvage it first); ``dst`` is then incomplete.
    """
    size = check_head(src, size, name)
    res = StreamRead()
    writer = Writer(dst)
    started = False
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, tuple[int, str, bool]] = {}  # input id -> (output id, topic, live wire channel)
    views: set[int] = set()
    view_channels: dict[str, int] = {}
    view_schemas: dict[tuple[str, str, bytes], int] = {}
    out = added = replaced = 0

    def start(profile: str = "", library: str = "") -> None:
        nonlocal started
        if not started:
            writer.start(profile=profile, library=f"{library}; {view} view added ({LIBRARY_IDENTIFIER})")
            started = True

    for rec in iter_records(src, size, res):
        if isinstance(rec, Header):
            start(rec.profile, rec.library)
            continue
        start()
        if isinstance(rec, Message):
            if rec.channel_id in views:
                replaced += 1
                continue
            ch = channel_ids.get(rec.channel_id)
            if ch is None:
                continue
            writer.add_message(ch[0], rec.log_time, rec.data, rec.publish_time, rec.sequence)
            out += 1
            if not ch[2]:
                continue
            for topic, schema, encoding, data, log_time in derive(ch[1], rec.data, rec.log_time):
                vid = view_channels.get(topic)
                if vid is None:
                    sid = view_schemas.get(schema)
                    if sid is None:
                        sid = view_schemas[schema] = writer.register_schema(*schema)
                    vid = view_channels[topic] = writer.register_channel(topic, encoding, sid, {VIEW_KEY: view})
                writer.add_message(vid, log_time, data, log_time, 0)
                added += 1
        elif isinstance(rec, Schema):
            if rec.id not in schema_ids:
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.metadata.get(VIEW_KEY):
                views.add(rec.id)
            elif rec.id not in channel_ids:
                cid = writer.register_channel(rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                                              dict(rec.metadata))
                channel_ids[rec.id] = (cid, rec.topic, rec.metadata.get("replay") != "1")
        elif isinstance(rec, Metadata):
            writer.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
    start()
    writer.finish()
    if not res.complete or res.damaged_chunks:
        why = res.damage[0] if res.damaged_chunks else res.stopped_because
        raise FlightLogError(f"{_label(name)}not a complete, undamaged log ({why}); "
                             f"{SALVAGE_HINT.format(name=name or 'LOG.mcap')} first")
    return AddViewsResult(out, added, replaced)
