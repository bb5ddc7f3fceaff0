"""The MCAP recorder (round trips through BytesIO), ``blimp log info`` / ``salvage`` on damaged files, and
the replay clock and plan with a fake time."""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import math
import random
import typing
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import SeekingReader
from mcap.stream_reader import StreamReader

from blimp import wire
from blimp.zenoh_session import REPLAY_ATTACHMENT, is_replay
from bridge.replay import ReplayClock, ReplayPlan, apply_command
from commands import main as blimp_main
from gcs import log_cli
from gcs.recorder import McapRecorder, envelope, measure_throughput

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
    """Summary and every (topic, data, log_time, publish_time, channel) of an MCAP file, via the seeking reader."""
    reader = SeekingReader(io.BytesIO(data))
    summary = reader.get_summary()
    msgs = [(ch.topic, m.data, m.log_time, m.publish_time, ch)
            for _, ch, m in reader.iter_messages(log_time_order=False)]
    return summary, msgs


# ------------------------------------------------------------------------------------------------
# recorder


def test_round_trip_every_wire_type_exact_bytes_keys_and_times() -> None:
    samples = wire_samples("b1", 20)
    buf = io.BytesIO()
    rec = McapRecorder(buf, flush_interval_s=1.0)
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
    rec = McapRecorder(buf)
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
    rec = McapRecorder(buf)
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
    rec = McapRecorder(buf, flush_interval_s=1.0)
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
        McapRecorder(io.BytesIO(), flush_interval_s=0)


def _records(data: bytes) -> list[Any]:
    out = []
    try:
        for r in StreamReader(io.BytesIO(data)).records:
            out.append(r)
    except Exception:
        pass
    return out


def test_throughput_at_least_50k_messages_per_second() -> None:
    figures = measure_throughput(n_messages=100_000, repeats=3)
    log.info("recorder %.0f msg/s, bare mcap Writer %.0f msg/s (200-byte payloads)", figures["recorder_msg_s"],
             figures["mcap_writer_msg_s"])
    assert figures["payload_bytes"] == 200
    assert figures["recorder_msg_s"] >= 50_000


# ------------------------------------------------------------------------------------------------
# crash and salvage


Written = list[tuple[str, bytes, int]]


def _crash_log(duration_s: float = 5.0, rate_hz: float = 100.0) -> tuple[Written, bytes, list[int]]:
    """Record every wire type at ``rate_hz`` for ``duration_s`` with a 1 s flush; return what was written,
    the bytes on the stream at the "crash" (never closed), and the stream length at each flush."""
    types = list(wire.MESSAGE_TYPES.values())
    buf = io.BytesIO()
    rec = McapRecorder(buf, flush_interval_s=1.0)
    written, flush_ends = [], []
    n = round(duration_s * rate_hz)
    for i in range(n):
        t = T0 + round(i * S / rate_hz)
        for cls in types:
            key, payload = wire.key("b1", cls.TOPIC), wire.encode(wire_sample(cls, i))  # type: ignore[attr-defined]
            rec.write(key, payload, t)
            written.append((key, payload, t))
        if rec.maybe_flush(t):
            flush_ends.append(len(buf.getvalue()))
    return written, buf.getvalue(), flush_ends


def _salvage_bytes(data: bytes, tmp_path: Path, name: str) -> tuple[log_cli.SalvageResult, Path]:
    src, dst = tmp_path / f"{name}.mcap", tmp_path / f"{name}-salvaged.mcap"
    src.write_bytes(data)
    return log_cli.salvage(src, dst), dst


def test_salvage_after_a_crash_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    written, crashed, flush_ends = _crash_log()
    assert len(flush_ends) == 4  # at 1, 2, 3, 4 s
    res, out = _salvage_bytes(crashed, tmp_path, "crash")
    assert not res.input_complete and res.messages > 0
    assert res.span_s >= 4.0, res
    summary, got = read_back(out.read_bytes())  # a valid, indexed file: the seeking reader opens it
    assert summary is not None and summary.statistics.message_count == res.messages
    assert summary.chunk_indexes and len(summary.schemas) == len(wire.MESSAGE_TYPES)
    assert [(k, d, t) for k, d, t, _, _ in got] == written[:len(got)]  # exact bytes, keys, times: a prefix
    lost_s = (written[-1][2] - got[-1][2]) / S
    log.info("crash after 5 s: %d of %d messages recovered, %.2f s lost", len(got), len(written), lost_s)
    assert lost_s <= 1.0


@pytest.mark.parametrize("seed", [1, 2])
def test_salvage_at_arbitrary_cut_offsets_recovers_a_prefix(tmp_path: Path, seed: int) -> None:
    written, crashed, flush_ends = _crash_log(duration_s=4.5)
    rng = random.Random(seed)
    cuts = [*flush_ends, *(rng.randrange(9, len(crashed)) for _ in range(6)), 9, 30, len(crashed) - 1]
    for k, cut in enumerate(sorted(set(cuts))):
        res, out = _salvage_bytes(crashed[:cut], tmp_path, f"cut{seed}-{k}")
        summary, got = read_back(out.read_bytes())
        assert summary is not None and summary.statistics.message_count == res.messages == len(got)
        assert [(key, d, t) for key, d, t, _, _ in got] == written[:len(got)], cut
        complete_flushes = [i for i, end in enumerate(flush_ends) if end <= cut]
        if complete_flushes:  # everything up to the last flush inside the cut is back
            expected_span_s = complete_flushes[-1] + 1.0
            assert res.span_s >= expected_span_s - 1e-9, (cut, res)


