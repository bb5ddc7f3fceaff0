"""The emulated blimp's firmware as a sans-I/O MAVLink 2 vehicle: bytes in, bytes out.

No sockets and no clock: every method takes ``now_ns``, the vehicle's time since boot (the
simulated time of :class:`plant_emulator.sim.PlantSimulator`, in real-time and lockstep runs alike).
The I/O loop (``plant_emulator.process``) feeds it datagrams (:meth:`Vehicle.receive`), the plant's
truth and sensor messages (:meth:`Vehicle.update_plant`), asks it for due telemetry
(:meth:`Vehicle.poll`) and for the force to apply (:meth:`Vehicle.force_command_body_n`).

It behaves like vehicle firmware:

* HEARTBEAT as ``MAV_TYPE_AIRSHIP`` / ``MAV_AUTOPILOT_GENERIC`` from component 1, with real
  ``base_mode`` (``CUSTOM_MODE_ENABLED | GUIDED_ENABLED``, ``SAFETY_ARMED`` when armed),
  ``custom_mode`` = :data:`blimp.vehicle_link.CUSTOM_MODE_FORCE` and ``system_status`` STANDBY
  (disarmed), ACTIVE (armed) or CRITICAL (command-loss failsafe).
* Telemetry streams (:data:`DEFAULT_RATES_HZ`, changeable with ``MAV_CMD_SET_MESSAGE_INTERVAL``);
  POSITION_TARGET_LOCAL_NED echoes the force the motors are commanded (the applied setpoint).
  The vehicle's "estimate" in ATTITUDE*, LOCAL_POSITION_NED and GLOBAL_POSITION_INT is the plant's
  truth (the ground station estimates from the raw sensors); HIGHRES_IMU, GPS_RAW_INT and
  DISTANCE_SENSOR carry the simulated sensors' samples: each new sample is sent once, at most at
  the stream's rate (so a 5 Hz GPS needs a stream rate of at least 5 Hz to send every fix).
* SYS_STATUS: sensors present (those the emulator has, ``VehicleSettings.sensors``) / enabled / healthy
  (gyro, accel, GPS, laser/ultrasonic position, motor outputs, XY/Z control = the GCS's command stream,
  battery, PREARM_CHECK when armable; the geofence health bit set, not present: no fence onboard, none
  breached) and a simulated 3S battery.
  ``errors_count1`` = failsafe entries, ``errors_count2`` = rejected setpoints, ``errors_comm`` = rejected
  datagrams.
* The parameter protocol (float parameters, :data:`PARAMS`) and COMMAND_ACK for every
  COMMAND_LONG / COMMAND_INT addressed to it.
* What stock ground stations ask on connect (:mod:`plant_emulator.ground_protocols`): the mission
  protocol (an empty mission; uploads refused with MISSION_ACK UNSUPPORTED and a STATUSTEXT), MAVLink FTP
  declined at once with a NAK (no file system, so MAVProxy and QGroundControl fetch parameters with
  PARAM_REQUEST_LIST without waiting), ``MAV_CMD_GET_HOME_POSITION``, and AUTOPILOT_VERSION capabilities
  that claim only what the vehicle does (:data:`CAPABILITIES`).
* Force setpoints (:mod:`blimp.vehicle_link`) are applied only while armed; when they stop for
  longer than ``FS_CMD_TMO`` the vehicle enters failsafe (zero thrust, CRITICAL, a STATUSTEXT) and
  leaves it only after ``FS_RECOVER_N`` consecutive valid setpoints, each within the timeout of the
  previous one.
* Hostile input is counted per kind in :attr:`Vehicle.counters`, logged once per kind, rejected.
* MAVLink 2 signing: with a key, outgoing messages are signed and unsigned or wrongly signed
  incoming messages are rejected (``unsigned`` / ``bad_signature`` counters).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
from collections import Counter, deque
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import common as mavlink2

from blimp import vehicle_link as vl
from blimp.frames import R_world_body, ned_to_geodetic, quat_from_euler
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import AltimeterSample, GpsFix, ImuSample, MagnetometerSample
from plant_emulator import ground_protocols as gp

log = logging.getLogger(__name__)

M = mavlink2
FORCE_DISARM_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming (no pre-arm checks) or disarming in the air."""
FIRMWARE_VERSION = (0, 1, 0)

DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 10.0,
    "HIGHRES_IMU": 50.0,
    "GPS_RAW_INT": 10.0,
    "DISTANCE_SENSOR": 20.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
}
"""Default stream rates, Hz (0: off). Sensor streams send each new sample at most at this rate.
POSITION_TARGET_LOCAL_NED reports the force the motors are commanded now (the setpoint, zero when
disarmed or in failsafe) in the force-setpoint encoding (docs/vehicle-contract.md)."""

