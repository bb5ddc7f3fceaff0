"""The UDP fault proxy: its pure decision core, its socket loop, its command line, and the emulator's
command-loss failsafe through it (drop all, then the link back; drop / delay / reorder / duplicate).

Assertions are on behaviour (failsafe entered within the timeout plus a margin, recovered, no
failsafe under delay or duplication), never on speed; the figures are in ``blimp bench faults``.
"""

from __future__ import annotations

import itertools
import os
import select
import signal
import socket
import sys
import time

import pytest
from conftest import Processes, free_udp_port, wait_for

from studies.fault_proxy import DROP_ALL, PASS, FaultCore, FaultProxy, FaultSpec, parse_host_port


def test_passthrough_releases_at_once_in_order() -> None:
    core = FaultCore(PASS, seed=1)
    for i in range(5):
        core.submit(bytes([i]), 10.0)
    assert core.due(10.0) == [bytes([i]) for i in range(5)]
    assert core.counters == {"received": 5, "forwarded": 5}


def test_drop_all_drops_everything() -> None:
    core = FaultCore(DROP_ALL)
    for i in range(100):
        assert core.submit(b"x", i * 0.1).dropped
    assert core.due(1e9) == [] and core.counters["dropped"] == 100


def test_drop_fraction_is_close_to_the_probability_and_seeded() -> None:
    def pattern(seed: int) -> list[bool]:
        core = FaultCore(FaultSpec(drop_fraction=0.3), seed=seed)
        return [core.submit(b"x", 0.0).dropped for _ in range(10_000)]

    a = pattern(7)
    assert 0.28 < sum(a) / len(a) < 0.32
    assert a == pattern(7) and a != pattern(8)


def test_decisions_do_not_depend_on_the_spec_in_force() -> None:
    """The same seed gives the same uniforms per datagram: an outage in the middle does not reshuffle the rest."""
    spec = FaultSpec(drop_fraction=0.5)
    a = FaultCore(spec, seed=3)
    b = FaultCore(spec, seed=3)
    fate_a = [a.submit(b"x", 0.0).dropped for _ in range(200)]
    fate_b = [b.submit(b"x", 0.0).dropped for _ in range(100)]
    b.set_spec(DROP_ALL)
    [b.submit(b"x", 0.0) for _ in range(50)]
    b.set_spec(spec)
    fate_b_tail = [b.submit(b"x", 0.0).dropped for _ in range(50)]
    assert fate_b == fate_a[:100] and fate_b_tail == fate_a[150:]


def test_delay_holds_each_datagram() -> None:
    core = FaultCore(FaultSpec(delay_s=0.2))
    core.submit(b"a", 1.0)
    core.submit(b"b", 1.05)
    assert core.due(1.19) == []
    assert core.next_due_s() == pytest.approx(1.2)
    assert core.due(1.2) == [b"a"]
    assert core.due(1.3) == [b"b"]


def test_reorder_lets_later_datagrams_overtake() -> None:
    core = FaultCore(FaultSpec(reorder_fraction=0.3, reorder_hold_s=0.15), seed=2)
    out: list[int] = []
    for i in range(200):
        core.submit(i.to_bytes(2, "big"), i * 0.1)
        out += [int.from_bytes(d, "big") for d in core.due(i * 0.1)]
    out += [int.from_bytes(d, "big") for d in core.due(1e9)]
    assert sorted(out) == list(range(200))  # nothing lost
    inversions = sum(1 for x, y in itertools.pairwise(out) if y < x)
    assert core.counters["reordered"] > 40 and inversions > 40
    assert out != sorted(out)


def test_duplicate_sends_twice() -> None:
    core = FaultCore(FaultSpec(duplicate_fraction=1.0, duplicate_gap_s=0.001))
    core.submit(b"a", 0.0)
    assert core.due(0.0) == [b"a"] and core.due(0.001) == [b"a"]
    assert core.counters["duplicated"] == 1 and core.counters["forwarded"] == 2


