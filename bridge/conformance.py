"""``blimp conformance LINK``: check a vehicle against the vehicle contract (docs/vehicle-contract.md).

It connects to any vehicle (real firmware, the emulator, a third party's) on any link of
:mod:`blimp.links`, as a ground station (system 255, component 190, its own HEARTBEAT at 1 Hz), and runs
the contract's clauses in order, one pass/fail line each with the measured value and the contract's
figure, then writes a JSON report (``--json FILE``). Exit code 0 when no clause failed, 1 otherwise, 2 for
a bad command line, 3 when no vehicle was heard at all.

**It arms the vehicle and commands small forces** (at most 0.3 N per axis, the vertical one pressing the
hull down): take the propellers off, or tether the hull, before running it against a real blimp.

The clauses and their figures are :data:`CONTRACT` (the emulator's defaults satisfy it, a test holds them
together). Rates are measured on the vehicle's own time stamps where the message has one (HIGHRES_IMU,
ATTITUDE), on the receiver's clock otherwise (HEARTBEAT, SYS_STATUS), so a busy ground machine does not
fail a good vehicle. The whole run takes about 12 s against the emulator.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp.links import Link, open_link, parse_link_url


@dataclass(frozen=True)
class ContractFigures:
    """The numbers of the vehicle contract that the kit checks (docs/vehicle-contract.md)."""

    heartbeat_hz: float = 1.0
    heartbeat_tolerance: float = 0.25
    """Measured heartbeat rate within ±25 % of 1 Hz (receiver's clock, idle vehicle)."""
    sys_status_min_hz: float = 0.5
    requested_streams_hz: tuple[tuple[str, float], ...] = (("HIGHRES_IMU", 100.0), ("ATTITUDE", 50.0),
                                                           ("POSITION_TARGET_LOCAL_NED", 10.0))
    """What the bridge asks for with MAV_CMD_SET_MESSAGE_INTERVAL (and the setpoint echo)."""
    stream_min_fraction: float = 0.8
    """A requested stream must arrive at >= 80 % of the requested rate (vehicle's stamps)."""
    required_params: tuple[tuple[str, float, float], ...] = (("FS_CMD_TMO", 0.05, 10.0), ("FS_RECOVER_N", 1.0, 100.0),
                                                             ("FS_FORCE_MAX", 1.0, 1000.0))
    """Parameters the vehicle must have, with the range of values the contract allows."""
    ack_timeout_s: float = 1.0
    """A COMMAND_LONG is answered by its COMMAND_ACK within this."""
    state_report_s: float = 1.0
    """Arming / disarming shows in a HEARTBEAT within this."""
    failsafe_slack_s: float = 0.3
    """The failsafe shows in a HEARTBEAT at most FS_CMD_TMO + this after the last setpoint (the vehicle
    sends a HEARTBEAT when it enters or leaves failsafe), and not before FS_CMD_TMO - 0.05 s."""
    setpoint_hz: float = 10.0
    test_force_n: tuple[float, float, float] = (0.2, -0.2, 0.3)
    """The kit's force setpoint, body FRD, N: small, and pressing the hull down."""


CONTRACT = ContractFigures()
UNSUPPORTED_COMMAND = M.MAV_CMD_USER_5
"""A command id no vehicle of this contract implements: it must be answered UNSUPPORTED."""


@dataclass
class ClauseResult:
    """One clause's outcome: ``status`` is ``pass``, ``fail`` or ``skip`` (cannot be checked on this run)."""

    clause: str
    status: str
    measured: Any
    expected: str
    detail: str = ""

    def line(self) -> str:
        return f"{self.status.upper():4}  {self.clause:28} measured {self.measured!s:34} contract {self.expected}" + (
            f"  ({self.detail})" if self.detail else "")


@dataclass
class Report:
    link: str
    signing: bool
    vehicle_system: int | None = None
    clauses: list[ClauseResult] = field(default_factory=list)
    link_counters: str = ""
    duration_s: float = 0.0

    @property
    def failed(self) -> list[str]:
        return [c.clause for c in self.clauses if c.status == "fail"]

    def as_json(self) -> dict[str, Any]:
        return {"link": self.link, "signing": self.signing, "vehicle_system": self.vehicle_system,
                "passed": not self.failed, "failed": self.failed, "duration_s": round(self.duration_s, 2),
                "link_counters": self.link_counters, "contract": asdict(CONTRACT),
                "clauses": [asdict(c) for c in self.clauses]}


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


class VehicleSession:
    """A ground station on a link: decodes everything (signature checked with a key), keeps what came with
    its arrival time, sends its HEARTBEAT at 1 Hz, signs what it sends with a key."""

    def __init__(self, link: Link, key: bytes | None, clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self.clock = clock
        self.mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        self.unsigned_mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        self.decoder = vl.DatagramDecoder(M.MAVLink(None, 255, vl.GCS_COMPONENT_ID))
        if key is not None:
            t0 = vl.signing_timestamp(time.time_ns())
            vl.setup_signing(self.mav, key, 3, t0)
            vl.setup_signing(self.decoder.mav, key, 3, t0)
        self.received: list[tuple[float, Any]] = []
        self.rejected: Counter[str] = Counter()
        self.system: int | None = None
        self._next_hb = 0.0

    def pump(self, duration_s: float) -> None:
        end = self.clock() + duration_s
        while True:
            now = self.clock()
            if now >= self._next_hb:
                self.send(self.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
                self._next_hb = now + 1.0
            self.link.wait_readable(max(0.0, min(end, self._next_hb) - now) if duration_s > 0 else 0.0)
            for frame, t in self.link.receive_all_stamped():
                result = self.decoder.decode(frame)
                for kind, _ in result.errors:
                    self.rejected[kind] += 1
                for m in result.messages:
                    if (self.system is None and m.get_type() == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS
                            and m.get_srcComponent() == vl.VEHICLE_COMPONENT_ID):
                        self.system = m.get_srcSystem()
                    if m.get_srcSystem() == self.system:
                        self.received.append((t, m))
            if self.clock() >= end:
                return

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, since: float) -> tuple[float, Any] | None:
        end = self.clock() + timeout_s
        checked = 0
        while True:
            items = self.received
            for t, m in items[checked:]:
                if t >= since and pred(m):
                    return t, m
            checked = len(items)
            if self.clock() >= end:
                return None
            self.pump(min(0.02, max(0.0, end - self.clock())))

    def of(self, kind: str, since: float = 0.0, until: float = math.inf) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.received if since <= t <= until and m.get_type() == kind]

    def send(self, msg: Any, signed: bool = True) -> None:
        mav = self.mav if signed else self.unsigned_mav
        self.link.send([vl.pack(mav, msg)])

    def command(self, command: int, *params: float, signed: bool = True,
                timeout_s: float = CONTRACT.ack_timeout_s) -> tuple[int | None, float]:
        """COMMAND_LONG (sent up to twice on a lossy link); (MAV_RESULT or None, seconds to the ACK)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        t0 = self.clock()
        for attempt in range(2):
            mav = self.mav if signed else self.unsigned_mav
            sent = self.clock()
            self.send(mav.command_long_encode(self.system or 1, vl.VEHICLE_COMPONENT_ID, command, attempt, *p),
                      signed=signed)
            got = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout_s / 2, sent)
            if got is not None:
                return int(got[1].result), got[0] - t0
        return None, self.clock() - t0

    def setpoint(self, force: tuple[float, float, float], frame: int = vl.FORCE_SETPOINT_FRAME) -> None:
        msg = vl.encode_force_setpoint(self.mav, round(self.clock() * 1000), self.system or 1,
                                       vl.VEHICLE_COMPONENT_ID, force)
        msg.coordinate_frame = frame
        self.send(msg)

    def heartbeat(self, since: float, pred: Callable[[Any], bool], timeout_s: float) -> tuple[float, Any] | None:
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and pred(m), timeout_s, since)


def _armed(m: Any) -> bool:
    return bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _rate(samples: list[tuple[float, Any]], stamp: Callable[[Any], float] | None = None) -> float:
    if len(samples) < 2:
        return 0.0
    times = [stamp(m) for _, m in samples] if stamp is not None else [t for t, _ in samples]
    span = times[-1] - times[0]
    return (len(times) - 1) / span if span > 0 else math.inf


def _result_name(result: int | None) -> str:
    if result is None:
        return "no ACK"
    return str(M.enums["MAV_RESULT"][result].name.removeprefix("MAV_RESULT_")) if result in M.enums["MAV_RESULT"] \
        else str(result)


class Conformance:
    """The clauses, run in order on one session (:meth:`run`)."""

    def __init__(self, session: VehicleSession, signing: bool, contract: ContractFigures = CONTRACT) -> None:
        self.s = session
        self.c = contract
        self.signing = signing
        self.results: list[ClauseResult] = []
        self.params: dict[str, float] = {}
        self.failsafe_seen = False
        self._t0 = session.clock()

    def add(self, clause: str, ok: bool | None, measured: Any, expected: str, detail: str = "") -> None:
        status = "skip" if ok is None else ("pass" if ok else "fail")
        self.results.append(ClauseResult(clause, status, measured, expected, detail))

    def run(self, print_fn: Callable[[str], None] = print) -> list[ClauseResult]:
        steps = (self.identity, self.streams, self.unsupported_command, self.param_list, self.param_set,
                 self.idle_rates, self.arming, self.setpoint, self.failsafe, self.disarm, self.signing_clause)
        for step in steps:
            n = len(self.results)
            step()
            for r in self.results[n:]:
                print_fn(r.line())
        return self.results

    # -- clauses

    def identity(self) -> None:
        s = self.s
        self._t0 = s.clock()
        s.wait(lambda m: m.get_type() == "SYS_STATUS", 2.5, self._t0)
        hbs = s.of("HEARTBEAT")
        last = hbs[-1][1] if hbs else None
        want = (M.MAV_TYPE_AIRSHIP, M.MAV_AUTOPILOT_GENERIC, vl.CUSTOM_MODE_FORCE, 3)
        got = None if last is None else (int(last.type), int(last.autopilot), int(last.custom_mode),
                                         int(last.mavlink_version))
        ok = got == want and last is not None and bool(last.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) \
            and not _armed(last)
        self.add("heartbeat.identity", ok, "none" if got is None else f"type/autopilot/mode/ver {got}",
                 f"{want}, CUSTOM_MODE_ENABLED, disarmed at start")

    def idle_rates(self) -> None:
        """Heartbeat and SYS_STATUS rates over everything since the start (the vehicle idle and disarmed
        all along: the stream requests and the parameter protocol change no state), at least 4 s."""
        c, s = self.c, self.s
        t0 = self._t0
        s.pump(max(0.0, t0 + 4.2 - s.clock()))
        t1 = s.clock()
        hbs = s.of("HEARTBEAT", t0, t1)
        hz = _rate(hbs)
        lo, hi = c.heartbeat_hz * (1 - c.heartbeat_tolerance), c.heartbeat_hz * (1 + c.heartbeat_tolerance)
        self.add("heartbeat.rate", len(hbs) >= 2 and lo <= hz <= hi, f"{hz:.2f} Hz ({len(hbs)} in {t1 - t0:.1f} s)",
                 f"{c.heartbeat_hz:g} Hz ±{c.heartbeat_tolerance:.0%}")
        sts = s.of("SYS_STATUS", t0, t1)
        st_hz = _rate(sts)
        present = bool(sts) and bool(sts[-1][1].onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK)
        self.add("telemetry.sys_status", len(sts) >= 2 and st_hz >= c.sys_status_min_hz and present,
                 f"{st_hz:.2f} Hz, PREARM_CHECK reported {present}", f">= {c.sys_status_min_hz:g} Hz with PREARM_CHECK")

    def streams(self) -> None:
        c, s = self.c, self.s
        acks = {}
        for name, hz in c.requested_streams_hz:
            result, _ = s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, float(getattr(M, f"MAVLINK_MSG_ID_{name}")), 1e6 / hz)
            acks[name] = _result_name(result)
        t0 = s.clock() + 0.2
        s.pump(1.7)
        t1 = s.clock()
        stamps: dict[str, Callable[[Any], float] | None] = {
            "HIGHRES_IMU": lambda m: m.time_usec * 1e-6, "ATTITUDE": lambda m: m.time_boot_ms * 1e-3,
            "POSITION_TARGET_LOCAL_NED": lambda m: m.time_boot_ms * 1e-3}
        for name, hz in c.requested_streams_hz:
            got = s.of(name, t0, t1)
            measured = _rate(got, stamps.get(name))
            ok = acks[name] == "ACCEPTED" and measured >= c.stream_min_fraction * hz and math.isfinite(measured)
            self.add(f"telemetry.{name.lower()}", ok, f"{measured:.1f} Hz, ACK {acks[name]}",
                     f"ACCEPTED, >= {c.stream_min_fraction * hz:g} Hz of {hz:g} Hz requested")

    def unsupported_command(self) -> None:
        result, dt = self.s.command(UNSUPPORTED_COMMAND, 1.0)
        self.add("command.unsupported", result == M.MAV_RESULT_UNSUPPORTED,
                 f"{_result_name(result)} in {dt * 1e3:.0f} ms", f"UNSUPPORTED within {self.c.ack_timeout_s:g} s")

    def param_list(self) -> None:
        s = self.s
        t0 = s.clock()
        s.send(s.mav.param_request_list_encode(s.system or 1, vl.VEHICLE_COMPONENT_ID))

        def complete(_: Any) -> bool:
            got = s.of("PARAM_VALUE", t0)
            return bool(got) and len({int(m.param_index) for _, m in got}) >= int(got[0][1].param_count)

        s.wait(complete, 1.5, t0)
        s.pump(0.1)
        values = {int(m.param_index): m for _, m in s.of("PARAM_VALUE", t0)}
        count = max((int(m.param_count) for m in values.values()), default=0)
        missing = [i for i in range(count) if i not in values]
        for i in missing:  # the protocol's answer to a lossy link: ask for the missing indices
            t = s.clock()
            s.send(s.mav.param_request_read_encode(s.system or 1, vl.VEHICLE_COMPONENT_ID, b"", i))
            def is_index(m: Any, i: int = i) -> bool:
                return bool(m.get_type() == "PARAM_VALUE" and m.param_index == i)

            got = s.wait(is_index, 0.5, t)
            if got is not None:
                values[i] = got[1]
        names = {_name(m.param_id): m for m in values.values()}
        self.params = {n: float(m.param_value) for n, m in names.items()}
        problems = []
        if count == 0:
            problems.append("no PARAM_VALUE")
        if len(values) != count:
            problems.append(f"{count - len(values)} of {count} indices missing")
        if any(int(m.param_type) != M.MAV_PARAM_TYPE_REAL32 for m in values.values()):
            problems.append("a parameter not REAL32")
        for name, lo, hi in self.c.required_params:
            v = self.params.get(name)
            if v is None:
                problems.append(f"{name} missing")
            elif not lo <= v <= hi:
                problems.append(f"{name}={v:g} outside [{lo:g}, {hi:g}]")
        self.add("params.list", not problems, f"{len(values)}/{count} params, " + ", ".join(
            f"{n}={self.params[n]:g}" for n, _, _ in self.c.required_params if n in self.params),
            "PARAM_VALUE for every index, REAL32, " + ", ".join(n for n, _, _ in self.c.required_params),
            "; ".join(problems))

    def param_set(self) -> None:
        s = self.s
        current = self.params.get("FS_CMD_TMO")
        if current is None:
            self.add("params.set", None, "-", "PARAM_SET echoed; out-of-range refused", "no FS_CMD_TMO")
            return

        def set_and_echo(value: float) -> float | None:
            t = s.clock()
            s.send(s.mav.param_set_encode(s.system or 1, vl.VEHICLE_COMPONENT_ID, b"FS_CMD_TMO", value,
                                          M.MAV_PARAM_TYPE_REAL32))
            got = s.wait(lambda m: m.get_type() == "PARAM_VALUE" and _name(m.param_id) == "FS_CMD_TMO", 1.0, t)
            return None if got is None else float(got[1].param_value)

        same = set_and_echo(current)
        refused = set_and_echo(1000.0)  # far outside any allowed range: must be refused, echo the old value
        ok = same is not None and same == _f32(current) and refused is not None and refused == _f32(current)
        if refused is not None and refused != _f32(current):
            set_and_echo(current)  # put it back
        self.add("params.set", ok, f"echo {same}, out-of-range 1000 -> echo {refused}",
                 f"echo {_f32(current):g}; 1000 refused (echo {_f32(current):g})")

    def arming(self) -> None:
        s = self.s
        sts = s.of("SYS_STATUS")
        prearm_ok = bool(sts) and bool(sts[-1][1].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        t = s.clock()
        result, _ = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        shown = s.heartbeat(t, _armed, self.c.state_report_s) if result == M.MAV_RESULT_ACCEPTED else None
        if prearm_ok:
            ok = result == M.MAV_RESULT_ACCEPTED and shown is not None
            expected = "pre-arm healthy: ACCEPTED, HEARTBEAT armed within 1 s"
        else:
            ok = result in (M.MAV_RESULT_DENIED, M.MAV_RESULT_TEMPORARILY_REJECTED) and not any(
                _armed(m) for _, m in s.of("HEARTBEAT", t))
            expected = "pre-arm unhealthy: DENIED (or TEMPORARILY_REJECTED), stays disarmed"
        self.add("arming.follows_prearm", ok, f"PREARM_CHECK healthy {prearm_ok}: {_result_name(result)}, "
                 f"armed shown {'yes' if shown else 'no'}", expected)

    def _echo(self, since: float) -> tuple[float, Any] | None:
        return self.s.wait(lambda m: m.get_type() == "POSITION_TARGET_LOCAL_NED", 0.5, since)

    def _stream_setpoints(self, force: tuple[float, float, float], duration_s: float) -> float:
        s = self.s
        period = 1.0 / self.c.setpoint_hz
        end = s.clock() + duration_s
        last = s.clock()
        while s.clock() < end:
            s.setpoint(force)
            last = s.clock()
            s.pump(period)
        return last

    def setpoint(self) -> None:
        s, f = self.s, self.c.test_force_n
        if not any(_armed(m) for _, m in s.of("HEARTBEAT")[-1:]):
            self.add("setpoint.applied", None, "-", "echoed in POSITION_TARGET_LOCAL_NED", "vehicle not armed")
            return
        self._stream_setpoints(f, 0.8)
        t = s.clock()
        echo = self._echo(t)
        # a setpoint in the wrong frame amid the stream must be refused: the echo keeps the good force
        s.setpoint((0.1, 0.1, 0.1), frame=M.MAV_FRAME_LOCAL_NED)
        t_bad = s.clock()
        self._stream_setpoints(f, 0.4)
        echoes = [m for _, m in s.of("POSITION_TARGET_LOCAL_NED", t_bad)]
        want = tuple(_f32(x) for x in f)
        got = None if echo is None else (float(echo[1].afx), float(echo[1].afy), float(echo[1].afz))
        good_form = echo is not None and echo[1].coordinate_frame == vl.FORCE_SETPOINT_FRAME and \
            echo[1].type_mask == vl.FORCE_SETPOINT_TYPE_MASK
        kept = bool(echoes) and all((float(m.afx), float(m.afy), float(m.afz)) == want for m in echoes)
        self.add("setpoint.applied", got == want and good_form and kept,
                 f"echo {_vec(got)}, wrong-frame setpoint {'ignored' if kept else 'applied or no echo'}",
                 f"echo {_vec(want)} N in BODY_FRD, mask {vl.FORCE_SETPOINT_TYPE_MASK}; other frames refused")

    def failsafe(self) -> None:
        s, c = self.s, self.c
        tmo = self.params.get("FS_CMD_TMO")
        recover_n = round(self.params.get("FS_RECOVER_N", 5.0))
        if tmo is None or not any(_armed(m) for _, m in s.of("HEARTBEAT")[-1:]):
            self.add("failsafe.command_loss", None, "-", "CRITICAL within FS_CMD_TMO + slack",
                     "not armed or no FS_CMD_TMO")
            self.add("failsafe.recovery", None, "-", "ACTIVE after FS_RECOVER_N setpoints", "not checked")
            return
        last = self._stream_setpoints(c.test_force_n, 0.3)
        fs = s.heartbeat(last, lambda m: m.system_status == M.MAV_STATE_CRITICAL, tmo + c.failsafe_slack_s + 0.5)
        delay = None if fs is None else fs[0] - last
        zero = None
        if fs is not None:
            echo = self._echo(fs[0])
            zero = echo is not None and (echo[1].afx, echo[1].afy, echo[1].afz) == (0.0, 0.0, 0.0)
        ok = delay is not None and tmo - 0.05 <= delay <= tmo + c.failsafe_slack_s and bool(zero)
        self.add("failsafe.command_loss", ok, "no failsafe" if delay is None else
                 f"CRITICAL {delay * 1e3:.0f} ms after the last setpoint, force echo zero {zero}",
                 f"CRITICAL in [{(tmo - 0.05) * 1e3:.0f}, {(tmo + c.failsafe_slack_s) * 1e3:.0f}] ms, zero force")
        if fs is None:
            self.add("failsafe.recovery", None, "-", f"ACTIVE after {recover_n} setpoints",
                     "no failsafe to recover from")
            return
        self.failsafe_seen = True
        t = s.clock()
        period = 1.0 / c.setpoint_hz
        sent = 0
        back = None
        while s.clock() < t + (recover_n + 5) * period + 0.5:
            s.setpoint(c.test_force_n)
            sent += 1
            s.pump(period)
            back = next(((tt, m) for tt, m in s.of("HEARTBEAT", t) if m.system_status == M.MAV_STATE_ACTIVE), None)
            if back is not None:
                break
        self.add("failsafe.recovery", back is not None and recover_n <= sent <= recover_n + 2,
                 "still in failsafe" if back is None else f"ACTIVE after {sent} setpoints",
                 f"ACTIVE after FS_RECOVER_N = {recover_n} setpoints (+2 for the HEARTBEAT)")

    def disarm(self) -> None:
        s = self.s
        t = s.clock()
        result, _ = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        forced = False
        if result == M.MAV_RESULT_DENIED:  # in the air: the contract's forced disarm
            forced = True
            result, _ = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        shown = s.heartbeat(t, lambda m: not _armed(m), self.c.state_report_s)
        self.add("arming.disarm", result == M.MAV_RESULT_ACCEPTED and shown is not None,
                 f"{_result_name(result)}{' (forced)' if forced else ''}, disarmed shown {'yes' if shown else 'no'}",
                 "ACCEPTED (on the ground; 21196 forces it in the air), HEARTBEAT disarmed within 1 s")

    def signing_clause(self) -> None:
        s = self.s
        if not self.signing:
            self.add("signing.enforced", None, "-", "unsigned rejected, everything signed", "no --signing-key given")
            return
        unsigned_in = s.rejected["unsigned"]
        result, _ = s.command(UNSUPPORTED_COMMAND, 2.0, signed=False)
        signed_result, _ = s.command(UNSUPPORTED_COMMAND, 3.0)
        ok = result is None and signed_result is not None and unsigned_in == 0 and bool(s.received)
        self.add("signing.enforced", ok, f"unsigned command: {_result_name(result)}; signed: "
                 f"{_result_name(signed_result)}; unsigned frames from the vehicle {unsigned_in}",
                 "unsigned command ignored (no ACK), signed answered, every vehicle frame signed")


def _vec(v: tuple[float, ...] | None) -> str:
    return "none" if v is None else "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def _name(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def run_conformance(link_url: str, key: bytes | None = None, wait_s: float = 10.0,
                    print_fn: Callable[[str], None] = print) -> Report:
    """Connect, wait up to ``wait_s`` for the vehicle's heartbeat, run every clause; the report."""
    start = time.monotonic()
    link = open_link(link_url, udp_reply="last")
    report = Report(str(parse_link_url(link_url)), key is not None)
    try:
        session = VehicleSession(link, key)
        deadline = time.monotonic() + wait_s
        while session.system is None and time.monotonic() < deadline:
            session.pump(0.1)
        report.vehicle_system = session.system
        if session.system is None:
            return report
        print_fn(f"vehicle: system {session.system} on {link_url}; running the contract's clauses")
        report.clauses = Conformance(session, key is not None).run(print_fn)
        report.link_counters = link.status()
    finally:
        link.close()
        report.duration_s = time.monotonic() - start
    return report


DESCRIPTION = """\
Check a vehicle (real firmware, 'blimp emulator', a third party's) against the vehicle contract
(docs/vehicle-contract.md): heartbeat identity and rate, telemetry streams on request, command ACKs,
the parameter protocol, arming, the force setpoint and its echo, the command-loss failsafe and its
recovery, disarming, signing. One pass/fail line per clause with the measured value and the contract's
figure; exit code 1 if any clause failed.

It ARMS the vehicle and commands forces of up to 0.3 N: take the propellers off or tether the hull."""

EPILOG = """\
examples:
  blimp emulator --mavlink udpout:127.0.0.1:14550 --no-zenoh &
  blimp conformance udpin:127.0.0.1:14550 --json report.json
  blimp conformance serial:/dev/ttyUSB0:57600 --signing-key blimp.key"""


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("conformance", help="check a vehicle against the vehicle contract, clause by clause",
                              description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("link", metavar="LINK", help="the vehicle's link: udpin:/udpout:/tcp:/tcpin:HOST:PORT or "
                   "serial:DEVICE:BAUD")
    p.add_argument("--json", metavar="FILE", help="write the JSON report here")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file: sign, and check that the "
                   "vehicle signs and refuses unsigned commands")
    p.add_argument("--wait", type=float, default=10.0, metavar="S", help="wait S seconds for the vehicle (default 10)")


def run(args: argparse.Namespace) -> int:
    import logging

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("pymavlink").setLevel(logging.WARNING)  # its signing code logs every new stream at INFO
    try:
        parse_link_url(args.link)
        key = None if args.signing_key is None else vl.load_signing_key(args.signing_key)
    except (OSError, ValueError) as exc:
        print(f"blimp conformance: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    try:
        report = run_conformance(args.link, key, args.wait)
    except OSError as exc:
        print(f"blimp conformance: cannot open {args.link}: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(report.as_json(), indent=2) + "\n")
    if report.vehicle_system is None:
        print(f"blimp conformance: no vehicle heartbeat on {args.link} within {args.wait:g} s",  # noqa: T201
              file=sys.stderr)
        return 3
    n_pass = sum(c.status == "pass" for c in report.clauses)
    n_skip = sum(c.status == "skip" for c in report.clauses)
    print(f"{'PASS' if not report.failed else 'FAIL'}: {n_pass} passed, {len(report.failed)} failed, {n_skip} "  # noqa: T201
          f"skipped in {report.duration_s:.1f} s" + (f" (failed: {', '.join(report.failed)})" if report.failed else ""))
    return 1 if report.failed else 0
