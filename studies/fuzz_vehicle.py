"""Fuzzing the vehicle's MAVLink handling: hostile datagrams in, counted rejections and invariants out.

Pure (no sockets, no clock): :class:`DatagramFuzzer` makes datagrams from a seed, :func:`fuzz_vehicle`
feeds them to :meth:`plant_emulator.vehicle.Vehicle.receive` with simulated time and checks, after
every input, that nothing escaped (the vehicle catches everything itself: an exception here is a
bug), and every ``check_every`` inputs that the vehicle's invariants hold (commanded force finite and
within FS_FORCE_MAX, every parameter finite and within its range, the airframe physical). At the end
it checks that the vehicle still answers: a COMMAND_LONG gets its COMMAND_ACK, a PARAM_REQUEST_READ
its PARAM_VALUE, and the heartbeat stream still runs.

Input kinds (:data:`KINDS`), all built from real frames of the force-setpoint contract
(HEARTBEAT, SET_POSITION_TARGET_LOCAL_NED force setpoints, PARAM_SET, COMMAND_LONG and a few others):

* ``random``: random bytes, 0-300 long, sometimes starting with a MAVLink 1/2 magic;
* ``bitflip``: a valid frame with 1-8 random bits flipped (mostly caught by the CRC);
* ``bad_crc``: a valid frame whose checksum is wrong;
* ``truncated``: a valid frame cut short (or with trailing garbage);
* ``payload_mutation``: a valid frame whose payload bytes are mutated and whose CRC is recomputed,
  so it passes the framing and reaches the handlers with arbitrary field values;
* ``retyped``: random payload under the header of any known message id, CRC recomputed;
* ``out_of_range``: well-formed messages with NaN / inf / huge forces, wrong frame or type mask,
  NaN / huge / out-of-range parameter values, unknown parameter names, NaN and unknown commands;
* ``concatenated``: several frames, valid and broken, in one datagram;
* ``mavlink1``: MAVLink 1 frames (valid and broken).

The same generator drives the hypothesis test (a seed per example) and ``blimp bench faults``.
"""

from __future__ import annotations

import logging
import math
import random
import struct
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names

from blimp import vehicle_link as vl
from blimp.wire import ImuSample
from plant_emulator.vehicle import FORCE_DISARM_MAGIC, PARAMS, Vehicle, VehicleSettings

log = logging.getLogger(__name__)

KINDS = ("random", "bitflip", "bad_crc", "truncated", "payload_mutation", "retyped", "out_of_range",
         "concatenated", "mavlink1")
GCS_SYSTEM = 255
_F32_MAX = 3.4028234663852886e38
_HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, _F32_MAX, -_F32_MAX, 1e30, -1e30, 1e-45, -0.0, 20.0001, 1e4,
                   -1e4, 21.0, 1000.0)


def _frame_crc(frame: bytes | bytearray, v2: bool = True) -> int:
    """The X.25 checksum of a MAVLink frame (header after the magic, payload, CRC_EXTRA)."""
    if v2:
        n_payload = frame[1]
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        body = bytes(frame[1:10 + n_payload])
    else:
        n_payload = frame[1]
        msg_id = frame[5]
        body = bytes(frame[1:6 + n_payload])
    crc = M.x25crc(body)
    cls = M.mavlink_map.get(msg_id)
    if cls is not None:
        crc.accumulate(struct.pack("B", cls.crc_extra))
    return int(crc.crc)


def reframe_v2(msg_id: int, payload: bytes, seq: int = 0, src_system: int = GCS_SYSTEM,
               src_component: int = vl.GCS_COMPONENT_ID, incompat: int = 0) -> bytes:
    """A MAVLink 2 frame with this payload and a correct CRC (whatever the payload holds)."""
    payload = payload[:255]
    header = struct.pack("<BBBBBBBHB", M.PROTOCOL_MARKER_V2, len(payload), incompat, 0, seq & 0xFF, src_system,
                         src_component, msg_id & 0xFFFF, (msg_id >> 16) & 0xFF)
    frame = header + payload
    return frame + struct.pack("<H", _frame_crc(frame + b"\x00\x00"))


def _f32(v: float) -> float:
    """A float as MAVLink carries it (float32); inf for values beyond float32 range."""
    try:
        return float(struct.unpack("<f", struct.pack("<f", v))[0])
    except OverflowError:
        return math.copysign(math.inf, v)


