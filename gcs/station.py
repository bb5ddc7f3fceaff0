"""The ground station as one pure composition: messages in -> messages out, no I/O.

:class:`Station` wires the VICON estimator (``gcs.estimator``) and the wind observer
(``gcs.wind_estimator``), guidance (``gcs.guidance``), the controller runner (``gcs.runner``) and the
supervisor (``gcs.supervisor``). The process (``gcs.process``) hands it every decoded sample with the
time it arrived on the *station clock* and calls :meth:`Station.tick` once per control period; each
call returns the messages to publish as ``(topic, message)`` pairs (a ``blimp.wire`` message, or
``bytes`` for the Foxglove topics).

Clocks. The station clock is whatever the process uses: monotonic ns in real time, simulated ns
(the sensors' own stamps) in lockstep. Sensor stamps live in the vehicle's time base; the station
keeps the offset of the newest VICON frame (stamp − arrival) and stamps everything it publishes in
the sensor time base (``now + offset``), so estimates line up with the VICON frames in a log.
The estimate's age is the station-clock time since the last VICON frame that gave a healthy
estimate, so a VICON outage is seen whichever clock drives the ticks.

Home (outdoors, ``estimator_source = "gps_imu"``): the NED origin is ``[gcs.gps] home`` (``gcs.gps_estimator``):
the vehicle's HOME_POSITION (:meth:`Station.on_home`, from the bridge's ``vehicle/home``), the first good fix,
or pinned. Where it came from is noted in the events and published as :class:`~blimp.wire.NedOrigin` on
``gcs/home`` (on change and at 1 Hz); a new home resets the position filter while disarmed and is refused, and
noted, while the vehicle is armed, arming or in a hold or failsafe.

Replay: once any input sample carries the replay attachment, the station publishes no
``ForceCommand`` and no ``VehicleCommand`` and reports ``SupervisorStatus.replay``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from blimp import wire
from blimp.config import require
from blimp.frames import FloatArray
from blimp.geodesy import geodetic_to_ned
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.vehicle import THESIS_VEHICLE, VehicleDescription
from blimp.wire import (
    Advisory,
    AltimeterSample,
    ForceCommand,
    GpsFix,
    HomePosition,
    ImuSample,
    MagnetometerSample,
    NedOrigin,
    OperatorCommand,
    OperatorTargets,
    PreflightReport,
    StateEstimate,
    SupervisorStatus,
    VehicleCommand,
    VehicleStatus,
    ViconMarkers,
)
from controllers.base import Controller
from gcs import foxglove
from gcs.arbitration import ForceSource, arbitrate
from gcs.attitude_guard import AttitudeGuard, AttitudeGuardConfig
from gcs.envelope import Envelope, EnvelopeConfig
from gcs.estimator import ViconEstimator, ViconEstimatorConfig
from gcs.gps_estimator import GpsImuConfig, GpsImuEstimator
from gcs.guidance import NAN3, Guidance, GuidanceConfig
from gcs.preflight import PreflightInputs, PreflightItem
from gcs.preflight import evaluate as evaluate_preflight
from gcs.preflight import report as preflight_report
from gcs.runner import ControllerRunner, RunnerConfig, RunnerStep, review_verdict
from gcs.supervisor import (
    ARMED,
    DISARMED,
    ESTOP,
    FAILSAFE,
    FLYING,
    HOLD,
    Decision,
    Inputs,
    Supervisor,
    SupervisorConfig,
)
from gcs.wind_estimator import WindEstimator, WindEstimatorConfig

log = logging.getLogger(__name__)

CLOCKS = ("realtime", "sim")
WIND_FLOOR_MARGIN_M = 0.1
"""The wind filter holds while the hull is within ground contact plus this of the floor (the floor's
reaction, and the lift-off law's force, are not in its model), m."""
WIND_LIFT_OFF_SETTLE_S = 2.0
"""... and for this long after it left that height (the lift-off transient made up 0.5-1 m/s of wind), s."""
LIFT_OFF_RAMP_AFTER_S = 1.0
"""A lift-off still on the floor after this long has its force raised (``lift_off_ramp_n_s``), s..."""
LIFT_OFF_CLIMB_M_S = 0.05
"""... while the hull climbs slower than this (estimated), m/s; a reference climbing faster than this lifts
the hull off (guidance's reference starts its climb from rest), m/s."""
PREFLIGHT_PERIOD_S = 1.0
"""The preflight report (``gcs/preflight``) is published this often, and on every change, s."""
Output = tuple[str, Any]
"""(topic, message): a blimp.wire message, or bytes for a Foxglove topic."""


@dataclass(frozen=True)
class GcsConfig:
    """Everything ``blimp gcs`` reads from ``config/gcs.toml`` (a ``[gcs]`` table)."""

    vehicle_id: str = "blimp1"
    """Key space blimp/<vehicle_id>/..."""
    controller: str = "pid"
    """Controller flown at start."""
    controllers: tuple[str, ...] = ("pid", "smc", "mpc", "tvmpc")
    """Controllers built at start (selectable at run time); must include ``controller`` and the fallback."""
    clock: str = "realtime"
    """"realtime" (monotonic pacing) or "sim" (step when the sensor stamps cross each control period)."""
    status_rate_hz: float = 10.0
    """SupervisorStatus rate, Hz (and on every transition)."""
    scene_rate_hz: float = 2.0
    """Foxglove SceneUpdate rate, Hz (pose and transforms go with every estimate)."""
    foxglove: bool = False
    """Also publish the old Foxglove JSON topics ``foxglove/*`` (vehicle-time stamps, skeleton schemas). Off:
    Foxglove's own channels come from the wire, in the recorder and in ``blimp foxglove`` (docs/foxglove.md)."""
    use_imu: bool = False
    """Feed the gyro (sensor/imu) to the VICON filter (holds attitude through occlusions). Off by default:
    IMU (through the bridge) and VICON (direct) can arrive out of stamp order, and the filter takes samples
    in stamp order only (there is no reordering buffer)."""
    sim_watchdog_s: float = 1.0
    """Clock "sim": wall seconds without any sensor sample before the clock follows the wall clock."""
    sim_vicon_period_s: float = 0.01
    """Clock "sim": the VICON frame interval. A control period's tick fires on its last frame (stamp at
    least the period's end minus this), so the lockstep emulator gets that period's command at once."""
    ground_contact_m: float = 0.15
    """Below this height above the ground (``guidance.ground_down_m``) the hull is taken to rest on the
    floor: the station sits still or lifts off on the trim force (``lift_off_margin_n``) instead of running
    the controller, whose integrators and disturbance observer would wind up against the floor, m."""
    lift_off_margin_n: float = 0.8
    """Lift-off: straight-up force beyond the hover trim's magnitude while the hull rests on the floor and
    the reference climbs (slew-limited like every command), N. The emulated floor holds the hull until
    about 2.5 N (0.65 N beyond the net weight): the pitching pendulum presses it down."""
    lift_off_ramp_n_s: float = 0.5
    """... growing at this rate while the hull stays on the floor, not climbing, after ``LIFT_OFF_RAMP_AFTER_S``
    (a hull heavier than its model, a floor that holds it), up to the force limit, N/s."""
    predicted_points: int = 20
    """MPC predicted positions published in the status (subsampled from the horizon)."""
    vehicle: VehicleDescription = THESIS_VEHICLE
    """The vehicle (``blimp.vehicle``, from ``--vehicle FILE``, not from the gcs file): the controllers, the
    hover trim and the wind filter are built on its airframe and the estimator fits its markers
    (:func:`make_station`); the same file the emulator flies, e.g. ``config/vehicle-finned.toml``."""
    estimator_source: str = "vicon"
    """"vicon" (the lab: markers on sensor/vicon) or "gps_imu" (outdoors: sensor/gps, sensor/imu, sensor/altimeter)."""
    gps: GpsImuConfig = field(default_factory=GpsImuConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    """When the station warns that the wind or the vehicle's position says a target may not be held."""
    attitude_guard: AttitudeGuardConfig = field(default_factory=AttitudeGuardConfig)
    """The controllers' side force may not pump the roll pendulum past its limit (``gcs.attitude_guard``)."""
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    estimator: ViconEstimatorConfig = field(default_factory=ViconEstimatorConfig)
    wind: WindEstimatorConfig = field(default_factory=WindEstimatorConfig)
    controller_settings: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Controller name (``controllers.registry.REGISTRY``) -> its settings table, laid over the registry's
    preset when the controller is built (``build_controller(name, params, table)``). In the file these are
    ``[gcs.pid]``, ``[gcs.smc]``, ``[gcs.mpc]``, ``[gcs.tvmpc]`` ... (what ``blimp tune pid --out`` writes);
    :func:`load_config` checks each by building its config, so a bad key fails at load naming it
    ("unknown key 'kp_x' in gcs.pid")."""

    @property
    def airship(self) -> AirshipParams:
        """The vehicle's airframe (the model the controllers are built on)."""
        return self.vehicle.airship

    def validate(self) -> None:
        wire.key(self.vehicle_id, "x")  # raises naming the bad id
        require(all(r <= v for r, v in zip(self.runner.force_limit_n, self.vehicle.force_limit_n, strict=True)),
                f"runner.force_limit_n {self.runner.force_limit_n} exceeds the vehicle's force limit "
                f"{self.vehicle.force_limit_n} (vehicle.airship.force_limit_n)")
        require(math.isfinite(self.ground_contact_m) and 0 <= self.ground_contact_m <= 1,
                f"ground_contact_m must be in [0, 1], got {self.ground_contact_m}")
        require(math.isfinite(self.lift_off_margin_n) and 0 <= self.lift_off_margin_n <= 2,
                f"lift_off_margin_n must be in [0, 2] N, got {self.lift_off_margin_n}")
        require(math.isfinite(self.lift_off_ramp_n_s) and 0 <= self.lift_off_ramp_n_s <= 10,
                f"lift_off_ramp_n_s must be in [0, 10] N/s, got {self.lift_off_ramp_n_s}")
        require(self.estimator_source in ("vicon", "gps_imu"),
                f"estimator_source must be vicon or gps_imu, got {self.estimator_source!r}")
        require(self.clock in CLOCKS, f"clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        require(len(self.controllers) > 0, "controllers must name at least one controller")
        require(len(set(self.controllers)) == len(self.controllers), f"controllers has duplicates: {self.controllers}")
        require(self.controller in self.controllers,
                f"controller {self.controller!r} is not in controllers {list(self.controllers)}")
        require(self.runner.fallback in self.controllers,
                f"runner.fallback {self.runner.fallback!r} is not in controllers {list(self.controllers)}")
        require(math.isfinite(self.status_rate_hz) and 0.5 <= self.status_rate_hz <= 50,
                f"status_rate_hz must be in [0.5, 50], got {self.status_rate_hz}")
        require(math.isfinite(self.scene_rate_hz) and 0.1 <= self.scene_rate_hz <= 50,
                f"scene_rate_hz must be in [0.1, 50], got {self.scene_rate_hz}")
        require(math.isfinite(self.sim_watchdog_s) and 0.05 <= self.sim_watchdog_s <= 60,
                f"sim_watchdog_s must be in [0.05, 60], got {self.sim_watchdog_s}")
        require(math.isfinite(self.sim_vicon_period_s) and 0 <= self.sim_vicon_period_s <= 0.1,
                f"sim_vicon_period_s must be in [0, 0.1], got {self.sim_vicon_period_s}")
        require(0 <= self.predicted_points <= 200, f"predicted_points must be in [0, 200], got {self.predicted_points}")


_VEHICLE_KEYS = {"vehicle": "the vehicle description is its own file: --vehicle FILE",
                 "airship": "the airframe is the vehicle's: [vehicle.airship] in the --vehicle file"}
_MARKER_KEYS = ("marker_names", "marker_positions_frd_m")


def with_vehicle(config: GcsConfig, vehicle: VehicleDescription) -> GcsConfig:
    """``config`` for ``vehicle``: its description, and the estimator fitting its marker geometry."""
    return replace(config, vehicle=vehicle, estimator=config.estimator.with_vehicle(vehicle))


def load_config(path: str | None = None, **overrides: Any) -> GcsConfig:
    """The config from a TOML file (a ``[gcs]`` table or top-level keys), then overrides (``vehicle=`` a
    :class:`blimp.vehicle.VehicleDescription`, default the thesis blimp), validated; the estimator's marker
    geometry is the vehicle's.

    Tables named like a controller of ``controllers.registry.REGISTRY`` (``[gcs.pid]``, ``[gcs.mpc]``, ...) go
    to :attr:`GcsConfig.controller_settings`, each checked by building its config on the vehicle's airframe.
    Raises :class:`blimp.config.ConfigError` naming a missing, unknown or out-of-range key, or one that
    belongs in the vehicle file.
    """

    from blimp.config import ConfigError, load, read_table

    data: dict[str, Any] = read_table(path, "gcs")[0] if path is not None else {}
    for name, why in _VEHICLE_KEYS.items():
        if name in data:
            raise ConfigError(f"gcs.{name}: {why}")
    est = data.get("estimator")
    for name in _MARKER_KEYS:
        if isinstance(est, dict) and name in est:
            raise ConfigError(f"gcs.estimator.{name}: the marker geometry is the vehicle's: "
                              "[vehicle.markers] in the --vehicle file")
    settings = _controller_tables(data)
    cfg = load(GcsConfig, {k: v for k, v in data.items() if k not in settings}, "gcs")
    cfg = replace(cfg, **overrides)
    cfg = with_vehicle(cfg, cfg.vehicle)
    if settings:
        from controllers.registry import controller_config

        for name, table in settings.items():  # raises ConfigError naming gcs.<name>.<key>
            controller_config(name, cfg.airship, table, path=f"gcs.{name}")
        # an empty table flies the preset, as no table does (config/gcs.toml loads to the defaults)
        cfg = replace(cfg, controller_settings={k: v for k, v in settings.items() if v})
    try:
        cfg.validate()
    except ValueError as exc:
        raise ConfigError(f"gcs: {exc}") from None
    return cfg


def _controller_tables(data: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``[gcs.<controller>]`` tables of a ``[gcs]`` table (keys named like a registry entry)."""
    from blimp.config import ConfigError
    from controllers.registry import REGISTRY

    if "controller_settings" in data:
        raise ConfigError("gcs.controller_settings: write one table per controller instead, [gcs.pid], [gcs.mpc], ...")
    fields = set(GcsConfig.__dataclass_fields__)
    tables: dict[str, dict[str, Any]] = {}
    for key, value in data.items():
        if key in fields:
            continue
        if key in REGISTRY:
            if not isinstance(value, dict):
                raise ConfigError(f"gcs.{key}: expected a table of {key} settings ([gcs.{key}]), got {value!r}")
            tables[key] = value
        elif isinstance(value, dict):
            settable = ", ".join(sorted(fields - {"controller_settings"}))
            raise ConfigError(f"unknown table [gcs.{key}]: neither a gcs setting ({settable}) nor a controller "
                              f"({', '.join(REGISTRY)})")
    return tables


def trim_force_body_n(params: AirshipParams = THESIS_BLIMP) -> FloatArray:
    """The hover trim force (level, still air), body FRD, N: what "hold" applies."""
    from blimp.linearize import hover_trim
    from blimp.model import AirshipModel

    return np.asarray(hover_trim(AirshipModel(params)).u, dtype=float)


def build_runner(config: GcsConfig, params: AirshipParams = THESIS_BLIMP,
                 build: Callable[[str], Controller] | None = None,
                 review: Callable[[str, Controller], str] | None = None) -> ControllerRunner:
    """Build every configured controller, review it, and the runner around them (CPU only, seconds for MPC)."""
    if build is None:
        from controllers.registry import build_controller

        def build(name: str) -> Controller:
            return build_controller(name, params, config.controller_settings.get(name))

    controllers: dict[str, Controller] = {}
    reviews: dict[str, str] = {}
    for name in config.controllers:
        try:
            controllers[name] = build(name)
        except Exception as exc:  # a controller that cannot be built is listed as failed, not fatal
            log.warning("controller %s cannot be built: %s", name, exc)
            continue
        try:
            reviews[name] = review(name, controllers[name]) if review else review_verdict(name, controllers[name])
        except Exception as exc:
            reviews[name] = f"fail: review raised {type(exc).__name__}: {exc}"
        log.info("controller %s: design review %s", name, reviews[name])
    return ControllerRunner(controllers, reviews, config.controller, config=config.runner)


@dataclass(frozen=True)
class StationSnapshot:
    """What a process loop shows of the station at one moment (read-only; the station keeps its state)."""

    state: str
    """Supervisor state."""
    controller: str
    """Active controller."""
    controller_ok: bool
    """The last controller step succeeded."""
    position_ned_m: wire.Vec3
    """The last tick's estimated position (NaN before the first estimate), m."""
    estimate_age_s: float
    """Seconds since the last healthy estimate (NaN: none yet)."""
    link_up: bool
    """The vehicle's last report said the link was up."""
    lock_holder: str
    """Operator holding the control lock ("" if none)."""
    step_median_ms: float
    """Median measured step time of the active controller (NaN before the first), ms."""
    deadline_misses: int
    replay: bool
    stats: StationStats
    advisory: str = ""
    """The envelope's advisory sentence ("" when all clear)."""


@dataclass
class StationStats:
    """Counters for the status line and the exit summary."""

    vicon_frames: int = 0
    imu_samples: int = 0
    decode_errors: int = 0
    refused: int = 0
    ticks: int = 0
    force_commands: int = 0
    replay_inputs: int = 0


class Station:
    """Estimator + guidance + runner + supervisor (see the module docstring)."""

    def __init__(self, config: GcsConfig, runner: ControllerRunner, trim_force_body_n: FloatArray, *,
                 params: AirshipParams = THESIS_BLIMP, stopwatch: Callable[[], float] | None = None) -> None:
        config.validate()
        self.config = config
        self.runner = runner
        self.trim_force_body_n = np.asarray(trim_force_body_n, dtype=float).reshape(3)
        self._on_ground = False
        self._lift_off_since_ns: int | None = None
        self._wind_near_floor = True  # (a hull that starts on the floor has nothing to forget)
        self._lift_off_tick_ns = 0
        self._lift_off_ramp_n = 0.0
        self.estimator = ViconEstimator(config.estimator)
        self.gps = GpsImuEstimator(config.gps) if config.estimator_source == "gps_imu" else None
        wind = config.wind if self.gps is None else replace(  # GPS-grade velocities: noisier differences
            config.wind, accel_noise_m_s2=config.wind.accel_noise_gps_m_s2)
        self.wind = WindEstimator(params, wind)
        self.guidance = Guidance(config.guidance)
        self.envelope = Envelope(config.envelope, params)
        self.attitude_guard = AttitudeGuard(config.attitude_guard, params)
        self.supervisor = Supervisor(config.supervisor)
        self.supervisor.set_review_failure(self._review_failure(runner.active))
        self.stopwatch = stopwatch
        self.replay = False
        self.stats = StationStats()
        self.reason = "started"
        self.events: list[tuple[int, str]] = []
        self._offset_ns: int | None = None
        self._good_rx_ns: int | None = None
        self._healthy = False
        self._status: VehicleStatus | None = None
        self._status_rx_ns: int | None = None
        self._sent_force = np.zeros(3)
        self._wind_hold_until_ns = 0
        self._last_estimate: StateEstimate | None = None
        self._predicted: tuple[wire.Vec3, ...] = ()
        self._thinning: dict[int, NDArray[np.intp]] = {}
        """The predicted path's points shown (status, scene), per path length."""
        self._next_status_ns: int | None = None
        self._next_scene_ns: int | None = None
        self._n_transitions = 0
        self._prev_state = self.supervisor.state
        self._last_tick_ns: int | None = None
        self._started_while_arming = False
        self._marker_seen_ns: dict[str, int] = {}
        self._gps_fix: GpsFix | None = None
        self._gps_rx_ns: int | None = None
        self._arm_sent_ns: int | None = None
        self.arm_round_trip_s = math.nan
        """The last arm's command round trip: arm order out to the vehicle reporting armed, station clock, s."""
        self._next_preflight_ns: int | None = None
        self._last_preflight: PreflightReport | None = None
        self.last_step: RunnerStep | None = None
        """The controller step of the last tick (None when the controller did not run in it)."""
        self._origin_sent: tuple[float, float, float, str, bool] | None = None
        self._next_origin_ns: int | None = None
        self._home_said: set[str] = set()

    # -- inputs -----------------------------------------------------------------------------------

    def _review_failure(self, name: str) -> str | None:
        v = self.runner.reviews.get(name, "pass")
        return v if v.startswith("fail") else None

    def _mark(self, replay: bool, rx_ns: int) -> None:
        if replay:
            self.stats.replay_inputs += 1
            if not self.replay:
                self.replay = True
                self._note(rx_ns, "replay input seen: commanding nothing")

    def _note(self, stamp_ns: int, text: str, level: int = logging.INFO) -> None:
        self.reason = text
        self.events.append((stamp_ns, text))
        log.log(level, "%s", text)

    def sensor_time_ns(self, now_ns: int) -> int:
        """The station-clock time ``now_ns`` in the sensors' time base."""
        return now_ns + (self._offset_ns or 0)

    def on_vicon(self, msg: ViconMarkers, rx_ns: int, replay: bool = False) -> None:
        self._mark(replay, rx_ns)
        self.stats.vicon_frames += 1
        if self.gps is not None:
            return
        seen = self._marker_seen_ns
        for name, p in zip(msg.marker_names, msg.positions_ned_m, strict=False):
            if p[0] == p[0] and p[1] == p[1] and p[2] == p[2]:  # not NaN: visible this frame
                seen[name] = rx_ns
        healthy = self.estimator.ingest_healthy(msg)
        if healthy is None:
            return
        self._offset_ns = msg.stamp_ns - rx_ns
        self._healthy = healthy
        if healthy:
            self._good_rx_ns = rx_ns

    def on_imu(self, msg: ImuSample, rx_ns: int, replay: bool = False) -> None:
        self._mark(replay, rx_ns)
        self.stats.imu_samples += 1
        if self.gps is not None:
            n_resets = len(self.gps.resets)
            ok = self.gps.update_imu(msg)
            self._gps_resets_noted(n_resets, msg.stamp_ns)
            if ok:
                self._offset_ns = msg.stamp_ns - rx_ns
                est = self.gps.estimate_at(msg.stamp_ns)
                self._healthy = est is not None and est.healthy
                if self._healthy:
                    self._good_rx_ns = rx_ns
            return
        if self.config.use_imu:
            self.estimator.update_imu(msg)

    def on_gps(self, msg: GpsFix, rx_ns: int, replay: bool = False) -> None:
        self._mark(replay, rx_ns)
        self._gps_fix, self._gps_rx_ns = msg, rx_ns
        if self.gps is not None:
            n_resets = len(self.gps.resets)
            self.gps.update_gps(msg)
            self._gps_resets_noted(n_resets, msg.stamp_ns)

    def on_altimeter(self, msg: AltimeterSample, rx_ns: int, replay: bool = False) -> None:
        self._mark(replay, rx_ns)
        if self.gps is not None:
            self.gps.update_altimeter(msg)

    def on_magnetometer(self, msg: MagnetometerSample, rx_ns: int, replay: bool = False) -> None:
        self._mark(replay, rx_ns)
        if self.gps is not None:
            n_resets = len(self.gps.resets)
            self.gps.update_magnetometer(msg)
            self._gps_resets_noted(n_resets, msg.stamp_ns)

    def _gps_resets_noted(self, before: int, stamp_ns: int) -> None:
        """The GPS/IMU EKF reset part of its state since ``before``: said (event, warning log), not hidden."""
        assert self.gps is not None
        if len(self.gps.resets) > before:
            self._note(stamp_ns, f"GPS/IMU estimate reset ({', '.join(self.gps.resets[before:])}): "
                                 f"{self.gps.last_refusal}", logging.WARNING)

    def on_sensor(self, msg: wire.SensorMessage, rx_ns: int, replay: bool = False) -> None:
        """Any sensor sample, to its ``on_*`` by type (VICON, IMU, GPS, altimeter, magnetometer)."""
        if isinstance(msg, ViconMarkers):
            self.on_vicon(msg, rx_ns, replay)
        elif isinstance(msg, ImuSample):
            self.on_imu(msg, rx_ns, replay)
        elif isinstance(msg, GpsFix):
            self.on_gps(msg, rx_ns, replay)
        elif isinstance(msg, MagnetometerSample):
            self.on_magnetometer(msg, rx_ns, replay)
        else:
            self.on_altimeter(msg, rx_ns, replay)

    def home_locked(self) -> bool:
        """A new home is refused now: the vehicle is armed, or the supervisor arms it or flies (hold, failsafe)."""
        return (self.supervisor.state in (ARMED, HOLD, FAILSAFE) or self.supervisor.arming
                or bool(self._status is not None and self._status.armed))

    def _note_once(self, key: str, stamp_ns: int, text: str) -> None:
        if key not in self._home_said:
            self._home_said.add(key)
            self._note(stamp_ns, text)

    def on_home(self, msg: HomePosition, rx_ns: int, replay: bool = False) -> None:
        """The vehicle's home: the NED origin with ``[gcs.gps] home = "vehicle"`` unless the vehicle is armed."""
        self._mark(replay, rx_ns)
        g = self.gps
        if g is None:
            return
        where = f"lat {msg.lat_deg:.7f} lon {msg.lon_deg:.7f} alt {msg.alt_m:.2f} m MSL"
        if g.config.home != "vehicle":
            pinned = "pinned in the config" if g.home_source == "config" else "the first good fix"
            self._note_once("ignored", rx_ns, f"vehicle home ({where}) ignored: [gcs.gps] home is {pinned}")
            return
        if g.home is not None and g.home_source == "vehicle" and g.home == (msg.lat_deg, msg.lon_deg, msg.alt_m):
            return
        if self.home_locked():
            if g.home is None or math.hypot(*geodetic_to_ned(msg.lat_deg, msg.lon_deg, msg.alt_m, *g.home)) > 0.01:
                self._note_once(f"locked {where}", rx_ns, f"vehicle home changed to {where}: refused while armed, "
                                "the NED origin stays")
            return
        before = g.home_source
        if g.set_home(msg.lat_deg, msg.lon_deg, msg.alt_m, "vehicle"):
            self._healthy = False
            moved = f" (was {before}: position filter reset)" if before else ""
            self._note(rx_ns, f"home from the vehicle's HOME_POSITION: {where}{moved}")

    def _origin(self, now_ns: int, stamp: int, out: list[Output]) -> None:
        """NedOrigin when the home is set or changes, its lock flips, and at 1 Hz; where it came from in the events."""
        g = self.gps
        if g is None or g.home is None:
            return
        lat, lon, alt = g.home
        state = (lat, lon, alt, g.home_source, self.home_locked())
        sent = self._origin_sent
        if sent == state and self._next_origin_ns is not None and now_ns < self._next_origin_ns:
            return
        if (sent is None or sent[:4] != state[:4]) and g.home_source != "vehicle":  # the vehicle's: in on_home
            how = "pinned in the config" if g.home_source == "config" else "from the first good 3-D fix"
            self._note(now_ns, f"home {how}: lat {lat:.7f} lon {lon:.7f} alt {alt:.2f} m MSL")
        self._origin_sent = state
        self._next_origin_ns = now_ns + 1_000_000_000
        out.append((NedOrigin.TOPIC, NedOrigin(stamp, lat, lon, alt, g.home_source, state[4])))

    def on_vehicle_status(self, msg: VehicleStatus, rx_ns: int, replay: bool = False) -> None:
        self._mark(replay, rx_ns)
        was_armed = self._status is not None and self._status.armed
        if self._arm_sent_ns is not None and msg.armed and not was_armed and self.supervisor.arming:
            self.arm_round_trip_s = (rx_ns - self._arm_sent_ns) * 1e-9
            self._note(rx_ns, f"arm round trip {self.arm_round_trip_s * 1e3:.0f} ms (arm order out, armed "
                              "vehicle status in)")
            self._arm_sent_ns = None
        self._status = msg
        self._status_rx_ns = rx_ns

    def on_targets(self, msg: OperatorTargets, rx_ns: int, replay: bool = False) -> list[Output]:
        self._mark(replay, rx_ns)
        if not self.supervisor.may_edit(msg.operator):
            self.stats.refused += 1
            self._note(rx_ns, f"targets from {msg.operator or 'anonymous'} refused: control lock held by "
                       f"{self.supervisor.lock_holder or 'nobody'}")
        else:
            try:
                self.guidance.edit(msg)
                self._note(rx_ns, f"targets {msg.action} by {msg.operator}: {len(msg.points_ned_m)} point(s)")
            except ValueError as exc:
                self.stats.refused += 1
                self._note(rx_ns, f"targets refused: {exc}")
        return [self._status_msg(rx_ns)]

    def on_command(self, msg: OperatorCommand, rx_ns: int, replay: bool = False) -> list[Output]:
        """Apply an operator command at once; e-stop and disarm produce their orders immediately."""
        self._mark(replay, rx_ns)
        self.supervisor.note_link(self.link_ok(rx_ns))
        if msg.action in ("arm", "override"):
            self.supervisor.set_preflight(self.preflight(rx_ns))
            if msg.action == "arm":
                log.info("preflight at the arm request: %s", "; ".join(
                    f"{it.name} {it.result} ({it.measured})" for it in self.supervisor.preflight))
        reply = self.supervisor.command(msg, rx_ns)
        text = reply.reason
        if reply.accepted and self.supervisor.may_edit(msg.operator):
            if msg.action == "select_controller":
                ok, text = self.runner.select(msg.argument)
                if ok:
                    self.supervisor.set_review_failure(self._review_failure(self.runner.active))
                else:
                    self.stats.refused += 1
            elif msg.action == "land":
                if self.supervisor.state in FLYING:
                    self.guidance.land(rx_ns)
                    text = f"landing (by {msg.operator})"
                else:
                    text = f"land ignored: {self.supervisor.state}"
        if not reply.accepted:
            self.stats.refused += 1
        if msg.action == "override" and reply.accepted:
            self._note(rx_ns, text, logging.WARNING)
        elif msg.action not in ("estop", "disarm", "reset_estop", "arm") or not reply.accepted:
            self._note(rx_ns, text)  # (a transition's reason is noted below)
        out: list[Output] = []
        stamp = self.sensor_time_ns(rx_ns)
        cmds = self.supervisor.take_commands()
        if any(a == "arm" for a, _ in cmds):
            self._arm_sent_ns = rx_ns
            for o in self.supervisor.used_overrides:
                log.warning("arming with the preflight item %s overridden by %s: %s", o.item, o.operator, o.reason)
        if msg.action in ("arm", "override"):
            out.append(self._preflight_msg(rx_ns))
        if msg.action in ("estop", "disarm") and reply.accepted:
            zero = np.zeros(3)
            self.runner.set_applied(zero)
            self._sent_force = zero
            out.append((ForceCommand.TOPIC, ForceCommand(stamp, (0.0, 0.0, 0.0), self.runner.active, True)))
        out.extend((VehicleCommand.TOPIC, VehicleCommand(stamp, a, r)) for a, r in cmds)
        self._log_transitions(rx_ns)
        out.append(self._status_msg(rx_ns))
        return self._filter(out)

    def _log_transitions(self, now_ns: int) -> bool:
        new = self.supervisor.transitions[self._n_transitions:]
        self._n_transitions = len(self.supervisor.transitions)
        for t in new:
            self._note(now_ns, f"{t.from_state} -> {t.to_state}: {t.reason}")
        return bool(new)

    # -- the tick ---------------------------------------------------------------------------------

    def estimate(self, now_ns: int) -> StateEstimate | None:
        """The estimate extrapolated to the station time ``now_ns`` (None before the first fit / fix)."""
        if self.gps is not None:
            return self.gps.estimate_at(self.sensor_time_ns(now_ns))
        t_filter = self.estimator.time_ns
        if t_filter is None:
            return None
        # extrapolate over a short gap only: with the markers gone the estimate is flagged stale and
        # must not fly off on its last velocity
        horizon_ns = round(self.config.supervisor.stale_hold_s * 1e9)
        return self.estimator.estimate_at(min(max(self.sensor_time_ns(now_ns), t_filter), t_filter + horizon_ns))

    @property
    def last_estimate(self) -> StateEstimate | None:
        """The estimate of the last tick (with the wind observer's wind), None before the first."""
        return self._last_estimate

    def snapshot(self, now_ns: int) -> StationSnapshot:
        """A read-only view for status lines and dashboards, at station time ``now_ns``."""
        est = self._last_estimate
        times = self.runner.step_time_stats_ms().get(self.runner.active, {})
        return StationSnapshot(
            state=self.supervisor.state, controller=self.runner.active, controller_ok=self.runner.last_ok,
            position_ned_m=est.position_ned_m if est is not None else NAN3,
            estimate_age_s=self.estimate_age_s(now_ns),
            link_up=bool(self._status is not None and self._status.link_ok),
            lock_holder=self.supervisor.lock_holder or "", step_median_ms=times.get("median_ms", math.nan),
            deadline_misses=self.runner.deadline_misses, replay=self.replay, stats=replace(self.stats),
            advisory=self.envelope.text)

    def estimate_age_s(self, now_ns: int) -> float:
        return math.nan if self._good_rx_ns is None else max(0.0, (now_ns - self._good_rx_ns) * 1e-9)

    def link_ok(self, now_ns: int) -> bool:
        s, rx = self._status, self._status_rx_ns
        return (s is not None and rx is not None and s.link_ok
                and (now_ns - rx) * 1e-9 <= self.config.supervisor.link_timeout_s)

    @property
    def step_max_n(self) -> float:
        """The slew limit per tick and axis, N."""
        return self.runner.config.force_rate_limit_n_s * self.runner.period_s

    def tick(self, now_ns: int) -> list[Output]:
        """One control period at station time ``now_ns``: estimate, supervise, guide, control, publish."""
        self.stats.ticks += 1
        self.last_step = None
        out: list[Output] = []
        stamp = self.sensor_time_ns(now_ns)
        est = self._observe(now_ns, out)
        age = self.estimate_age_s(now_ns)
        fresh = est is not None and math.isfinite(age) and age <= self.config.supervisor.stale_hold_s + 1e-9
        d = self._supervise(now_ns, est, age)
        source, wanted, ok = self._choose_force(now_ns, stamp, est, fresh, d.force, out)
        force = arbitrate(source, wanted, self.runner.applied_force_body_n, self.step_max_n)
        self._send(stamp, force, ok, d.force, out)
        if d.state not in FLYING:
            self._predicted = ()
        out.extend((VehicleCommand.TOPIC, VehicleCommand(stamp, a, r)) for a, r in d.vehicle_cmds)
        self._advise(stamp, est, d.state in FLYING, out)
        self._origin(now_ns, stamp, out)
        self._report(now_ns, stamp, out)
        self._last_tick_ns = now_ns
        return self._filter(out)

    def _observe(self, now_ns: int, out: list[Output]) -> StateEstimate | None:
        """The estimate at ``now_ns`` with the wind observer's wind (held near the floor), published."""
        est = self.estimate(now_ns)
        if est is None:
            return None
        near_floor = (self.guidance.config.ground_down_m - est.position_ned_m[2]
                      < self.config.ground_contact_m + WIND_FLOOR_MARGIN_M)
        if near_floor:
            if not self._wind_near_floor and self.supervisor.state in (FAILSAFE, ESTOP, DISARMED):
                # it came down outside the station's control (the vehicle's failsafe, an e-stop, a disarm in
                # the air): the observer's last seconds came from forces the vehicle did not apply (2.2-2.7 m/s
                # of phantom wind in the restart test), and held on the floor they refused every re-arm
                self.wind.reset()
                self._note(now_ns, "wind estimate reset to its prior: the hull came down without the station "
                                   f"flying it ({self.supervisor.state})")
            self._wind_hold_until_ns = now_ns + round(WIND_LIFT_OFF_SETTLE_S * 1e9)
        self._wind_near_floor = near_floor
        est = self.wind.update(est, self._sent_force, frozen=now_ns < self._wind_hold_until_ns)
        self._last_estimate = est
        out.append((StateEstimate.TOPIC, est))
        if self.config.foxglove:
            out.append((foxglove.POSE_TOPIC, foxglove.pose_in_frame(est)))
            out.append((foxglove.TRANSFORMS_TOPIC, foxglove.frame_transforms(est)))
        return est

    def _supervise(self, now_ns: int, est: StateEstimate | None, age: float) -> Decision:
        """The supervisor's decision, and what it starts: guidance and the runner at arming, out of a hold,
        the geofence return."""
        position = est.position_ned_m if est is not None else NAN3
        armed = bool(self._status.armed) if self._status is not None else False
        prev_state = self.supervisor.state
        d = self.supervisor.update(Inputs(now_ns, age, bool(est is not None and est.healthy), self.link_ok(now_ns),
                                          armed, self.runner.last_ok, position, self.guidance.landed,
                                          self.runner.last_status))
        if d.armed_now and est is not None:
            self._start_control(est, now_ns, continue_from_applied=self._started_while_arming)
            self._started_while_arming = False
        if prev_state == HOLD and d.state == ARMED:
            self.runner.start(self.runner.applied_force_body_n)  # bumpless out of the trim hold
        if d.return_point_ned_m is not None:
            self.guidance.go_to(d.return_point_ned_m, now_ns)
        return d

    def _start_control(self, est: StateEstimate, now_ns: int, continue_from_applied: bool) -> None:
        """Guidance from here, and the controller from the force applied (``continue_from_applied``), else
        from the hover trim when the vehicle is in the air (taken over in flight: not a 1.85 N drop), else
        from nothing (on the floor)."""
        self.guidance.reset(est.position_ned_m, now_ns, est.attitude_rpy_rad[2])
        airborne = self.guidance.config.ground_down_m - est.position_ned_m[2] >= self.config.ground_contact_m
        if continue_from_applied:
            self.runner.start(self.runner.applied_force_body_n.copy())
        else:
            self.runner.start(self.trim_force_body_n.copy() if airborne else None)
        self._predicted = ()

    def _choose_force(self, now_ns: int, stamp: int, est: StateEstimate | None, fresh: bool, mode: str,
                      out: list[Output]) -> tuple[ForceSource, FloatArray | None, bool]:
        """Which force this tick wants (see ``gcs.arbitration``): (source, wanted force, controller ok).

        In a hold the controller still runs while the estimate is fresh (its output unsent) so that the
        hold ends when it recovers.
        """
        if mode == "zero":
            return ForceSource.ZERO, None, True
        flying = mode == "controller"
        source, wanted, ok = ForceSource.NONE, None, True
        applied = self.runner.applied_force_body_n
        if flying or (mode == "trim" and fresh and not self.runner.last_ok):
            if est is not None and fresh and not est.healthy:
                if flying:
                    source, wanted = ForceSource.COAST, applied.copy()
            elif est is not None and fresh:
                if self.supervisor.arming and not self._started_while_arming:  # its force flows already
                    self._start_control(est, now_ns, continue_from_applied=False)
                    self._started_while_arming = True
                elif self.guidance.home_ned_m is None:
                    self.guidance.reset(est.position_ned_m, now_ns, est.attitude_rpy_rad[2])
                active = self.runner.controllers.get(self.runner.active)
                ref = self.guidance.step(now_ns, est.position_ned_m,
                                         wait=not getattr(active, "caps_horizontal_error", False))
                if flying:
                    out.append((wire.Reference.TOPIC, replace(ref, stamp_ns=stamp)))
                ground = self.guidance.config.ground_down_m
                if flying and ground - est.position_ned_m[2] < self.config.ground_contact_m:
                    # resting on the floor the plant cannot follow the controller's model, and an integrator
                    # or disturbance observer learning from it launches the hull at full thrust when it lifts
                    # off: sit still, or lift off on the trim force plus a margin when the reference climbs or is
                    # above twice the contact height (a lower one that does not climb is a landing: sit down, do
                    # not bounce)
                    self._on_ground = True
                    self.guidance.pin_horizontal(est.position_ned_m)
                    climbing = ref.velocity_ned_m_s[2] < -LIFT_OFF_CLIMB_M_S  # (a descending one is landing)
                    if climbing or ref.altitude_m - (-ground) > 2.0 * self.config.ground_contact_m:
                        lift_n = min(float(np.linalg.norm(self.trim_force_body_n)) + self.config.lift_off_margin_n
                                     + self._lift_off_extra(now_ns, est), float(self.runner.config.force_limit_n[2]))
                        return ForceSource.LIFT_OFF, np.array([0.0, 0.0, -lift_n]), True
                    self._lift_off_since_ns = None  # the next lift-off starts its ramp afresh
                    return ForceSource.SIT, np.zeros(3), True
                self._lift_off_since_ns = None  # the next lift-off starts its ramp afresh
                if self._on_ground:
                    self._on_ground = False
                    self.runner.start(applied)  # airborne: the controller takes over bumplessly
                step = self._run_controller(est, ref, stamp)
                for e in step.events:
                    self._note(now_ns, e)
                if flying:
                    wanted = self.attitude_guard.apply(step.force_body_n, est.attitude_rpy_rad, est.rates_frd_rad_s)
                    source, ok = ForceSource.CONTROLLER, step.ok
            elif flying:
                source, wanted, ok = ForceSource.COAST, applied.copy(), False
        if mode == "trim":
            source, wanted = ForceSource.TRIM, self.trim_force_body_n
        return source, wanted, ok

    def _lift_off_extra(self, now_ns: int, est: StateEstimate) -> float:
        """The lift-off force beyond trim and margin, N: it grows at ``lift_off_ramp_n_s`` while the hull has
        been on the floor longer than ``LIFT_OFF_RAMP_AFTER_S`` and is not climbing, and holds once it climbs
        (a hull rising through the contact height on the margin alone must not be launched)."""
        if self._lift_off_since_ns is None:
            self._lift_off_since_ns, self._lift_off_ramp_n, self._lift_off_tick_ns = now_ns, 0.0, now_ns
        dt = (now_ns - self._lift_off_tick_ns) * 1e-9
        self._lift_off_tick_ns = now_ns
        climbing = -float(est.velocity_ned_m_s[2]) > LIFT_OFF_CLIMB_M_S
        if not climbing and (now_ns - self._lift_off_since_ns) * 1e-9 > LIFT_OFF_RAMP_AFTER_S:
            self._lift_off_ramp_n += self.config.lift_off_ramp_n_s * dt
        return self._lift_off_ramp_n

    def _send(self, stamp: int, force: FloatArray | None, ok: bool, mode: str, out: list[Output]) -> None:
        if force is None:
            self._sent_force = np.zeros(3)
            return
        self.runner.set_applied(force)
        self._sent_force = np.asarray(force, dtype=float)
        self.stats.force_commands += 1
        label = self.runner.active if mode == "controller" else mode
        out.append((ForceCommand.TOPIC, ForceCommand(stamp, (float(force[0]), float(force[1]), float(force[2])),
                                                     label, ok)))

    def _advise(self, stamp: int, est: StateEstimate | None, flying: bool, out: list[Output]) -> None:
        """The envelope's advisories (``gcs.envelope``): published on change and while raised; said in the log."""
        before = self.envelope.active
        target = self.guidance.active_target
        msg = self.envelope.update(stamp, est.wind_ned_m_s if est is not None else None,
                                   est.position_ned_m if est is not None else None,
                                   self.guidance.reference_ned_m if flying else None, flying,
                                   target.position_ned_m if target is not None else None,
                                   est.velocity_ned_m_s if est is not None else None)
        if msg is None:
            return
        out.append((Advisory.TOPIC, msg))
        if msg.active != before:
            text = msg.text or "advisories cleared"
            self.events.append((stamp, f"advisory: {text}"))
            (log.warning if msg.active else log.info)("advisory: %s", text)

    def _report(self, now_ns: int, stamp: int, out: list[Output]) -> None:
        """The status (on every transition and at its rate) and the Foxglove scene (at its rate)."""
        new = self._log_transitions(now_ns)
        due = self._next_status_ns is None or now_ns >= self._next_status_ns
        if new or due:
            out.append(self._status_msg(now_ns))
            self._next_status_ns = now_ns + round(1e9 / self.config.status_rate_hz)
            # the preflight: at its period, and (not flying: evaluated at the status rate) whenever an item's
            # result changed; in flight only at its period (one evaluation: ~50 us, 6 % of a test lockstep period)
            due = self._next_preflight_ns is None or now_ns >= self._next_preflight_ns
            if due or self.supervisor.state not in FLYING:
                last = self._last_preflight
                pf = self.preflight_report(now_ns)
                if due or last is None or (last.results, last.overridden_by) != (pf.results, pf.overridden_by):
                    self._next_preflight_ns = now_ns + round(PREFLIGHT_PERIOD_S * 1e9)
                    self._last_preflight = pf
                    out.append((PreflightReport.TOPIC, pf))
        if self.config.foxglove and (self._next_scene_ns is None or now_ns >= self._next_scene_ns):
            self._next_scene_ns = now_ns + round(1e9 / self.config.scene_rate_hz)
            out.append((foxglove.SCENE_TOPIC, self._scene(stamp)))

    def _run_controller(self, est: StateEstimate, ref: wire.Reference, stamp: int) -> RunnerStep:
        sw = self.stopwatch
        t0 = sw() if sw is not None else 0.0
        step = self.runner.step(est, ref)
        if sw is not None:
            step.events.extend(self.runner.report_step_time(sw() - t0, step.controller))
        if step.predicted_ned_m is not None and self.config.predicted_points > 0:
            p = np.asarray(step.predicted_ned_m, dtype=float)
            idx = self._thinning.get(len(p))
            if idx is None:  # the same few horizon lengths every tick: worked out once each
                idx = self._thinning[len(p)] = np.unique(
                    np.linspace(0, len(p) - 1, min(len(p), self.config.predicted_points)).round().astype(int))
            self._predicted = tuple(map(tuple, p[idx, :3].tolist()))
        else:
            self._predicted = ()
        self.supervisor.set_review_failure(self._review_failure(self.runner.active))
        self.last_step = step
        return step

    def _filter(self, out: list[Output]) -> list[Output]:
        if not self.replay:
            return out
        return [(t, m) for t, m in out if t not in (ForceCommand.TOPIC, VehicleCommand.TOPIC)]

    # -- reports ----------------------------------------------------------------------------------

    def preflight(self, now_ns: int) -> tuple[PreflightItem, ...]:
        """The preflight items (``gcs.preflight``) on the station's state at ``now_ns``."""
        sup = self.config.supervisor
        est = self._last_estimate
        source = self.config.estimator_source
        if est is not None and est.source not in ("vicon", "gps_imu"):
            source = est.source  # e.g. "truth" in the harness
        names = self.config.estimator.marker_names
        seen = self._marker_seen_ns
        status_age = math.nan if self._status_rx_ns is None else max(0.0, (now_ns - self._status_rx_ns) * 1e-9)
        gps_age = math.nan if self._gps_rx_ns is None else max(0.0, (now_ns - self._gps_rx_ns) * 1e-9)
        wind = math.hypot(est.wind_ned_m_s[0], est.wind_ned_m_s[1]) if est is not None else math.nan
        inputs = PreflightInputs(
            status=self._status, status_age_s=status_age, estimate=est, estimate_age_s=self.estimate_age_s(now_ns),
            estimator_source=source, marker_names=names,
            marker_seen_age_s=tuple(max(0.0, (now_ns - seen[n]) * 1e-9) if n in seen else math.nan for n in names),
            gps=self._gps_fix, gps_age_s=gps_age, geofence=sup.geofence, link_timeout_s=sup.link_timeout_s,
            stale_hold_s=sup.stale_hold_s, wind_m_s=wind,
            wind_limit_m_s=self.envelope.config.wind_margin * self.envelope.holdable_wind_m_s,
            wind_held=now_ns < self._wind_hold_until_ns, controller=self.runner.active,
            review=self.runner.reviews.get(self.runner.active, "pass"), arm_round_trip_s=self.arm_round_trip_s)
        return evaluate_preflight(inputs, sup.preflight)

    def preflight_report(self, now_ns: int) -> PreflightReport:
        """The preflight as published: items, standing overrides, armable."""
        overrides = {k: o.operator for k, o in self.supervisor.standing_overrides(now_ns).items()}
        return preflight_report(self.sensor_time_ns(now_ns), self.preflight(now_ns), overrides)

    def _preflight_msg(self, now_ns: int) -> Output:
        self._next_preflight_ns = now_ns + round(PREFLIGHT_PERIOD_S * 1e9)
        self._last_preflight = msg = self.preflight_report(now_ns)
        return (PreflightReport.TOPIC, msg)

    def status(self, now_ns: int) -> SupervisorStatus:
        g = self.guidance
        active = g.active_target
        names = self.runner.names
        return SupervisorStatus(
            self.sensor_time_ns(now_ns), self.supervisor.state, self.reason, self.runner.active, names,
            tuple(self.runner.reviews[n] for n in names), self.runner.last_ok,
            self.runner.last_step_time_s * 1e3, self.runner.deadline_misses, self.estimate_age_s(now_ns),
            self._healthy, self.link_ok(now_ns), self.supervisor.lock_holder,
            active.position_ned_m if active is not None else NAN3,
            tuple(t.position_ned_m for t in g.queue), self._predicted, self.replay)

    def _status_msg(self, now_ns: int) -> Output:
        return (SupervisorStatus.TOPIC, self.status(now_ns))

    def _scene(self, stamp: int) -> bytes:
        g = self.guidance
        f = self.config.supervisor.geofence
        active = g.active_target
        v = self.config.vehicle
        return foxglove.scene_update(
            stamp, hull_length_m=v.hull_length_m, hull_diameter_m=v.hull_diameter_m,
            active_target_ned_m=active.position_ned_m if active is not None else None,
            queue_ned_m=[t.position_ned_m for t in g.queue], predicted_ned_m=self._predicted,
            geofence=((f.north_m[0], f.east_m[0], f.down_m[0]), (f.north_m[1], f.east_m[1], f.down_m[1])))

    def summary(self) -> dict[str, Any]:
        """Figures for the exit log / stats file."""
        return {
            "state": self.supervisor.state, "controller": self.runner.active,
            "step_time_ms": self.runner.step_time_stats_ms(), "deadline_misses": self.runner.deadline_misses,
            "transitions": [{"stamp_ns": t.stamp_ns, "from": t.from_state, "to": t.to_state, "reason": t.reason}
                            for t in self.supervisor.transitions],
            "arrivals": [{"target_ned_m": list(a.target.position_ned_m), "kind": a.target.kind,
                          "activated_ns": a.activated_ns, "reached_ns": a.reached_ns, "done_ns": a.done_ns,
                          "error_m": a.error_m} for a in self.guidance.arrivals],
            "events": [{"stamp_ns": s, "text": t} for s, t in self.events[-200:]],
            "home": (None if self.gps is None or self.gps.home is None else
                     {"lat_deg": self.gps.home[0], "lon_deg": self.gps.home[1], "alt_m": self.gps.home[2],
                      "source": self.gps.home_source, "changes": self.gps.home_changes}),
            "gps_estimator": (None if self.gps is None else
                              {"gps_refused": self.gps.gps_refused, "mag_used": self.gps.mag_used,
                               "mag_refused": self.gps.mag_refused, "ground_constraints": self.gps.ground_constraints,
                               "resets": list(self.gps.resets), "rejected": self.gps.rejected}),
            "advisories_raised": self.envelope.raised, "holdable_wind_m_s": self.envelope.holdable_wind_m_s,
            "stats": self.stats.__dict__.copy(),
        }


def make_station(config: GcsConfig, params: AirshipParams | None = None,
                 stopwatch: Callable[[], float] | None = None,
                 controllers: Mapping[str, Controller] | None = None) -> Station:
    """A station for ``config.vehicle``: the estimator fits its markers, every configured controller is
    built and reviewed on ``params`` (default: the vehicle's airframe), the hover trim is that model's."""
    config = with_vehicle(config, config.vehicle)
    if params is None:
        params = config.vehicle.airship
    if controllers is not None:
        runner = ControllerRunner(controllers, {n: review_verdict(n, c) for n, c in controllers.items()},
                                  config.controller, config=config.runner)
    else:
        runner = build_runner(config, params)
    return Station(config, runner, trim_force_body_n(params), params=params, stopwatch=stopwatch)
