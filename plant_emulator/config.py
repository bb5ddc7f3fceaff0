"""The emulator's configuration: one frozen, validated dataclass, loadable from TOML.

``blimp.config.load_toml(EmulatorConfig, "emulator.toml")`` (or with ``section="emulator"``) reads
it; every field has a default, so an empty file is the default emulator: the thesis blimp as
system 1 sending to ``udpout:127.0.0.1:14540`` (PX4 SITL's layout, where MAVSDK listens with
``udpin://127.0.0.1:14540``), real-time clock, VICON markers on zenoh as ``blimp/blimp1/sensor/vicon``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from typing import Any

from blimp.config import ConfigError, load, overlay, require
from blimp.links import LinkUrl, parse_link_url
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.vehicle import VehicleDescription
from blimp.vehicle_link import DEFAULT_MAX_ABS_FORCE_N
from plant_emulator.sim import PlantConfig
from plant_emulator.vehicle import DEFAULT_RATES_HZ

CLOCKS = ("realtime", "lockstep")
ZENOH_MODES = ("peer", "client", "router")


LinkAddress = LinkUrl
"""A parsed link URL (:class:`blimp.links.LinkUrl`; the one grammar of every process)."""


@dataclass(frozen=True)
class TelemetryRatesConfig:
    """Default rate of each telemetry stream, Hz (0: off); the GCS can change them with SET_MESSAGE_INTERVAL."""

    heartbeat_hz: float = DEFAULT_RATES_HZ["HEARTBEAT"]
    sys_status_hz: float = DEFAULT_RATES_HZ["SYS_STATUS"]
    extended_sys_state_hz: float = DEFAULT_RATES_HZ["EXTENDED_SYS_STATE"]
    system_time_hz: float = DEFAULT_RATES_HZ["SYSTEM_TIME"]
    attitude_hz: float = DEFAULT_RATES_HZ["ATTITUDE"]
    attitude_quaternion_hz: float = DEFAULT_RATES_HZ["ATTITUDE_QUATERNION"]
    local_position_ned_hz: float = DEFAULT_RATES_HZ["LOCAL_POSITION_NED"]
    global_position_int_hz: float = DEFAULT_RATES_HZ["GLOBAL_POSITION_INT"]
    highres_imu_hz: float = DEFAULT_RATES_HZ["HIGHRES_IMU"]
    """Sends each new IMU sample, at most at this rate."""
    gps_raw_int_hz: float = DEFAULT_RATES_HZ["GPS_RAW_INT"]
    """Sends each new GPS fix, at most at this rate (keep it >= the GPS rate)."""
    distance_sensor_hz: float = DEFAULT_RATES_HZ["DISTANCE_SENSOR"]
    """Sends each new altimeter sample, at most at this rate."""
    position_target_local_ned_hz: float = DEFAULT_RATES_HZ["POSITION_TARGET_LOCAL_NED"]
    """The force the motors are commanded now (the setpoint echo)."""

    def as_rates(self) -> dict[str, float]:
        """Rates keyed by MAVLink message name."""
        return {name.removesuffix("_hz").upper(): float(getattr(self, name)) for name in self.__dataclass_fields__}

    def validate(self) -> None:
        for name, hz in self.as_rates().items():
            require(math.isfinite(hz) and 0.0 <= hz <= 1000.0, f"{name.lower()}_hz must be in [0, 1000], got {hz}")


@dataclass(frozen=True)
class EmulatorConfig:
    """The ``blimp emulator`` process: the plant, its MAVLink endpoint, its clock and its zenoh output."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    """Physics rate, seed, wind, sensors, home, start state."""
    airship: AirshipParams = THESIS_BLIMP
    """The airframe the emulator flies (model parameters; also settable live as BLMP_* parameters). Set
    from the vehicle description by :func:`emulator_config`; an ``[emulator.airship]`` table overrides
    single fields of it (a plant that differs from the model the ground station designs on)."""
    link_url: str = "udpout:127.0.0.1:14540"
    """MAVLink link: ``udpout:HOST:PORT`` sends to a GCS listening there (PX4 SITL layout);
    ``udpin:HOST:PORT`` listens there and answers whoever sends; ``tcpin:HOST:PORT`` a TCP server (a WiFi
    board), ``tcp:HOST:PORT`` a TCP client, ``serial:DEVICE:BAUD`` a serial port (:mod:`blimp.links`)."""
    system_id: int = 1
    """MAVLink system id of the vehicle."""
    component_id: int = 1
    """MAVLink component id (MAVSDK discovers autopilots on component 1 only)."""
    clock: str = "realtime"
    """``realtime``: physics paced to the wall clock; ``lockstep``: each control period waits for the
    period's force setpoint (deterministic, faster than real time)."""
    control_period_s: float = 0.1
    """Lockstep control period, s: physics advances this much per force setpoint (a whole number of
    physics steps)."""
    lockstep_wall_timeout_s: float = 0.25
    """Lockstep: advance anyway when no setpoint arrives within this wall time, so a silent GCS cannot
    hang the emulator and the (simulated-time) command-loss failsafe still fires."""
    command_timeout_s: float = 0.5
    """Command-loss failsafe timeout, s (parameter FS_CMD_TMO)."""
    recover_setpoints: int = 5
    """Consecutive valid setpoints that end a failsafe (parameter FS_RECOVER_N)."""
    max_abs_force_n: float = DEFAULT_MAX_ABS_FORCE_N
    """Setpoints beyond this force on an axis are rejected as garbage, N (parameter FS_FORCE_MAX)."""
    signing_key_file: str | None = None
    """File with the MAVLink 2 signing key (32 raw bytes or 64 hex digits); none: no signing."""
    signing_link_id: int = 0
    """Link id put in the vehicle's signatures."""
    vehicle_id: str = "blimp1"
    """Zenoh key space of this vehicle: ``blimp/<vehicle_id>/...``."""
    zenoh_enabled: bool = True
    """Publish the VICON markers on zenoh."""
    zenoh_mode: str = "peer"
    """Zenoh session mode: peer, client or router."""
    zenoh_connect: tuple[str, ...] = ()
    """Zenoh endpoints to connect to (e.g. ``tcp/127.0.0.1:7447``). Multicast scouting is always off."""
    zenoh_listen: tuple[str, ...] = ()
    """Zenoh endpoints to listen on."""
    zenoh_config_file: str | None = None
    """Zenoh JSON5 config file under the session (TLS, credentials; docs/security.md); none: zenoh defaults."""
    zenoh_publish_sensors: bool = False
    """Also publish IMU, GPS and altimeter samples on zenoh (normally the bridge does that from MAVLink)."""
    telemetry: TelemetryRatesConfig = field(default_factory=TelemetryRatesConfig)
    duration_s: float | None = None
    """Stop after this much simulated time, s (none: run until SIGINT/SIGTERM)."""
    status_period_s: float = 1.0
    """Wall-clock period of the one-line INFO status log, s (0: off)."""

    @property
    def link(self) -> LinkAddress:
        return parse_link_url(self.link_url)

    @property
    def steps_per_control_period(self) -> int:
        return round(self.control_period_s * self.plant.physics_rate_hz)

    def validate(self) -> None:
        try:
            parse_link_url(self.link_url)
        except ValueError as exc:
            raise ValueError(f"link_url: {exc}") from None
        require(1 <= self.system_id <= 255, f"system_id must be in [1, 255], got {self.system_id}")
        require(1 <= self.component_id <= 255, f"component_id must be in [1, 255], got {self.component_id}")
        require(self.clock in CLOCKS, f"clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        require(math.isfinite(self.control_period_s) and self.control_period_s > 0,
                f"control_period_s must be > 0, got {self.control_period_s}")
        steps = self.control_period_s * self.plant.physics_rate_hz
        require(steps >= 1 and abs(steps - round(steps)) < 1e-6,
                f"control_period_s ({self.control_period_s}) must be a whole number of physics steps "
                f"(1/{self.plant.physics_rate_hz} s)")
        require(math.isfinite(self.lockstep_wall_timeout_s) and 0.001 <= self.lockstep_wall_timeout_s <= 60,
                f"lockstep_wall_timeout_s must be in [0.001, 60], got {self.lockstep_wall_timeout_s}")
        require(0.05 <= self.command_timeout_s <= 10.0,
                f"command_timeout_s must be in [0.05, 10], got {self.command_timeout_s}")
        require(1 <= self.recover_setpoints <= 100,
                f"recover_setpoints must be in [1, 100], got {self.recover_setpoints}")
        require(1.0 <= self.max_abs_force_n <= 1000.0,
                f"max_abs_force_n must be in [1, 1000], got {self.max_abs_force_n}")
        require(0 <= self.signing_link_id <= 255, f"signing_link_id must be in [0, 255], got {self.signing_link_id}")
        require(bool(self.vehicle_id) and not any(c in self.vehicle_id for c in "/*$?# "),
                f"vehicle_id must be non-empty without / * $ ? # or spaces, got {self.vehicle_id!r}")
        require(self.zenoh_mode in ZENOH_MODES, f"zenoh_mode must be one of {', '.join(ZENOH_MODES)}, "
                f"got {self.zenoh_mode!r}")
        for key, endpoints in (("zenoh_connect", self.zenoh_connect), ("zenoh_listen", self.zenoh_listen)):
            for ep in endpoints:
                require("/" in ep, f"{key}: zenoh endpoint {ep!r} must look like tcp/HOST:PORT")
        require(self.duration_s is None or (math.isfinite(self.duration_s) and self.duration_s > 0),
                f"duration_s must be > 0, got {self.duration_s}")
        require(math.isfinite(self.status_period_s) and self.status_period_s >= 0,
                f"status_period_s must be >= 0, got {self.status_period_s}")
        _require_finite(self.plant, "plant")  # no plant setting means "infinite" (the airship's own checks differ)
        self.plant.validate()
        self.airship.validate()
        self.telemetry.validate()