class DatagramFuzzer:
    """Seeded generator of hostile datagrams for a vehicle with ``system_id`` (``key``: also sign some)."""

    def __init__(self, seed: int = 0, system_id: int = 1, key: bytes | None = None) -> None:
        self.rng = random.Random(seed)
        self.system_id = system_id
        self.mav = M.MAVLink(None, GCS_SYSTEM, vl.GCS_COMPONENT_ID)
        self.mav.robust_parsing = True
        self.signed_mav: M.MAVLink | None = None
        if key is not None:
            self.signed_mav = M.MAVLink(None, GCS_SYSTEM, vl.GCS_COMPONENT_ID)
            vl.setup_signing(self.signed_mav, key, 1, vl.signing_timestamp(time.time_ns()))
        self._ids = sorted(M.mavlink_map)
        self._mav1 = M.MAVLink(None, GCS_SYSTEM, vl.GCS_COMPONENT_ID)
        self._mav1.WIRE_PROTOCOL_VERSION = "1.0"

    # -- real frames of the contract

    def valid_messages(self) -> list[Any]:
        """One of each message a ground station sends this vehicle, all valid."""
        m, s = self.mav, self.system_id
        return [
            m.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE),
            vl.encode_force_setpoint(m, 1234, s, 1, (1.0, -0.5, -1.85)),
            vl.encode_force_setpoint(m, 1334, s, 0, (0.0, 0.0, 0.0)),
            m.param_set_encode(s, 1, b"FS_CMD_TMO", 0.6, M.MAV_PARAM_TYPE_REAL32),
            m.param_set_encode(s, 1, b"BLMP_MASS", 3.9, M.MAV_PARAM_TYPE_REAL32),
            m.param_request_read_encode(s, 1, b"FS_RECOVER_N", -1),
            m.param_request_list_encode(s, 1),
            m.command_long_encode(s, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
            m.command_long_encode(s, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0),
            m.command_long_encode(s, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 50000, 0, 0, 0, 0, 0),
            m.command_long_encode(s, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
            m.command_int_encode(s, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 242, 0, 0, 0, 0, 0, 0),
            m.timesync_encode(0, 123456789),
            m.ping_encode(1000, 3, 0, 0),
        ]

    def _pack(self, msg: Any, mav: M.MAVLink | None = None) -> bytes:
        return vl.pack(mav or self.mav, msg)

    def valid_frame(self) -> bytes:
        msgs = self.valid_messages()
        msg = msgs[self.rng.randrange(len(msgs))]
        if self.signed_mav is not None and self.rng.random() < 0.3:
            return self._pack(msg, self.signed_mav)
        return self._pack(msg)

    # -- hostile inputs

    def random(self) -> bytes:
        r = self.rng
        data = r.randbytes(r.randrange(0, 301))
        if data and r.random() < 0.5:
            data = bytes([r.choice((M.PROTOCOL_MARKER_V2, M.PROTOCOL_MARKER_V1))]) + data[1:]
        return data

    def bitflip(self) -> bytes:
        frame = bytearray(self.valid_frame())
        for _ in range(self.rng.randint(1, 8)):
            i = self.rng.randrange(len(frame) * 8)
            frame[i // 8] ^= 1 << (i % 8)
        return bytes(frame)

    def bad_crc(self) -> bytes:
        frame = bytearray(self.valid_frame())
        signed = frame[2] & M.MAVLINK_IFLAG_SIGNED
        at = len(frame) - (13 if signed else 0) - 2
        frame[at + self.rng.randrange(2)] ^= self.rng.randint(1, 255)
        return bytes(frame)

    def truncated(self) -> bytes:
        frame = self.valid_frame()
        if self.rng.random() < 0.2:
            return frame + self.rng.randbytes(self.rng.randint(1, 20))
        return frame[: self.rng.randrange(0, len(frame))]

    def payload_mutation(self) -> bytes:
        r = self.rng
        frame = self.valid_frame()
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        payload = bytearray(frame[10:10 + frame[1]])
        choice = r.random()
        if choice < 0.4 and payload:
            for _ in range(r.randint(1, 6)):
                payload[r.randrange(len(payload))] = r.randrange(256)
        elif choice < 0.7 and len(payload) >= 4:
            at = r.randrange(0, len(payload) - 3)
            payload[at:at + 4] = struct.pack("<f", r.choice(_HOSTILE_FLOATS))
        elif choice < 0.85:
            payload = payload[: r.randrange(0, len(payload) + 1)]  # shorter: zero-extended by the receiver
        else:
            payload += r.randbytes(r.randint(1, 40))  # longer than the message
        return reframe_v2(msg_id, bytes(payload), seq=r.randrange(256))

    def retyped(self) -> bytes:
        r = self.rng
        msg_id = r.choice(self._ids) if r.random() < 0.9 else r.randrange(1 << 24)
        return reframe_v2(msg_id, r.randbytes(r.randrange(0, 256)), seq=r.randrange(256),
                          src_system=r.randrange(256), src_component=r.randrange(256))

    def out_of_range(self) -> bytes:
        r, m, s = self.rng, self.mav, self.system_id
        which = r.randrange(7)
        hostile = r.choice(_HOSTILE_FLOATS)
        f = [r.uniform(-3, 3) for _ in range(3)]
        if which == 0:  # force setpoint with NaN / inf / huge components
            f[r.randrange(3)] = hostile
            f = [_f32(c) for c in f]
            msg = m.set_position_target_local_ned_encode(0, s, 1, vl.FORCE_SETPOINT_FRAME, vl.FORCE_SETPOINT_TYPE_MASK,
                                                         0, 0, 0, 0, 0, 0, f[0], f[1], f[2], 0, 0)
        elif which == 1:  # wrong frame or type mask
            frame = r.choice((M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_GLOBAL, 255,
                              vl.FORCE_SETPOINT_FRAME))
            mask = r.choice((0, 0xFFFF, vl.FORCE_SETPOINT_TYPE_MASK & ~M.POSITION_TARGET_TYPEMASK_FORCE_SET,
                             vl.FORCE_SETPOINT_TYPE_MASK, r.randrange(1 << 16)))
            if frame == vl.FORCE_SETPOINT_FRAME and mask == vl.FORCE_SETPOINT_TYPE_MASK:
                mask ^= 1
            msg = m.set_position_target_local_ned_encode(0, s, 1, frame, mask, 0, 0, 0, 0, 0, 0, *f, 0, 0)
        elif which == 2:  # parameter values: NaN, inf, huge, out of range, unknown names
            p = r.choice(PARAMS)
            name = p.name.encode() if r.random() < 0.8 else r.choice((b"NOPE", b"", b"FS_CMD_TMO\x00X",
                                                                      r.randbytes(16), b"\xff" * 16))
            value = r.choice((hostile, p.min_value - 1e-3, p.max_value * 2 + 1, -p.max_value - 1, 0.5))
            msg = m.param_set_encode(s, 1, name, _f32(value), r.randrange(256))
        elif which == 3:  # commands with NaN / inf parameters
            cmd = r.choice((M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
                            M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES))
            params = [_f32(r.choice((hostile, r.uniform(-1e6, 1e6), 0.0, 1.0, -1.0))) for _ in range(7)]
            msg = m.command_long_encode(s, 1, cmd, r.randrange(256), *params)
        elif which == 4:  # unknown or unsupported commands
            msg = m.command_long_encode(s, 1, r.randrange(1 << 16), 0, *[_f32(r.choice(_HOSTILE_FLOATS))
                                                                         for _ in range(7)])
        elif which == 5:  # COMMAND_INT with extreme integers
            msg = m.command_int_encode(s, 1, r.randrange(256), r.choice((M.MAV_CMD_REQUEST_MESSAGE,
                                                                         M.MAV_CMD_COMPONENT_ARM_DISARM,
                                                                         r.randrange(1 << 16))),
                                       0, 0, _f32(hostile), 0, 0, 0, r.randrange(-2**31, 2**31),
                                       r.randrange(-2**31, 2**31), _f32(hostile))
        else:  # a read of a parameter index far out of range
            msg = m.param_request_read_encode(s, 1, r.randbytes(16), r.randrange(-32768, 32768))
        return self._pack(msg)

    def concatenated(self) -> bytes:
        parts = [self.next_single()[1] if self.rng.random() < 0.5 else self.valid_frame()
                 for _ in range(self.rng.randint(2, 5))]
        return b"".join(parts)

    def mavlink1(self) -> bytes:
        msgs = self.valid_messages()
        frame = bytearray(vl.pack(self._mav1, msgs[self.rng.randrange(len(msgs))]))
        if self.rng.random() < 0.5:
            frame[self.rng.randrange(len(frame))] ^= 1 << self.rng.randrange(8)
        return bytes(frame)

    def next_single(self) -> tuple[str, bytes]:
        kind = self.rng.choice(KINDS[:-2])
        return kind, getattr(self, kind)()

    def next(self) -> tuple[str, bytes]:
        """One hostile datagram and its kind."""
        kind = self.rng.choice(KINDS)
        return kind, getattr(self, kind)()


# ----------------------------------------------------------------------------------------------
# running it against the sans-I/O vehicle


REJECTION_FAMILIES = ("bad_prefix", "bad_crc", "bad_signature", "unsigned", "bad_length", "truncated",
                      "unknown_message", "bad_data", "setpoint_", "param_unknown", "param_set_rejected",
                      "command_unsupported", "command_error", "handler_error", "commands_not_for_us",
                      "setpoint_wrong_target", "setpoint_disarmed", "unhandled")
"""Counter keys (or prefixes) of :attr:`Vehicle.counters` that record an input the vehicle refused."""


def rejection_counts(counters: Counter[str]) -> dict[str, int]:
    """The vehicle's rejection counters, per-command and per-type keys folded into their family."""
    out: Counter[str] = Counter()
    for k, v in counters.items():
        family = k.split(":", 1)[0]
        if family in REJECTION_FAMILIES or family.startswith("setpoint_"):
            out[family] += v
    return dict(sorted(out.items()))


def check_invariants(vehicle: Vehicle, now_ns: int) -> list[str]:
    """What is wrong with the vehicle's state (empty: nothing)."""
    problems = []
    fmax = vehicle._params["FS_FORCE_MAX"]
    force = vehicle.force_command_body_n(now_ns)
    if not all(math.isfinite(c) and abs(c) <= fmax for c in force):
        problems.append(f"commanded force {force} not finite or beyond FS_FORCE_MAX {fmax}")
    for p in PARAMS:
        v = vehicle._params[p.name]
        if not (math.isfinite(v) and p.min_value <= v <= p.max_value):
            problems.append(f"parameter {p.name} = {v} outside [{p.min_value}, {p.max_value}]")
    try:
        vehicle.airship.validate()
    except ValueError as exc:
        problems.append(f"airframe invalid: {exc}")
    return problems


def _imu(now_ns: int) -> ImuSample:
    return ImuSample(now_ns, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81))


def feed_plant(vehicle: Vehicle, now_ns: int) -> None:
    """Give the vehicle a resting plant and a fresh IMU sample (so arming and telemetry work)."""
    vehicle.update_plant(now_ns, [0.0] * 12, [0.0] * 3, [0.0] * 3, True, [_imu(now_ns)])


def vehicle_answers(vehicle: Vehicle, now_ns: int, key: bytes | None = None) -> dict[str, bool]:
    """Does the vehicle still answer a valid command, a parameter read and send its heartbeat?"""
    mav = M.MAVLink(None, GCS_SYSTEM, vl.GCS_COMPONENT_ID)
    if key is not None:
        vl.setup_signing(mav, key, 3, vl.signing_timestamp(time.time_ns()) + 10**9)
    decoder = vl.DatagramDecoder(M.MAVLink(None, 1, 1))
    sid = vehicle.system_id
    # restore the heartbeat stream's default rate first (the fuzz may have turned it off: a valid command)
    out = vehicle.receive(vl.pack(mav, mav.command_long_encode(sid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                M.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)), now_ns)
    out += vehicle.receive(vl.pack(mav, mav.command_long_encode(sid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                                 M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0,
                                                                 0)), now_ns)
    out += vehicle.receive(vl.pack(mav, mav.param_request_read_encode(sid, 1, b"FS_CMD_TMO", -1)), now_ns)
    out += vehicle.poll(now_ns + 1_100_000_000)
    msgs = [m for d in out for m in decoder.decode(d).messages]
    types = {m.get_type() for m in msgs}
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_REQUEST_MESSAGE]
    return {"command_ack": bool(acks) and acks[0].result == M.MAV_RESULT_ACCEPTED,
            "autopilot_version": "AUTOPILOT_VERSION" in types,
            "param_value": "PARAM_VALUE" in types, "heartbeat": "HEARTBEAT" in types}


