"""Fuzzing the vehicle's MAVLink handling: the sans-I/O core with hypothesis and a seeded generator,
and the real UDP port of a running ``blimp emulator``.

Every input must be rejected and counted or handled; nothing may escape ``Vehicle.receive``; the
vehicle's invariants (force finite and bounded, parameters in range) hold; it still answers afterwards.
The 100,000-input run is ``blimp bench faults``.
"""

from __future__ import annotations

import math
import select
import socket
import time
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_udp_port
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M  # noqa: N812

from blimp import vehicle_link as vl
from plant_emulator.vehicle import _DATAGRAM_ERRORS, Vehicle, VehicleSettings
from studies.fuzz_vehicle import (
    KINDS,
    DatagramFuzzer,
    check_invariants,
    datagram_rejections,
    feed_plant,
    fuzz_vehicle,
    reframe_v2,
    rejection_counts,
    vehicle_answers,
)

KEY = bytes(range(32))


def test_seeded_fuzz_of_5000_inputs_is_survived_and_every_rejection_counted() -> None:
    r = fuzz_vehicle(5000, seed=11)
    assert r.exceptions == 0, r.first_exception
    assert r.invariant_violations == []
    assert r.answers_after == {"command_ack": True, "autopilot_version": True, "param_value": True,
                               "heartbeat": True}
    assert set(r.by_input_kind) == set(KINDS) and sum(r.by_input_kind.values()) == 5000
    assert min(r.by_input_kind.values()) > 400  # every kind well represented
    # the framing layer refused the broken frames, the contract layer the hostile values
    for kind in ("bad_crc", "bad_prefix", "truncated", "unknown_message", "setpoint_not_finite",
                 "setpoint_out_of_range", "setpoint_wrong_frame", "setpoint_wrong_type_mask", "param_unknown",
                 "param_set_rejected", "command_unsupported"):
        assert r.rejections.get(kind, 0) > 0, (kind, r.rejections)
    assert r.rejected_total > 5000  # concatenated datagrams hold several rejections each
    assert r.messages_decoded > 2000  # and many inputs reached the handlers (CRC recomputed)
    assert r.max_input_s < 1.0  # no hang (a generous bound: the figure itself is in the benchmark)


def test_same_seed_same_rejections() -> None:
    a, b = fuzz_vehicle(600, seed=5), fuzz_vehicle(600, seed=5)
    assert a.counters == b.counters and a.rejections == b.rejections
    assert fuzz_vehicle(600, seed=6).counters != a.counters


def test_signed_vehicle_rejects_unsigned_and_forged_fuzz() -> None:
    # a fuzzer without the key: nothing reaches a handler, every frame is counted
    r = fuzz_vehicle(2000, seed=3, settings=VehicleSettings(signing_key=KEY), sign_some=False)
    assert r.exceptions == 0 and r.invariant_violations == [] and all(r.answers_after.values())
    assert r.messages_decoded == 0
    assert r.rejections["unsigned"] > 1000
    assert "setpoint_not_finite" not in r.rejections and "param_set_rejected" not in r.rejections
    # a fuzzer that signs some valid frames with the key, then flips bits in them
    r = fuzz_vehicle(2000, seed=3, settings=VehicleSettings(signing_key=KEY))
    assert r.exceptions == 0 and r.invariant_violations == [] and all(r.answers_after.values())
    assert r.rejections["bad_signature"] > 0 and r.rejections["unsigned"] > 500
    assert 0 < r.messages_decoded < 0.3 * 2000 * 2  # only the signed, intact frames got through


def test_sys_status_reports_the_datagram_rejections() -> None:
    v = Vehicle()
    fz = DatagramFuzzer(seed=2)
    feed_plant(v, 0)
    for i in range(1500):
        v.receive(fz.next()[1], (i + 1) * 1_000_000)
    expected = sum(n for k, n in v.counters.items() if k in _DATAGRAM_ERRORS)
    decoder = vl.DatagramDecoder(M.MAVLink(None, 1, 1))
    out = v.emit(M.MAVLINK_MSG_ID_SYS_STATUS, 2_000_000_000)
    (status,) = [m for d in out for m in decoder.decode(d).messages]
    assert status.errors_comm == min(65535, expected) > 1000
    assert status.errors_count2 == v.counters["setpoints_rejected"] > 0