STREAM_IDS: dict[str, int] = {name: getattr(M, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
_SENSOR_STREAMS = {"HIGHRES_IMU", "GPS_RAW_INT", "DISTANCE_SENSOR"}

SENSORS_PRESENT = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK
)
NO_FAULT_BITS = M.MAV_SYS_STATUS_GEOFENCE
"""Health bits set although the subsystem is not present: the vehicle has no fence (the ground station keeps
the geofence), so none is breached. A clear geofence health bit means "breached" to ground stations: MAVProxy
announced "fence breach" at the first SYS_STATUS (ArduPilot reports it healthy while no fence is breached)."""
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
"""AUTOPILOT_VERSION capabilities: MAVLink 2 (and signing), float parameters, COMMAND_INT, and the mission
protocol in its MISSION_*_INT form (MAVSDK downloads a mission only from a vehicle that says so; the
mission is always empty and uploads are refused with a reason). Not claimed: FTP (declined), the float
mission items, and SET_POSITION_TARGET_LOCAL_NED, which carries only the force-setpoint contract here
(position and velocity targets are rejected)."""
_SENSOR_BITS = {
    "imu": M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "gps": M.MAV_SYS_STATUS_SENSOR_GPS,
    "altimeter": M.MAV_SYS_STATUS_SENSOR_LASER_POSITION,
    "mag": M.MAV_SYS_STATUS_SENSOR_3D_MAG,
}
_CONTROL_BITS = M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
_SENSOR_STALE_NS = 1_000_000_000
"""A sensor with no sample for this long is reported unhealthy."""
_GPS_STALE_NS = 2_000_000_000


def _f32(value: float) -> float:
    """``value`` rounded to float32, as a PARAM_VALUE carries it."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


# ----------------------------------------------------------------------------------------------
# Parameters


@dataclass(frozen=True)
class ParamDef:
    """One float parameter. ``model_field`` maps it into :class:`blimp.params.AirshipParams`."""

    name: str
    min_value: float
    max_value: float
    doc: str
    model_field: str | None = None
    model_index: int | None = None
    integer: bool = False


PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FS_CMD_TMO", 0.05, 10.0, "Command-loss timeout, s: armed with no valid force setpoint for longer "
             "than this -> failsafe (zero thrust, CRITICAL). Applies at once."),
    ParamDef("FS_RECOVER_N", 1.0, 100.0, "Consecutive valid setpoints (each within FS_CMD_TMO of the last) that "
             "end a failsafe. Applies at once.", integer=True),
    ParamDef("FS_FORCE_MAX", 1.0, 1000.0, "Setpoints with |F| above this on an axis are rejected as garbage, N "
             "(within it they are saturated by BLMP_FMAX_*). Applies at once."),
    ParamDef("BLMP_MASS", 0.1, 100.0, "Structural mass, kg. Model parameter: applies at the next physics step.",
             "mass_kg"),
    ParamDef("BLMP_VOLUME", 0.1, 100.0, "Hull volume, m^3. Model parameter: applies at the next physics step.",
             "volume_m3"),
    ParamDef("BLMP_RHO_AIR", 0.5, 2.0, "Air density, kg/m^3. Model parameter: applies at the next physics step.",
             "rho_air_kg_m3"),
    ParamDef("BLMP_RHO_GAS", 0.0, 2.0, "Lifting-gas density, kg/m^3. Model parameter: applies at the next "
             "physics step.", "rho_gas_kg_m3"),
    ParamDef("BLMP_CD_AXIAL", 0.0, 2.0, "Axial drag coefficient (volumetric). Model parameter: applies at the "
             "next physics step.", "cd_axial_volumetric"),
    ParamDef("BLMP_CD_CROSS", 0.0, 5.0, "Cross-flow drag coefficient. Model parameter: applies at the next "
             "physics step.", "cd_crossflow"),
    ParamDef("BLMP_DAMP_LIN", 0.0, 10.0, "Linear translational damping, N s/m. Model parameter: applies at the "
             "next physics step.", "damping_linear_n_s_m"),
    ParamDef("BLMP_MUNK_EFF", 0.0, 1.0, "Fraction of the Munk moment that acts. Model parameter: applies at the "
             "next physics step.", "munk_efficiency"),
    ParamDef("BLMP_MOT_TAU", 0.0, 5.0, "Motor time constant, s. Model parameter: applies at the next physics "
             "step.", "motor_time_constant_s"),
    ParamDef("BLMP_FMAX_X", 0.0, 100.0, "Forward force limit, N. Model parameter: applies at the next physics "
             "step.", "force_limit_n", 0),
    ParamDef("BLMP_FMAX_Y", 0.0, 100.0, "Side force limit, N. Model parameter: applies at the next physics step.",
             "force_limit_n", 1),
    ParamDef("BLMP_FMAX_Z", 0.0, 100.0, "Vertical force limit, N. Model parameter: applies at the next physics "
             "step.", "force_limit_n", 2),
)
"""Exposed parameters (all MAV_PARAM_TYPE_REAL32). FS_* apply at once. BLMP_* (model parameters)
change the emulator's plant live: the I/O loop rebuilds the model when :attr:`Vehicle.model_revision`
changes, before the next physics step (lockstep: the next control period); the motor state and the
flight state carry over. A value that makes the airframe unphysical (``AirshipParams.validate``) is
rejected. Nothing is persisted: a restart comes back with the configured values."""
PARAM_BY_NAME = {p.name: p for p in PARAMS}


# ----------------------------------------------------------------------------------------------
# Settings and the battery


@dataclass(frozen=True)
class VehicleSettings:
    """Everything the vehicle needs at boot (built by the emulator from its config)."""

    system_id: int = 1
    component_id: int = vl.VEHICLE_COMPONENT_ID
    airship: AirshipParams = THESIS_BLIMP
    command_timeout_s: float = 0.5
    recover_setpoints: int = 5
    max_abs_force_n: float = vl.DEFAULT_MAX_ABS_FORCE_N
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    rates_hz: Mapping[str, float] = dataclasses.field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key; None: no signing."""
    signing_link_id: int = 0
    signing_timestamp0: int = 0
    """Signing timestamp (10 µs units since 2015) at ``now_ns = 0``; the I/O loop gives the wall clock."""
    unix_time_offset_ns: int = 0
    """UNIX time at ``now_ns = 0`` for SYSTEM_TIME (0: unknown, sent as 0)."""
    battery_capacity_mah: float = 2200.0
    sensors: frozenset[str] = frozenset({"imu", "gps", "altimeter", "mag"})
    """The emulated sensors that exist (``imu``, ``gps``, ``altimeter``, ``mag``): only these are reported present in
    SYS_STATUS (a VICON-only vehicle with its GPS turned off does not claim an unhealthy GPS)."""


@dataclass
class Battery:
    """A 3S LiPo: avionics draw plus a current proportional to the motor force."""

    capacity_mah: float = 2200.0
    used_mah: float = 0.0
    current_a: float = 0.4
    idle_current_a: float = 0.4
    amps_per_newton: float = 1.2
    internal_resistance_ohm: float = 0.05

    def step(self, dt_s: float, motor_force_body_n: ArrayLike) -> None:
        f = np.abs(np.asarray(motor_force_body_n, dtype=float))
        self.current_a = self.idle_current_a + self.amps_per_newton * float(np.sum(f))
        self.used_mah = min(self.capacity_mah, self.used_mah + self.current_a * dt_s / 3.6)

    @property
    def remaining(self) -> float:
        """State of charge, 0-1."""
        return max(0.0, 1.0 - self.used_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return 3 * (3.5 + 0.7 * self.remaining) - self.internal_resistance_ohm * self.current_a


# ----------------------------------------------------------------------------------------------
# The vehicle


class Vehicle:
    """Sans-I/O MAVLink 2 vehicle. See the module docstring for the behaviour."""

    def __init__(self, settings: VehicleSettings = VehicleSettings()) -> None:
        self.settings = settings
        if not 1 <= settings.system_id <= 255:
            raise ValueError(f"system_id must be in [1, 255], got {settings.system_id}")
        self.system_id = settings.system_id
        self.component_id = settings.component_id
        self.mav = M.MAVLink(None, srcSystem=settings.system_id, srcComponent=settings.component_id)
        self._decoder = vl.DatagramDecoder(self.mav)
        if settings.signing_key is not None:
            vl.setup_signing(self.mav, settings.signing_key, settings.signing_link_id, settings.signing_timestamp0)
        unknown_sensors = set(settings.sensors) - set(_SENSOR_BITS)
        if unknown_sensors:
            raise ValueError(f"unknown sensors {sorted(unknown_sensors)}; known: {sorted(_SENSOR_BITS)}")
        self._absent_bits = 0
        for name, bits in _SENSOR_BITS.items():
            if name not in settings.sensors:
                self._absent_bits |= bits
        self.counters: Counter[str] = Counter()
        self._logged_kinds: set[str] = set()
        self._outbox: list[bytes] = []

        self.airship = settings.airship
        self.model_revision = 0
        self._params: dict[str, float] = {}
        self._params["FS_CMD_TMO"] = settings.command_timeout_s
        self._params["FS_RECOVER_N"] = float(settings.recover_setpoints)
        self._params["FS_FORCE_MAX"] = settings.max_abs_force_n
        for p in PARAMS:
            if p.model_field is not None:
                v = getattr(self.airship, p.model_field)
                self._params[p.name] = float(v if p.model_index is None else v[p.model_index])
        for p in PARAMS:
            value = self._params[p.name]
            if not p.min_value <= value <= p.max_value:
                raise ValueError(f"{p.name} = {value} outside [{p.min_value}, {p.max_value}]")

        self._intervals_ns: dict[int, int] = {}
        self._default_intervals_ns: dict[int, int] = {}
        for name, msg_id in STREAM_IDS.items():
            hz = float(settings.rates_hz.get(name, DEFAULT_RATES_HZ[name]))
            if not (math.isfinite(hz) and hz >= 0.0):
                raise ValueError(f"stream rate of {name} must be >= 0 Hz, got {hz}")
            interval = 0 if hz == 0.0 else round(1e9 / hz)
            self._intervals_ns[msg_id] = self._default_intervals_ns[msg_id] = interval
        unknown = set(settings.rates_hz) - set(STREAM_IDS)
        if unknown:
            raise ValueError(f"unknown telemetry streams {sorted(unknown)}; known: {sorted(STREAM_IDS)}")
        self._next_due_ns: dict[int, int] = dict.fromkeys(self._intervals_ns, 0)

        self.armed = False
        self.failsafe = False
        self._armed_at_ns = 0
        self._last_setpoint_ns: int | None = None
        self._recover_count = 0
        self._force_cmd_n = (0.0, 0.0, 0.0)
        self.setpoint_count = 0
        """Force setpoints addressed to this vehicle that passed the contract (armed or not)."""
        self.setpoint_stamps_ms: deque[int] = deque(maxlen=256)
        """The ``time_boot_ms`` of the latest of those, oldest first (the lockstep emulator reads them)."""

        self._now_ns = 0
        self._have_plant = False
        self._state = np.zeros(12)
        self._wind = np.zeros(3)
        self._motor_force = np.zeros(3)
        self._ground_contact = True
        self.battery = Battery(capacity_mah=settings.battery_capacity_mah)
        self._last_plant_ns: int | None = None
        self._imu: ImuSample | None = None
        self._gps: GpsFix | None = None
        self._alt: AltimeterSample | None = None
        self._mag: MagnetometerSample | None = None
        self._mag_rx_ns: int | None = None
        self._imu_rx_ns: int | None = None
        self._gps_rx_ns: int | None = None
        self._alt_rx_ns: int | None = None
        self._sent_stamp: dict[str, int] = {}

        self._handlers: dict[str, Callable[[Any, int], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
        }
        self._commands: dict[int, Callable[[Any, int], tuple[int, list[Any]]]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
        }

    # ------------------------------------------------------------------------------------------
    # Public API

    @property
    def params(self) -> dict[str, float]:
        """Current parameter values (as stored; PARAM_VALUE carries them as float32)."""
        return dict(self._params)

    @property
    def command_timeout_ns(self) -> int:
        return round(self._params["FS_CMD_TMO"] * 1e9)

    @property
    def system_status(self) -> int:
        if self.failsafe:
            return int(M.MAV_STATE_CRITICAL)
        return int(M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY)

    @property
    def base_mode(self) -> int:
        mode = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        return int(mode | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0))

    def interval_ns(self, msg_id: int) -> int:
        """Current interval of a telemetry stream, ns (0: off)."""
        return self._intervals_ns[msg_id]

    def receive(self, datagram: bytes, now_ns: int) -> list[bytes]:
        """Handle one datagram; return what to send (replies and any pending messages)."""
        self._tick(now_ns)
        self.counters["rx_datagrams"] += 1
        result = self._decoder.decode(datagram)
        for kind, detail in result.errors:
            self._reject(kind, detail)
        for msg in result.messages:
            self.counters["rx_messages"] += 1
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                self._count_once(f"unhandled:{msg.get_type()}", f"ignoring {msg.get_type()} (not handled)",
                                 logging.INFO)
                continue
            try:
                handler(msg, now_ns)
            except Exception as exc:  # a handler must never take the vehicle down
                self._reject("handler_error", f"{msg.get_type()}: {type(exc).__name__}: {exc}")
        return self._drain()

    def update_plant(self, now_ns: int, state: ArrayLike, wind_ned_m_s: ArrayLike, motor_force_body_n: ArrayLike,
                     ground_contact: bool, messages: Sequence[Any] = ()) -> None:
        """Give the vehicle the plant's truth after a physics step and the sensor samples it produced."""
        self._tick(now_ns)
        self._state = np.asarray(state, dtype=float).reshape(12).copy()
        self._wind = np.asarray(wind_ned_m_s, dtype=float).reshape(3).copy()
        self._motor_force = np.asarray(motor_force_body_n, dtype=float).reshape(3).copy()
        self._ground_contact = bool(ground_contact)
        if self._last_plant_ns is not None and now_ns > self._last_plant_ns:
            self.battery.step((now_ns - self._last_plant_ns) * 1e-9, self._motor_force)
        self._last_plant_ns = now_ns
        self._have_plant = True
        for m in messages:
            if isinstance(m, ImuSample):
                self._imu, self._imu_rx_ns = m, now_ns
            elif isinstance(m, GpsFix):
                self._gps, self._gps_rx_ns = m, now_ns
            elif isinstance(m, AltimeterSample):
                self._alt, self._alt_rx_ns = m, now_ns
            elif isinstance(m, MagnetometerSample):
                self._mag, self._mag_rx_ns = m, now_ns

    def poll(self, now_ns: int, exclude: Collection[int] = ()) -> list[bytes]:
        """Failsafe check and due telemetry; return what to send.

        Streams in ``exclude`` that are due are skipped this time (the caller sends them itself, e.g. the
        lockstep loop's end-of-period LOCAL_POSITION_NED, which must come last).
        """
        self._tick(now_ns)
        for msg_id, interval in self._intervals_ns.items():
            if interval <= 0 or now_ns < self._next_due_ns[msg_id]:
                continue
            nxt = self._next_due_ns[msg_id] + interval
            self._next_due_ns[msg_id] = nxt if nxt > now_ns else now_ns + interval
            if msg_id in exclude:
                continue
            msg = self._build_stream(msg_id, now_ns, only_new=True)
            if msg is not None:
                self._send(msg)
        return self._drain()

    def emit(self, msg_id: int, now_ns: int) -> list[bytes]:
        """Send one message of a stream now (as MAV_CMD_REQUEST_MESSAGE would); ``[]`` if it has no data."""
        self._tick(now_ns)
        msg = self._build_stream(msg_id, now_ns, only_new=False)
        if msg is not None:
            self._send(msg)
        return self._drain()

    def force_command_body_n(self, now_ns: int) -> tuple[float, float, float]:
        """The force the motors should produce now: the last setpoint, or zero when disarmed / in failsafe."""
        self._tick(now_ns)
        if not self.armed or self.failsafe:
            return (0.0, 0.0, 0.0)
        return self._force_cmd_n

    # ------------------------------------------------------------------------------------------
    # Time, failsafe, output

    def _tick(self, now_ns: int) -> None:
        self._now_ns = now_ns
        if self.mav.signing.secret_key is not None:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp,
                                             self.settings.signing_timestamp0 + now_ns // 10_000)
        if self.armed and not self.failsafe:
            last = self._last_setpoint_ns if self._last_setpoint_ns is not None else self._armed_at_ns
            if now_ns - last > self.command_timeout_ns:
                self._enter_failsafe(now_ns, last)

    def _enter_failsafe(self, now_ns: int, last_ns: int) -> None:
        self.failsafe = True
        self._recover_count = 0
        self.counters["failsafe_entries"] += 1
        gap_s = (now_ns - last_ns) * 1e-9
        log.warning("failsafe: no force setpoint for %.2f s (timeout %.2f s): thrust zero", gap_s,
                    self._params["FS_CMD_TMO"])
        self._statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe: no command {gap_s:.1f}s, thrust 0")
        self._send(self._heartbeat())

    def _leave_failsafe(self) -> None:
        self.failsafe = False
        self._recover_count = 0
        log.warning("failsafe cleared: fresh force-setpoint stream")
        self._statustext(M.MAV_SEVERITY_NOTICE, "Failsafe cleared: command stream back")
        self._send(self._heartbeat())

    def _send(self, msg: Any) -> None:
        self._outbox.append(vl.pack(self.mav, msg))

    def _drain(self) -> list[bytes]:
        out, self._outbox = self._outbox, []
        self.counters["tx_messages"] += len(out)
        return out

    def _statustext(self, severity: int, text: str) -> None:
        self._send(self.mav.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def _reject(self, kind: str, detail: str) -> None:
        self._count_once(kind, f"rejected {kind}: {detail}", logging.WARNING)

    def _count_once(self, kind: str, text: str, level: int) -> None:
        self.counters[kind] += 1
        if kind not in self._logged_kinds:
            self._logged_kinds.add(kind)
            log.log(level, "%s (further ones are only counted)", text)

    # ------------------------------------------------------------------------------------------
    # Message handlers

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.system_id) and target_component in (0, self.component_id)

    def _on_heartbeat(self, msg: Any, now_ns: int) -> None:
        self.counters["rx_heartbeats"] += 1

    def _on_setpoint(self, msg: Any, now_ns: int) -> None:
        try:
            sp = vl.decode_force_setpoint(msg, self._params["FS_FORCE_MAX"])
        except vl.ForceSetpointError as exc:
            self.counters["setpoints_rejected"] += 1
            self._reject(f"setpoint_{exc.kind}", exc.reason)
            return
        if sp.target_system != self.system_id or sp.target_component not in (0, self.component_id):
            self._count_once("setpoint_wrong_target", f"ignoring force setpoint for {sp.target_system}/"
                             f"{sp.target_component} (we are {self.system_id}/{self.component_id})", logging.INFO)
            return
        self.setpoint_count += 1
        self.setpoint_stamps_ms.append(sp.time_boot_ms)
        if not self.armed:
            self._count_once("setpoint_disarmed", "ignoring force setpoints while disarmed", logging.INFO)
            return
        self.counters["setpoints_accepted"] += 1
        if self.failsafe:
            fresh = self._last_setpoint_ns is not None and now_ns - self._last_setpoint_ns <= self.command_timeout_ns
            self._recover_count = self._recover_count + 1 if fresh else 1
            if self._recover_count >= round(self._params["FS_RECOVER_N"]):
                self._leave_failsafe()
        self._last_setpoint_ns = now_ns
        self._force_cmd_n = sp.force_body_n

    def _on_timesync(self, msg: Any, now_ns: int) -> None:
        if msg.tc1 == 0:  # a request: answer with our time
            self._send(self.mav.timesync_encode(now_ns, msg.ts1))

    def _on_ping(self, msg: Any, now_ns: int) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request: echo it back to the sender
            self._send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    # -- what ground stations ask on connect (plant_emulator.ground_protocols)

    def _on_ftp(self, msg: Any, now_ns: int) -> None:
        if msg.target_network != 0 or not self._for_us(msg.target_system, msg.target_component):
            return
        reply = gp.ftp_reply(msg.payload)
        if reply is not None:
            self.counters["ftp_declined"] += 1
            self._send(self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), reply))

    def _on_mission_request_list(self, msg: Any, now_ns: int) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                     msg.mission_type))

    def _on_mission_request(self, msg: Any, now_ns: int) -> None:
        if self._for_us(msg.target_system, msg.target_component):  # no item exists: any sequence number is wrong
            self._send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                   M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type))

    def _on_mission_count(self, msg: Any, now_ns: int) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        result = gp.mission_upload_result(int(msg.count))
        if result != M.MAV_MISSION_ACCEPTED:
            self._count_once("mission_upload_refused", f"refusing a mission upload of {msg.count} items "
                             f"(type {msg.mission_type}): no mission storage", logging.INFO)
            self._statustext(M.MAV_SEVERITY_WARNING, gp.MISSION_REFUSED_TEXT)
        self._send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type))

    def _on_mission_clear_all(self, msg: Any, now_ns: int) -> None:
        if self._for_us(msg.target_system, msg.target_component):  # nothing stored: cleared already
            self._send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                   M.MAV_MISSION_ACCEPTED, msg.mission_type))

    # -- parameters

    def _param_value(self, name: str) -> Any:
        index = next(i for i, p in enumerate(PARAMS) if p.name == name)
        return self.mav.param_value_encode(name.encode("ascii"), _f32(self._params[name]),
                                           M.MAV_PARAM_TYPE_REAL32, len(PARAMS), index)

    def _on_param_request_list(self, msg: Any, now_ns: int) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for p in PARAMS:
            self._send(self._param_value(p.name))

    def _on_param_request_read(self, msg: Any, now_ns: int) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            if msg.param_index >= len(PARAMS):
                self._reject("param_unknown", f"PARAM_REQUEST_READ index {msg.param_index}")
                return
            name = PARAMS[msg.param_index].name
        else:
            name = _param_name(msg.param_id)
            if name not in PARAM_BY_NAME:
                self._reject("param_unknown", f"PARAM_REQUEST_READ {name!r}")
                return
        self._send(self._param_value(name))

    def _on_param_set(self, msg: Any, now_ns: int) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = _param_name(msg.param_id)
        p = PARAM_BY_NAME.get(name)
        if p is None:
            self._reject("param_unknown", f"PARAM_SET {name!r}")
            return
        error = self._set_param(p, float(msg.param_value))
        if error is not None:
            self._reject("param_set_rejected", f"{name} = {msg.param_value}: {error}")
            self._statustext(M.MAV_SEVERITY_WARNING, f"{name} rejected: {error}"[:50])
        # the echo carries the value now in force (the old one if rejected), as the protocol says
        self._send(self._param_value(name))

    def _set_param(self, p: ParamDef, value: float) -> str | None:
        if not math.isfinite(value):
            return "not finite"
        if not p.min_value <= value <= p.max_value:
            return f"outside [{p.min_value:g}, {p.max_value:g}]"
        if p.integer and value != round(value):
            return "must be an integer"
        value = _f32(value)
        if p.model_field is not None:
            current = getattr(self.airship, p.model_field)
            if p.model_index is not None:
                lst = list(current)
                lst[p.model_index] = value
                new_value: Any = tuple(lst)
            else:
                new_value = value
            candidate = dataclasses.replace(self.airship, **{p.model_field: new_value})
            try:
                candidate.validate()
            except ValueError as exc:
                return str(exc)
            if candidate != self.airship:
                self.airship = candidate
                self.model_revision += 1
        self._params[p.name] = value
        log.info("parameter %s set to %g", p.name, value)
        return None

    # -- commands

    def _on_command_long(self, msg: Any, now_ns: int) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, params, now_ns)

    def _on_command_int(self, msg: Any, now_ns: int) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, params, now_ns)

    def _command(self, msg: Any, params: tuple[float, ...], now_ns: int) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.counters["commands_not_for_us"] += 1
            return
        self.counters["commands"] += 1
        handler = self._commands.get(msg.command)
        extra: list[Any] = []
        if handler is None:
            self._count_once(f"command_unsupported:{msg.command}", f"unsupported command {msg.command}",
                             logging.INFO)
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result, extra = handler(params, now_ns)
            except Exception as exc:  # never leave a command unanswered
                self._reject("command_error", f"command {msg.command} {params}: {type(exc).__name__}: {exc}")
                result, extra = M.MAV_RESULT_FAILED, []
        self._send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        for m in extra:
            self._send(m)

    def _cmd_arm_disarm(self, p: tuple[float, ...], now_ns: int) -> tuple[int, list[Any]]:
        force = p[1] == FORCE_DISARM_MAGIC
        if p[0] == 1.0:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED, []
            problem = None if force else self._prearm_problem(now_ns)
            if problem is not None:
                self._statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {problem}")
                return M.MAV_RESULT_DENIED, []
            self.armed = True
            self.failsafe = False
            self._armed_at_ns = now_ns
            self._last_setpoint_ns = None
            self._force_cmd_n = (0.0, 0.0, 0.0)
            log.info("armed%s", " (forced)" if force else "")
            self._statustext(M.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if force else ""))
            return M.MAV_RESULT_ACCEPTED, [self._heartbeat()]
        if p[0] == 0.0:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED, []
            if not self._ground_contact and not force:
                self._statustext(M.MAV_SEVERITY_WARNING, "Disarm denied: in air (use force)")
                return M.MAV_RESULT_DENIED, []
            self.armed = False
            self.failsafe = False
            self._force_cmd_n = (0.0, 0.0, 0.0)
            log.info("disarmed%s", " (forced)" if force else "")
            self._statustext(M.MAV_SEVERITY_INFO, "Disarmed" + (" (forced)" if force else ""))
            return M.MAV_RESULT_ACCEPTED, [self._heartbeat()]
        return M.MAV_RESULT_DENIED, []

    def _prearm_problem(self, now_ns: int) -> str | None:
        if not self._sensor_healthy(self._imu_rx_ns, now_ns):
            return "no IMU data"
        if self.battery.remaining < 0.15:
            return "battery low"
        return None

    def _sensor_healthy(self, rx_ns: int | None, now_ns: int, stale_ns: int = _SENSOR_STALE_NS) -> bool:
        return rx_ns is not None and now_ns - rx_ns <= stale_ns

    def _cmd_set_message_interval(self, p: tuple[float, ...], now_ns: int) -> tuple[int, list[Any]]:
        msg_id, interval_us = _int_param(p[0]), p[1]
        if msg_id not in self._intervals_ns or not math.isfinite(interval_us):
            return M.MAV_RESULT_DENIED, []
        if interval_us == 0:
            interval_ns = self._default_intervals_ns[msg_id]
        elif interval_us == -1:
            interval_ns = 0
        elif interval_us > 0:
            interval_ns = max(1, round(interval_us * 1000))
        else:
            return M.MAV_RESULT_DENIED, []
        self._intervals_ns[msg_id] = interval_ns
        self._next_due_ns[msg_id] = now_ns
        return M.MAV_RESULT_ACCEPTED, []

    def _message_interval(self, msg_id: int) -> Any:
        interval = self._intervals_ns.get(msg_id)
        interval_us = 0 if interval is None else (-1 if interval == 0 else interval // 1000)
        return self.mav.message_interval_encode(msg_id, interval_us)

    def _cmd_get_message_interval(self, p: tuple[float, ...], now_ns: int) -> tuple[int, list[Any]]:
        msg_id = _message_id_param(p[0])
        if msg_id is None:
            return M.MAV_RESULT_DENIED, []
        return M.MAV_RESULT_ACCEPTED, [self._message_interval(msg_id)]

    def _cmd_request_message(self, p: tuple[float, ...], now_ns: int) -> tuple[int, list[Any]]:
        msg_id = _int_param(p[0])
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_ACCEPTED, [self._autopilot_version()]
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return M.MAV_RESULT_ACCEPTED, [self._home_position(now_ns)]
        if msg_id == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            other = _message_id_param(p[1])
            if other is None:
                return M.MAV_RESULT_DENIED, []
            return M.MAV_RESULT_ACCEPTED, [self._message_interval(other)]
        if msg_id in self._intervals_ns:
            msg = self._build_stream(msg_id, now_ns, only_new=False)
            return (M.MAV_RESULT_ACCEPTED, [msg]) if msg is not None else (M.MAV_RESULT_FAILED, [])
        return M.MAV_RESULT_DENIED, []

    def _cmd_request_capabilities(self, p: tuple[float, ...], now_ns: int) -> tuple[int, list[Any]]:
        return M.MAV_RESULT_ACCEPTED, [self._autopilot_version()]

    def _cmd_get_home_position(self, p: tuple[float, ...], now_ns: int) -> tuple[int, list[Any]]:
        return M.MAV_RESULT_ACCEPTED, [self._home_position(now_ns)]  # deprecated, still sent by MAVProxy

    # ------------------------------------------------------------------------------------------
    # Message builders

    def _autopilot_version(self) -> Any:
        caps = CAPABILITIES
        major, minor, patch = FIRMWARE_VERSION
        version = (major << 24) | (minor << 16) | (patch << 8) | M.FIRMWARE_VERSION_TYPE_DEV
        uid = 0xB11F_0000_0000_0000 | self.system_id
        return self.mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid)

    def _home_position(self, now_ns: int) -> Any:
        s = self.settings
        return self.mav.home_position_encode(
            round(s.home_lat_deg * 1e7), round(s.home_lon_deg * 1e7), round(s.home_alt_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, now_ns // 1000)

    def _heartbeat(self) -> Any:
        return self.mav.heartbeat_encode(vl.MAV_TYPE_AIRSHIP, vl.MAV_AUTOPILOT, self.base_mode,
                                         vl.CUSTOM_MODE_FORCE, self.system_status, 3)

    def _ground_velocity_ned(self) -> np.ndarray:
        x = self._state
        return R_world_body(x[9], x[10], x[11]) @ x[0:3] + self._wind

    def _build_stream(self, msg_id: int, now_ns: int, only_new: bool) -> Any:
        boot_ms = (now_ns // 1_000_000) & 0xFFFFFFFF
        x = self._state
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status(now_ns)
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = M.MAV_LANDED_STATE_ON_GROUND if self._ground_contact else M.MAV_LANDED_STATE_IN_AIR
            return self.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed)
        if msg_id == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            fx, fy, fz = self.force_command_body_n(now_ns)
            return self.mav.position_target_local_ned_encode(boot_ms, vl.FORCE_SETPOINT_FRAME,
                                                             vl.FORCE_SETPOINT_TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                             0.0, fx, fy, fz, 0.0, 0.0)
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            offset = self.settings.unix_time_offset_ns
            unix_us = 0 if offset == 0 else (offset + now_ns) // 1000
            return self.mav.system_time_encode(unix_us, boot_ms)
        if not self._have_plant:
            return None
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            return self.mav.attitude_encode(boot_ms, x[9], x[10], x[11], x[3], x[4], x[5])
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = quat_from_euler(x[9], x[10], x[11])
            return self.mav.attitude_quaternion_encode(boot_ms, q[0], q[1], q[2], q[3], x[3], x[4], x[5])
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            v = self._ground_velocity_ned()
            return self.mav.local_position_ned_encode(boot_ms, x[6], x[7], x[8], v[0], v[1], v[2])
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            s = self.settings
            lat, lon, alt = ned_to_geodetic(x[6], x[7], x[8], s.home_lat_deg, s.home_lon_deg, s.home_alt_m)
            v = self._ground_velocity_ned()
            hdg = round(math.degrees(x[11]) * 100) % 36000
            return self.mav.global_position_int_encode(
                boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(-x[8] * 1000),
                _clamp_i16(v[0] * 100), _clamp_i16(v[1] * 100), _clamp_i16(v[2] * 100), hdg)
        if msg_id == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            imu = self._imu
            if imu is None or (only_new and self._sent_stamp.get("imu") == imu.stamp_ns):
                return None
            self._sent_stamp["imu"] = imu.stamp_ns
            a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
            # the magnetometer rides along (fields_updated bits 6-8) when it has a reading not yet sent
            mag, updated, m = self._mag, 0b111111, (0.0, 0.0, 0.0)
            if mag is not None and self._sent_stamp.get("mag") != mag.stamp_ns:
                self._sent_stamp["mag"] = mag.stamp_ns
                m, updated = mag.field_frd_gauss, 0b111111111
            return self.mav.highres_imu_encode(imu.stamp_ns // 1000, a[0], a[1], a[2], g[0], g[1], g[2],
                                               m[0], m[1], m[2], 0.0, 0.0, 0.0, 20.0, updated, 0)
        if msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            gps = self._gps
            if gps is None or (only_new and self._sent_stamp.get("gps") == gps.stamp_ns):
                return None
            self._sent_stamp["gps"] = gps.stamp_ns
            return self._gps_raw_int(gps)
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
            alt_s = self._alt
            if alt_s is None or (only_new and self._sent_stamp.get("alt") == alt_s.stamp_ns):
                return None
            self._sent_stamp["alt"] = alt_s.stamp_ns
            min_cm, max_cm = round(alt_s.min_distance_m * 100), round(alt_s.max_distance_m * 100)
            valid = math.isfinite(alt_s.distance_m)
            # out of range / no echo: max + 1 cm and signal quality 1 ("invalid"), as the spec allows; nearer than
            # the minimum ("too close", on the ground): min - 1 cm, a valid reading below the span
            if valid and alt_s.distance_m < alt_s.min_distance_m:
                cur_cm = max(0, min_cm - 1)
            else:
                cur_cm = min(65535, round(alt_s.distance_m * 100)) if valid else max_cm + 1
            return self.mav.distance_sensor_encode(
                (alt_s.stamp_ns // 1_000_000) & 0xFFFFFFFF, min_cm, max_cm, cur_cm, M.MAV_DISTANCE_SENSOR_ULTRASOUND,
                0, M.MAV_SENSOR_ROTATION_PITCH_270, 255, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], 100 if valid else 1)
        return None

    def _gps_raw_int(self, gps: GpsFix) -> Any:
        has_fix = gps.fix_type >= 2 and math.isfinite(gps.lat_deg) and math.isfinite(gps.lon_deg)
        lat = round(gps.lat_deg * 1e7) if has_fix else 0
        lon = round(gps.lon_deg * 1e7) if has_fix else 0
        alt = round(gps.alt_m * 1000) if has_fix and math.isfinite(gps.alt_m) else 0
        vn, ve, _ = gps.vel_ned_m_s
        if has_fix and math.isfinite(vn) and math.isfinite(ve):
            vel = min(65534, round(math.hypot(vn, ve) * 100))
            cog = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000
        else:
            vel, cog = 65535, 65535
        # eph/epv are "HDOP/VDOP x 100"; we send the 1-sigma error in cm (a user-equivalent range error of
        # 1 m) and the exact accuracies in h_acc / v_acc (mm)
        eph = min(65534, round(gps.eph_m * 100)) if math.isfinite(gps.eph_m) else 65535
        epv = min(65534, round(gps.epv_m * 100)) if math.isfinite(gps.epv_m) else 65535
        h_acc = min(2**32 - 1, round(gps.eph_m * 1000)) if math.isfinite(gps.eph_m) else 0
        v_acc = min(2**32 - 1, round(gps.epv_m * 1000)) if math.isfinite(gps.epv_m) else 0
        sats = max(0, min(254, gps.satellites))
        return self.mav.gps_raw_int_encode(gps.valid_at_ns // 1000, max(0, min(8, gps.fix_type)), lat, lon, alt,
                                           eph, epv, vel, cog, sats, 0, h_acc, v_acc, 0, 0, 0)

    def _sys_status(self, now_ns: int) -> Any:
        present = SENSORS_PRESENT & ~self._absent_bits
        enabled = present & ~(M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _CONTROL_BITS)
        if self.armed:
            enabled |= M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _CONTROL_BITS
        health = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | NO_FAULT_BITS
        if self._sensor_healthy(self._imu_rx_ns, now_ns):
            health |= M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        gps_ok = self._sensor_healthy(self._gps_rx_ns, now_ns, _GPS_STALE_NS) and self._gps is not None \
            and self._gps.fix_type >= 3
        if gps_ok:
            health |= M.MAV_SYS_STATUS_SENSOR_GPS
        if self._sensor_healthy(self._alt_rx_ns, now_ns):
            health |= M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
        if self._sensor_healthy(self._mag_rx_ns, now_ns):
            health |= M.MAV_SYS_STATUS_SENSOR_3D_MAG
        if not self.failsafe:
            health |= _CONTROL_BITS
        if self.battery.remaining >= 0.15:
            health |= M.MAV_SYS_STATUS_SENSOR_BATTERY
        if self.armed or (self._prearm_problem(now_ns) is None):
            health |= M.MAV_SYS_STATUS_PREARM_CHECK  # "always healthy when armed"
        rejected_datagrams = sum(v for k, v in self.counters.items() if k in _DATAGRAM_ERRORS)
        b = self.battery
        return self.mav.sys_status_encode(
            present, enabled, health, 0, round(b.voltage_v * 1000), round(b.current_a * 100),
            round(b.remaining * 100), 0, min(65535, rejected_datagrams), min(65535, self.counters["failsafe_entries"]),
            min(65535, self.counters["setpoints_rejected"]), 0, 0)


_DATAGRAM_ERRORS = {"bad_prefix", "bad_crc", "bad_signature", "unsigned", "bad_length", "truncated",
                    "unknown_message", "bad_data"}


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _int_param(value: float) -> int | None:
    """A command parameter that must be an integer (message id); None if NaN, infinite or fractional."""
    if not math.isfinite(value) or value != round(value):
        return None
    return int(value)


MESSAGE_INTERVAL_ID_MAX = 65535
"""MESSAGE_INTERVAL.message_id is a uint16: a larger id cannot be reported (refused, not ACKed)."""


def _message_id_param(value: float) -> int | None:
    """A message id that MESSAGE_INTERVAL can carry (an integer in 0..65535); None otherwise."""
    msg_id = _int_param(value)
    if msg_id is None or not 0 <= msg_id <= MESSAGE_INTERVAL_ID_MAX:
        return None
    return msg_id


def _clamp_i16(value: float) -> int:
    return max(-32768, min(32767, round(value)))
