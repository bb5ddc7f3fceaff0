"""Logs that are truncated, empty, foreign or damaged, through ``blimp log info``, ``blimp log salvage``
and ``blimp replay`` as real processes with a timeout: a clear error or a salvage, never a hang and
never a traceback. And a recorder killed with SIGKILL mid-flight: its log is salvageable with at
most about one flush interval (1 s) lost.
"""

from __future__ import annotations

import io
import json
import logging
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import REPO_ROOT, Processes, blimp_command, free_tcp_port, wait_for
from mcap.writer import CompressionType, Writer

from blimp import wire
from blimp.flightlog import load_log
from gcs.log_cli import read_info
from gcs.recorder import McapRecorder

T0_NS = 1_700_000_000_000_000_000


def recorder_log(seconds: float = 20.0, rate_hz: float = 100.0) -> bytes:
    buf = io.BytesIO()
    rec = McapRecorder(buf, flush_interval_s=1.0)
    n = round(seconds * rate_hz)
    for i in range(n):
        t = T0_NS + round(i * 1e9 / rate_hz)
        rec.write("blimp/b1/gcs/force_cmd", wire.encode(wire.ForceCommand(t, (0.1, 0.0, -1.8), "pid", True)), t)
        rec.write("blimp/b1/sensor/imu", wire.encode(wire.ImuSample(t, (0.0, 0.0, 0.01), (0.0, 0.0, -9.8))), t)
        rec.maybe_flush(t)
    rec.close()
    return buf.getvalue()


def foreign_mcap() -> bytes:
    """A valid MCAP from someone else: protobuf and ROS 2 schemas, ROS topic names, binary payloads."""
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD)
    w.start(profile="ros2", library="another tool")
    rng = random.Random(3)
    s1 = w.register_schema("foxglove.CompressedImage", "protobuf", rng.randbytes(200))
    s2 = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
    c1 = w.register_channel("/camera/image", "protobuf", s1)
    c2 = w.register_channel("/chatter", "cdr", s2)
    for i in range(300):
        w.add_message(c1, T0_NS + i * 10**7, rng.randbytes(300), T0_NS + i * 10**7)
        w.add_message(c2, T0_NS + i * 10**7, b"\x00\x01\x00\x00\x06\x00\x00\x00hello\x00", T0_NS + i * 10**7)
    w.finish()
    return buf.getvalue()


def wildcard_mcap() -> bytes:
    """A valid MCAP whose topic is a zenoh wildcard: replaying it would publish to every vehicle."""
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("ForceCommand", "jsonschema", b"{}")
    cid = w.register_channel("blimp/*/gcs/force_cmd", "json", sid)
    w.add_message(cid, T0_NS, wire.encode(wire.ForceCommand(0, (5.0, 0.0, 0.0), "evil", True)), T0_NS)
    w.finish()
    return buf.getvalue()


