"""End to end: ``blimp log record`` → ``blimp log info`` → ``blimp replay --max`` through a real zenoh router.

The router is a zenoh session in router mode opened by the test (tcp/127.0.0.1, a free port, multicast
scouting off); the recorder and the replay are separate ``blimp`` processes (killed by PID at teardown).
The test publishes every wire type, stops the recorder with SIGTERM, summarises the log, replays it as
fast as possible and checks that the replayed samples are the recorded bytes on the recorded keys,
each marked as replay.
"""

from __future__ import annotations

import io
import re
import subprocess
import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh
from conftest import Processes, blimp_command, free_tcp_port, wait_for
from mcap.reader import SeekingReader
from test_flightlog import wire_samples

from blimp import wire
from blimp.zenoh_session import REPLAY_ATTACHMENT, open_session

pytestmark = pytest.mark.e2e
VEHICLE = "e2e"
STARTUP_S = 20.0


def _recorded(path: Path) -> list[tuple[str, bytes, dict[str, str]]]:
    """The wire channels' messages (Foxglove's view channels, metadata view=foxglove, left out)."""
    with path.open("rb") as f:
        reader = SeekingReader(f)
        return [(ch.topic, m.data, dict(ch.metadata)) for _, ch, m in reader.iter_messages(log_time_order=True)
                if "view" not in ch.metadata]


def _recorder_count(text: str) -> int:
    counts = [int(m) for m in re.findall(r"recorder: messages=(\d+) ", text)]
    return max(counts, default=-1)


