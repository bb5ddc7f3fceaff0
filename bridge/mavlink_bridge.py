"""The MAVLink ⇄ zenoh bridge core, sans-I/O: datagrams and wire messages in, datagrams and wire messages out.

No sockets, no zenoh, no clock: every method takes ``now_ns``, the bridge's own monotonic time (the
I/O loop, :mod:`bridge.process`, passes ``time.monotonic_ns()`` minus its start). What the core does:

* **Ground station heartbeat**: HEARTBEAT as ``MAV_TYPE_GCS`` / ``MAV_AUTOPILOT_INVALID`` (system 255,
  component 240, MAV_COMP_ID_UDP_BRIDGE, by default) once per ``heartbeat_period_s``, link up or not (so a
  vehicle that listens, the ``udpout`` layout, finds the bridge again after a restart).
* **Link state machine**: the vehicle is the system heard with a HEARTBEAT from ``target_component``
  (1, the autopilot) that is not a GCS (``target_system`` 0: the first one heard; a fixed id otherwise).
  ``link_ok`` is true while its heartbeats arrive within ``link_timeout_s``; the first heartbeat after
  a loss brings the link back (counted in ``link_recoveries``), and the stream requests are sent again.
* **Telemetry** → wire messages, stamped with the *vehicle's* time fields (the emulator sends simulated
  time since its start, so VICON markers and the IMU share one time base):
  HIGHRES_IMU → :class:`~blimp.wire.ImuSample` (``time_usec``) and, when its ``fields_updated`` bits 6-8
  say so, :class:`~blimp.wire.MagnetometerSample` (same stamp), GPS_RAW_INT → :class:`~blimp.wire.GpsFix`
  (``valid_at_ns`` = ``time_usec``, the measurement instant; ``stamp_ns`` = the vehicle's clock when the
  fix arrived, see :meth:`MavlinkBridge.vehicle_clock_ns`), DISTANCE_SENSOR (downward) →
  :class:`~blimp.wire.AltimeterSample` (``time_boot_ms``), ATTITUDE → :class:`~blimp.wire.VehicleAttitude`
  (``time_boot_ms``), HOME_POSITION → :class:`~blimp.wire.HomePosition` (asked for with
  MAV_CMD_REQUEST_MESSAGE whenever the link comes up, and again every ``home_request_s`` until one came; every
  one the vehicle sends later, e.g. a new home at arming, is published too),
  HEARTBEAT / SYS_STATUS / BATTERY_STATUS / STATUSTEXT → :class:`~blimp.wire.VehicleStatus`
  every ``status_period_s`` and at once when link, armed, failsafe or the status text change.
  Frames are the vehicle's: body FRD, world NED, SI after the unit conversions of each message.
* **Commands**: :class:`~blimp.wire.ForceCommand` → the force setpoint of :mod:`blimp.vehicle_link`
  (``time_boot_ms``: the vehicle's clock, or the command's own stamp when that is on the vehicle's clock,
  :data:`COMMAND_ON_VEHICLE_CLOCK_NS`), only while the link is up; samples marked as replay, ``ok=False``,
  NaN or out-of-range forces are refused with a counted, logged reason. :class:`~blimp.wire.VehicleCommand`
  arm / disarm → COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` (disarm is forced, param2 21196, so it
  stops the motors in the air too), resent every ``command_retry_s`` until a COMMAND_ACK or ``command_attempts`` tries.
* **Signing**: with a key, everything sent is signed and unsigned or wrongly signed frames are rejected
  (counted as ``unsigned`` / ``bad_signature``). Malformed datagrams are counted, never raised.
* **Ground stations beside it** (``forward_peers``, :mod:`bridge.forwarding`): every frame accepted from the
  vehicle is also given out for the forward endpoints (:attr:`Output.forward`, byte for byte), except those
  addressed to the bridge; a peer's datagrams (:meth:`MavlinkBridge.receive_peer`) reach the vehicle only
  signed as the link requires and only if they change nothing that flies; refusals are answered to that
  peer (:attr:`Output.to_peers`) and counted in :attr:`MavlinkBridge.refusals` as ``peer:REASON``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from blimp import vehicle_link as vl
from blimp import wire
from blimp.zenoh_session import is_replay
from bridge import forwarding

log = logging.getLogger(__name__)

M = mavlink2
FORCE_DISARM_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that disarms even in the air."""
UINT16_MAX = 65535
HIGHRES_IMU_MAG_BITS = 0b111000000
"""HIGHRES_IMU ``fields_updated`` bits of xmag, ymag, zmag: the message carries a new magnetometer reading."""
DEFAULT_STREAM_RATES_HZ: dict[str, float] = {
    "HIGHRES_IMU": 100.0,
    "ATTITUDE": 50.0,
    "GPS_RAW_INT": 10.0,
    "DISTANCE_SENSOR": 20.0,
}
"""Telemetry rates the bridge asks for (MAV_CMD_SET_MESSAGE_INTERVAL) whenever the link comes up.
HIGHRES_IMU at 100 Hz: the emulator's IMU samples at 100 Hz and sends each new sample at most at the
stream rate, whose default (50 Hz) would drop every other one."""
VEHICLE_TIME_RESET_NS = 2_000_000_000
"""A vehicle time stamp this far behind the latest one means the vehicle rebooted: the clock restarts."""
COMMAND_ON_VEHICLE_CLOCK_NS = 10_000_000_000
"""A ForceCommand stamped within this of the vehicle's clock is on it (a ``--clock sim`` station stamps its
tick in simulated time, which is the vehicle's): its stamp becomes the setpoint's ``time_boot_ms``."""
REFUSAL_LOG_PERIOD_NS = 5_000_000_000
"""A refusal reason is logged at most once per this period (every one is counted)."""
DATAGRAM_ERRORS = ("bad_prefix", "bad_crc", "bad_signature", "unsigned", "bad_length", "truncated",
                   "unknown_message", "bad_data")