def _require_finite(obj: object, path: str) -> None:
    """Every float in a (nested) config dataclass is finite; the error names the key path."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            _require_finite(getattr(obj, f.name), f"{path}.{f.name}")
    elif isinstance(obj, tuple):
        for i, v in enumerate(obj):
            _require_finite(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        require(math.isfinite(obj), f"{path} must be finite, got {obj}")


_MARKER_KEYS = ("marker_names", "marker_positions_frd_m")


def emulator_config(data: dict[str, Any], vehicle: VehicleDescription, section: str = "") -> EmulatorConfig:
    """The emulator config of the parsed table ``data`` for ``vehicle``: the airframe is the vehicle's
    with the ``airship`` table laid over it, the VICON markers are the vehicle's; validated, errors name
    the key as written (``emulator.airship.mass_kg``).

    Marker geometry in ``plant.sensors.vicon`` is refused: it is the vehicle's (``[vehicle.markers]``),
    so the emulator and the ground station's estimator cannot disagree.
    """
    def key(name: str) -> str:
        return f"{section}.{name}" if section else name

    rest = dict(data)
    vicon = rest.get("plant", {}).get("sensors", {}).get("vicon", {}) if isinstance(rest.get("plant"), dict) else {}
    if isinstance(vicon, dict):
        for name in _MARKER_KEYS:
            if name in vicon:
                raise ConfigError(f"{key('plant.sensors.vicon.' + name)}: the marker geometry is the vehicle's: "
                                  "set [vehicle.markers] in the --vehicle file")
    overrides = rest.pop("airship", {})
    if not isinstance(overrides, dict):
        raise ConfigError(f"{key('airship')}: expected a table, got {type(overrides).__name__}")
    airship = overlay(vehicle.airship, overrides, key("airship"))
    cfg = load(EmulatorConfig, rest, section)
    sensors = cfg.plant.sensors
    vicon_cfg = replace(sensors.vicon, marker_names=vehicle.markers.names,
                        marker_positions_frd_m=vehicle.markers.positions_frd_m)
    cfg = replace(cfg, airship=airship, plant=replace(cfg.plant, sensors=replace(sensors, vicon=vicon_cfg)))
    try:
        cfg.validate()
    except ValueError as exc:
        raise ConfigError(f"{section or 'emulator'}: {exc}") from None
    return cfg
