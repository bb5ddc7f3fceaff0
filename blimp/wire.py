"""The wire contract: every message that crosses a process boundary, its version and its zenoh key.

Encoding (one on the wire and in the log): UTF-8 JSON objects, compact separators, with two
envelope fields ``"_type"`` (class name) and ``"_v"`` (version). Floats that are NaN ("not
measured" / "not commanded") are written as ``null``. JSON was chosen because Foxglove and
MCAP read it with a JSON schema and no code generation, it is debuggable with any zenoh client,
and at this vehicle's rates (a few hundred messages per second) its cost is negligible; see
docs/architecture.md.

Key expressions: one key space per vehicle, ``blimp/<vehicle_id>/<topic>``, so a fleet shares one
router and ``blimp/<vehicle_id>/**`` records one vehicle.

Frames and units follow ``blimp.frames``: world NED and body FRD, SI units, stamps in ns.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import types
import typing
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar

from orjson import dumps as _fast_dumps  # the codec's fast writer and parser (same bytes: encode)
from orjson import loads as _fast_loads

Vec3 = tuple[float, float, float]

KEY_PREFIX = "blimp"


class SupervisorState(StrEnum):
    """``SupervisorStatus.state``: the supervisor's states (``gcs.supervisor`` has the transitions)."""

    DISARMED = "disarmed"
    ARMED = "armed"
    HOLD = "hold"
    FAILSAFE = "failsafe"
    ESTOP = "estop"
    LANDED = "landed"


class OperatorAction(StrEnum):
    """``OperatorCommand.action``."""

    ARM = "arm"
    DISARM = "disarm"
    ESTOP = "estop"
    RESET_ESTOP = "reset_estop"
    LAND = "land"
    SELECT_CONTROLLER = "select_controller"
    TAKE_LOCK = "take_lock"
    RELEASE_LOCK = "release_lock"
    OVERRIDE = "override"
    """Override the failed preflight item named in the argument for the next arm (``gcs.preflight``)."""


class TargetsAction(StrEnum):
    """``OperatorTargets.action``."""

    REPLACE = "replace"
    APPEND = "append"
    CLEAR = "clear"


class ReferenceMode(StrEnum):
    """``Reference.mode``: the thesis's speed mode [u, east, altitude] or position mode [north, east, altitude]."""

    SPEED = "speed"
    POSITION = "position"


class VehicleAction(StrEnum):
    """``VehicleCommand.action``."""

    ARM = "arm"
    DISARM = "disarm"


class AdvisoryCode(StrEnum):
    """``Advisory.active``: what the station warns of (``gcs.envelope`` raises them)."""

    WIND_BEYOND_ENVELOPE = "wind_beyond_envelope"
    OFF_REFERENCE = "off_reference"
    OFF_TARGET = "off_target"


class PreflightCheck(StrEnum):
    """``PreflightReport.names``: the items of the preflight check the supervisor runs before it arms
    (``gcs.preflight`` evaluates them; the dashboard shows one row and, when it fails, one override button each)."""

    LINK = "link"
    SIGNING = "signing"
    ESTIMATOR = "estimator"
    POSITION_FIX = "position_fix"
    BATTERY = "battery"
    GEOFENCE = "geofence"
    WIND = "wind"
    CONTROLLER_REVIEW = "controller_review"
    COMMAND_PATH = "command_path"


class PreflightResult(StrEnum):
    """``PreflightReport.results``."""

    PASS = "pass"
    FAIL = "fail"
    SKIP = "skip"


class WireError(ValueError):
    """A payload that does not decode to a valid message; the text says what was wrong."""


def key(vehicle_id: str, topic: str) -> str:
    """Zenoh key expression for ``topic`` of ``vehicle_id`` (e.g. ``blimp/b1/sensor/vicon``)."""
    if not vehicle_id or any(ch in vehicle_id for ch in "/*$?#"):
        raise ValueError(f"invalid vehicle id {vehicle_id!r}: must be non-empty without / * $ ? #")
    return f"{KEY_PREFIX}/{vehicle_id}/{topic}"