@pytest.mark.parametrize(("spec", "field"), [
    (FaultSpec(drop_fraction=1.5), "drop_fraction"), (FaultSpec(delay_s=-1), "delay_s"),
    (FaultSpec(jitter_s=float("nan")), "jitter_s"), (FaultSpec(duplicate_fraction=-0.1), "duplicate_fraction"),
    (FaultSpec(reorder_hold_s=1e9), "reorder_hold_s"),
])
def test_bad_spec_names_the_field(spec: FaultSpec, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FaultCore(spec)


def test_parse_host_port() -> None:
    assert parse_host_port("udpin:127.0.0.1:14540") == ("127.0.0.1", 14540)
    assert parse_host_port("127.0.0.2:5") == ("127.0.0.2", 5)
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_host_port("14540")
    with pytest.raises(ValueError, match="not a number"):
        parse_host_port("h:x")


# ------------------------------------------------------------------------------------------------
# the socket loop with plain sockets


def _recv_all(sock: socket.socket, timeout_s: float) -> list[bytes]:
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([sock], [], [], 0.02)[0]:
            out.append(sock.recvfrom(65535)[0])
    return out


def test_proxy_forwards_both_ways_and_applies_faults_per_direction() -> None:
    import threading

    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    proxy = FaultProxy(("127.0.0.1", 0), ground.getsockname(), up=DROP_ALL)
    stop = threading.Event()
    t = threading.Thread(target=proxy.serve, args=(stop,), daemon=True)
    t.start()
    try:
        for i in range(5):
            vehicle.sendto(b"telemetry%d" % i, proxy.vehicle_side_address)
        got = _recv_all(ground, 0.5)
        assert got == [b"telemetry%d" % i for i in range(5)]  # down passes, in order
        addr = proxy.ground_side_address
        ground.sendto(b"cmd", addr)
        assert _recv_all(vehicle, 0.3) == []  # up is cut
        proxy.set_faults(up=FaultSpec(delay_s=0.1))
        t0 = time.monotonic()
        ground.sendto(b"cmd2", addr)
        (data,) = wait_for(lambda: _recv_all(vehicle, 0.05), 3.0, "the delayed command")
        assert data == b"cmd2" and time.monotonic() - t0 >= 0.1  # never early
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        intruder.sendto(b"spoof", addr)  # not from the ground address: refused
        assert _recv_all(vehicle, 0.3) == []
        intruder.close()
        c = proxy.counters()
        assert c["up"]["dropped"] == 1 and c["up"]["forwarded"] == 1 and c["up"]["foreign_source"] == 1
        assert c["down"]["forwarded"] == 5
    finally:
        stop.set()
        t.join(2)
        proxy.close()
        ground.close()
        vehicle.close()


@pytest.mark.e2e
def test_command_line_proxy_ready_line_sigusr1_outage_and_clean_exit(processes: Processes) -> None:
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vport = free_udp_port()
    try:
        proc = processes.start([sys.executable, "-m", "studies.fault_proxy", "--vehicle-side", f"127.0.0.1:{vport}",
                                "--ground", f"127.0.0.1:{ground.getsockname()[1]}", "--up-delay-ms", "20",
                                "--seed", "4"], name="proxy")
        wait_for(lambda: "fault proxy ready" in processes.log_text(proc), 10.0, "the readiness line")
        vehicle.sendto(b"hello", ("127.0.0.1", vport))
        got = wait_for(lambda: _recv_from(ground), 3.0, "telemetry through the proxy")
        assert got is not None
        src = got[1]
        ground.sendto(b"up1", src)
        assert wait_for(lambda: _recv_all(vehicle, 0.05), 3.0, "a command through the proxy") == [b"up1"]
        os.kill(proc.pid, signal.SIGUSR1)  # outage on
        time.sleep(0.1)
        ground.sendto(b"up2", src)
        assert _recv_all(vehicle, 0.4) == []
        os.kill(proc.pid, signal.SIGUSR1)  # link back
        time.sleep(0.1)
        ground.sendto(b"up3", src)
        assert wait_for(lambda: _recv_all(vehicle, 0.05), 3.0, "a command after the outage") == [b"up3"]
        assert Processes.stop(proc) == 0
        text = processes.log_text(proc)
        assert "delay 20 ms" in text and "fault proxy stopped" in text and "dropped=1" in text
    finally:
        ground.close()
        vehicle.close()


def _recv_from(sock: socket.socket) -> tuple[bytes, tuple[str, int]] | None:
    if select.select([sock], [], [], 0.05)[0]:
        data, addr = sock.recvfrom(65535)
        return data, addr
    return None


def test_bad_command_line_is_refused_with_the_field() -> None:
    from studies.fault_proxy import main

    assert main(["--vehicle-side", "127.0.0.1:0", "--ground", "127.0.0.1:9", "--up-drop", "2"]) == 2


# ------------------------------------------------------------------------------------------------
# the real emulator through the proxy


@pytest.mark.e2e
def test_emulator_fails_safe_on_a_cut_link_recovers_and_rides_out_degraded_links() -> None:
    from studies.bench_faults import DEGRADED, run_link_faults

    r = run_link_faults(phase_s=2.0, outage_s=1.5, seed=1)
    timeout = r.command_timeout_s
    # (a phase in which the emulator process itself was starved of CPU on this shared machine proves
    # nothing about the link: its failsafe clock ran on while the setpoints waited in the socket)
    assert (r.baseline.failsafe_entries == 0 or r.baseline.emulator_stalled) and r.baseline.up_dropped == 0
    assert r.baseline.up_forwarded == r.baseline.setpoints_sent
    # drop all: the vehicle enters its failsafe within its timeout plus a margin, and stays there
    assert r.time_to_failsafe_s is not None and r.time_to_failsafe_s <= timeout + 1.0
    assert r.failsafe_after_last_delivered_s is not None and r.failsafe_after_last_delivered_s >= timeout - 0.05
    assert r.stayed_in_failsafe_during_outage
    # link back: it needs FS_RECOVER_N fresh setpoints, then it flies again
    assert r.time_to_recover_s is not None and r.setpoints_to_recover >= r.recover_setpoints
    phases = {p.name: p for p in r.phases}
    assert set(phases) == {name for name, _ in DEGRADED}
    for name in ("delay_200ms", "duplicate_30pct", "reorder_30pct"):
        assert phases[name].stayed_out_of_failsafe or phases[name].emulator_stalled, phases[name]
    for p in r.phases:  # the vehicle enters failsafe only when the link left a gap longer than its timeout
        if p.longest_delivery_gap_s < timeout - 0.25 and not p.emulator_stalled:
            assert p.failsafe_entries == 0, p
    assert phases["duplicate_30pct"].up_forwarded > phases["duplicate_30pct"].setpoints_sent
    drop = phases["drop_30pct"]
    assert drop.up_dropped > 0 and drop.recovered_by_end  # any failsafe it caused was left again
    assert r.emulator_alive_at_end


def test_bench_faults_is_a_blimp_bench_target() -> None:
    import argparse

    from studies import bench

    parser = argparse.ArgumentParser()
    bench.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "faults", "--quick"])
    assert args.target == "faults" and args.quick