@dataclass(frozen=True)
class BridgeSettings:
    """Everything the core needs at start (built by the CLI from its options)."""

    system_id: int = 255
    """MAVLink system id of the ground station."""
    component_id: int = M.MAV_COMP_ID_UDP_BRIDGE
    """MAVLink component id of the bridge (240, MAV_COMP_ID_UDP_BRIDGE). Not QGroundControl's 190
    (MAV_COMP_ID_MISSIONPLANNER, with system 255 its default): a QGroundControl beside the station
    (``--forward``) then has its own address, so the vehicle's acks reach the one that asked and the two
    never share a signing stream (link id, system, component), whose timestamps would collide."""
    target_system: int = 0
    """Vehicle system id; 0: the first vehicle whose heartbeat is heard."""
    target_component: int = vl.VEHICLE_COMPONENT_ID
    """Component of the vehicle's autopilot (1)."""
    link_timeout_s: float = 1.5
    """No vehicle heartbeat for this long: link lost."""
    heartbeat_period_s: float = 1.0
    """Period of the ground station's own HEARTBEAT, s."""
    status_period_s: float = 0.5
    """Period of VehicleStatus on zenoh, s (also sent at once on a change)."""
    max_abs_force_n: float = vl.DEFAULT_MAX_ABS_FORCE_N
    """ForceCommands with a larger component are refused as garbage, N."""
    command_retry_s: float = 0.3
    """COMMAND_LONG resend period while no COMMAND_ACK came, s."""
    command_attempts: int = 5
    """COMMAND_LONG sends before giving up."""
    stream_rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_STREAM_RATES_HZ))
    """Stream rates to request whenever the link comes up (empty: request nothing)."""
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key; None: no signing."""
    signing_link_id: int = 1
    signing_timestamp0: int = 0
    """Signing timestamp (10 µs units since 2015) at ``now_ns = 0``; the I/O loop gives the wall clock."""
    forward_peers: int = 0
    """Number of forward endpoints (other ground stations beside the bridge, :mod:`bridge.forwarding`)."""
    home_request_s: float = 5.0
    """Ask for HOME_POSITION again this often while the link is up and none has come, s."""

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting."""
        for name in ("system_id", "target_component"):
            v = getattr(self, name)
            if not 1 <= v <= 255:
                raise ValueError(f"{name} must be in [1, 255], got {v}")
        if not 0 <= self.component_id <= 255:
            raise ValueError(f"component_id must be in [0, 255], got {self.component_id}")
        if not 0 <= self.target_system <= 255:
            raise ValueError(f"target_system must be in [0, 255] (0: first heard), got {self.target_system}")
        for name in ("link_timeout_s", "heartbeat_period_s", "status_period_s", "max_abs_force_n",
                     "command_retry_s", "home_request_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        if self.command_attempts < 1:
            raise ValueError(f"command_attempts must be >= 1, got {self.command_attempts}")
        for name, hz in self.stream_rates_hz.items():
            if getattr(M, f"MAVLINK_MSG_ID_{name}", None) is None:
                raise ValueError(f"unknown MAVLink message {name!r} in the stream rates")
            if not (math.isfinite(hz) and hz > 0):
                raise ValueError(f"stream rate of {name} must be a finite number > 0 Hz, got {hz}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(self.signing_key)}")
        if not 0 <= self.signing_link_id <= 255:
            raise ValueError(f"signing_link_id must be in [0, 255], got {self.signing_link_id}")
        if self.forward_peers < 0:
            raise ValueError(f"forward_peers must be >= 0, got {self.forward_peers}")


@dataclass
class Output:
    """What to do after a call: datagrams for the vehicle, wire messages to publish."""

    datagrams: list[bytes] = field(default_factory=list)
    messages: list[Any] = field(default_factory=list)
    forward: list[bytes] = field(default_factory=list)
    """The vehicle's frames for every forward endpoint (empty without ``forward_peers``)."""
    to_peers: list[tuple[int, bytes]] = field(default_factory=list)
    """``(peer index, datagram)``: the bridge's answers to one forward endpoint (refusals)."""

    def extend(self, other: Output) -> None:
        self.datagrams.extend(other.datagrams)
        self.messages.extend(other.messages)
        self.forward.extend(other.forward)
        self.to_peers.extend(other.to_peers)


@dataclass
class _PendingCommand:
    command: int
    params: tuple[float, ...]
    label: str
    attempts: int = 0
    next_send_ns: int = 0


class MavlinkBridge:
    """Sans-I/O bridge core. See the module docstring for the behaviour."""

    def __init__(self, settings: BridgeSettings = BridgeSettings()) -> None:
        settings.validate()
        self.settings = settings
        self.mav = M.MAVLink(None, srcSystem=settings.system_id, srcComponent=settings.component_id)
        self._decoder = vl.DatagramDecoder(self.mav)
        if settings.signing_key is not None:
            vl.setup_signing(self.mav, settings.signing_key, settings.signing_link_id, settings.signing_timestamp0)
        self.counters: Counter[str] = Counter()
        """Everything counted: rx/tx, telemetry per kind, rejected datagrams per kind, refused commands."""
        self.refusals: Counter[str] = Counter()
        """Refused zenoh commands per reason (``force:replay``, ``force:link_down``, ``arm:link_down`` ...)."""
        self._last_logged: dict[str, int] = {}
        self._outbox: list[bytes] = []
        self._published: list[Any] = []
        self._forward: list[bytes] = []
        self._to_peers: list[tuple[int, bytes]] = []
        self._peer_decoders = []
        self._proxies: dict[tuple[int, int], Any] = {}
        for _ in range(settings.forward_peers):  # one parser (and signature check) per endpoint
            peer_mav = M.MAVLink(None, srcSystem=settings.system_id, srcComponent=settings.component_id)
            if settings.signing_key is not None:
                vl.setup_signing(peer_mav, settings.signing_key, settings.signing_link_id, settings.signing_timestamp0)
            self._peer_decoders.append(vl.DatagramDecoder(peer_mav))
        self._protected_streams = frozenset(getattr(M, f"MAVLINK_MSG_ID_{name}") for name in settings.stream_rates_hz)

        self.vehicle_system: int | None = settings.target_system or None
        self.link_ok = False
        self._last_hb_ns: int | None = None
        self.armed = False
        self.system_status = int(M.MAV_STATE_UNINIT)
        self.failsafe = False
        self.battery_voltage_v = math.nan
        self.battery_remaining_pct = math.nan
        self.last_statustext = ""
        self.last_ack = ""
        """Last COMMAND_ACK of an arm/disarm, e.g. ``"arm: ACCEPTED"``."""
        self.commands_sent = 0
        self.replay_refused = 0

        self._vehicle_time_ns: int | None = None
        self._vehicle_time_at_ns = 0
        self._next_heartbeat_ns = 0
        self._next_status_ns = 0
        self.home: wire.HomePosition | None = None
        """The vehicle's last HOME_POSITION (None: none heard yet)."""
        self._next_home_request_ns: int | None = None
        self._pending: dict[int, _PendingCommand] = {}
        self._queued: deque[_PendingCommand] = deque()

    # ------------------------------------------------------------------------------------------
    # Public API

    @property
    def signing(self) -> bool:
        return self.settings.signing_key is not None

    def heartbeat_age_s(self, now_ns: int) -> float:
        return math.nan if self._last_hb_ns is None else (now_ns - self._last_hb_ns) * 1e-9

    def vehicle_clock_ns(self, now_ns: int) -> int | None:
        """The vehicle's clock now (its latest time stamp plus our time since), ns; None before any stamp."""
        if self._vehicle_time_ns is None:
            return None
        return self._vehicle_time_ns + max(0, now_ns - self._vehicle_time_at_ns)

    def receive(self, datagram: bytes, now_ns: int) -> Output:
        """Handle one datagram from the vehicle link."""
        self._tick(now_ns)
        self.counters["rx_datagrams"] += 1
        result = self._decoder.decode(datagram)
        for kind, detail in result.errors:
            self._count_reject(kind, detail, now_ns)
        for msg in result.messages:
            self.counters["rx_messages"] += 1
            try:
                self._on_message(msg, now_ns)
            except Exception as exc:  # a malformed field must never take the bridge down
                self._count_reject("handler_error", f"{msg.get_type()}: {type(exc).__name__}: {exc}", now_ns)
        self._update_link(now_ns)
        return self._drain()

    def receive_peer(self, peer: int, datagram: bytes, now_ns: int) -> Output:
        """Handle one datagram from forward endpoint ``peer``: what may reach the vehicle goes in
        :attr:`Output.datagrams` (the peer's frames unchanged), refusals are answered in :attr:`Output.to_peers`."""
        self._tick(now_ns)
        decoder = self._peer_decoders[peer]
        if decoder.mav.signing.secret_key is not None:
            decoder.mav.signing.timestamp = max(decoder.mav.signing.timestamp, self.mav.signing.timestamp)
        self.counters["peer_rx_datagrams"] += 1
        result = decoder.decode(datagram)
        for kind, detail in result.errors:
            self._refuse("peer", kind, f"{detail} (forward endpoint {peer})", now_ns)
        for msg in result.messages:
            try:
                reason = forwarding.peer_refusal(msg, self._protected_streams, self.vehicle_system)
            except Exception as exc:  # a malformed field refuses the message, never takes the bridge down
                self._refuse("peer", "handler_error", f"{msg.get_type()}: {type(exc).__name__}: {exc}", now_ns)
                continue
            if reason is None:
                self._outbox.append(bytes(msg.get_msgbuf()))
                self.counters["peer_forwarded"] += 1
                continue
            self._refuse("peer", reason, f"{msg.get_type()} from {msg.get_srcSystem()}/{msg.get_srcComponent()} "
                         f"on forward endpoint {peer}", now_ns,
                         logging.INFO if reason in forwarding.QUIET_REASONS else logging.WARNING)
            proxy = self._proxy_mav()
            for reply in forwarding.refusal_replies(proxy, msg, reason):
                self._to_peers.append((peer, vl.pack(proxy, reply)))
        return self._drain()

    def _proxy_mav(self) -> Any:
        """The encoder of answers to peers: in the vehicle's name (system, autopilot component) once it is known,
        so a ground station that matches a COMMAND_ACK to its target (MAVSDK, QGroundControl) gets the refusal at
        once instead of timing out; signed with the bridge's key and link id. Its STATUSTEXT says "bridge:"."""
        system = self.vehicle_system or self.settings.system_id
        component = self.settings.target_component if self.vehicle_system else self.settings.component_id
        mav = self._proxies.get((system, component))
        if mav is None:
            mav = self._proxies[(system, component)] = M.MAVLink(None, srcSystem=system, srcComponent=component)
            if self.settings.signing_key is not None:
                vl.setup_signing(mav, self.settings.signing_key, self.settings.signing_link_id,
                                 self.mav.signing.timestamp)
        if mav.signing.secret_key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, self.mav.signing.timestamp)
        return mav

    def poll(self, now_ns: int) -> Output:
        """Timers: own heartbeat, link timeout, command retries, periodic status."""
        self._tick(now_ns)
        self._update_link(now_ns)
        if now_ns >= self._next_heartbeat_ns:
            self._send(self.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
            self._next_heartbeat_ns = now_ns + round(self.settings.heartbeat_period_s * 1e9)
        if (self.link_ok and self.home is None and self._next_home_request_ns is not None
                and now_ns >= self._next_home_request_ns):
            self._request_home(now_ns)
        self._service_commands(now_ns)
        if now_ns >= self._next_status_ns:
            self._publish_status(now_ns)
        return self._drain()

    def handle_sample(self, topic: str, payload: bytes, attachment: bytes | None, now_ns: int) -> Output:
        """A zenoh sample on ``gcs/force_cmd`` or ``gcs/vehicle_cmd`` (payload undecoded)."""
        self._tick(now_ns)
        replay = is_replay(attachment)
        if topic == wire.ForceCommand.TOPIC:
            if replay:  # never even decoded: a replayed command must not reach a vehicle
                self.replay_refused += 1
                self._refuse("force", "replay", "sample marked as replay", now_ns)
                return self._drain()
            try:
                cmd = wire.decode(payload, wire.ForceCommand)
            except wire.WireError as exc:
                self._refuse("force", "bad_payload", str(exc), now_ns)
                return self._drain()
            return self.force_command(cmd, now_ns)
        if topic == wire.VehicleCommand.TOPIC:
            if replay:
                self._refuse("vehicle_cmd", "replay", "sample marked as replay", now_ns)
                return self._drain()
            try:
                vcmd = wire.decode(payload, wire.VehicleCommand)
            except wire.WireError as exc:
                self._refuse("vehicle_cmd", "bad_payload", str(exc), now_ns)
                return self._drain()
            return self.vehicle_command(vcmd, now_ns)
        self._refuse("sample", "unknown_topic", topic, now_ns)
        return self._drain()

    def force_command(self, cmd: wire.ForceCommand, now_ns: int) -> Output:
        """Forward a (live) force command as a force setpoint, or refuse it with a counted reason."""
        self._tick(now_ns)
        self._update_link(now_ns)
        if not cmd.ok:
            self._refuse("force", "not_ok", f"controller {cmd.controller!r} marked its command not ok", now_ns)
        elif not self.link_ok or self.vehicle_system is None:
            self._refuse("force", "link_down", "vehicle link is down", now_ns)
        else:
            vclock = self.vehicle_clock_ns(now_ns) or 0
            # A command stamped on the vehicle's clock (a sim-clock station's tick) keeps its stamp: a lockstep
            # emulator tells by it a late answer to a period it already ran from the answer to the period it
            # waits for (plant_emulator.process); the extrapolated clock would make a late one look current.
            on_clock = cmd.stamp_ns > 0 and abs(cmd.stamp_ns - vclock) <= COMMAND_ON_VEHICLE_CLOCK_NS
            stamp = cmd.stamp_ns if on_clock else vclock
            try:
                msg = vl.encode_force_setpoint(self.mav, stamp // 1_000_000, self.vehicle_system,
                                               self.settings.target_component, cmd.force_body_n,
                                               self.settings.max_abs_force_n)
            except vl.ForceSetpointError as exc:
                self._refuse("force", exc.kind, exc.reason, now_ns)
            else:
                self._send(msg)
                self.commands_sent += 1
        return self._drain()

    def vehicle_command(self, cmd: wire.VehicleCommand, now_ns: int) -> Output:
        """Arm / disarm: COMMAND_LONG resent until acknowledged."""
        self._tick(now_ns)
        self._update_link(now_ns)
        if cmd.action not in ("arm", "disarm"):
            self._refuse("vehicle_cmd", "bad_action", f"action {cmd.action!r} is not arm or disarm", now_ns)
        elif not self.link_ok or self.vehicle_system is None:
            self._refuse(cmd.action, "link_down", f"vehicle link is down ({cmd.reason})", now_ns)
        else:
            params = (1.0, 0.0) if cmd.action == "arm" else (0.0, float(FORCE_DISARM_MAGIC))
            log.info("%s requested (%s)", cmd.action, cmd.reason or "no reason given")
            self._submit(_PendingCommand(M.MAV_CMD_COMPONENT_ARM_DISARM, (*params, 0, 0, 0, 0, 0), cmd.action),
                         now_ns, replace=True)
            self._service_commands(now_ns)
        return self._drain()

    def status(self, now_ns: int) -> wire.VehicleStatus:
        """The link as the bridge sees it now (stamped with the vehicle's clock when known)."""
        vclock = self.vehicle_clock_ns(now_ns)
        return wire.VehicleStatus(
            stamp_ns=now_ns if vclock is None else vclock, link_ok=self.link_ok,
            heartbeat_age_s=self.heartbeat_age_s(now_ns), armed=self.armed, system_status=self.system_status,
            failsafe=self.failsafe, battery_voltage_v=self.battery_voltage_v,
            battery_remaining_pct=self.battery_remaining_pct, last_statustext=self.last_statustext,
            commands_sent=self.commands_sent, replay_refused=self.replay_refused, signing=self.signing)

    def rejected_datagrams(self) -> int:
        return sum(self.counters[k] for k in DATAGRAM_ERRORS)

    def status_line(self, now_ns: int) -> str:
        """One human-readable line: link, arming, counts, rejects."""
        c = self.counters
        age = self.heartbeat_age_s(now_ns)
        link = (f"link {'UP' if self.link_ok else 'DOWN'}"
                + (f" sys {self.vehicle_system}" if self.vehicle_system is not None else "")
                + ("" if math.isnan(age) else f" hb {age:.1f}s ago"))
        rejects = {k: c[k] for k in (*DATAGRAM_ERRORS, "handler_error", "other_system") if c[k]}
        rejects.update(self.refusals)
        return (f"{link} {'ARMED' if self.armed else 'disarmed'}{' FAILSAFE' if self.failsafe else ''} "
                f"rx={c['rx_messages']} tx={c['tx_messages']} setpoints={self.commands_sent} "
                f"imu={c['imu']} gps={c['gps']} alt={c['altimeter']} att={c['attitude']} "
                f"losses={c['link_losses']}{' signed' if self.signing else ''}"
                + (f" last_ack={self.last_ack!r}" if self.last_ack else "")
                + (" rejects: " + " ".join(f"{k}={n}" for k, n in sorted(rejects.items())) if rejects else ""))

    # ------------------------------------------------------------------------------------------
    # Time, link, output

    def _tick(self, now_ns: int) -> None:
        if self.mav.signing.secret_key is not None:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp,
                                             self.settings.signing_timestamp0 + now_ns // 10_000)

    def _vehicle_stamp(self, stamp_ns: int, now_ns: int) -> None:
        latest = self.vehicle_clock_ns(now_ns)
        if latest is not None and stamp_ns < latest - VEHICLE_TIME_RESET_NS:
            log.warning("vehicle time went back from %.1f s to %.1f s: vehicle rebooted, clock restarted",
                        latest * 1e-9, stamp_ns * 1e-9)
            self.counters["vehicle_reboots"] += 1
            self._vehicle_time_ns = None
        if self._vehicle_time_ns is None or stamp_ns > self._vehicle_time_ns:
            self._vehicle_time_ns = stamp_ns
            self._vehicle_time_at_ns = now_ns

    def _update_link(self, now_ns: int) -> None:
        ok = self._last_hb_ns is not None and now_ns - self._last_hb_ns <= round(self.settings.link_timeout_s * 1e9)
        if ok == self.link_ok:
            return
        self.link_ok = ok
        if ok:
            if self.counters["link_ups"]:
                self.counters["link_recoveries"] += 1
                log.warning("vehicle link back (system %s)", self.vehicle_system)
            else:
                log.info("vehicle link up (system %s)", self.vehicle_system)
            self.counters["link_ups"] += 1
            for name, hz in self.settings.stream_rates_hz.items():
                msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
                self._submit(_PendingCommand(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                             (float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0), f"{name} at {hz:g} Hz"),
                             now_ns)
            self._request_home(now_ns)
        else:
            self.counters["link_losses"] += 1
            log.warning("vehicle link lost: no heartbeat for %.2f s (timeout %.2f s)",
                        self.heartbeat_age_s(now_ns), self.settings.link_timeout_s)
            for p in [*self._pending.values(), *self._queued]:
                log.warning("%s abandoned: link lost", p.label)
            self._pending.clear()
            self._queued.clear()
        self._publish_status(now_ns)

    def _request_home(self, now_ns: int) -> None:
        params = (float(M.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0)
        self._submit(_PendingCommand(M.MAV_CMD_REQUEST_MESSAGE, params, "HOME_POSITION request"), now_ns, replace=True)
        self._next_home_request_ns = now_ns + round(self.settings.home_request_s * 1e9)

    def _publish_status(self, now_ns: int) -> None:
        self._published.append(self.status(now_ns))
        self.counters["status"] += 1
        self._next_status_ns = now_ns + round(self.settings.status_period_s * 1e9)

    def _send(self, msg: Any) -> None:
        self._outbox.append(vl.pack(self.mav, msg))

    def _drain(self) -> Output:
        out = Output(self._outbox, self._published, self._forward, self._to_peers)
        self._outbox, self._published, self._forward, self._to_peers = [], [], [], []
        self.counters["tx_messages"] += len(out.datagrams)
        return out

    def _log_limited(self, key: str, level: int, text: str, now_ns: int) -> None:
        last = self._last_logged.get(key)
        if last is None or now_ns - last >= REFUSAL_LOG_PERIOD_NS:
            self._last_logged[key] = now_ns
            log.log(level, "%s", text)

    def _count_reject(self, kind: str, detail: str, now_ns: int) -> None:
        self.counters[kind] += 1
        self._log_limited(f"rx:{kind}", logging.WARNING,
                          f"rejected datagram ({kind}): {detail} [{self.counters[kind]} so far]", now_ns)

    def _refuse(self, what: str, reason: str, detail: str, now_ns: int, level: int = logging.WARNING) -> None:
        key = f"{what}:{reason}"
        self.refusals[key] += 1
        self._log_limited(key, level, f"refused {what} ({reason}): {detail} [{self.refusals[key]} so far]",
                          now_ns)

    # ------------------------------------------------------------------------------------------
    # Commands with retries

    def _submit(self, cmd: _PendingCommand, now_ns: int, replace: bool = False) -> None:
        """Queue a COMMAND_LONG; one per command id is in flight (COMMAND_ACK names only the command)."""
        if replace:
            old = self._pending.pop(cmd.command, None)
            if old is not None:
                log.info("%s superseded by %s", old.label, cmd.label)
            self._queued = deque(q for q in self._queued if q.command != cmd.command)
        cmd.next_send_ns = now_ns
        if cmd.command in self._pending:
            self._queued.append(cmd)
        else:
            self._pending[cmd.command] = cmd

    def _service_commands(self, now_ns: int) -> None:
        if not self.link_ok or self.vehicle_system is None:
            return
        for command, p in list(self._pending.items()):
            if now_ns < p.next_send_ns:
                continue
            if p.attempts >= self.settings.command_attempts:
                log.warning("%s: no COMMAND_ACK after %d tries, giving up", p.label, p.attempts)
                self.counters["commands_unacknowledged"] += 1
                if p.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.last_ack = f"{p.label}: no ack"
                self._finish(command, now_ns)
                continue
            self._send(self.mav.command_long_encode(self.vehicle_system, self.settings.target_component,
                                                    p.command, min(p.attempts, 255), *p.params))
            p.attempts += 1
            p.next_send_ns = now_ns + round(self.settings.command_retry_s * 1e9)
            self.counters["commands_long"] += 1

    def _finish(self, command: int, now_ns: int) -> None:
        self._pending.pop(command, None)
        for q in list(self._queued):
            if q.command == command:
                self._queued.remove(q)
                q.next_send_ns = now_ns
                self._pending[command] = q
                break

    # ------------------------------------------------------------------------------------------
    # Incoming messages

    def _on_message(self, msg: Any, now_ns: int) -> None:
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.settings.target_component or msg.type == M.MAV_TYPE_GCS:
                self.counters["heartbeats_other"] += 1
                return
            if self.vehicle_system is None:
                self.vehicle_system = src
                log.info("vehicle found: system %d (MAV_TYPE %d, autopilot %d)", src, msg.type, msg.autopilot)
        if self.vehicle_system is None:
            self.counters["before_vehicle_found"] += 1  # no heartbeat yet: we do not know who the vehicle is
            return
        if src != self.vehicle_system:
            self.counters["other_system"] += 1
            return
        if self._peer_decoders and not forwarding.addressed_to(msg, self.settings.system_id,
                                                               self.settings.component_id):
            self._forward.append(bytes(msg.get_msgbuf()))
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.counters["ignored"] += 1
            return
        handler(self, msg, now_ns)

    def _on_heartbeat(self, msg: Any, now_ns: int) -> None:
        self.counters["heartbeats"] += 1
        self._last_hb_ns = now_ns
        armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        status = int(msg.system_status)
        failsafe = status in (M.MAV_STATE_CRITICAL, M.MAV_STATE_EMERGENCY)
        changed = armed != self.armed or failsafe != self.failsafe
        if armed != self.armed:
            log.info("vehicle %s", "ARMED" if armed else "disarmed")
        if failsafe != self.failsafe:
            log.log(logging.WARNING if failsafe else logging.INFO, "vehicle failsafe %s (MAV_STATE %d)",
                    "ON" if failsafe else "cleared", status)
        self.armed, self.system_status, self.failsafe = armed, status, failsafe
        self._update_link(now_ns)  # a link that comes back publishes its own status
        if changed:
            self._publish_status(now_ns)

    def _on_highres_imu(self, msg: Any, now_ns: int) -> None:
        stamp = int(msg.time_usec) * 1000
        self._vehicle_stamp(stamp, now_ns)
        self.counters["imu"] += 1
        self._published.append(wire.ImuSample(
            stamp_ns=stamp, gyro_frd_rad_s=(float(msg.xgyro), float(msg.ygyro), float(msg.zgyro)),
            accel_frd_m_s2=(float(msg.xacc), float(msg.yacc), float(msg.zacc))))
        if int(msg.fields_updated) & HIGHRES_IMU_MAG_BITS == HIGHRES_IMU_MAG_BITS:  # a new magnetometer reading
            field = (float(msg.xmag), float(msg.ymag), float(msg.zmag))
            if all(math.isfinite(v) for v in field):
                self.counters["mag"] += 1
                self._published.append(wire.MagnetometerSample(stamp_ns=stamp, field_frd_gauss=field))

    def _on_gps_raw_int(self, msg: Any, now_ns: int) -> None:
        valid_at = int(msg.time_usec) * 1000
        vclock = self.vehicle_clock_ns(now_ns)
        stamp = valid_at if vclock is None else max(valid_at, vclock)
        self.counters["gps"] += 1
        self._published.append(gps_fix_from_mavlink(msg, stamp))

    def _on_home_position(self, msg: Any, now_ns: int) -> None:
        home = home_from_mavlink(msg, self.vehicle_clock_ns(now_ns) or 0)
        if home is None:
            self.counters["home_invalid"] += 1
            return
        self.counters["home"] += 1
        if self.home is None or (home.lat_deg, home.lon_deg, home.alt_m) != (self.home.lat_deg, self.home.lon_deg,
                                                                          self.home.alt_m):
            log.info("vehicle home: lat %.7f lon %.7f alt %.2f m MSL", home.lat_deg, home.lon_deg, home.alt_m)
        self.home = home
        self._published.append(home)

    def _on_distance_sensor(self, msg: Any, now_ns: int) -> None:
        if msg.orientation != M.MAV_SENSOR_ROTATION_PITCH_270:
            self.counters["distance_not_downward"] += 1
            return
        stamp = int(msg.time_boot_ms) * 1_000_000
        self._vehicle_stamp(stamp, now_ns)
        self.counters["altimeter"] += 1
        self._published.append(altimeter_from_mavlink(msg, stamp))

    def _on_attitude(self, msg: Any, now_ns: int) -> None:
        stamp = int(msg.time_boot_ms) * 1_000_000
        self._vehicle_stamp(stamp, now_ns)
        self.counters["attitude"] += 1
        self._published.append(wire.VehicleAttitude(
            stamp_ns=stamp, attitude_rpy_rad=(float(msg.roll), float(msg.pitch), float(msg.yaw)),
            rates_frd_rad_s=(float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))))

    def _on_time_boot_ms(self, msg: Any, now_ns: int) -> None:
        self._vehicle_stamp(int(msg.time_boot_ms) * 1_000_000, now_ns)

    def _on_sys_status(self, msg: Any, now_ns: int) -> None:
        self.counters["sys_status"] += 1
        self.battery_voltage_v = math.nan if msg.voltage_battery == UINT16_MAX else msg.voltage_battery / 1000.0
        self.battery_remaining_pct = math.nan if msg.battery_remaining < 0 else float(msg.battery_remaining)

    def _on_battery_status(self, msg: Any, now_ns: int) -> None:
        self.counters["battery_status"] += 1
        cells = [v for v in msg.voltages if v != UINT16_MAX]
        if cells:
            self.battery_voltage_v = sum(cells) / 1000.0
        self.battery_remaining_pct = math.nan if msg.battery_remaining < 0 else float(msg.battery_remaining)

    def _on_statustext(self, msg: Any, now_ns: int) -> None:
        text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes | bytearray) else str(msg.text)
        text = text.split("\x00", 1)[0]
        self.counters["statustext"] += 1
        log.info("vehicle says (severity %d): %s", msg.severity, text)
        if text != self.last_statustext:
            self.last_statustext = text
            self._publish_status(now_ns)

    def _on_command_ack(self, msg: Any, now_ns: int) -> None:
        if msg.target_system not in (0, self.settings.system_id) \
                or msg.target_component not in (0, self.settings.component_id):
            return  # another ground station's (a forward endpoint's, which may share our system id)
        p = self._pending.get(msg.command)
        result_name = _RESULT_NAMES.get(int(msg.result), str(msg.result))
        if p is None:
            self.counters["acks_unexpected"] += 1
            return
        if msg.result == M.MAV_RESULT_IN_PROGRESS:
            p.next_send_ns = now_ns + round(self.settings.command_retry_s * 1e9)
            return
        self.counters[f"ack_{result_name.lower()}"] += 1
        level = logging.INFO if msg.result == M.MAV_RESULT_ACCEPTED else logging.WARNING
        log.log(level, "%s: COMMAND_ACK %s after %d send(s)", p.label, result_name, p.attempts)
        if p.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.last_ack = f"{p.label}: {result_name}"
        self._finish(msg.command, now_ns)


_HANDLERS: dict[str, Any] = {
    "HEARTBEAT": MavlinkBridge._on_heartbeat,
    "HIGHRES_IMU": MavlinkBridge._on_highres_imu,
    "GPS_RAW_INT": MavlinkBridge._on_gps_raw_int,
    "DISTANCE_SENSOR": MavlinkBridge._on_distance_sensor,
    "HOME_POSITION": MavlinkBridge._on_home_position,
    "ATTITUDE": MavlinkBridge._on_attitude,
    "LOCAL_POSITION_NED": MavlinkBridge._on_time_boot_ms,
    "SYSTEM_TIME": MavlinkBridge._on_time_boot_ms,
    "SYS_STATUS": MavlinkBridge._on_sys_status,
    "BATTERY_STATUS": MavlinkBridge._on_battery_status,
    "STATUSTEXT": MavlinkBridge._on_statustext,
    "COMMAND_ACK": MavlinkBridge._on_command_ack,
}
_RESULT_NAMES = {int(k): v.name.removeprefix("MAV_RESULT_") for k, v in M.enums["MAV_RESULT"].items()
                 if v.name.startswith("MAV_RESULT_") and not v.name.endswith("ENUM_END")}


# ----------------------------------------------------------------------------------------------
# Unit conversions (pure functions, one per message)