@dataclass(frozen=True)
class ViconMarkers:
    """Marker positions as a VICON DataStream bridge publishes them (pose is recovered by the consumer)."""

    TOPIC: ClassVar[str] = "sensor/vicon"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the frame was captured, ns (simulated time in lockstep runs)."""
    frame_number: int
    """VICON frame counter, increments by one per camera frame."""
    marker_names: tuple[str, ...]
    """Names of the markers, in the order of ``positions_ned_m``."""
    positions_ned_m: tuple[Vec3, ...]
    """Marker positions, world NED, m; NaN components mean the marker is occluded this frame.
    (The VICON bridge converts from VICON's z-up millimetres.)"""


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading (gyro and accelerometer), body FRD."""

    TOPIC: ClassVar[str] = "sensor/imu"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of the reading, ns."""
    gyro_frd_rad_s: Vec3
    """Angular rate, body FRD, rad/s (with bias and noise)."""
    accel_frd_m_s2: Vec3
    """Specific force, body FRD, m/s² (reads −g on z when level and still; with bias and noise)."""


@dataclass(frozen=True)
class GpsFix:
    """One GPS fix, as the receiver reports it (after its latency)."""

    TOPIC: ClassVar[str] = "sensor/gps"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the fix was output by the receiver, ns."""
    valid_at_ns: int
    """Time the fix refers to, ns (``stamp_ns`` minus the receiver latency)."""
    fix_type: int
    """0-1 no fix, 2 2-D, 3 3-D (MAVLink GPS_FIX_TYPE)."""
    lat_deg: float
    """Latitude, degrees (WGS-84)."""
    lon_deg: float
    """Longitude, degrees (WGS-84)."""
    alt_m: float
    """Altitude above mean sea level, m."""
    vel_ned_m_s: Vec3
    """Ground velocity, world NED, m/s."""
    eph_m: float
    """Horizontal position accuracy (1σ), m."""
    epv_m: float
    """Vertical position accuracy (1σ), m."""
    satellites: int
    """Satellites used."""


@dataclass(frozen=True)
class AltimeterSample:
    """Ultrasonic range to the ground, along the body z axis."""

    TOPIC: ClassVar[str] = "sensor/altimeter"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of the reading, ns."""
    distance_m: float
    """Measured range, m; NaN when beyond the maximum range, tilted or no echo. A value below
    ``min_distance_m`` means "closer than the minimum range" (the vehicle on or just above the ground), not
    a measured distance: ultrasonic sensors report that case as such."""
    min_distance_m: float
    """Shortest range the sensor reports, m."""
    max_distance_m: float
    """Longest range the sensor reports, m."""


@dataclass(frozen=True)
class MagnetometerSample:
    """One magnetometer reading, body FRD: the Earth's field plus the vehicle's own (hard-iron) field."""

    TOPIC: ClassVar[str] = "sensor/mag"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of the reading, ns."""
    field_frd_gauss: Vec3
    """Magnetic field, body FRD, gauss (MAVLink HIGHRES_IMU's xmag/ymag/zmag; with offset and noise)."""


@dataclass(frozen=True)
class HomePosition:
    """The vehicle's home (MAVLink HOME_POSITION), as the bridge hears it: where the vehicle says its NED origin is."""

    TOPIC: ClassVar[str] = "vehicle/home"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Vehicle time of the report, ns (HOME_POSITION ``time_usec``, else the vehicle's clock on arrival)."""
    lat_deg: float
    """Latitude, degrees (WGS-84)."""
    lon_deg: float
    """Longitude, degrees (WGS-84)."""
    alt_m: float
    """Altitude above mean sea level, m (HOME_POSITION ``altitude``; see ``blimp.geodesy`` on heights)."""


@dataclass(frozen=True)
class NedOrigin:
    """The geodetic point the ground station's world NED frame is anchored at (its home), and where it came from;
    published when it is set or changes and at 1 Hz."""

    TOPIC: ClassVar[str] = "gcs/home"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of this report (sensor time base), ns."""
    lat_deg: float
    """Latitude of the NED origin, degrees (WGS-84)."""
    lon_deg: float
    """Longitude of the NED origin, degrees (WGS-84)."""
    alt_m: float
    """Altitude of the NED origin (the ground at home) above mean sea level, m."""
    source: str
    """"vehicle" (its HOME_POSITION), "first_fix" (the first good 3-D GPS fix) or "config" (pinned in the gcs
    config)."""
    locked: bool
    """The vehicle is armed: a new home is refused until it is disarmed."""


@dataclass(frozen=True)
class StateEstimate:
    """The ground station's estimate of the vehicle state (what controllers and the UI see)."""

    TOPIC: ClassVar[str] = "gcs/estimate"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the estimate refers to, ns."""
    position_ned_m: Vec3
    """Centre-of-volume position, world NED, m."""
    velocity_ned_m_s: Vec3
    """Ground velocity, world NED, m/s."""
    attitude_rpy_rad: Vec3
    """ZYX Euler angles (roll, pitch, yaw), rad."""
    rates_frd_rad_s: Vec3
    """Body angular rates, body FRD, rad/s."""
    wind_ned_m_s: Vec3
    """Estimated wind, world NED, m/s (NaN: not estimated, treated as still air)."""
    position_std_m: Vec3
    """One-sigma position uncertainty per NED axis, m."""
    healthy: bool
    """False when the estimator has lost its sensors or diverged: do not fly on it."""
    source: str
    """What the estimate is built from: "vicon", "gps_imu", "truth" (simulation only)."""


@dataclass(frozen=True)
class Reference:
    """What the controller should track now (from guidance). NaN fields are not commanded."""

    TOPIC: ClassVar[str] = "gcs/reference"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the reference applies to, ns."""
    mode: str
    """"speed": the thesis's [u, east, altitude]; "position": [north, east, altitude] with heading."""
    u_m_s: float
    """Forward air speed along the body x axis, m/s (speed mode)."""
    north_m: float
    """Target north position, world NED, m (position mode)."""
    east_m: float
    """Target east position, world NED, m (the thesis's py)."""
    altitude_m: float
    """Target altitude above home, m (the thesis's pz; = -down)."""
    yaw_rad: float
    """Target heading, rad from north (NaN: the controller chooses, e.g. nose into the wind)."""
    velocity_ned_m_s: Vec3
    """Feed-forward ground velocity of the reference path, world NED, m/s (NaN: none)."""


@dataclass(frozen=True)
class ForceCommand:
    """The force the ground station commands (sent to the vehicle over MAVLink by the bridge)."""

    TOPIC: ClassVar[str] = "gcs/force_cmd"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the command was computed for, ns."""
    force_body_n: Vec3
    """Propulsive force, body FRD, N (main propeller Fx, Fz; tail Fy)."""
    controller: str
    """Name of the controller that produced it."""
    ok: bool
    """False when the controller could not produce a valid command (the supervisor then holds or stops)."""


@dataclass(frozen=True)
class VehicleAttitude:
    """The vehicle's own attitude estimate (MAVLink ATTITUDE), as the bridge forwards it."""

    TOPIC: ClassVar[str] = "vehicle/attitude"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the bridge received it, ns (ground-station clock; sim time in lockstep runs)."""
    attitude_rpy_rad: Vec3
    """ZYX Euler angles (roll, pitch, yaw), world NED to body FRD, rad."""
    rates_frd_rad_s: Vec3
    """Body angular rates, body FRD, rad/s."""


@dataclass(frozen=True)
class VehicleStatus:
    """The vehicle link as the bridge sees it: heartbeat, arming, failsafe, battery, rejected input."""

    TOPIC: ClassVar[str] = "vehicle/status"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of this report, ns."""
    link_ok: bool
    """True while heartbeats arrive within the link timeout."""
    heartbeat_age_s: float
    """Seconds since the last vehicle heartbeat (NaN: none yet)."""
    armed: bool
    """Vehicle reports MAV_MODE_FLAG_SAFETY_ARMED."""
    system_status: int
    """MAV_STATE of the last heartbeat (4 ACTIVE, 5 CRITICAL = the vehicle's own failsafe)."""
    failsafe: bool
    """The vehicle is in its command-loss failsafe (MAV_STATE_CRITICAL)."""
    battery_voltage_v: float
    """Battery voltage, V (NaN: not reported)."""
    battery_remaining_pct: float
    """Battery charge remaining, percent (NaN: not reported)."""
    last_statustext: str
    """Text of the last STATUSTEXT from the vehicle ("" if none)."""
    commands_sent: int
    """Force setpoints sent to the vehicle since the bridge started."""
    replay_refused: int
    """Force commands refused because they were marked as replay."""
    signing: bool
    """MAVLink 2 signing is on for this link."""


@dataclass(frozen=True)
class OperatorTargets:
    """An operator's edit of the target queue (the web UI, a script); guidance owns the queue."""

    TOPIC: ClassVar[str] = "operator/targets"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the operator sent it, ns."""
    operator: str
    """Who sent it (the holder of the control lock; others are ignored)."""
    action: str
    """"replace": the queue becomes ``points``; "append": ``points`` go to the end; "clear": empty it."""
    points_ned_m: tuple[Vec3, ...]
    """Target positions, world NED, m (down = -altitude)."""
    yaw_rad: tuple[float, ...]
    """Heading per target, rad from north (NaN: free, nose into the wind); same length as ``points_ned_m``."""


@dataclass(frozen=True)
class OperatorCommand:
    """An operator's command to the supervisor or the controller runner."""

    TOPIC: ClassVar[str] = "operator/command"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the operator sent it, ns."""
    operator: str
    """Who sent it (e-stop is obeyed from anyone; everything else only from the control-lock holder)."""
    action: str
    """"arm", "disarm", "estop", "reset_estop", "land", "select_controller", "take_lock", "release_lock",
    "override"."""
    argument: str
    """The controller name for "select_controller", the preflight item for "override"; "" otherwise."""


@dataclass(frozen=True)
class VehicleCommand:
    """The supervisor's order to the bridge, which turns it into MAVLink (COMMAND_LONG arm/disarm)."""

    TOPIC: ClassVar[str] = "gcs/vehicle_cmd"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time the supervisor decided it, ns."""
    action: str
    """"arm" or "disarm" (disarm also stops the motors at once)."""
    reason: str
    """Why (human readable, logged by the bridge)."""


@dataclass(frozen=True)
class SupervisorStatus:
    """The ground station's state: arming, failsafes, controller, guidance; published at 10 Hz and on change."""

    TOPIC: ClassVar[str] = "gcs/status"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of this report, ns."""
    state: str
    """Supervisor state: "disarmed", "armed", "hold", "failsafe", "estop", "landed"."""
    reason: str
    """Why the last transition happened (human readable)."""
    controller: str
    """Controller in use."""
    controllers: tuple[str, ...]
    """Controllers that can be selected."""
    review: tuple[str, ...]
    """Design-review verdict per selectable controller, same order: "pass", "warn" or "fail: why"."""
    controller_ok: bool
    """The last controller step succeeded."""
    solve_time_ms: float
    """Controller step time of the last step, ms."""
    deadline_misses: int
    """Controller steps that took longer than the control period."""
    estimate_age_s: float
    """Seconds since the last state estimate (NaN: none yet)."""
    estimator_healthy: bool
    """The estimator reports healthy."""
    link_ok: bool
    """The bridge reports the vehicle link up."""
    lock_holder: str
    """Operator holding the control lock ("" if free)."""
    active_target_ned_m: Vec3
    """Target being flown to, world NED, m (NaN: none)."""
    queue_ned_m: tuple[Vec3, ...]
    """Targets waiting after the active one, world NED, m."""
    predicted_ned_m: tuple[Vec3, ...]
    """The controller's predicted positions (MPC), world NED, m; empty if it predicts none."""
    replay: bool
    """The ground station is fed by a replay: it commands nothing."""


@dataclass(frozen=True)
class SimClock:
    """Simulated time of a lockstep emulator (so processes can follow simulated, not wall, time)."""

    TOPIC: ClassVar[str] = "sim/clock"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Simulated time, ns."""
    real_time_factor: float
    """Simulated seconds per wall second over the last report."""


@dataclass(frozen=True)
class Advisory:
    """The station's warnings that the vehicle may not do what it was asked (the wind beyond what it holds,
    blown off its reference); published on every change and at 1 Hz while one is raised."""

    TOPIC: ClassVar[str] = "gcs/advisory"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of this report, ns."""
    active: tuple[str, ...]
    """Advisories raised now (:class:`AdvisoryCode` values); empty: all clear."""
    text: str
    """One sentence for the operator ("" when all clear)."""
    wind_m_s: float
    """Horizontal wind speed estimated, m/s (NaN: no estimate)."""
    holdable_wind_m_s: float
    """The highest steady wind the vehicle holds a point in, m/s."""
    off_reference_m: float
    """Distance from guidance's reference point, m (NaN: not flying)."""


@dataclass(frozen=True)
class PreflightReport:
    """The preflight check the supervisor runs before it arms, item by item (parallel tuples, one entry per
    item, in :class:`PreflightCheck` order); published at 1 Hz, on every change and on every arm or override
    request. A message of its own (not fields of ``SupervisorStatus``) so that logs written before it decode."""

    TOPIC: ClassVar[str] = "gcs/preflight"
    VERSION: ClassVar[int] = 1
    stamp_ns: int
    """Time of the evaluation, ns."""
    names: tuple[str, ...]
    """Item names (:class:`PreflightCheck` values)."""
    results: tuple[str, ...]
    """"pass", "fail" or "skip" (not applicable or not measurable) per item."""
    measured: tuple[str, ...]
    """What was measured, with its unit (e.g. "12.41 V, 96 %"), per item."""
    limits: tuple[str, ...]
    """The limit it is held to, with its unit (e.g. ">= 40 %"), per item."""
    reasons: tuple[str, ...]
    """One line per item: why it passes, fails or was skipped."""
    overridable: tuple[bool, ...]
    """The operator may override this item when it fails (link, estimator, geofence and the controller
    review may not: the supervisor cannot fly without them)."""
    overridden_by: tuple[str, ...]
    """The operator whose override of this item stands for the next arm ("" if none)."""
    armable: bool
    """No item fails without a standing override."""
    summary: str
    """One sentence: "all items pass" or which fail."""


SensorMessage = ViconMarkers | ImuSample | GpsFix | AltimeterSample | MagnetometerSample
MESSAGE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (ViconMarkers, ImuSample, GpsFix, AltimeterSample, MagnetometerSample, StateEstimate, Reference,
                ForceCommand, VehicleAttitude, VehicleStatus, OperatorTargets, OperatorCommand, VehicleCommand,
                SupervisorStatus, SimClock, Advisory, HomePosition, NedOrigin, PreflightReport)
}


# ----------------------------------------------------------------------------------------------
# Codec


def _to_json(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else (None if math.isnan(value) else _inf_error(value))
    if isinstance(value, tuple | list):
        return [_to_json(v) for v in value]
    return value


def _inf_error(value: float) -> None:
    raise WireError(f"cannot encode infinite float {value!r}")


def encode_reference(msg: Any) -> bytes:
    """The codec's definition (the bytes every log so far holds): each field through ``_to_json``, then
    the standard library's compact JSON. :func:`encode` must give the same bytes (``blimp bench wire``,
    tests/test_wire_codec.py); kept as the peer they are checked and measured against."""
    if type(msg).__name__ not in MESSAGE_TYPES:
        raise WireError(f"not a wire message: {type(msg).__name__}")
    body: dict[str, Any] = {"_type": type(msg).__name__, "_v": msg.VERSION}
    for f in dataclasses.fields(msg):
        body[f.name] = _to_json(getattr(msg, f.name))
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()



_INF, _NINF = math.inf, -math.inf
_ENCODERS: dict[type, tuple[dict[str, Any], int, tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {}


def _encode_plan(cls: type) -> tuple[dict[str, Any], int, tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """The envelope and the fields that may hold an infinity (which orjson would write as null): floats,
    tuples of floats, tuples of tuples of floats."""
    if cls.__name__ not in MESSAGE_TYPES:
        raise WireError(f"not a wire message: {cls.__name__}")
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    kinds: dict[str, list[str]] = {"float": [], "floats": [], "nested": []}
    for f in fields:
        tp = hints[f.name]
        args = typing.get_args(tp)
        if tp is float:
            kinds["float"].append(f.name)
        elif float in args:
            kinds["floats"].append(f.name)
        elif any(float in typing.get_args(a) for a in args):
            kinds["nested"].append(f.name)
    plan = ({"_type": cls.__name__, "_v": cls.VERSION}, len(fields),  # type: ignore[attr-defined]
            tuple(kinds["float"]), tuple(kinds["floats"]), tuple(kinds["nested"]))
    _ENCODERS[cls] = plan
    return plan


def encode(msg: Any) -> bytes:
    """Serialise a message of this module to its wire bytes.

    The bytes are :func:`encode_reference`'s, the stdlib JSON writer's (the bytes of every log so far).
    orjson writes the fields as they are (NaN as null, as the reference does) when no field holds an
    infinity (refused) and :func:`_same_as_stdlib` is sure it wrote the same bytes; anything else is
    written by :func:`encode_reference` (docs/architecture.md, "Wire codec")."""
    header, n, floats, vectors, nested = _ENCODERS.get(type(msg)) or _encode_plan(type(msg))
    try:
        d = msg.__dict__
        finite = len(d) == n
        for k in floats:
            v = d[k]
            finite = finite and v != _INF and v != _NINF
        for k in vectors:
            v = d[k]
            finite = finite and _INF not in v and _NINF not in v
        for k in nested:
            for v in d[k]:
                finite = finite and _INF not in v and _NINF not in v
        if finite:
            out: bytes = _fast_dumps({**header, **d})
            if _same_as_stdlib(out):
                return out
    except Exception:  # integers beyond 64 bits, lone surrogates, odd values: the reference writes them
        pass
    return encode_reference(msg)


def _same_as_stdlib(out: bytes) -> bool:
    """Whether orjson's bytes ``out`` are certainly the stdlib writer's. orjson differs only in floats below
    1e-4 (``0.00001``, ``1.5e-7`` for ``1e-05``, ``1.5e-07``) and non-ASCII or DEL characters (raw, not
    ``\\uXXXX``); each leaves a trace, ``e-``, ``0.0000`` or a byte above 0x7e, and such bytes are written
    again by the stdlib (a string that merely contains ``e-`` is written twice, never wrong). Four substring
    scans, not a regular expression: ``re`` took 2.2 us a VICON frame, two thirds of its encoding."""
    return not (b"e-" in out or b"0.0000" in out or b"\x7f" in out or not out.isascii())


def _from_json(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is float:
        if value is None:
            return math.nan
        if isinstance(value, _JsonConstant):
            raise WireError(f"{where}: {value.text} is not JSON (NaN travels as null; infinities are refused)")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise WireError(f"{where}: expected a number, got {type(value).__name__}")
        try:
            number = float(value)
        except OverflowError:
            raise WireError(f"{where}: number {str(value)[:20]}... is too large") from None
        if not math.isfinite(number):
            raise WireError(f"{where}: {number} is not a finite number")
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise WireError(f"{where}: expected an integer, got {type(value).__name__}")
        if not -(2**63) <= value < 2**63:
            raise WireError(f"{where}: integer {str(value)[:20]}... outside the 64-bit range")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise WireError(f"{where}: expected a string, got {type(value).__name__}")
        if not value.isascii():
            try:
                value.encode("utf-8")
            except UnicodeEncodeError:
                raise WireError(f"{where}: string is not valid Unicode (lone surrogate)") from None
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise WireError(f"{where}: expected true/false, got {type(value).__name__}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise WireError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            if len(value) > 10_000:
                raise WireError(f"{where}: list of {len(value)} items is too long")
            return tuple(_from_json(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise WireError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(_from_json(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (typing.Union, types.UnionType):
        raise WireError(f"{where}: union fields are not supported by the codec")
    raise WireError(f"{where}: unsupported field type {tp!r}")


_HINTS: dict[type, dict[str, Any]] = {}


class _JsonConstant:
    """What the decoder makes of the non-JSON literals NaN, Infinity and -Infinity (refused per field)."""

    def __init__(self, text: str) -> None:
        self.text = text


class _NeedsReferenceError(Exception):
    """The fast decoder met something it does not handle alone: the reference decoder decides."""


def _fast_float(v: Any) -> float:
    t = type(v)
    if t is float:
        if v - v == 0.0:
            return v
        raise _NeedsReferenceError
    if v is None:
        return math.nan
    if t is int and -(2**63) <= v < 2**64:
        return float(v)
    raise _NeedsReferenceError


def _fast_int(v: Any) -> int:
    if type(v) is int and -(2**63) <= v < 2**63:
        return v
    raise _NeedsReferenceError


def _fast_str(v: Any) -> str:
    if type(v) is str and v.isascii():
        return v
    raise _NeedsReferenceError


def _fast_bool(v: Any) -> bool:
    if type(v) is bool:
        return v
    raise _NeedsReferenceError


def _field_decoder(tp: Any) -> Any:
    """``JSON value -> field value`` that accepts only what :func:`_from_json` accepts, with its result,
    and raises :class:`_NeedsReferenceError` for everything else (errors are the reference decoder's to word)."""
    simple = {float: _fast_float, int: _fast_int, str: _fast_str, bool: _fast_bool}
    if tp in simple:
        return simple[tp]
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            item = _field_decoder(args[0])

            def many(v: Any) -> tuple[Any, ...]:
                if type(v) is not list or len(v) > 10_000:
                    raise _NeedsReferenceError
                return tuple([item(x) for x in v])
            return many
        items = tuple(_field_decoder(a) for a in args)
        n = len(items)

        def fixed(v: Any) -> tuple[Any, ...]:
            if type(v) is not list or len(v) != n:
                raise _NeedsReferenceError
            return tuple([f(x) for f, x in zip(items, v, strict=True)])
        return fixed

    def unsupported(v: Any) -> Any:
        raise _NeedsReferenceError
    return unsupported


_DECODERS: dict[type, tuple[int, frozenset[str], tuple[tuple[str, Any], ...]]] = {}


def decode(payload: bytes | bytearray | memoryview, expected: type | None = None) -> Any:
    """Parse wire bytes into a message; raise :class:`WireError` saying what was wrong.

    orjson parses and a per-type compiled walk checks the fields; anything that walk does not accept as
    it is (any error, NaN literals, huge numbers, non-ASCII text, ...) goes to :func:`decode_reference`,
    so messages and errors are the reference decoder's, only faster."""
    if type(payload) is bytes and len(payload) <= 1_000_000:
        try:
            body = _fast_loads(payload)
            cls = MESSAGE_TYPES[body["_type"]]
            plan = _DECODERS.get(cls)
            if plan is None:
                hints = typing.get_type_hints(cls)
                fields = tuple((f.name, _field_decoder(hints[f.name])) for f in dataclasses.fields(cls))
                plan = _DECODERS[cls] = (cls.VERSION, frozenset(n for n, _ in fields) | {"_type", "_v"},  # type: ignore[attr-defined]
                                         fields)
            version, names, fields = plan
            if (expected is None or cls is expected) and type(body["_v"]) is int and body["_v"] == version \
                    and len(body) == len(names) and all(k in names for k in body):
                return cls(**{n: conv(body[n]) for n, conv in fields})
        except Exception:  # _NeedsReferenceError, orjson's JSONDecodeError, KeyError, TypeError: the reference decides
            pass
    return decode_reference(payload, expected)


def decode_reference(payload: bytes | bytearray | memoryview, expected: type | None = None) -> Any:
    """The decoder's definition: the standard library's JSON and :func:`_from_json` per field, with the
    errors that name what was wrong. :func:`decode` gives the same messages, faster."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise WireError(f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > 1_000_000:
        raise WireError(f"payload of {len(payload)} bytes exceeds the 1 MB limit")
    try:
        body = json.loads(bytes(payload), parse_constant=_JsonConstant)
    except ValueError as exc:  # JSONDecodeError, bad UTF-8, integers of more than 4300 digits
        raise WireError(f"payload is not JSON: {exc}") from None
    except RecursionError:
        raise WireError("payload is not JSON: nested too deeply") from None
    if not isinstance(body, dict):
        raise WireError("payload is not a JSON object")
    type_name = body.get("_type")
    cls = MESSAGE_TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        raise WireError(f"unknown message type {type_name!r}")
    if expected is not None and cls is not expected:
        raise WireError(f"expected {expected.__name__}, got {type_name}")
    version = body.get("_v")
    if type(version) is not int or version != cls.VERSION:  # type: ignore[attr-defined]
        raise WireError(f"{type_name}: unsupported version {version!r} (this build speaks {cls.VERSION})")  # type: ignore[attr-defined]
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in body:
            raise WireError(f"{type_name}: missing field {f.name!r}")
        kwargs[f.name] = _from_json(body[f.name], hints[f.name], f"{type_name}.{f.name}")
    unknown = set(body) - {f.name for f in dataclasses.fields(cls)} - {"_type", "_v"}
    if unknown:
        raise WireError(f"{type_name}: unknown fields {sorted(unknown)}")
    return cls(**kwargs)


def json_schema(cls: type) -> dict[str, Any]:
    """JSON schema of a message type (registered with each MCAP channel), built from the dataclass."""
    hints = typing.get_type_hints(cls)

    def schema_of(tp: Any) -> dict[str, Any]:
        if tp is float:
            return {"type": ["number", "null"]}
        if tp is int:
            return {"type": "integer"}
        if tp is str:
            return {"type": "string"}
        if tp is bool:
            return {"type": "boolean"}
        if typing.get_origin(tp) is tuple:
            args = typing.get_args(tp)
            if len(args) == 2 and args[1] is Ellipsis:
                return {"type": "array", "items": schema_of(args[0])}
            return {"type": "array", "prefixItems": [schema_of(a) for a in args], "minItems": len(args),
                    "maxItems": len(args)}
        raise TypeError(tp)

    docs = _field_docs(cls)
    props: dict[str, Any] = {"_type": {"const": cls.__name__}, "_v": {"const": cls.VERSION}}  # type: ignore[attr-defined]
    for f in dataclasses.fields(cls):
        props[f.name] = {**schema_of(hints[f.name]), "description": docs.get(f.name, "")}
    return {"title": cls.__name__, "description": (cls.__doc__ or "").strip(), "type": "object",
            "properties": props, "required": list(props)}


@functools.cache
def _field_docs(cls: type) -> dict[str, str]:
    """Field docstrings (the string literal after each field) from the class source (read once per class: parsing
    the module's source was a fifth of writing a campaign flight's log). Read only, never changed."""
    import ast
    import inspect

    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for a, b in itertools.pairwise(body):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs
