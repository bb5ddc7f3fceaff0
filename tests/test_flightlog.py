"""blimp.flightlog, sans-I/O: the writer, the reader, salvage and the replay plan, all through ``BytesIO``
with caller-supplied times (no file, no socket, no clock)."""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import math
import random
import re
import time
import typing
from typing import Any

import pytest
from mcap.reader import SeekingReader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from blimp import wire
from blimp.flightlog import (
    FlightLogError,
    FlightLogWriter,
    ReplayClock,
    ReplayPlan,
    apply_command,
    envelope,
    read_log,
    salvage,
    scan,
    summarize,
)
from blimp.zenoh_session import REPLAY_ATTACHMENT, is_replay

log = logging.getLogger(__name__)
S = 1_000_000_000
T0 = 1_700_000_000 * S  # log times as the process stamps them: ns since the UNIX epoch


def _value(tp: Any, i: int, depth: int = 0) -> Any:
    if tp is float:
        return math.nan if i % 5 == 4 else round(0.25 * i - 1.5 + depth, 3)
    if tp is int:
        return 1000 * i + depth
    if tp is str:
        return f"s{i}"
    if tp is bool:
        return i % 2 == 0
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], i, depth + k) for k in range(3))
        return tuple(_value(a, i, depth + k) for k, a in enumerate(args))
    raise TypeError(tp)


def wire_sample(cls: type, i: int) -> Any:
    """A valid instance of any ``blimp.wire`` message type (NaN in some floats), built from its fields."""
    hints = typing.get_type_hints(cls)
    return cls(**{f.name: _value(hints[f.name], i, n) for n, f in enumerate(dataclasses.fields(cls))})


def wire_samples(vehicle_id: str, n_each: int) -> list[tuple[str, bytes]]:
    """``n_each`` encoded samples of every wire type, interleaved, each on its key."""
    out = []
    for i in range(n_each):
        for cls in wire.MESSAGE_TYPES.values():
            out.append((wire.key(vehicle_id, cls.TOPIC), wire.encode(wire_sample(cls, i))))  # type: ignore[attr-defined]
    return out


def read_back(data: bytes) -> tuple[Any, list[tuple[str, bytes, int, int, Any]]]:
    """Summary and every (topic, data, log_time, publish_time, channel) of an MCAP file, via mcap's own
    seeking reader (the format check: what this project writes, any MCAP reader reads)."""
    reader = SeekingReader(io.BytesIO(data))
    summary = reader.get_summary()
    msgs = [(ch.topic, m.data, m.log_time, m.publish_time, ch)
            for _, ch, m in reader.iter_messages(log_time_order=False)]
    return summary, msgs


# ------------------------------------------------------------------------------------------------
# writer


def test_round_trip_every_wire_type_exact_bytes_keys_and_times() -> None:
    samples = wire_samples("b1", 20)
    buf = io.BytesIO()
    rec = FlightLogWriter(buf, flush_interval_s=1.0)
    written = []
    for n, (key, payload) in enumerate(samples):
        t = T0 + n * 10_000_000
        pub = t - 1_000 if n % 2 else None
        rec.write(key, payload, t, pub)
        written.append((key, payload, t, t if pub is None else pub))
        rec.maybe_flush(t)
    rec.close()
    summary, got = read_back(buf.getvalue())
    assert [(k, d, t, p) for k, d, t, p, _ in got] == written
    # one channel per key, one schema per type, each equal to the wire's JSON schema
    n_types = len(wire.MESSAGE_TYPES)
    assert len(summary.channels) == n_types and len(summary.schemas) == n_types
    by_name = {s.name: s for s in summary.schemas.values()}
    assert set(by_name) == set(wire.MESSAGE_TYPES)
    for name, cls in wire.MESSAGE_TYPES.items():
        assert by_name[name].encoding == "jsonschema"
        assert json.loads(by_name[name].data) == wire.json_schema(cls)
    for ch in summary.channels.values():
        assert ch.message_encoding == "json" and ch.metadata == {}
        first = next(d for k, d, *_ in got if k == ch.topic)
        assert summary.schemas[ch.schema_id].name == type(wire.decode(first)).__name__
    assert summary.statistics.message_count == len(samples)
    assert rec.stats.messages == len(samples) and rec.stats.unknown_type_messages == 0
    assert rec.stats.flushes >= 1 and summary.statistics.chunk_count >= 2  # flushed on the way, not only at close
    # every payload still decodes to the message it was
    for _, data, *_ in got:
        assert wire.encode(wire.decode(data)) == data