def gps_fix_from_mavlink(msg: Any, stamp_ns: int) -> wire.GpsFix:
    """GPS_RAW_INT → GpsFix: degE7 → deg, mm → m, cm/s + course (cdeg) → NED m/s, accuracies mm → m.

    ``vel_ned_m_s[2]`` is NaN (GPS_RAW_INT has no vertical speed); so are the fields the receiver marks
    unknown (UINT16_MAX) and the position without a fix (fix_type < 2).
    """
    fix = int(msg.fix_type)
    has_fix = fix >= 2
    lat = msg.lat * 1e-7 if has_fix else math.nan
    lon = msg.lon * 1e-7 if has_fix else math.nan
    alt = msg.alt * 1e-3 if has_fix else math.nan
    if has_fix and msg.vel != UINT16_MAX and msg.cog != UINT16_MAX:
        speed, course = msg.vel * 0.01, math.radians(msg.cog * 0.01)
        vel = (speed * math.cos(course), speed * math.sin(course), math.nan)
    else:
        vel = (math.nan, math.nan, math.nan)
    h_acc = getattr(msg, "h_acc", 0) or 0
    v_acc = getattr(msg, "v_acc", 0) or 0
    eph = h_acc * 1e-3 if h_acc > 0 else (msg.eph * 0.01 if msg.eph != UINT16_MAX else math.nan)
    epv = v_acc * 1e-3 if v_acc > 0 else (msg.epv * 0.01 if msg.epv != UINT16_MAX else math.nan)
    sats = int(msg.satellites_visible)
    return wire.GpsFix(stamp_ns=stamp_ns, valid_at_ns=int(msg.time_usec) * 1000, fix_type=fix, lat_deg=lat,
                       lon_deg=lon, alt_m=alt, vel_ned_m_s=vel, eph_m=eph, epv_m=epv,
                       satellites=0 if sats == 255 else sats)