# ------------------------------------------------------------------------------------------------
# hypothesis: the same operators, plus hypothesis's own bytes and field values


def _fresh_vehicle(key: bytes | None = None) -> Vehicle:
    v = Vehicle(VehicleSettings(signing_key=key))
    feed_plant(v, 0)
    return v


def _survives(v: Vehicle, datagrams: list[bytes]) -> None:
    t = 1_000_000
    for d in datagrams:
        v.receive(d, t)  # raises if anything escapes: hypothesis then shrinks to the culprit
        t += 1_000_000
    assert check_invariants(v, t) == []
    total = sum(n for k, n in v.counters.items() if k in _DATAGRAM_ERRORS)
    assert v.counters["rx_datagrams"] == len(datagrams) and total >= 0


FUZZ_SETTINGS = settings(max_examples=600, deadline=None, derandomize=True,
                         suppress_health_check=[HealthCheck.too_slow])


@FUZZ_SETTINGS
@given(seed=st.integers(0, 2**32 - 1), kinds=st.lists(st.sampled_from(KINDS), min_size=1, max_size=8))
def test_hypothesis_mutated_frames(seed: int, kinds: list[str]) -> None:
    fz = DatagramFuzzer(seed)
    _survives(_fresh_vehicle(), [getattr(fz, k)() for k in kinds])


@FUZZ_SETTINGS
@given(st.lists(st.binary(max_size=300), min_size=1, max_size=6))
def test_hypothesis_random_bytes(datagrams: list[bytes]) -> None:
    _survives(_fresh_vehicle(), datagrams)


@FUZZ_SETTINGS
@given(msg_id=st.sampled_from(sorted(M.mavlink_map)), payload=st.binary(max_size=255))
def test_hypothesis_any_known_message_with_random_payload_and_valid_crc(msg_id: int, payload: bytes) -> None:
    v = _fresh_vehicle()
    _survives(v, [reframe_v2(msg_id, payload)])
    assert v.counters["rx_messages"] + v.counters["bad_data"] + v.counters["bad_length"] \
        + v.counters["unknown_message"] >= 1 or v.counters["bad_crc"] == 0


finite_or_hostile = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                              st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, 20.001, -20.001]))


@settings(max_examples=500, deadline=None, derandomize=True)
@given(force=st.tuples(finite_or_hostile, finite_or_hostile, finite_or_hostile),
       frame=st.integers(0, 255), mask=st.integers(0, 65535))
def test_hypothesis_setpoint_fields(force: tuple[float, float, float], frame: int, mask: int) -> None:
    v = _fresh_vehicle()
    gcs = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
    v.receive(vl.pack(gcs, gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), 1_000_000)
    assert v.armed
    v.receive(vl.pack(gcs, gcs.set_position_target_local_ned_encode(
        0, 1, 1, frame, mask, 0, 0, 0, 0, 0, 0, *force, 0, 0)), 2_000_000)
    valid = (frame == vl.FORCE_SETPOINT_FRAME and mask == vl.FORCE_SETPOINT_TYPE_MASK
             and all(math.isfinite(c) and abs(c) <= vl.DEFAULT_MAX_ABS_FORCE_N for c in force))
    cmd = v.force_command_body_n(2_000_000)
    if valid:
        assert cmd == pytest.approx(force) and v.counters["setpoints_accepted"] == 1
    else:
        assert cmd == (0.0, 0.0, 0.0) and v.counters["setpoints_rejected"] == 1
        assert sum(n for k, n in rejection_counts(v.counters).items() if k.startswith("setpoint_")) == 1
    assert check_invariants(v, 2_000_000) == []