def test_unknown_types_are_recorded_with_a_permissive_schema_and_counted() -> None:
    buf = io.BytesIO()
    rec = FlightLogWriter(buf)
    imu = wire.encode(wire_sample(wire.ImuSample, 1))
    future = b'{"_type":"FutureThing","_v":1,"x":1}'
    newer = imu.replace(b'"_v":1', b'"_v":9')
    rec.write("blimp/b1/sensor/imu", imu, T0)
    rec.write("blimp/b1/future", future, T0 + 1)
    rec.write("blimp/b1/sensor/imu", newer, T0 + 2)          # a version this build does not speak
    rec.write("blimp/b1/sensor/gps", b'{"stamp_ns":5}', T0 + 3)  # no envelope: the topic says GpsFix
    rec.write("blimp/b1/blob", b"\x00\xffraw", T0 + 4)       # not JSON at all
    rec.write("blimp/b1/future", future, T0 + 5)
    rec.write("blimp/b1/sensor/imu", imu, T0 + 6)
    rec.close()
    summary, got = read_back(buf.getvalue())
    assert [d for _, d, *_ in got] == [imu, future, newer, b'{"stamp_ns":5}', b"\x00\xffraw", future, imu]
    schemas = {(s.name, json.loads(s.data).get("type")) for s in summary.schemas.values()}
    assert ("ImuSample", "object") in schemas and ("GpsFix", "object") in schemas
    assert ("FutureThing", "object") in schemas
    permissive = next(json.loads(s.data) for s in summary.schemas.values() if s.name == "FutureThing")
    assert "properties" not in permissive
    by_topic: dict[str, list[Any]] = {}
    for k, _, _, _, ch in got:
        by_topic.setdefault(k, []).append(ch)
    imu_channels = {ch.id for ch in by_topic["blimp/b1/sensor/imu"]}
    assert len(imu_channels) == 2  # v1 and v9 on one key: two channels, two schemas
    blob = by_topic["blimp/b1/blob"][0]
    assert blob.schema_id == 0 and blob.message_encoding == "application/octet-stream"
    gps = by_topic["blimp/b1/sensor/gps"][0]
    assert summary.schemas[gps.schema_id].name == "GpsFix"
    assert rec.stats.unknown_type_messages == 4  # FutureThing x2, ImuSample v9, the raw blob
    assert rec.stats.schemas == len(summary.schemas)
    assert rec.per_topic() == {"blimp/b1/sensor/imu": 3, "blimp/b1/future": 2, "blimp/b1/sensor/gps": 1,
                               "blimp/b1/blob": 1}


def test_replayed_samples_go_to_a_marked_channel_on_the_same_topic() -> None:
    buf = io.BytesIO()
    rec = FlightLogWriter(buf)
    cmd = wire.encode(wire_sample(wire.ForceCommand, 2))
    rec.write("blimp/b1/gcs/force_cmd", cmd, T0)
    rec.write("blimp/b1/gcs/force_cmd", cmd, T0 + 1, replay=True)
    rec.close()
    summary, got = read_back(buf.getvalue())
    (_, _, _, _, live), (_, _, _, _, replayed) = got
    assert live.topic == replayed.topic and live.id != replayed.id
    assert live.metadata == {} and replayed.metadata == {"replay": "1"}
    assert live.schema_id == replayed.schema_id and len(summary.schemas) == 1
    assert rec.stats.replayed_messages == 1
    assert is_replay(REPLAY_ATTACHMENT) and is_replay(b"src=x;replay=1") and not is_replay(b"replay=0")
    assert not is_replay(None)