def home_from_mavlink(msg: Any, vehicle_clock_ns: int) -> wire.HomePosition | None:
    """HOME_POSITION → HomePosition: degE7 → deg, mm (MSL) → m; None for a home outside the globe (a vehicle
    without one sends zeros or nonsense); stamped with ``time_usec`` when set, else ``vehicle_clock_ns``."""
    lat, lon, alt = msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (msg.latitude == 0 and msg.longitude == 0):
        return None
    t_us = int(getattr(msg, "time_usec", 0) or 0)
    return wire.HomePosition(stamp_ns=t_us * 1000 if t_us else vehicle_clock_ns, lat_deg=lat, lon_deg=lon, alt_m=alt)


def altimeter_from_mavlink(msg: Any, stamp_ns: int) -> wire.AltimeterSample:
    """DISTANCE_SENSOR → AltimeterSample: cm → m; NaN above max or with signal quality 1 (invalid); below min
    (and not invalid) is "too close" and kept as the value sent (below ``min_distance_m``)."""
    min_m, max_m = msg.min_distance * 0.01, msg.max_distance * 0.01
    cur_cm = int(msg.current_distance)
    valid = cur_cm <= msg.max_distance and getattr(msg, "signal_quality", 0) != 1
    return wire.AltimeterSample(stamp_ns=stamp_ns, distance_m=cur_cm * 0.01 if valid else math.nan,
                                min_distance_m=min_m, max_distance_m=max_m)
