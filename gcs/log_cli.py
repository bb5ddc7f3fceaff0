"""``blimp log``: record a vehicle's key space to MCAP, summarise a log, salvage a truncated one.

* ``blimp log record [--vehicle-id ID] --out FILE [--connect ENDPOINT] [--duration S]``: the recorder
  process (``gcs.recorder.run_recorder``).
* ``blimp log info FILE``: duration, start/end, per-topic message count and rate, schema name and
  encoding. A complete file is summarised from its summary section without reading the data; a
  truncated one (a crash: no summary, no footer) is read as a stream up to its last complete record.
* ``blimp log salvage IN OUT``: stream every complete record of IN (``mcap``'s non-seeking
  ``StreamReader``, in file order, which is what the non-seeking reader does with
  ``log_time_order=False``) and write them into a new, chunked, indexed MCAP file OUT.

Exit codes: 0 success (``info``: the file is complete); 1 ``info`` on a truncated file (its readable
part summarised); 2 the input is missing, empty, not a regular file or not MCAP, or OUT exists.
Nothing here waits on input: a file is read to its end or to its first broken record.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import sys
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

from blimp.cli_grammar import add_duration_argument
from blimp.zenoh_session import add_zenoh_arguments

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
EXIT_OK, EXIT_TRUNCATED, EXIT_BAD_INPUT = 0, 1, 2


class LogFileError(ValueError):
    """The file cannot be read as MCAP at all; the text says why (missing, empty, foreign...)."""


# ----------------------------------------------------------------------------------------------
# reading (pure: streams in, records and summaries out)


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
    """What ``blimp log info`` reports about one file."""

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


def check_file(path: Path) -> int:
    """Size of ``path`` if it is a regular, non-empty file that starts with the MCAP magic; else LogFileError."""
    if not path.exists():
        raise LogFileError(f"{path}: no such file")
    if not path.is_file():
        raise LogFileError(f"{path}: not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise LogFileError(f"{path}: empty file (0 bytes), not an MCAP log")
    with path.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC[:len(head)]:
        raise LogFileError(f"{path}: not an MCAP file (starts with {head!r}, expected {MCAP_MAGIC!r})")
    if len(head) < len(MCAP_MAGIC):
        raise LogFileError(f"{path}: only {size} bytes, cut inside the MCAP magic: nothing to read")
    return size


@dataclass
class StreamRead:
    """The outcome of :func:`iter_records` once its iterator is exhausted."""

    complete: bool = False
    readable_bytes: int = 0
    stopped_because: str | None = None
    chunks: int = 0
    damaged_chunks: int = 0
    """Chunks whose framing was intact but whose content failed its CRC or decompression (skipped)."""


def iter_records(stream: IO[bytes], size: int, result: StreamRead) -> Iterator[Any]:
    """Every complete record of an MCAP stream in file order, chunks opened and CRC-checked.

    Stops at the footer, or where a record is cut off or its framing is unreadable; ``result`` then
    says where and why. A chunk that is complete but fails its CRC is skipped and counted. Record
    lengths are bounded by the file size, so a corrupt length never allocates.
    """
    import struct

    from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
    from mcap.records import Chunk, Footer
    from mcap.stream_reader import StreamReader, breakup_chunk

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
        result.readable_bytes = stream.tell()
        if isinstance(record, Chunk):
            result.chunks += 1
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception as exc:
                result.damaged_chunks += 1
                log.warning("chunk ending at byte %d skipped: %s: %s", result.readable_bytes, type(exc).__name__, exc)
                continue
            yield from inner
            continue
        yield record
        if isinstance(record, Footer):
            result.complete = True
            return


def scan(stream: IO[bytes], size: int, path: str = "") -> LogInfo:
    """Summarise an MCAP stream by reading every record (works on truncated files)."""
    from mcap.records import Channel, Header, Message, Schema

    res = StreamRead()
    info = LogInfo(path=path, size_bytes=size, complete=False, source="stream")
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


def read_info(path: str | Path) -> LogInfo:
    """Summary of an MCAP file: from its summary section when complete, else by a stream read."""
    from mcap.reader import SeekingReader

    p = Path(path)
    size = check_file(p)
    with p.open("rb") as f:
        summary = header = None
        try:
            reader = SeekingReader(f, record_size_limit=size)
            summary = reader.get_summary()
            header = reader.get_header()
        except Exception as exc:  # no footer / summary: a truncated file, read it as a stream
            log.debug("%s: seeking read failed (%s: %s); reading as a stream", p, type(exc).__name__, exc)
            summary = None
        if summary is None or summary.statistics is None:
            f.seek(0)
            return scan(f, size, str(p))
    stats = summary.statistics
    info = LogInfo(path=str(p), size_bytes=size, complete=True, source="summary", readable_bytes=size,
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


@dataclass
class SalvageResult:
    """What ``blimp log salvage`` recovered."""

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


def salvage_stream(src: IO[bytes], size: int, dst: IO[bytes]) -> SalvageResult:
    """Copy every complete record of ``src`` (possibly truncated) into a new, indexed MCAP on ``dst``."""
    from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
    from mcap.writer import LIBRARY_IDENTIFIER, Writer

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


def salvage(in_path: str | Path, out_path: str | Path, overwrite: bool = False) -> SalvageResult:
    """:func:`salvage_stream` from file to file (OUT must not exist unless ``overwrite``)."""
    src, dst = Path(in_path), Path(out_path)
    size = check_file(src)
    if dst.exists() and (not overwrite or dst.resolve() == src.resolve()):
        raise LogFileError(f"{dst}: exists; choose another output" +
                           ("" if dst.resolve() == src.resolve() else " or pass --force"))
    with src.open("rb") as fi, dst.open("wb") as fo:
        return salvage_stream(fi, size, fo)


# ----------------------------------------------------------------------------------------------
# presentation


def _when(ns: int | None) -> str:
    if ns is None:
        return "-"
    if ns >= 946_684_800 * 10**9:  # after 2000-01-01: a UNIX time
        return dt.datetime.fromtimestamp(ns * 1e-9, dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return f"{ns * 1e-9:.3f} s"


def format_info(info: LogInfo) -> str:
    lines = [f"{info.path}: MCAP, {info.size_bytes} bytes, "
             + ("complete" if info.complete else "TRUNCATED")
             + f" ({'summary section' if info.source == 'summary' else 'read as a stream'})"]
    if not info.complete:
        lines.append(f"  truncated: {info.stopped_because or 'no footer'}; a streaming read recovers "
                     f"{info.messages} messages over {info.duration_s:.3f} s from the first {info.readable_bytes} "
                     f"bytes. Run 'blimp log salvage {info.path} OUT.mcap' to write an indexed copy.")
    if info.library:
        lines.append(f"  library: {info.library}" + (f", profile {info.profile}" if info.profile else ""))
    lines.append(f"  start: {_when(info.start_ns)}  end: {_when(info.end_ns)}  duration: {info.duration_s:.3f} s")
    damaged = f" ({info.damaged_chunks} damaged, skipped)" if info.damaged_chunks else ""
    lines.append(f"  messages: {info.messages} on {len(info.channels)} channels, {info.schemas} schemas, "
                 f"{info.chunks} chunks{damaged}")
    if info.channels:
        width = max(len(c.topic) for c in info.channels)
        lines.append(f"  {'topic':<{width}}  {'messages':>9}  {'rate Hz':>9}  schema (encoding) / message encoding")
        d = info.duration_s
        for c in info.channels:
            rate = f"{c.messages / d:9.1f}" if d > 0 else f"{'-':>9}"
            extra = "".join(f"  [{k}={v}]" for k, v in sorted(c.metadata.items()))
            schema = f"{c.schema_name} ({c.schema_encoding})" if c.schema_name else "(no schema)"
            lines.append(f"  {c.topic:<{width}}  {c.messages:>9}  {rate}  {schema} / {c.message_encoding}{extra}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# command line


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "log", help="record a vehicle's topics to MCAP, summarise or salvage a log",
        description="Flight logs: every topic of blimp/<vehicle-id>/** in one chunked, indexed MCAP file "
        "(JSON payloads exactly as on the wire, a JSON schema per type), flushed every second so a crash "
        "loses at most about one second.", formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit codes: 0 ok; 1 'info' on a truncated file; 2 missing, empty or non-MCAP input")
    actions = p.add_subparsers(dest="log_action", metavar="ACTION", required=True)
    r = actions.add_parser("record", help="record blimp/<vehicle-id>/** until Ctrl-C, SIGTERM or --duration")
    add_zenoh_arguments(r, vehicle_id_help="key space blimp/ID/** to record (default blimp1)")
    r.add_argument("--out", required=True, metavar="FILE", help="MCAP file to write (must not exist unless --force)")
    add_duration_argument(r)
    r.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="close the chunk and flush (fsync) the file every S seconds (default 1)")
    r.add_argument("--replayed", choices=("mark", "skip"), default="mark",
                   help="samples marked as replay: record them on replay=1 channels (mark) or drop them")
    r.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    i = actions.add_parser("info", help="summarise an MCAP log (also a truncated one)")
    i.add_argument("file", metavar="FILE")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    s = actions.add_parser("salvage", help="recover every complete record of a truncated log into a valid MCAP")
    s.add_argument("input", metavar="IN")
    s.add_argument("output", metavar="OUT")
    s.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    out = out or sys.stdout
    try:
        if args.log_action == "info":
            info = read_info(args.file)
            if args.json:
                body = {**asdict(info), "duration_s": info.duration_s}
                out.write(json.dumps(body, indent=2) + "\n")
            else:
                out.write(format_info(info) + "\n")
            return EXIT_OK if info.complete else EXIT_TRUNCATED
        if args.log_action == "salvage":
            res = salvage(args.input, args.output, overwrite=args.force)
            if args.json:
                out.write(json.dumps({**asdict(res), "span_s": res.span_s}, indent=2) + "\n")
            else:
                state = ("was complete" if res.input_complete
                         else f"was truncated ({res.stopped_because}); {res.input_bytes - res.readable_bytes} "
                              f"bytes could not be read")
                out.write(f"{args.input} {state}.\nrecovered {res.messages} messages on {res.channels} channels "
                          f"({res.schemas} schemas) spanning {res.span_s:.3f} s ({_when(res.start_ns)} to "
                          f"{_when(res.end_ns)}) into {args.output} (indexed)\n")
                if res.damaged_chunks:
                    out.write(f"skipped {res.damaged_chunks} damaged chunks (CRC or decompression failed)\n")
                if res.skipped_messages:
                    out.write(f"skipped {res.skipped_messages} messages of channels never defined\n")
                if res.messages == 0:
                    out.write("warning: no message could be recovered\n")
            return EXIT_OK
        if args.log_action == "record":
            from gcs.recorder import run_recorder

            result = run_recorder(args.vehicle_id, args.out, mode=args.mode, connect=args.connect, listen=args.listen,
                                  duration_s=args.duration, flush_interval_s=args.flush_interval,
                                  replayed=args.replayed, overwrite=args.force,
                                  zenoh_config=args.zenoh_config)
            out.write(f"recorded {result.stats.messages} messages on {result.stats.channels} channels to "
                      f"{result.path} in {result.duration_s:.1f} s\n")
            return EXIT_OK
    except (LogFileError, FileExistsError) as exc:
        sys.stderr.write(f"blimp log {args.log_action}: {exc}\n")
        return EXIT_BAD_INPUT
    raise AssertionError(args.log_action)