def test_record_info_and_replay_byte_for_byte(processes: Processes, tmp_path: Path) -> None:
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_session("router", listen=[endpoint])
    received: list[tuple[str, bytes, bytes | None]] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        att = sample.attachment
        with lock:
            received.append((str(sample.key_expr), sample.payload.to_bytes(), None if att is None else att.to_bytes()))

    try:
        # 1. record what the test publishes: every wire type, an unknown type, one replayed sample
        log_path = tmp_path / "flight.mcap"
        rec = processes.start([*blimp_command(), "log", "record", "--vehicle-id", VEHICLE, "--out", str(log_path),
                               "--connect", endpoint], name="record")
        samples = wire_samples(VEHICLE, 40)
        unknown = (wire.key(VEHICLE, "future/thing"), b'{"_type":"FutureThing","_v":1,"x":1}')
        replayed = (wire.key(VEHICLE, wire.ForceCommand.TOPIC), samples[-1][1])
        keys = sorted({k for k, _ in samples} | {unknown[0]})
        block = zenoh.CongestionControl.BLOCK
        pubs = {k: router.declare_publisher(k, congestion_control=block) for k in keys}
        other = router.declare_publisher(wire.key("other", wire.ImuSample.TOPIC), congestion_control=block)
        wait_for(lambda: all(p.matching_status.matching for p in pubs.values()) or rec.poll() is not None, STARTUP_S,
                 "the recorder's subscriber to reach the router")
        assert rec.poll() is None, processes.log_text(rec)
        published: list[tuple[str, bytes, dict[str, str]]] = []
        for n, (k, payload) in enumerate(samples):
            pubs[k].put(payload)
            published.append((k, payload, {}))
            if n == 100:
                pubs[unknown[0]].put(unknown[1])
                published.append((unknown[0], unknown[1], {}))
                other.put(samples[0][1])  # another vehicle's key space: not recorded
        pubs[replayed[0]].put(replayed[1], attachment=REPLAY_ATTACHMENT)
        published.append((replayed[0], replayed[1], {"replay": "1"}))
        wait_for(lambda: _recorder_count(processes.log_text(rec)) == len(published), 10.0,
                 f"the recorder to report {len(published)} messages")
        assert Processes.stop(rec) == 0, processes.log_text(rec)
        rec_log = processes.log_text(rec)
        assert "recorder stopped" in rec_log and "closed and indexed" in rec_log

        recorded = _recorded(log_path)
        assert sorted(recorded) == sorted(published)  # exact bytes, keys; nothing from the other vehicle
        for k in keys:  # per key, in the order published
            assert [d for kk, d, m in recorded if kk == k and not m] == [d for kk, d, m in published
                                                                          if kk == k and not m]
        with log_path.open("rb") as f:
            summary = SeekingReader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        schema_names = {s.name for s in summary.schemas.values()}
        assert set(wire.MESSAGE_TYPES) <= schema_names and "FutureThing" in schema_names
        in_file = summary.statistics.message_count  # the wire's plus Foxglove's view channels beside them
        views = {ch.topic for ch in summary.channels.values() if ch.metadata.get("view") == "foxglove"}
        assert in_file > len(published) and f"/{VEHICLE}/pose" in views and f"/{VEHICLE}/log" in views

        # 2. blimp log info on it
        info = subprocess.run([*blimp_command(), "log", "info", str(log_path)], capture_output=True, text=True,
                              timeout=30)
        assert info.returncode == 0, info.stderr
        assert "complete" in info.stdout and f"messages: {in_file} on " in info.stdout
        for cls in wire.MESSAGE_TYPES.values():
            key = wire.key(VEHICLE, cls.TOPIC)  # type: ignore[attr-defined]
            assert re.search(rf"{re.escape(key)}\s+40\s+[\d.]+\s+{cls.__name__} \(jsonschema\) / json", info.stdout), \
                info.stdout
        assert "[replay=1]" in info.stdout

        # 3. replay as fast as possible while the test subscribes
        sub = router.declare_subscriber(wire.key(VEHICLE, "**"), on_sample)
        replay = processes.start([*blimp_command(), "replay", str(log_path), "--max", "--connect", endpoint],
                                 name="replay")
        assert replay.wait(timeout=30) == 0, processes.log_text(replay)
        # a deadline, not a sleep: 5 s timed out twice inside the full suite (alone it takes well under 1 s)
        try:
            wait_for(lambda: len(received) >= len(recorded), 30.0, f"{len(recorded)} replayed samples")
        except AssertionError:  # which ones are missing: the tail (lost at the replay's close) or scattered
            with lock:
                seen = {(k, d) for k, d, _ in received}
            missing = [i for i, (k, d, _) in enumerate(recorded) if (k, d) not in seen]
            raise AssertionError(f"{len(received)} of {len(recorded)} replayed samples arrived in 30 s; missing "
                                 f"indices {missing[:10]}...{missing[-5:]} ({len(missing)}); replay log: "
                                 f"{processes.log_text(replay)[-1500:]}") from None
        sub.undeclare()
        with lock:
            got = list(received)
        assert len(got) == len(recorded)
        assert [(k, d) for k, d, _ in got] == [(k, d) for k, d, _ in recorded]  # same keys, same bytes, same order
        assert all(att == REPLAY_ATTACHMENT for _, _, att in got)
        out = processes.log_text(replay)
        assert f"replayed {len(recorded)} messages on {len(keys)} keys" in out, out
        assert re.search(r"replay t=[\d.]+/[\d.]+ s sent=\d+", out) or "replay finished" in out
    finally:
        router.close()


def test_replay_refuses_a_truncated_log_and_points_to_salvage(tmp_path: Path) -> None:
    from gcs.recorder import McapRecorder

    buf = io.BytesIO()
    rec = McapRecorder(buf)
    for n, (k, p) in enumerate(wire_samples(VEHICLE, 2)):
        rec.write(k, p, n)
    rec.flush()
    path = tmp_path / "cut.mcap"
    path.write_bytes(buf.getvalue())  # never closed: no summary, no footer
    res = subprocess.run([*blimp_command(), "replay", str(path), "--max"], capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "blimp log salvage" in res.stderr, res.stderr
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    res = subprocess.run([*blimp_command(), "replay", str(empty)], capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "empty" in res.stderr
