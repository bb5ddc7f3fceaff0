"""``blimp bench faults``: what the vehicle survives, in figures (printed and written as JSON).

* **Fuzz** (``studies.fuzz_vehicle``): 100,000 hostile datagrams (``--quick``: 10,000) into the sans-I/O
  ``Vehicle.receive``: inputs per kind, rejections per kind (the vehicle's own counters), exceptions
  that escaped (must be 0), longest single input (a hang would show), invariants, and whether the
  vehicle still answers a command, a parameter read and sends its heartbeat afterwards. Then a smaller
  run against the real UDP port of a running ``blimp emulator`` (paced), read back from its SYS_STATUS.
* **Command link** (``studies.fault_proxy``): a 10 Hz force-setpoint sender of our own
  (``studies.udp_ground.LinkSender``, built on ``blimp.vehicle_link``, standing in for the bridge) talks to a
  real ``blimp emulator`` through the fault proxy. Drop everything -> time until the vehicle's heartbeat says
  MAV_STATE_CRITICAL (its failsafe); link back -> time until it says ACTIVE again. Then drop 30 %,
  delay 200 ms, reorder, duplicate: does the vehicle stay out of failsafe? The peer for every figure
  is the clean link in the same run (baseline phase: setpoints delivered, failsafe entries 0).

Faults apply to the up direction (ground -> vehicle: the commands); telemetry comes back untouched
so the transitions can be timed. Times are wall-clock seconds on this (shared, 2-core) machine.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import logging
import os
import platform
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names

from stack.launcher import Launcher, blimp_argv, free_port
from studies.udp_ground import LinkSender

log = logging.getLogger(__name__)

STARTUP_S = 30.0


# ----------------------------------------------------------------------------------------------
# the command-link scenario


@dataclass
class PhaseResult:
    """One phase of degraded link."""

    name: str
    faults: str
    duration_s: float
    setpoints_sent: int
    up_forwarded: int
    up_dropped: int
    longest_delivery_gap_s: float
    """Longest time between two setpoints the proxy delivered (> FS_CMD_TMO means a failsafe is due)."""
    failsafe_entries: int
    stayed_out_of_failsafe: bool
    recovered_by_end: bool
    emulator_stalled: bool = False
    """The emulator process itself was starved of CPU during the phase (its log shows a lag or a gap of
    more than 1.5 s between status lines): a failsafe then says nothing about the link."""


@dataclass
class LinkFaultReport:
    """Figures of the command-link scenario."""

    command_timeout_s: float
    recover_setpoints: int
    rate_hz: float
    baseline: PhaseResult
    time_to_failsafe_s: float | None
    """From the moment the proxy starts dropping everything to the first CRITICAL heartbeat."""
    failsafe_after_last_delivered_s: float | None
    """From the last setpoint the proxy delivered before the cut to the first CRITICAL heartbeat."""
    outage_s: float
    stayed_in_failsafe_during_outage: bool
    time_to_recover_s: float | None
    """From the link coming back to the first ACTIVE heartbeat."""
    setpoints_to_recover: int
    phases: list[PhaseResult] = field(default_factory=list)
    emulator_alive_at_end: bool = False


DEGRADED: list[tuple[str, dict[str, Any]]] = [
    ("drop_30pct", {"drop_fraction": 0.3}),
    ("delay_200ms", {"delay_s": 0.2}),
    ("reorder_30pct", {"reorder_fraction": 0.3, "reorder_hold_s": 0.15}),
    ("duplicate_30pct", {"duplicate_fraction": 0.3}),
    ("delay_200ms_jitter_50ms_drop_10pct", {"delay_s": 0.2, "jitter_s": 0.05, "drop_fraction": 0.1}),
]


def _stalled(log_path: Path, offset: int, max_gap_s: float = 1.5) -> bool:
    """Whether the emulator's log from ``offset`` on shows it starved: a lag warning, or status lines
    (one a second) further apart than ``max_gap_s``."""
    import datetime as dt

    with open(log_path, "rb") as f:
        f.seek(offset)
        text = f.read().decode(errors="replace")
    if "behind real time" in text:
        return True
    stamps = []
    for line in text.splitlines():
        if " t=" in line and " rx=" in line:
            try:
                stamps.append(dt.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp())
            except ValueError:
                continue
    return any(b - a > max_gap_s for a, b in itertools.pairwise(stamps))


def run_link_faults(phase_s: float = 5.0, outage_s: float = 2.0, seed: int = 1, rate_hz: float = 10.0,
                    phases: Sequence[tuple[str, dict[str, Any]]] = DEGRADED, log_dir: Path | None = None,
                    emulator_args: Sequence[str] = ()) -> LinkFaultReport:
    """Start an emulator and a fault proxy, fly the link through an outage and degraded phases."""
    from studies.fault_proxy import DROP_ALL, PASS, FaultProxy, FaultSpec

    ground_port = free_port("udp")
    sender = LinkSender(ground_port)
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", ground_port), seed=seed)
    stop = threading.Event()
    thread = threading.Thread(target=proxy.serve, args=(stop,), name="fault-proxy", daemon=True)
    thread.start()
    vport = proxy.vehicle_side_address[1]
    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="bench-faults-"))
    log_path = log_dir / "emulator-link.log"
    argv = [*blimp_argv(), "emulator", "--link", f"udpout:127.0.0.1:{vport}", "--no-zenoh", "--duration", "3600",
            *emulator_args]
    launcher = Launcher(log_dir, stop_grace_s=10.0)
    emulator = launcher.start("emulator-link", argv, log_path=log_path)
    try:
        sender.wait_type("HEARTBEAT", STARTUP_S)
        sender.send(sender.mav.param_request_read_encode(1, 1, b"FS_CMD_TMO", -1))
        timeout_s = float(sender.wait_type("PARAM_VALUE", 3.0, lambda m: m.param_id == "FS_CMD_TMO").param_value)
        sender.send(sender.mav.param_request_read_encode(1, 1, b"FS_RECOVER_N", -1))
        recover_n = round(sender.wait_type("PARAM_VALUE", 3.0, lambda m: m.param_id == "FS_RECOVER_N").param_value)
        sender.arm()

        def counters() -> dict[str, int]:
            return proxy.counters()["up"]

        def phase(name: str, spec: FaultSpec, duration: float) -> PhaseResult:
            if sender.failsafe:  # start every phase from a flying vehicle
                sender.stream(5.0, rate_hz, until=lambda: not sender.failsafe)
            proxy.set_faults(up=spec)
            proxy.max_gap_s("up", reset=True)
            c0, n0, k0 = counters(), sender.setpoints_sent, len(sender.transitions)
            log0 = log_path.stat().st_size
            t0 = sender.clock()
            sender.stream(duration, rate_hz)
            gap = proxy.max_gap_s("up")
            proxy.set_faults(up=PASS)
            sender.stream(max(spec.delay_s + spec.jitter_s + spec.reorder_hold_s, 0.0) + 0.3, rate_hz)  # drain
            c1 = counters()
            entries = sum(1 for tr in sender.transitions[k0:] if tr.system_status == M.MAV_STATE_CRITICAL)
            return PhaseResult(name, spec.describe(), sender.clock() - t0, sender.setpoints_sent - n0,
                               c1.get("forwarded", 0) - c0.get("forwarded", 0),
                               c1.get("dropped", 0) - c0.get("dropped", 0), gap, entries, entries == 0,
                               not sender.failsafe, _stalled(log_path, log0))

        baseline = phase("baseline", PASS, phase_s)

        # outage: drop everything, keep sending
        proxy.set_faults(up=DROP_ALL)
        t_cut = sender.clock()
        t_last = proxy.last_forward_s("up")
        entered = sender.stream(timeout_s + 3.0, rate_hz, until=lambda: sender.failsafe)
        t_fs = sender.clock() if entered else None
        left_early = sender.stream(max(0.0, outage_s - (sender.clock() - t_cut)), rate_hz,
                                   until=lambda: not sender.failsafe)
        stayed = entered and not left_early and sender.failsafe
        # link back
        proxy.set_faults(up=PASS)
        t_back, n_back = sender.clock(), sender.setpoints_sent
        recovered = sender.stream(5.0, rate_hz, until=lambda: not sender.failsafe)
        t_rec = sender.clock() if recovered else None
        report = LinkFaultReport(
            command_timeout_s=timeout_s, recover_setpoints=recover_n, rate_hz=rate_hz, baseline=baseline,
            time_to_failsafe_s=None if t_fs is None else t_fs - t_cut,
            failsafe_after_last_delivered_s=None if t_fs is None or t_last is None else t_fs - t_last,
            outage_s=sender.clock() - t_cut,
            stayed_in_failsafe_during_outage=stayed,
            time_to_recover_s=None if t_rec is None else t_rec - t_back,
            setpoints_to_recover=sender.setpoints_sent - n_back)
        report.outage_s = t_back - t_cut
        for name, kw in phases:
            report.phases.append(phase(name, FaultSpec(**kw), phase_s))
        report.emulator_alive_at_end = emulator.alive()
        return report
    finally:
        stop.set()
        thread.join(2.0)
        proxy.close()
        sender.close()
        launcher.stop_all()


# ----------------------------------------------------------------------------------------------
# fuzzing the real UDP port


def _is_ping(m: Any, marker: int) -> bool:
    return bool(m.time_usec == marker)


def fuzz_udp(n_inputs: int = 10_000, seed: int = 21, batch: int = 50) -> dict[str, Any]:
    """Hostile datagrams at a running emulator's UDP port; its SYS_STATUS ``errors_comm`` before and after.

    After every ``batch`` datagrams a PING round trip makes sure the vehicle has read them (so the
    socket buffer of a slow, loaded emulator drops none and every one is counted).
    """
    from studies.fuzz_vehicle import DatagramFuzzer, datagram_rejections

    expected = datagram_rejections(n_inputs, seed)
    port = free_port("udp")
    gcs = LinkSender(port)
    with tempfile.TemporaryDirectory(prefix="bench-fuzz-udp-") as tmp, Launcher(tmp, stop_grace_s=10.0) as launcher:
        emulator = launcher.start("emulator", [*blimp_argv(), "emulator", "--link", f"udpout:127.0.0.1:{port}",
                                               "--no-zenoh", "--duration", "3600"])
        try:
            gcs.wait_type("HEARTBEAT", STARTUP_S)
            before = int(gcs.wait_type("SYS_STATUS", 3.0).errors_comm)
            fz = DatagramFuzzer(seed)
            assert gcs.peer is not None
            t0 = time.perf_counter()
            for i in range(n_inputs):
                gcs.sock.sendto(fz.next()[1], gcs.peer)
                if i % batch == batch - 1:  # a PING round trip per batch: all read, none lost in the socket buffer
                    marker = 777_000_000 + i
                    gcs.send(gcs.mav.ping_encode(marker, i % 256, 0, 0))
                    gcs.wait_type("PING", 10.0, functools.partial(_is_ping, marker=marker))
            wall = time.perf_counter() - t0
            alive = emulator.alive()
            for msg_id in (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS):
                gcs.send(gcs.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 0, 0, 0, 0, 0,
                                                     0))
            t_ask = time.perf_counter()
            answered = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout_s=3.0) == 0
            answer_s = time.perf_counter() - t_ask
            try:
                after = int(gcs.wait_type("SYS_STATUS", 5.0, lambda m: m.errors_comm >= before + expected).errors_comm)
            except TimeoutError:
                after = int(gcs.last["SYS_STATUS"].errors_comm)
            return {"inputs": n_inputs, "wall_s": wall, "emulator_alive": alive, "answers_command_after": answered,
                    "command_round_trip_after_s": answer_s, "errors_comm_before": before,
                    "errors_comm_after": after, "datagram_rejections_counted": after - before,
                    "datagram_rejections_expected_from_core": expected}
        finally:
            gcs.close()


# ----------------------------------------------------------------------------------------------
# wire decoders


def fuzz_wire(n_inputs: int = 100_000, seed: int = 1) -> dict[str, Any]:
    """Mutated wire payloads into ``blimp.wire.decode``: refused with WireError, or decoded; anything else is a bug."""
    import dataclasses as dc
    import random
    import typing
    from collections import Counter

    from blimp import wire

    rng = random.Random(seed)

    def value(tp: Any, k: int) -> Any:
        if tp is int:
            return k
        if tp is float:
            return 0.5 * k
        if tp is str:
            return f"s{k}"
        if tp is bool:
            return True
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return (value(args[0], k),)
        return tuple(value(a, k + i) for i, a in enumerate(args))

    valid = []
    for cls in wire.MESSAGE_TYPES.values():
        hints = typing.get_type_hints(cls)
        valid.append(wire.encode(cls(**{f.name: value(hints[f.name], i) for i, f in enumerate(dc.fields(cls))})))
    hostile = [b"NaN", b"Infinity", b"-Infinity", b"1e400", b"9" * 400, b"null", b"true", b'"x"', b"[]", b"{}",
               b"[[[[[[]]]]]]", b"-0", b"18446744073709551616", b'"\\ud800"']
    outcomes: Counter[str] = Counter()
    other: list[str] = []
    max_s = 0.0
    t0 = time.perf_counter()
    for _ in range(n_inputs):
        base = bytearray(rng.choice(valid))
        op = rng.randrange(5)
        if op == 0:  # random bytes changed
            for _ in range(rng.randint(1, 4)):
                base[rng.randrange(len(base))] = rng.randrange(256)
        elif op == 1:  # truncated
            base = base[: rng.randrange(len(base))]
        elif op == 2:  # a value replaced by a hostile literal
            colons = [i for i, c in enumerate(base) if c == ord(":")]
            at = rng.choice(colons) + 1
            end = at
            while end < len(base) and base[end] not in b",}":
                end += 1
            base[at:end] = rng.choice(hostile)
        elif op == 3:  # a field renamed / removed
            base = bytearray(bytes(base).replace(b'"stamp_ns"', rng.choice([b'"stamp"', b'"stamp_ns2"', b'"_v"'])))
        else:  # random bytes
            base = bytearray(rng.randbytes(rng.randrange(0, 200)))
        t = time.perf_counter()
        try:
            wire.decode(bytes(base))
            outcomes["decoded"] += 1
        except wire.WireError:
            outcomes["wire_error"] += 1
        except Exception as exc:  # a bug: record it
            outcomes["other_exception"] += 1
            if len(other) < 5:
                other.append(f"{type(exc).__name__}: {exc}"[:200])
        max_s = max(max_s, time.perf_counter() - t)
    return {"inputs": n_inputs, "outcomes": dict(outcomes), "other_exceptions": other,
            "max_input_ms": max_s * 1e3, "wall_s": time.perf_counter() - t0}


# ----------------------------------------------------------------------------------------------
# the recorder killed mid-flight


def _publish_until(stop: threading.Event, pub: Any, sent: list[int], rate_hz: float) -> None:
    """Publish stamped force commands at ``rate_hz`` until ``stop``; record each send time (UNIX ns)."""
    from blimp import wire

    while not stop.is_set():
        t = time.time_ns()
        pub.put(wire.encode(wire.ForceCommand(t, (0.0, 0.0, -1.8), "pid", True)))
        sent.append(t)
        stop.wait(1.0 / rate_hz)


def recorder_crash(trials: int = 3, rate_hz: float = 100.0, seed: int = 1) -> dict[str, Any]:
    """SIGKILL a ``blimp log record`` process mid-flight, salvage its log: messages and seconds lost."""
    import random
    import signal

    import zenoh

    from blimp import wire
    from blimp.zenoh_session import open_session
    from gcs.log_cli import salvage

    rng = random.Random(seed)
    out: list[dict[str, Any]] = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-crash-"))
    for trial in range(trials):
        endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
        router = open_session("router", listen=[endpoint])
        log_path = tmp / f"crash{trial}.mcap"
        stop = threading.Event()
        sent: list[int] = []
        launcher = Launcher(tmp)
        recorder = launcher.start("recorder", [*blimp_argv(), "log", "record", "--vehicle-id", "crash", "--out",
                                               str(log_path), "--connect", endpoint],
                                  log_path=tmp / f"record{trial}.log")
        try:
            pub = router.declare_publisher(wire.key("crash", wire.ForceCommand.TOPIC),
                                           congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + STARTUP_S
            while not pub.matching_status.matching and time.monotonic() < deadline and recorder.alive():
                time.sleep(0.02)
            th = threading.Thread(target=_publish_until, args=(stop, pub, sent, rate_hz), daemon=True)
            th.start()
            time.sleep(2.5 + rng.random())  # a random moment between two flushes
            t_kill = time.time_ns()
            recorder.send_signal(signal.SIGKILL)  # by its PID
            recorder.wait(5)
            stop.set()
            th.join(2)
            res = salvage(log_path, tmp / f"crash{trial}.salvaged.mcap", overwrite=True)
            before = [t for t in sent if t <= t_kill]
            lost_s = None if res.end_ns is None or not before else (before[-1] - res.end_ns) * 1e-9
            out.append({"published_before_kill": len(before), "salvaged": res.messages,
                        "lost_messages": len(before) - res.messages, "lost_s": lost_s})
        finally:
            stop.set()
            launcher.stop_all()
            router.close()
    lost = [t["lost_s"] for t in out if t["lost_s"] is not None]
    return {"trials": out, "flush_interval_s": 1.0, "rate_hz": rate_hz,
            "max_lost_s": max(lost) if lost else None, "mean_lost_s": sum(lost) / len(lost) if lost else None}


# ----------------------------------------------------------------------------------------------
# the benchmark command


def run_bench(quick: bool = False, seed: int = 1) -> dict[str, Any]:
    import dataclasses

    from studies.fuzz_vehicle import fuzz_vehicle

    results: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version()}}
    n = 10_000 if quick else 100_000
    log.info("fuzzing Vehicle.receive with %d inputs", n)
    r = fuzz_vehicle(n, seed=seed)
    results["fuzz_vehicle"] = {
        "inputs": r.inputs, "seed": r.seed, "by_input_kind": r.by_input_kind, "rejections": r.rejections,
        "rejected_total": r.rejected_total, "messages_reaching_handlers": r.messages_decoded,
        "exceptions_escaped": r.exceptions, "first_exception": r.first_exception,
        "invariant_violations": r.invariant_violations, "max_input_ms": r.max_input_s * 1e3,
        "mean_input_us": r.mean_input_s * 1e6, "wall_s": r.wall_s, "answers_after": r.answers_after, "ok": r.ok}
    log.info("fuzzing the real UDP port")
    results["fuzz_udp"] = fuzz_udp(2_000 if quick else 10_000)
    log.info("fuzzing the wire decoders")
    results["fuzz_wire"] = fuzz_wire(10_000 if quick else 100_000, seed=seed)
    log.info("command link through the fault proxy")
    link = run_link_faults(phase_s=3.0 if quick else 8.0, seed=seed)
    results["link"] = dataclasses.asdict(link)
    log.info("recorder killed with SIGKILL")
    results["recorder_crash"] = recorder_crash(trials=1 if quick else 3, seed=seed)
    return results


def format_report(r: dict[str, Any]) -> str:
    f, u, k = r["fuzz_vehicle"], r["fuzz_udp"], r["link"]
    lines = [
        f"fuzz Vehicle.receive: {f['inputs']} inputs (seed {f['seed']}), {f['rejected_total']} rejections counted, "
        f"{f['messages_reaching_handlers']} messages reached a handler; exceptions escaped: "
        f"{f['exceptions_escaped']}; invariant violations: {len(f['invariant_violations'])}; "
        f"slowest input {f['max_input_ms']:.2f} ms (mean {f['mean_input_us']:.0f} us); answers afterwards: "
        + ", ".join(f"{a} {'yes' if v else 'NO'}" for a, v in f["answers_after"].items()),
        "  inputs by kind: " + ", ".join(f"{a}={v}" for a, v in f["by_input_kind"].items()),
        "  rejections by kind: " + ", ".join(f"{a}={v}" for a, v in f["rejections"].items()),
        f"fuzz real UDP port: {u['inputs']} datagrams in {u['wall_s']:.1f} s; emulator alive: {u['emulator_alive']}; "
        f"answers a command afterwards: {u['answers_command_after']} ({u['command_round_trip_after_s'] * 1e3:.0f} ms); "
        f"SYS_STATUS errors_comm {u['errors_comm_before']} -> {u['errors_comm_after']} (the sans-I/O core counts "
        f"{u['datagram_rejections_expected_from_core']} for the same datagrams)",
        f"fuzz wire decoders: {r['fuzz_wire']['inputs']} payloads: "
        + ", ".join(f"{a}={v}" for a, v in sorted(r["fuzz_wire"]["outcomes"].items()))
        + f"; slowest {r['fuzz_wire']['max_input_ms']:.2f} ms",
        f"command link (setpoints at {k['rate_hz']:g} Hz, FS_CMD_TMO {k['command_timeout_s']:g} s, "
        f"FS_RECOVER_N {k['recover_setpoints']}):",
        f"  baseline: {k['baseline']['setpoints_sent']} sent, {k['baseline']['up_forwarded']} delivered, failsafe "
        f"entries {k['baseline']['failsafe_entries']}"
        + (" [the emulator itself was starved of CPU]" if k["baseline"]["emulator_stalled"] else ""),
        f"  drop all -> failsafe (CRITICAL) after {_s(k['time_to_failsafe_s'])} ("
        f"{_s(k['failsafe_after_last_delivered_s'])} after the last delivered setpoint); stayed in failsafe for the "
        f"{k['outage_s']:.1f} s outage: {k['stayed_in_failsafe_during_outage']}",
        f"  link back -> ACTIVE after {_s(k['time_to_recover_s'])} ({k['setpoints_to_recover']} setpoints sent)",
    ]
    for p in k["phases"]:
        lines.append(f"  {p['name']:<36} [{p['faults']}]: {p['setpoints_sent']} sent, {p['up_forwarded']} delivered, "
                     f"{p['up_dropped']} dropped, longest gap {p['longest_delivery_gap_s']:.2f} s; failsafe entries "
                     f"{p['failsafe_entries']} -> "
                     + ("stayed out of failsafe" if p["stayed_out_of_failsafe"] else
                        f"FAILSAFE ({'recovered' if p['recovered_by_end'] else 'not recovered'})")
                     + (" [the emulator itself was starved of CPU]" if p["emulator_stalled"] else ""))
    c = r["recorder_crash"]
    lines.append(f"recorder SIGKILLed mid-flight ({c['rate_hz']:g} Hz, flush every {c['flush_interval_s']:g} s), "
                 f"{len(c['trials'])} trials: lost " + ", ".join(
                     f"{t['lost_messages']} msgs / {_s(t['lost_s'])}" for t in c["trials"])
                 + f"; max {_s(c['max_lost_s'])}")
    return "\n".join(lines)


def _s(v: float | None) -> str:
    return "never" if v is None else f"{v:.3f} s"


def run(args: argparse.Namespace) -> int:
    """``blimp bench faults`` (called by ``studies.bench``)."""
    logging.getLogger("pymavlink").setLevel(logging.WARNING)
    r = run_bench(quick=args.quick)
    print(format_report(r))  # noqa: T201 - a command's output
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(r, indent=2, default=str))
    print(f"wrote {args.out}")  # noqa: T201
    ok = (r["fuzz_vehicle"]["ok"] and r["fuzz_udp"]["emulator_alive"] and r["fuzz_udp"]["answers_command_after"]
          and r["fuzz_wire"]["outcomes"].get("other_exception", 0) == 0
          and r["link"]["time_to_failsafe_s"] is not None and r["link"]["time_to_recover_s"] is not None)
    return 0 if ok else 1