@dataclass
class FuzzReport:
    """Outcome of a fuzz run."""

    inputs: int
    seed: int
    by_input_kind: dict[str, int]
    rejections: dict[str, int]
    """Vehicle rejection counters (folded, see :func:`rejection_counts`) after the run."""
    messages_decoded: int
    """Messages that passed the framing (CRC, signature) and reached a handler."""
    exceptions: int
    """Exceptions that escaped ``Vehicle.receive`` (a bug if not 0)."""
    first_exception: str | None
    invariant_violations: list[str]
    max_input_s: float
    """Longest single ``receive`` call, s (a hang would show here)."""
    mean_input_s: float
    wall_s: float
    answers_after: dict[str, bool]
    counters: dict[str, int] = field(default_factory=dict)
    """Every vehicle counter, unfolded."""

    @property
    def ok(self) -> bool:
        return self.exceptions == 0 and not self.invariant_violations and all(self.answers_after.values())

    @property
    def rejected_total(self) -> int:
        return sum(self.rejections.values())


def fuzz_vehicle(n_inputs: int, seed: int = 0, settings: VehicleSettings | None = None,
                 inputs: Callable[[DatagramFuzzer], tuple[str, bytes]] | None = None,
                 check_every: int = 100, sign_some: bool = True,
                 clock: Callable[[], float] = time.perf_counter) -> FuzzReport:
    """Feed ``n_inputs`` hostile datagrams to a fresh, armed-capable vehicle; see the module docstring.

    With a signing key in ``settings`` and ``sign_some``, 30 % of the fuzzer's valid frames are signed
    with that key before being mutated (so bit flips make ``bad_signature``); without ``sign_some`` the
    fuzzer knows no key and nothing it sends may reach a handler. ``clock`` only measures how long each
    input took (the vehicle itself sees simulated time).
    """
    settings = settings or VehicleSettings()
    vehicle = Vehicle(settings)
    fuzzer = DatagramFuzzer(seed, settings.system_id, settings.signing_key if sign_some else None)
    gen = inputs or DatagramFuzzer.next
    logging.getLogger("plant_emulator.vehicle").setLevel(logging.ERROR)  # a log line per new kind is noise here
    now_ns = 0
    feed_plant(vehicle, now_ns)
    kinds: Counter[str] = Counter()
    exceptions = 0
    first_exc: str | None = None
    violations: list[str] = []
    max_dt = total = 0.0
    t_start = clock()
    for i in range(n_inputs):
        kind, datagram = gen(fuzzer)
        kinds[kind] += 1
        now_ns += 1_000_000  # 1 ms of simulated time per input
        t0 = clock()
        try:
            vehicle.receive(datagram, now_ns)
        except Exception:
            exceptions += 1
            if first_exc is None:
                first_exc = f"input {i} ({kind}, {datagram.hex()}):\n{traceback.format_exc()}"
        dt = clock() - t0
        total += dt
        max_dt = max(max_dt, dt)
        if (i + 1) % check_every == 0:
            feed_plant(vehicle, now_ns)
            vehicle.poll(now_ns)
            for problem in check_invariants(vehicle, now_ns):
                if len(violations) < 20:
                    violations.append(f"after input {i}: {problem}")
    wall = clock() - t_start
    counters = Counter(vehicle.counters)  # before the checks below add their own three messages
    answers = vehicle_answers(vehicle, now_ns + 1_000_000, settings.signing_key)
    return FuzzReport(
        inputs=n_inputs, seed=seed, by_input_kind=dict(sorted(kinds.items())),
        rejections=rejection_counts(counters), messages_decoded=counters["rx_messages"],
        exceptions=exceptions, first_exception=first_exc, invariant_violations=violations, max_input_s=max_dt,
        mean_input_s=total / max(1, n_inputs), wall_s=wall, answers_after=answers,
        counters=dict(sorted(counters.items())))


def datagram_rejections(n_inputs: int, seed: int, system_id: int = 1) -> int:
    """How many framing-level rejections (SYS_STATUS ``errors_comm``) the first ``n_inputs`` datagrams of
    ``DatagramFuzzer(seed)`` cause in an unsigned vehicle: what a real emulator must count for them."""
    from plant_emulator.vehicle import _DATAGRAM_ERRORS

    logging.getLogger("plant_emulator.vehicle").setLevel(logging.ERROR)
    vehicle = Vehicle(VehicleSettings(system_id=system_id))
    fuzzer = DatagramFuzzer(seed, system_id)
    for i in range(n_inputs):
        vehicle.receive(fuzzer.next()[1], (i + 1) * 1_000_000)
    return sum(n for k, n in vehicle.counters.items() if k in _DATAGRAM_ERRORS)