def test_envelope_fast_path_and_fallback() -> None:
    assert envelope(wire.encode(wire_sample(wire.GpsFix, 0))) == ("GpsFix", 1)
    assert envelope(b'{"x":1,"_v":2,"_type":"Odd"}') == ("Odd", 2)
    assert envelope(b'{"x":1}') is None and envelope(b"\xff") is None and envelope(b"[1]") is None


def test_maybe_flush_closes_a_chunk_once_per_interval() -> None:
    buf = io.BytesIO()
    rec = FlightLogWriter(buf, flush_interval_s=1.0)
    payload = wire.encode(wire_sample(wire.ImuSample, 0))
    rec.write("blimp/b1/sensor/imu", payload, T0)
    assert rec.maybe_flush(T0) is False  # the first call starts the interval
    size0 = len(buf.getvalue())
    rec.write("blimp/b1/sensor/imu", payload, T0 + S // 2)
    assert rec.maybe_flush(T0 + S // 2) is False and len(buf.getvalue()) == size0  # still in the open chunk
    assert rec.maybe_flush(T0 + S) is True
    assert len(buf.getvalue()) > size0
    n = sum(1 for r in _records(buf.getvalue()) if type(r).__name__ == "Message")
    assert n == 2  # everything written so far is on the stream as a complete chunk
    assert rec.maybe_flush(T0 + S + 10) is False
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.write("blimp/b1/sensor/imu", payload, T0)
    with pytest.raises(ValueError):
        FlightLogWriter(io.BytesIO(), flush_interval_s=0)


def _records(data: bytes) -> list[Any]:
    out = []
    try:
        for r in StreamReader(io.BytesIO(data)).records:
            out.append(r)
    except Exception:
        pass
    return out


def test_record_routes_attachments_mark_skip_and_other() -> None:
    cmd = wire.encode(wire_sample(wire.ForceCommand, 1))
    key = "blimp/b1/gcs/force_cmd"
    buf = io.BytesIO()
    w = FlightLogWriter(buf)
    assert w.record(key, cmd, T0) and w.record(key, cmd, T0 + 1, REPLAY_ATTACHMENT)
    assert w.record(key, cmd, T0 + 2, b"src=web;replay=1") and w.record(key, cmd, T0 + 3, b"src=web")
    w.close()
    _, got = read_back(buf.getvalue())
    assert [ch.metadata for *_, ch in got] == [{}, {"replay": "1"}, {"replay": "1"}, {}]
    assert w.stats.replayed_messages == 2 and w.stats.other_attachments == 1 and w.stats.skipped_replayed == 0
    skip = FlightLogWriter(io.BytesIO(), replayed="skip")
    assert skip.record(key, cmd, T0) and not skip.record(key, cmd, T0 + 1, REPLAY_ATTACHMENT)
    assert skip.stats.messages == 1 and skip.stats.skipped_replayed == 1 and skip.stats.replayed_messages == 0
    with pytest.raises(ValueError, match="replayed"):
        FlightLogWriter(io.BytesIO(), replayed="drop")
    with pytest.raises(ValueError, match="compression"):
        FlightLogWriter(io.BytesIO(), compression="gzip")


def test_well_known_schemas_name_the_channels_of_envelope_free_topics() -> None:
    schema = {"title": "viewer.Pose", "type": "object", "properties": {"x": {"type": "number"}}}
    buf = io.BytesIO()
    w = FlightLogWriter(buf, well_known={"viewer/pose": ("viewer.Pose", schema)})
    w.write("blimp/b1/viewer/pose", b'{"x":1.0}', T0)
    w.write("blimp/b2/viewer/pose", b'{"x":2.0}', T0 + 1)  # one schema for both vehicles
    w.write("blimp/b1/other", b'{"x":3.0}', T0 + 2)  # not well known: permissive "unknown"
    w.close()
    summary, _ = read_back(buf.getvalue())
    names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert names == {"blimp/b1/viewer/pose": "viewer.Pose", "blimp/b2/viewer/pose": "viewer.Pose",
                     "blimp/b1/other": "unknown"}
    pose = next(s for s in summary.schemas.values() if s.name == "viewer.Pose")
    assert json.loads(pose.data) == schema and pose.encoding == "jsonschema"
    assert w.stats.unknown_type_messages == 1


def measure_throughput(n_messages: int = 200_000, payload_bytes: int = 200, n_keys: int = 8,
                       repeats: int = 3) -> dict[str, float]:
    """Messages/s written into ``BytesIO`` by :class:`FlightLogWriter` and by a bare ``mcap`` Writer (the peer).

    Pre-encoded ``ForceCommand`` payloads padded to ``payload_bytes`` on ``n_keys`` keys, 10 kHz of log
    time, a flush every simulated second; best of ``repeats`` runs each.
    """
    base = wire.encode(wire.ForceCommand(0, (0.5, 0.1, -1.8), "", True))
    pad = max(0, payload_bytes - len(base))
    payload = wire.encode(wire.ForceCommand(0, (0.5, 0.1, -1.8), "x" * pad, True))
    keys = [f"blimp/bench/gcs/force_cmd{k}" for k in range(n_keys)]
    step_ns = 100_000

    def writer_run() -> float:
        w = FlightLogWriter(io.BytesIO())
        t0 = time.perf_counter()
        for i in range(n_messages):
            t = i * step_ns
            w.write(keys[i % n_keys], payload, t)
            if i % 64 == 0:
                w.maybe_flush(t)
        w.close()
        return n_messages / (time.perf_counter() - t0)

    def peer_run() -> float:
        w = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("ForceCommand", "jsonschema", b"{}")
        ids = [w.register_channel(k, "json", sid) for k in keys]
        per_second = 1_000_000_000 // step_ns
        t0 = time.perf_counter()
        for i in range(n_messages):
            t = i * step_ns
            w.add_message(ids[i % n_keys], t, payload, t, i)
            if i % per_second == 0:
                w.flush()
        w.finish()
        return n_messages / (time.perf_counter() - t0)

    rate = max(writer_run() for _ in range(repeats))
    peer = max(peer_run() for _ in range(repeats))
    return {"writer_msg_s": rate, "mcap_writer_msg_s": peer, "payload_bytes": float(len(payload)),
            "messages": float(n_messages)}


def test_throughput_at_least_50k_messages_per_second() -> None:
    figures = measure_throughput(n_messages=100_000, repeats=3)
    log.info("flight log writer %.0f msg/s, bare mcap Writer %.0f msg/s (200-byte payloads)",
             figures["writer_msg_s"], figures["mcap_writer_msg_s"])
    assert figures["payload_bytes"] == 200
    assert figures["writer_msg_s"] >= 50_000


# ------------------------------------------------------------------------------------------------
# reader


Written = list[tuple[str, bytes, int]]


def _crash_log(duration_s: float = 5.0, rate_hz: float = 100.0) -> tuple[Written, bytes, list[int]]:
    """Record every wire type at ``rate_hz`` for ``duration_s`` with a 1 s flush; return what was written,
    the bytes on the stream at the "crash" (never closed), and the stream length at each flush."""
    types = list(wire.MESSAGE_TYPES.values())
    buf = io.BytesIO()
    w = FlightLogWriter(buf, flush_interval_s=1.0)
    written, flush_ends = [], []
    for i in range(round(duration_s * rate_hz)):
        t = T0 + round(i * S / rate_hz)
        for cls in types:
            key, payload = wire.key("b1", cls.TOPIC), wire.encode(wire_sample(cls, i))  # type: ignore[attr-defined]
            w.write(key, payload, t)
            written.append((key, payload, t))
        if w.maybe_flush(t):
            flush_ends.append(len(buf.getvalue()))
    return written, buf.getvalue(), flush_ends


def _closed(written: Written, **options: Any) -> bytes:
    buf = io.BytesIO()
    with FlightLogWriter(buf, **options) as w:
        for key, payload, t in written:
            w.write(key, payload, t)
    return buf.getvalue()


def test_read_log_gives_keys_times_and_payloads_in_log_time_order_as_mcap_does() -> None:
    rng = random.Random(4)
    samples = wire_samples("b1", 15)
    # out of order and with ties, as a recorder's arrival times can be
    written = [(k, p, T0 + rng.randrange(0, 50) * 1_000_000) for k, p in samples]
    data = _closed(written, chunk_size=2048)
    got = read_log(io.BytesIO(data))
    assert len(got) == len(written) and sorted(got.keys) == sorted({k for k, _, _ in written})
    ref = [(ch.topic, m.log_time, m.data)
           for _, ch, m in SeekingReader(io.BytesIO(data)).iter_messages(log_time_order=True)]
    assert list(got) == ref  # mcap's log-time order, file order among equal times
    assert got.log_times_ns == sorted(got.log_times_ns)
    assert list(got) == sorted(((k, t, p) for k, p, t in written), key=lambda r: r[1])  # stable sort of writes
    assert got.key(0) == got.keys[got.key_index[0]]


def test_read_log_of_an_old_style_log_written_by_a_bare_mcap_writer() -> None:
    """The format is plain MCAP: a log from an older build (or any writer with the same layout) reads."""
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start(profile="", library="blimp-gcs recorder; mcap-python 1.0")
    sid = w.register_schema("ImuSample", "jsonschema", json.dumps(wire.json_schema(wire.ImuSample)).encode())
    cid = w.register_channel("blimp/b1/sensor/imu", "json", sid)
    rid = w.register_channel("blimp/b1/sensor/imu", "json", sid, {"replay": "1"})
    payloads = [wire.encode(wire_sample(wire.ImuSample, i)) for i in range(4)]
    for i, p in enumerate(payloads):
        w.add_message(rid if i == 3 else cid, T0 + i, p, T0 + i, i)
    w.finish()
    got = read_log(io.BytesIO(buf.getvalue()))
    assert got.keys == ["blimp/b1/sensor/imu"] and got.payloads == payloads
    info = summarize(io.BytesIO(buf.getvalue()))
    assert info.complete and info.source == "summary" and info.messages == 4
    assert [c.metadata for c in info.channels] == [{}, {"replay": "1"}]


def test_summarize_complete_and_truncated() -> None:
    written, crashed, flush_ends = _crash_log(duration_s=3.5)
    complete = _closed(written)
    info = summarize(io.BytesIO(complete), name="ok.mcap")
    assert info.complete and info.source == "summary" and info.messages == len(written)
    assert info.path == "ok.mcap" and info.duration_s == pytest.approx(3.49)
    assert scan(io.BytesIO(complete)).messages == len(written)  # the stream read agrees
    cut = crashed[:flush_ends[-2] + 50]  # 50 bytes into the chunk of the last flush
    info = summarize(io.BytesIO(cut))
    assert not info.complete and info.source == "stream" and info.duration_s >= 2.0
    assert info.readable_bytes == flush_ends[-2] and "incomplete" in (info.stopped_because or "")


@pytest.mark.parametrize(("content", "message"), [
    (b"", "empty file (0 bytes), not an MCAP log"),
    (b"hello, this is not a log\n" * 10, "not an MCAP file (starts with b'hello, t'"),
    (b"\x89MC", "only 3 bytes, cut inside the MCAP magic"),
])
def test_foreign_and_empty_streams_are_refused_naming_what_is_wrong(content: bytes, message: str) -> None:
    for fn in (read_log, summarize, scan):
        with pytest.raises(FlightLogError, match="^" + re.escape(f"x.mcap: {message}")):
            fn(io.BytesIO(content), name="x.mcap")
    out = io.BytesIO()
    with pytest.raises(FlightLogError, match=r"^x\.mcap: "):
        salvage(io.BytesIO(content), out, name="x.mcap")
    assert out.getvalue() == b""  # nothing written for a stream that is not a log


def test_read_log_refuses_a_truncated_log_saying_where_and_what_salvage_recovers() -> None:
    _, crashed, flush_ends = _crash_log(duration_s=2.5)
    cut = flush_ends[0] + 100
    with pytest.raises(FlightLogError) as err:
        read_log(io.BytesIO(crashed[:cut]), name="crash.mcap")
    text = str(err.value)
    recoverable = salvage(io.BytesIO(crashed[:cut]), io.BytesIO()).messages
    assert f"after byte {flush_ends[0]} of {cut}" in text and "the last 100 bytes are incomplete" in text
    assert f"the {recoverable} complete messages before it are recoverable" in text
    assert "blimp log salvage crash.mcap OUT.mcap" in text


def test_read_log_refuses_a_damaged_chunk_and_salvage_keeps_the_others() -> None:
    written, _, _ = _crash_log(duration_s=3.0)
    good = _closed(written, chunk_size=64 * 1024)
    damaged = bytearray(good)
    pos, chunks = 8, []
    while pos + 9 <= len(good):  # find the chunk records (opcode 0x06)
        length = int.from_bytes(good[pos + 1:pos + 9], "little")
        if good[pos] == 0x06:
            chunks.append((pos, length))
        pos += 9 + length
    assert len(chunks) >= 3
    p, n = chunks[1]
    damaged[p + 9 + n // 2] ^= 0xFF
    # a flipped byte in a zstd chunk is caught by the decompressor or by the CRC, whichever meets it first
    damaged_msg = r"1 damaged chunk\(s\), chunk ending at byte \d+: (CRCValidationError|ZstdError)"
    with pytest.raises(FlightLogError, match=damaged_msg):
        read_log(io.BytesIO(bytes(damaged)))
    out = io.BytesIO()
    res = salvage(io.BytesIO(bytes(damaged)), out)
    assert res.input_complete and res.damaged_chunks == 1 and 0 < res.messages < len(written)
    back = read_log(io.BytesIO(out.getvalue()))
    got = {(k, t, p) for k, t, p in back}
    assert got <= {(k, t, p) for k, p, t in written} and len(got) == res.messages


@pytest.mark.parametrize(("topic", "problem"), [("blimp/*/gcs/force_cmd", "contains zenoh wildcard"),
                                                ("/camera/image", "is not a zenoh key expression")])
def test_read_log_refuses_foreign_topics(topic: str, problem: str) -> None:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    w.add_message(w.register_channel(topic, "json", 0), T0, b"{}", T0)
    w.finish()
    with pytest.raises(FlightLogError, match=re.escape(f"channel topic '{topic}' {problem}")):
        read_log(io.BytesIO(buf.getvalue()))
    assert read_log(io.BytesIO(buf.getvalue()), check_keys=False).keys == [topic]


# ------------------------------------------------------------------------------------------------
# salvage


def test_salvage_after_a_crash_loses_at_most_the_last_flush_interval() -> None:
    written, crashed, flush_ends = _crash_log()
    assert len(flush_ends) == 4  # at 1, 2, 3, 4 s
    out = io.BytesIO()
    res = salvage(io.BytesIO(crashed), out)
    assert not res.input_complete and res.messages > 0 and res.lost_bytes == len(crashed) - res.readable_bytes
    assert res.span_s >= 4.0, res
    summary, got = read_back(out.getvalue())  # a valid, indexed file: the seeking reader opens it
    assert summary is not None and summary.statistics.message_count == res.messages
    assert summary.chunk_indexes and len(summary.schemas) == len(wire.MESSAGE_TYPES)
    assert [(k, d, t) for k, d, t, _, _ in got] == written[:len(got)]  # exact bytes, keys, times: a prefix
    lost_s = (written[-1][2] - got[-1][2]) / S
    log.info("crash after 5 s: %d of %d messages recovered, %.2f s lost", len(got), len(written), lost_s)
    assert lost_s <= 1.0


@pytest.mark.parametrize("seed", [1, 2])
def test_salvage_at_many_cut_points_recovers_every_complete_message(seed: int) -> None:
    written, crashed, flush_ends = _crash_log(duration_s=4.5)
    rng = random.Random(seed)
    cuts = [*flush_ends, *(e + d for e in flush_ends for d in (-1, 1, 9)),
            *(rng.randrange(9, len(crashed)) for _ in range(6)), 8, 9, 30, len(crashed) - 1, len(crashed)]
    for cut in sorted(set(cuts)):
        src = crashed[:cut]
        info = scan(io.BytesIO(src))
        out = io.BytesIO()
        res = salvage(io.BytesIO(src), out)
        summary, got = read_back(out.getvalue())
        assert summary is not None and summary.statistics.message_count == res.messages == len(got)
        assert [(key, d, t) for key, d, t, _, _ in got] == written[:len(got)], cut
        assert res.messages == info.messages and res.readable_bytes == info.readable_bytes, cut  # all it could read
        assert not res.input_complete and res.stopped_because and res.readable_bytes <= cut
        complete_flushes = [i for i, end in enumerate(flush_ends) if end <= cut]
        if complete_flushes:  # everything up to the last flush inside the cut is back
            assert res.readable_bytes >= flush_ends[complete_flushes[-1]], cut
            assert res.span_s >= complete_flushes[-1] + 1.0 - 1e-9, (cut, res)
        if len(got):
            assert list(read_log(io.BytesIO(out.getvalue()))) == sorted(
                ((k, t, p) for k, p, t in written[:len(got)]), key=lambda r: r[1])


def test_salvage_of_a_complete_log_copies_everything_with_channel_metadata() -> None:
    buf = io.BytesIO()
    w = FlightLogWriter(buf)
    samples = wire_samples("b1", 3)
    for n, (k, p) in enumerate(samples):
        w.write(k, p, T0 + n, T0 + n - 7)
    w.write("blimp/b1/gcs/force_cmd", samples[-1][1], T0 + 99, replay=True)
    w.close()
    out = io.BytesIO()
    res = salvage(io.BytesIO(buf.getvalue()), out)
    assert res.input_complete and res.messages == len(samples) + 1 and res.stopped_because is None
    assert res.lost_bytes == 0 and res.skipped_messages == 0 and res.damaged_chunks == 0
    _, got = read_back(out.getvalue())
    _, orig = read_back(buf.getvalue())
    assert [(k, d, t, p) for k, d, t, p, _ in got] == [(k, d, t, p) for k, d, t, p, _ in orig]
    assert got[-1][4].metadata == {"replay": "1"}  # channel metadata survives


# ------------------------------------------------------------------------------------------------
# replay clock and plan (fake time)


def test_clock_paces_at_speed_and_pauses_without_a_jump() -> None:
    c = ReplayClock(10 * S, now_s=100.0, speed=2.0)
    assert c.replay_time_ns(100.0) == 10 * S
    assert c.replay_time_ns(101.0) == 12 * S
    assert c.wall_time_s(14 * S, 100.0) == pytest.approx(102.0)
    c.pause(101.0)
    assert c.paused and c.replay_time_ns(500.0) == 12 * S and c.wall_time_s(13 * S, 500.0) is None
    c.resume(600.0)
    assert c.replay_time_ns(600.5) == 13 * S
    c.set_speed(1.0, 601.0)  # no jump: 14 s at 601, then 1x
    assert c.replay_time_ns(601.0) == 14 * S and c.replay_time_ns(602.0) == 15 * S
    c.seek(3 * S, 602.0)
    assert c.replay_time_ns(602.25) == 3 * S + S // 4
    with pytest.raises(ValueError):
        ReplayClock(0, 0.0, speed=-1.0)
    with pytest.raises(ValueError):
        ReplayClock(0, 0.0, speed=math.inf)


def test_plan_releases_messages_when_due_at_1x_and_nx() -> None:
    times = [0, S // 2, S, 2 * S, 2 * S, 5 * S]
    p = ReplayPlan(times, now_s=50.0, speed=1.0)
    assert list(p.due(50.0)) == [0]
    assert list(p.due(50.49)) == [] and p.next_due_s(50.49) == pytest.approx(50.5)
    assert list(p.due(50.5)) == [1]
    assert list(p.due(52.0)) == [2, 3, 4]  # equal log times go together
    assert p.next_due_s(52.0) == pytest.approx(55.0) and not p.done
    assert list(p.due(60.0)) == [5] and p.done and p.next_due_s(60.0) is None
    fast = ReplayPlan(times, now_s=0.0, speed=10.0)
    assert list(fast.due(0.1)) == [0, 1, 2]
    assert fast.next_due_s(0.1) == pytest.approx(0.2)


def test_plan_as_fast_as_possible_in_batches() -> None:
    times = list(range(0, 2500 * 1000, 1000))
    p = ReplayPlan(times, now_s=0.0, speed=0.0)
    assert p.next_due_s(0.0) == 0.0
    batches = []
    while not p.done:
        batches.append(len(p.due(0.0, max_count=1000)))
    assert batches == [1000, 1000, 500]
    assert p.replay_time_ns(0.0) == times[-1]


def test_plan_pause_resume_and_seek() -> None:
    times = [k * S for k in range(10)]  # one message per second, 0..9 s
    p = ReplayPlan(times, now_s=0.0, speed=1.0)
    assert list(p.due(2.5)) == [0, 1, 2]
    p.pause(2.5)
    assert list(p.due(100.0)) == [] and p.next_due_s(100.0) is None
    p.resume(100.0)
    assert list(p.due(100.4)) == [] and list(p.due(100.5)) == [3]  # resumes at 2.5 s of log, no jump
    p.seek_offset(7.25, 200.0)
    assert list(p.due(200.5)) == [] and list(p.due(200.75)) == [8]
    p.seek_offset(1.0, 300.0)  # backwards
    assert list(p.due(300.0)) == [1]
    p.seek_offset(-5, 400.0)  # clamped to the start
    assert list(p.due(400.0)) == [0]
    p.seek_offset(99, 500.0)  # past the end: finished
    assert p.done


def test_plan_start_and_loop() -> None:
    times = [k * S for k in range(4)]
    p = ReplayPlan(times, now_s=0.0, speed=1.0, start_ns=2 * S, loop=True)
    assert list(p.due(0.0)) == [2] and list(p.due(1.0)) == [3]
    assert not p.done and p.next_due_s(1.0) == 1.0
    assert list(p.due(1.0)) == [2] and p.loops == 1  # back to the start of the loop
    with pytest.raises(ValueError, match="sorted"):
        ReplayPlan([2, 1], now_s=0.0)


def test_pause_at_max_speed_and_change_speed() -> None:
    times = [k * S for k in range(10)]
    p = ReplayPlan(times, now_s=0.0, speed=0.0)
    assert list(p.due(0.0, max_count=3)) == [0, 1, 2]
    p.pause(0.0)
    assert list(p.due(1.0)) == []
    p.resume(1.0)
    p.set_speed(1.0, 1.0)  # leaves max speed where it got to (2 s of log)
    assert list(p.due(1.5)) == [] and list(p.due(2.0)) == [3]


def test_operator_commands() -> None:
    p = ReplayPlan([k * S for k in range(10)], now_s=0.0, speed=1.0)
    assert apply_command(p, "pause", 1.0) == "paused" and p.clock.paused
    assert apply_command(p, "resume", 2.0) == "resumed" and not p.clock.paused
    assert apply_command(p, "seek 5", 2.0) == "seek to 5.000 s" and list(p.due(2.0)) == [5]
    assert apply_command(p, "speed 4", 2.0) == "speed 4" and p.clock.speed == 4.0
    assert apply_command(p, "max", 2.0) == "speed max" and p.clock.speed == 0.0
    assert apply_command(p, "speed -1", 2.0).startswith("error")
    assert apply_command(p, "jump", 2.0).startswith("error: unknown command")
    assert apply_command(p, "q", 2.0) == "quit" and apply_command(p, "  ", 2.0) == ""