def nth_chunk_middle(data: bytes, n: int) -> int:
    """Offset of the middle byte of the ``n``-th Chunk record (opcode 0x06) of an MCAP file."""
    pos, seen = 8, 0
    while pos + 9 <= len(data):
        opcode, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        if opcode == 0x06:
            seen += 1
            if seen == n:
                return pos + 9 + length // 2
        pos += 9 + length
    raise ValueError(f"fewer than {n} chunks")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("logs")
    good = recorder_log()
    damaged = bytearray(good)
    damaged[nth_chunk_middle(good, 5)] ^= 0xFF  # inside the 5th chunk's records: its CRC fails
    files = {
        "good": good,
        "empty": b"",
        "truncated_half": good[: len(good) // 2],
        "truncated_to_magic": good[:8],
        "cut_in_magic": good[:5],
        "random_bytes": random.Random(1).randbytes(50_000),
        "json_file": json.dumps({"_type": "ForceCommand", "note": "not a log"}).encode(),
        "magic_then_garbage": good[:8] + random.Random(2).randbytes(5000),
        "huge_record_length": good[:8] + b"\x01" + (2**63).to_bytes(8, "little") + b"xx",
        "damaged_chunk": bytes(damaged),
        "foreign": foreign_mcap(),
        "wildcard_topic": wildcard_mcap(),
    }
    out = {}
    for name, data in files.items():
        p = d / f"{name}.mcap"
        p.write_bytes(data)
        out[name] = p
    (d / "a_directory.mcap").mkdir()
    out["a_directory"] = d / "a_directory.mcap"
    return out


LIGHT_ENTRY = (
    "import argparse, importlib, logging, sys\n"
    "logging.basicConfig(level=logging.INFO, format='%(asctime)s %(name)s %(levelname)s %(message)s')\n"
    "m = importlib.import_module(sys.argv[1])\n"
    "p = argparse.ArgumentParser(prog='blimp')\n"
    "m.add_parser(p.add_subparsers(dest='command'))\n"
    "sys.exit(m.run(p.parse_args(sys.argv[2:])))\n"
)


def blimp_sub(module: str) -> list[str]:
    """``blimp`` with only one subcommand registered (the same add_parser/run code as ``blimp``, without
    importing every other room at start-up: on this shared machine that costs seconds per process)."""
    return [sys.executable, "-c", LIGHT_ENTRY, module]


def run_all(cmds: dict[str, list[str]], timeout_s: float = 60.0, parallel: int = 4
            ) -> dict[str, subprocess.CompletedProcess[str]]:
    """Run the commands, ``parallel`` at a time, each with its own deadline: a hang fails the test."""
    results: dict[str, subprocess.CompletedProcess[str]] = {}
    items = list(cmds.items())
    for start in range(0, len(items), parallel):
        batch = items[start:start + parallel]
        procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO_ROOT,
                                     stdin=subprocess.DEVNULL) for k, c in batch}
        deadline = time.monotonic() + timeout_s
        try:
            for k, p in procs.items():
                try:
                    out, err = p.communicate(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    raise AssertionError(f"{k}: {' '.join(cmds[k])} hung for {timeout_s} s") from None
                results[k] = subprocess.CompletedProcess(cmds[k], p.returncode, out, err)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    os.kill(p.pid, signal.SIGKILL)
                    p.wait()
    return results


# expected (exit code, text) per file; info: 0 complete, 1 truncated, 2 not a log
INFO = {
    "good": (0, "complete (summary section)"),
    "empty": (2, "empty file (0 bytes), not an MCAP log"),
    "truncated_half": (1, "TRUNCATED (read as a stream)"),
    "truncated_to_magic": (1, "the file ends without a footer"),
    "cut_in_magic": (2, "cut inside the MCAP magic"),
    "random_bytes": (2, "not an MCAP file"),
    "json_file": (2, "not an MCAP file (starts with b'{\"_type\""),
    "magic_then_garbage": (1, "TRUNCATED"),
    "huge_record_length": (1, "TRUNCATED"),
    "damaged_chunk": (0, "complete"),
    "foreign": (0, "library: another tool, profile ros2"),
    "wildcard_topic": (0, "complete"),
    "a_directory": (2, "not a regular file"),
}
REPLAY = {  # the same checks and texts as info and salvage (blimp.flightlog), plus what replay refuses
    "good": (0, "replayed 4000 messages on 2 keys"),
    "empty": (2, "empty file (0 bytes), not an MCAP log"),
    "truncated_half": (2, "run 'blimp log salvage"),
    "truncated_to_magic": (2, "the file ends without a footer"),
    "cut_in_magic": (2, "cut inside the MCAP magic"),
    "random_bytes": (2, "not an MCAP file"),
    "json_file": (2, "not an MCAP file (starts with b'{\"_type\""),
    "magic_then_garbage": (2, "cannot be read as a complete MCAP file"),
    "huge_record_length": (2, "cannot be read as a complete MCAP file"),
    "damaged_chunk": (2, "CRCValidationError"),
    "foreign": (2, "channel topic '/camera/image' is not a zenoh key expression"),
    "wildcard_topic": (2, "channel topic 'blimp/*/gcs/force_cmd' contains zenoh wildcard"),
    "a_directory": (2, "not a regular file"),
}


@pytest.mark.e2e
def test_info_on_every_bad_log(logs: dict[str, Path]) -> None:
    res = run_all({k: [*blimp_sub("gcs.log_cli"), "log", "info", str(p)] for k, p in logs.items()})
    for k, (code, text) in INFO.items():
        r = res[k]
        out = r.stdout + r.stderr
        assert r.returncode == code and text in out, (k, r.returncode, out)
        assert "Traceback" not in out, (k, out)
    assert "messages: 600 on 2 channels, 2 schemas" in res["foreign"].stdout
    assert "/camera/image" in res["foreign"].stdout and "foxglove.CompressedImage (protobuf) / protobuf" in \
        res["foreign"].stdout


@pytest.mark.e2e
def test_salvage_of_every_bad_log(logs: dict[str, Path], tmp_path: Path) -> None:
    cmds = {k: [*blimp_sub("gcs.log_cli"), "log", "salvage", str(p), str(tmp_path / f"{k}.out.mcap"), "--json"]
            for k, p in logs.items()}
    res = run_all(cmds)
    refused = {"empty": "empty file", "cut_in_magic": "cut inside the MCAP magic", "random_bytes": "not an MCAP file",
               "json_file": "not an MCAP file", "a_directory": "not a regular file"}
    for k, r in res.items():
        out = r.stdout + r.stderr
        assert "Traceback" not in out, (k, out)
        if k in refused:
            assert r.returncode == 2 and refused[k] in r.stderr, (k, out)
            assert not (tmp_path / f"{k}.out.mcap").exists() or k == "a_directory"
            continue
        assert r.returncode == 0, (k, out)
        body = json.loads(r.stdout)
        salvaged = read_info(tmp_path / f"{k}.out.mcap")
        assert salvaged.complete and salvaged.messages == body["messages"], k  # a valid, indexed file
    bodies = {k: json.loads(r.stdout) for k, r in res.items() if k not in refused}
    assert bodies["good"]["messages"] == 4000 and bodies["good"]["input_complete"]
    half = bodies["truncated_half"]
    assert not half["input_complete"] and 1000 < half["messages"] < 4000 and half["stopped_because"]
    assert bodies["damaged_chunk"]["damaged_chunks"] == 1 and 3000 < bodies["damaged_chunk"]["messages"] < 4000
    assert bodies["foreign"]["messages"] == 600 and bodies["foreign"]["schemas"] == 2
    for k in ("truncated_to_magic", "magic_then_garbage", "huge_record_length"):
        assert bodies[k]["messages"] == 0 and not bodies[k]["input_complete"], k


@pytest.mark.e2e
def test_replay_of_every_bad_log(logs: dict[str, Path]) -> None:
    # peer mode with no endpoints and multicast scouting off: the replay publishes to nobody
    res = run_all({k: [*blimp_sub("bridge.replay_cli"), "replay", str(p), "--max", "--wait-subscribers", "0"]
                   for k, p in logs.items()})
    for k, (code, text) in REPLAY.items():
        r = res[k]
        out = r.stdout + r.stderr
        assert r.returncode == code and text in out, (k, r.returncode, out)
        assert "Traceback" not in out, (k, out)


@pytest.mark.e2e
def test_the_real_blimp_command_on_a_truncated_a_foreign_and_an_empty_log(logs: dict[str, Path],
                                                                          tmp_path: Path) -> None:
    res = run_all({
        "info": [*blimp_command(), "log", "info", str(logs["truncated_half"])],
        "salvage": [*blimp_command(), "log", "salvage", str(logs["truncated_half"]), str(tmp_path / "s.mcap")],
        "replay_foreign": [*blimp_command(), "replay", str(logs["foreign"]), "--max"],
        "replay_empty": [*blimp_command(), "replay", str(logs["empty"]), "--max"],
    }, timeout_s=120.0)
    assert res["info"].returncode == 1 and "TRUNCATED" in res["info"].stdout
    assert res["salvage"].returncode == 0 and "recovered" in res["salvage"].stdout
    assert res["replay_foreign"].returncode == 2 and "not a zenoh key expression" in res["replay_foreign"].stderr
    assert res["replay_empty"].returncode == 2 and "empty file" in res["replay_empty"].stderr
    assert not any("Traceback" in r.stderr for r in res.values())


# ------------------------------------------------------------------------------------------------
# a recorder killed with SIGKILL


@pytest.mark.e2e
def test_recorder_killed_with_sigkill_loses_at_most_about_one_second(processes: Processes, tmp_path: Path) -> None:
    from blimp.zenoh_session import open_session
    from gcs.log_cli import salvage

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_session("router", listen=[endpoint])
    stop = threading.Event()
    sent: list[int] = []
    try:
        log_path = tmp_path / "crash.mcap"
        rec = processes.start([*blimp_command(), "log", "record", "--vehicle-id", "crash", "--out", str(log_path),
                               "--connect", endpoint], name="record")
        import zenoh

        pub = router.declare_publisher(wire.key("crash", wire.ForceCommand.TOPIC),
                                       congestion_control=zenoh.CongestionControl.BLOCK)
        wait_for(lambda: pub.matching_status.matching or rec.poll() is not None, 20.0, "the recorder's subscriber")
        assert rec.poll() is None, processes.log_text(rec)

        def publish() -> None:
            k = 0
            while not stop.is_set():
                t = time.time_ns()
                pub.put(wire.encode(wire.ForceCommand(t, (0.0, 0.0, -1.8), "pid", True)))
                sent.append(t)
                k += 1
                stop.wait(0.01)

        th = threading.Thread(target=publish, daemon=True)
        th.start()
        wait_for(lambda: "flushes=2" in processes.log_text(rec) or "flushes=3" in processes.log_text(rec), 15.0,
                 "two flushes")
        time.sleep(0.55)  # somewhere between flushes
        t_kill = time.time_ns()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(5)
        stop.set()
        th.join(2)
        res = salvage(log_path, tmp_path / "crash.salvaged.mcap")
        assert res.messages > 100 and not res.input_complete
        assert res.end_ns is not None
        before_kill = [t for t in sent if t <= t_kill]
        lost_s = (before_kill[-1] - res.end_ns) * 1e-9  # log_time is the recorder's receive time (wall clock)
        wire_msgs = len(load_log(tmp_path / "crash.salvaged.mcap"))  # not the Foxglove view's messages beside them
        lost_msgs = len(before_kill) - wire_msgs
        logging.getLogger(__name__).info(f"SIGKILL: {lost_msgs} messages / {lost_s:.3f} s lost, "
                                         f"{res.messages} salvaged")
        assert lost_s <= 1.0 + 0.5, (lost_s, lost_msgs)  # the flush interval plus a margin for a loaded machine
        assert 0 <= lost_msgs <= 150, lost_msgs  # about one second at 100 Hz plus the margin
    finally:
        stop.set()
        router.close()