@settings(max_examples=300, deadline=None, derandomize=True)
@given(name=st.sampled_from(["FS_CMD_TMO", "FS_RECOVER_N", "FS_FORCE_MAX", "BLMP_MASS", "BLMP_MOT_TAU",
                             "BLMP_FMAX_X", "BLMP_RHO_GAS"]), value=finite_or_hostile)
def test_hypothesis_param_values(name: str, value: float) -> None:
    v = _fresh_vehicle()
    gcs = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
    out = v.receive(vl.pack(gcs, gcs.param_set_encode(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)),
                    1_000_000)
    decoder = vl.DatagramDecoder(M.MAVLink(None, 1, 1))
    echoes = [m for d in out for m in decoder.decode(d).messages if m.get_type() == "PARAM_VALUE"]
    assert len(echoes) == 1 and math.isfinite(echoes[0].param_value)  # always echoed, never NaN
    assert check_invariants(v, 1_000_000) == []


def test_vehicle_answers_after_hypothesis_style_abuse() -> None:
    v = _fresh_vehicle()
    fz = DatagramFuzzer(9)
    for i in range(300):
        v.receive(fz.out_of_range(), (i + 1) * 1_000_000)
    assert all(vehicle_answers(v, 400_000_000).values())


# ------------------------------------------------------------------------------------------------
# the real UDP port of a running emulator


class _Gcs:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        self.decoder = vl.DatagramDecoder(M.MAVLink(None, 255, vl.GCS_COMPONENT_ID))
        self.peer: Any = None

    def wait(self, name: str, timeout_s: float, cond: Any = lambda m: True) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            readable, _, _ = select.select([self.sock], [], [], max(0.0, min(0.05, deadline - time.monotonic())))
            if not readable:
                continue
            data, self.peer = self.sock.recvfrom(65535)
            for m in self.decoder.decode(data).messages:
                if m.get_type() == name and cond(m):
                    return m
        raise AssertionError(f"timed out after {timeout_s} s waiting for {name}")


@pytest.mark.e2e
def test_fuzz_over_the_real_udp_port(processes: Processes) -> None:
    port = free_udp_port()
    gcs = _Gcs(port)
    try:
        proc = processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{port}", "--no-zenoh",
                                "--duration", "120"], name="emulator")
        gcs.wait("HEARTBEAT", 20.0)
        before = gcs.wait("SYS_STATUS", 3.0).errors_comm
        fz = DatagramFuzzer(seed=21)
        n = 3000
        for i in range(n):
            gcs.sock.sendto(fz.next()[1], gcs.peer)
            if i % 50 == 49:  # a PING round trip per 50: the vehicle has read them all (no socket-buffer loss)
                gcs.sock.sendto(vl.pack(gcs.mav, gcs.mav.ping_encode(777_000_000 + i, i % 256, 0, 0)), gcs.peer)
                gcs.wait("PING", 10.0, lambda m, i=i: m.time_usec == 777_000_000 + i)
        assert proc.poll() is None, "the emulator died under fuzz"
        # it still answers a command (the fuzz may have turned streams off: restore the heartbeat first)
        gcs.sock.sendto(vl.pack(gcs.mav, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0,
                                                                     0, 0, 0, 0, 0)), gcs.peer)
        gcs.sock.sendto(vl.pack(gcs.mav, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                     M.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0,
                                                                     0)), gcs.peer)
        gcs.sock.sendto(vl.pack(gcs.mav, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0,
                                                                     0, 0, 0, 0)), gcs.peer)
        gcs.wait("AUTOPILOT_VERSION", 3.0)
        gcs.wait("HEARTBEAT", 3.0)
        expected = datagram_rejections(n, seed=21)
        after = gcs.wait("SYS_STATUS", 5.0, lambda m: m.errors_comm >= before + expected)
        assert after.errors_comm == before + expected > before + 1000  # every one counted, as the core counts
        assert Processes.stop(proc) == 0
        log = processes.log_text(proc)
        assert "bad_crc=" in log and "truncated=" in log and "Traceback" not in log
    finally:
        gcs.sock.close()