def test_salvage_of_a_complete_file_copies_everything(tmp_path: Path) -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    samples = wire_samples("b1", 3)
    for n, (k, p) in enumerate(samples):
        rec.write(k, p, T0 + n)
    rec.write("blimp/b1/gcs/force_cmd", samples[-1][1], T0 + 99, replay=True)
    rec.close()
    res, out = _salvage_bytes(buf.getvalue(), tmp_path, "complete")
    assert res.input_complete and res.messages == len(samples) + 1 and res.stopped_because is None
    _, got = read_back(out.read_bytes())
    assert got[-1][4].metadata == {"replay": "1"}  # channel metadata survives


# ------------------------------------------------------------------------------------------------
# blimp log info / salvage on damaged and foreign files


def test_info_on_a_complete_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    samples = wire_samples("b1", 11)
    for n, (k, p) in enumerate(samples):
        rec.write(k, p, T0 + (n // len(wire.MESSAGE_TYPES)) * S // 10)  # 11 rounds over 1 s
    rec.close()
    path = tmp_path / "ok.mcap"
    path.write_bytes(buf.getvalue())
    assert blimp_main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "complete" in out and f"messages: {len(samples)} on {len(wire.MESSAGE_TYPES)} channels" in out
    for cls in wire.MESSAGE_TYPES.values():
        line = next(ln for ln in out.splitlines() if wire.key("b1", cls.TOPIC) + " " in ln)  # type: ignore[attr-defined]
        assert f"{cls.__name__} (jsonschema) / json" in line and " 11 " in line
    assert "2023-11-14T22:13:20.000Z" in out and "duration: 1.000 s" in out
    info = log_cli.read_info(path)
    assert info.source == "summary" and info.messages == len(samples)
    assert blimp_main(["log", "info", "--json", str(path)]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["complete"] is True and body["messages"] == len(samples)


def test_info_on_a_truncated_file_says_so_and_summarises_what_a_stream_read_recovers(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, crashed, flush_ends = _crash_log(duration_s=3.5)
    path = tmp_path / "cut.mcap"
    path.write_bytes(crashed[:flush_ends[-2] + 50])  # 50 bytes into the chunk of the last flush
    assert blimp_main(["log", "info", str(path)]) == 1
    out = capsys.readouterr().out
    assert "TRUNCATED" in out and "a streaming read recovers" in out and "blimp log salvage" in out
    info = log_cli.read_info(path)
    assert not info.complete and info.source == "stream" and info.duration_s >= 2.0
    assert info.readable_bytes == flush_ends[-2] and "incomplete" in (info.stopped_because or "")


@pytest.mark.parametrize(("content", "message"), [
    (b"", "empty file"),
    (b"hello, this is not a log\n" * 10, "not an MCAP file"),
    (b"\x89MC", "cut inside the MCAP magic"),
    (b"PK\x03\x04" + bytes(200), "not an MCAP file"),
])
def test_info_and_salvage_refuse_foreign_and_empty_files(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         content: bytes, message: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    assert blimp_main(["log", "info", str(path)]) == 2
    assert message in capsys.readouterr().err
    assert blimp_main(["log", "salvage", str(path), str(tmp_path / "out.mcap")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out.mcap").exists()


def test_info_on_missing_file_and_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert blimp_main(["log", "info", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert blimp_main(["log", "info", str(tmp_path)]) == 2
    assert "not a regular file" in capsys.readouterr().err


def test_salvage_cli_reports_recovered_messages_and_span(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, crashed, _ = _crash_log(duration_s=2.5)
    src, dst = tmp_path / "crash.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(crashed)
    assert blimp_main(["log", "salvage", str(src), str(dst)]) == 0
    out = capsys.readouterr().out
    assert "was truncated" in out and "recovered" in out and "spanning 2.000 s" in out
    assert blimp_main(["log", "salvage", str(src), str(dst)]) == 2  # never overwrites without --force
    assert "exists" in capsys.readouterr().err
    assert blimp_main(["log", "info", str(dst)]) == 0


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


def test_foxglove_topics_get_their_well_known_schema_names() -> None:
    from gcs import foxglove

    est = wire.StateEstimate(1_500_000_000, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0),
                             (math.nan,) * 3, (0.01,) * 3, True, "vicon")
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    rec.write(wire.key("b1", foxglove.POSE_TOPIC), foxglove.pose_in_frame(est), 1)
    rec.write(wire.key("b1", foxglove.TRANSFORMS_TOPIC), foxglove.frame_transforms(est), 2)
    rec.write(wire.key("b1", foxglove.SCENE_TOPIC), foxglove.scene_update(1), 3)
    rec.close()
    summary, msgs = read_back(buf.getvalue())
    names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert names == {wire.key("b1", t): n for t, n in foxglove.TOPICS.items()}
    for s in summary.schemas.values():
        assert s.encoding == "jsonschema" and json.loads(s.data)["type"] == "object"
    assert rec.stats.unknown_type_messages == 0 and len(msgs) == 3
