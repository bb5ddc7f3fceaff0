"""The scenario harness: a controller flown in closed loop on the emulated blimp, in-process.

:func:`run_scenario` wires pure parts together (no sockets, no clock but the wall-time figure):

* the plant: :class:`plant_emulator.sim.PlantSimulator` (nonlinear 6-DOF model at 100 Hz, motor
  lag and ±5 N saturation, the scenario's wind, VICON markers with 1 mm noise and occlusions);
* the estimator: :class:`gcs.estimator.ViconEstimator` fed every VICON frame (and optionally the
  gyro), queried at each control tick; ``estimator="truth"``: the true state and wind; or
  ``estimator="gps_imu"``: the station's GPS/IMU estimator on the emulated GNSS, IMU and altimeter;
* the controller at a fixed rate (default 10 Hz): at tick ``t_k`` it gets the estimate and the
  reference at ``t_k`` and ``dt_s``; its force is applied for the next control period. When it
  fails (``ok=False``) or the estimate is unhealthy the last command is held (counted).

:func:`metrics` reduces a :class:`ScenarioResult` to the figures of issue 3 (RMS / max error per
output, settling time and overshoot per step, steady-state error, energy, peak force, saturation
time, solver time percentiles, deadline misses, failures) and :func:`write_outputs` writes
``metrics.json`` and the PNG figures (``studies.plots``).

Controllers are built by name with :func:`controllers.registry.build_controller`;
:class:`controllers.switching.SwitchingController` flies several in turn, switching bumplessly at given
flight times. Model mismatch (:class:`Mismatch`) perturbs the parameters the
*controller* is built with; the plant keeps ``plant_params``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from blimp.frames import FloatArray, R_world_body
from blimp.geofence import GeofenceConfig
from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import K_DLIN, K_KAX, K_KCR, THESIS_BLIMP, AirshipParams, ModelConstants
from blimp.wire import (
    ForceCommand,
    ImuSample,
    OperatorCommand,
    OperatorTargets,
    Reference,
    StateEstimate,
    VehicleCommand,
    VehicleStatus,
    ViconMarkers,
)
from controllers.base import Controller, ControllerFactory, estimate_from_state
from controllers.registry import REGISTRY, build_controller
from gcs.estimator import ViconEstimator, ViconEstimatorConfig
from gcs.runner import ControllerRunner, review_verdict
from gcs.station import GcsConfig, Output, Station, trim_force_body_n
from plant_emulator.sensors import (
    AltimeterConfig,
    GpsConfig,
    ImuConfig,
    MagnetometerConfig,
    SensorsConfig,
    ViconConfig,
)
from plant_emulator.sim import PlantConfig, PlantSimulator
from studies.scenarios import REFERENCE_FIELDS, Scenario, ScenarioFamily, StepEvent

log = logging.getLogger(__name__)

# ----------------------------------------------------------------------------------------------
# Model mismatch


@dataclass(frozen=True)
class Mismatch:
    """Factors applied to the controller's model parameters (the plant keeps its own).

    Defaults: 2 % heavier structure (0.78 N of net-weight error, 42 % of the 1.85 N net weight: a
    blimp's ballast is its most uncertain number), 20 % more added mass, 20 % less hull drag.
    """

    mass: float = 1.02
    """Structural mass factor (changes the net weight the controller assumes)."""
    added_mass: float = 1.2
    """Factor on the added-mass matrices A1, A2, M1, M2."""
    drag: float = 0.8
    """Factor on every drag and damping coefficient."""
    cm_down_m: float = 0.0
    """Shift of the centre of mass the controller assumes along body down, m (an additive offset on
    ``rho_cm_frd_m[2]``; the pendulum that keeps the hull level)."""

    def apply(self, params: AirshipParams) -> AirshipParams:
        """``params`` as the controller believes them."""
        drag_fields = ("cd_axial_volumetric", "cd_crossflow", "damping_linear_n_s_m", "damping_linear_roll_n_m_s",
                       "damping_linear_pitch_yaw_n_m_s")
        scale = {"mass_kg": self.mass, "added_mass": self.added_mass, **dict.fromkeys(drag_fields, self.drag)}
        out = params.perturbed(**scale)
        if self.cm_down_m != 0.0:
            cm = out.rho_cm_frd_m
            out = replace(out, rho_cm_frd_m=(cm[0], cm[1], cm[2] + self.cm_down_m))
        return out

    def as_dict(self) -> dict[str, float]:
        """The factors (the centre-of-mass shift only when it is not zero, as before it existed)."""
        d = asdict(self)
        if d["cm_down_m"] == 0.0:
            del d["cm_down_m"]
        return d

    @staticmethod
    def parse(spec: str) -> Mismatch:
        """``"mass=1.05,added_mass=1.2,drag=0.8"`` (any subset; empty: the defaults)."""
        values: dict[str, float] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            key, sep, val = part.partition("=")
            if not sep or key.strip() not in {f.name for f in fields(Mismatch)}:
                raise ValueError(f"bad mismatch term {part!r}: use mass=F, added_mass=F, drag=F, cm_down_m=M")
            try:
                values[key.strip()] = float(val)
            except ValueError:
                raise ValueError(f"bad mismatch factor in {part!r}") from None
            positive = key.strip() != "cm_down_m"  # an offset, not a factor
            if not (math.isfinite(values[key.strip()]) and (values[key.strip()] > 0 or not positive)):
                raise ValueError(f"mismatch factor must be > 0 in {part!r}")
        return Mismatch(**values)


# ----------------------------------------------------------------------------------------------
# Results


@dataclass
class ScenarioResult:
    """Time series of one closed-loop run, sampled at the control ticks ``t_s`` (K of them)."""

    scenario: Scenario
    controller: str
    seed: int
    estimator: str
    control_dt_s: float
    t_s: FloatArray
    """Tick times, s."""
    x: FloatArray
    """True state at each tick (K, 12; ``blimp.model.STATE_NAMES``)."""
    ground_velocity_ned_m_s: FloatArray
    """True ground velocity at each tick, world NED (K, 3)."""
    reference: FloatArray
    """Reference at each tick (K, 5): columns ``REFERENCE_FIELDS`` (NaN: not commanded)."""
    force_cmd_n: FloatArray
    """Force the controller commanded at each tick (held when it failed), body FRD (K, 3)."""
    force_applied_n: FloatArray
    """Motor force averaged over each control period, body FRD (K, 3)."""
    wind_ned_m_s: FloatArray
    """Wind at each tick, world NED (K, 3)."""
    solve_time_s: FloatArray
    """Controller's reported solve time per tick, s (K)."""
    iterations: FloatArray
    """Controller's reported iterations per tick (K)."""
    ok: FloatArray
    """1.0 where the controller returned ok=True, 0.0 where it failed, NaN where it was not called."""
    estimate_position_ned_m: FloatArray
    """Estimated position at each tick (K, 3)."""
    estimate_velocity_ned_m_s: FloatArray
    """Estimated ground velocity at each tick (K, 3)."""
    estimate_attitude_rpy_rad: FloatArray
    """Estimated attitude at each tick (K, 3)."""
    estimate_healthy: FloatArray
    """1.0 where the estimate was healthy (K)."""
    energy_n_s: FloatArray
    """∫|F| dt per body axis over the run, from the 100 Hz applied motor force, N s (3)."""
    peak_applied_n: FloatArray
    """Largest |applied motor force| per axis over the run, N (3)."""
    force_limit_n: FloatArray
    """The plant's force limit per axis, N (3)."""
    failures: list[tuple[float, str]] = field(default_factory=list)
    """(time, status) of the ticks where the controller returned ok=False."""
    estimator_stats: dict[str, int] = field(default_factory=dict)
    wall_time_s: float = 0.0
    plant_params: AirshipParams = THESIS_BLIMP
    controller_params: AirshipParams = THESIS_BLIMP
    mismatch: Mismatch | None = None
    station_summary: dict[str, Any] = field(default_factory=dict)
    """The flying station's :meth:`gcs.station.Station.summary` (transitions, arrivals, events)."""

    def output(self, name: str) -> FloatArray:
        """True output series: ``u_m_s`` (air-relative, body x), ``north_m``, ``east_m``, ``altitude_m``."""
        if name == "u_m_s":
            return self.x[:, 0]
        if name == "north_m":
            return self.x[:, 6]
        if name == "east_m":
            return self.x[:, 7]
        if name == "altitude_m":
            return -self.x[:, 8]
        raise ValueError(f"unknown output {name!r}")

    def reference_of(self, name: str) -> FloatArray:
        """Reference series of a field of ``REFERENCE_FIELDS``."""
        return self.reference[:, REFERENCE_FIELDS.index(name)]

    def position_error_m(self) -> FloatArray:
        """Distance from the commanded position at each tick, m (axes the reference leaves free count 0)."""
        pos_ref = np.column_stack([self.reference_of("north_m"), self.reference_of("east_m"),
                                   -self.reference_of("altitude_m")])
        d = self.x[:, 6:9] - pos_ref
        return np.asarray(np.linalg.norm(np.where(np.isfinite(d), d, 0.0), axis=1))


@dataclass
class FamilyResult:
    """The runs of a :class:`ScenarioFamily`."""

    family: ScenarioFamily
    controller: str
    seed: int
    estimator: str
    members: list[ScenarioResult]
    wall_time_s: float = 0.0
    mismatch: Mismatch | None = None


# ----------------------------------------------------------------------------------------------
# The closed loop


def _initial_state(scenario: Scenario, params: AirshipParams) -> tuple[FloatArray, FloatArray]:
    ini = scenario.initial
    if ini.trimmed:
        tr = hover_trim(AirshipModel(params), ini.altitude_m, math.radians(ini.yaw_deg))
        if not tr.ok:
            raise RuntimeError(f"no hover trim for the plant at {ini.altitude_m} m (residual {tr.residual:.3g})")
        x, f = tr.x.copy(), tr.u.copy()
    else:
        x, f = np.zeros(12), np.zeros(3)
        x[8] = -ini.altitude_m
        x[11] = math.radians(ini.yaw_deg)
    x[6], x[7] = ini.north_m, ini.east_m
    return x, f


def _deterministic_wind(scenario: Scenario, t_s: float) -> FloatArray:
    """Steady wind plus gusts at ``t_s`` (the truth-fed estimate's wind before the first chunk)."""
    w = np.asarray(scenario.wind.steady_ned_m_s, dtype=float).copy()
    for g in scenario.wind.gusts:
        phase = (t_s - g.start_s) / g.duration_s
        if 0.0 <= phase <= 1.0:
            w += 0.5 * (1.0 - math.cos(2.0 * math.pi * phase)) * np.asarray(g.amplitude_ned_m_s)
    return w


def _reference_row(ref: Any) -> list[float]:
    return [ref.u_m_s, ref.north_m, ref.east_m, ref.altitude_m, ref.yaw_rad]


def run_scenario(scenario: Scenario | ScenarioFamily, controller: Controller | ControllerFactory, *, seed: int = 1,
                 estimator: str = "vicon", plant_params: AirshipParams = THESIS_BLIMP,
                 mismatch: Mismatch | None = None, control_rate_hz: float = 10.0, physics_rate_hz: float = 100.0,
                 vicon: ViconConfig | None = None, estimator_config: ViconEstimatorConfig | None = None,
                 use_imu: bool = False, wind_sensor: bool = False, controller_name: str | None = None,
                 progress: Callable[[str], None] | None = None) -> ScenarioResult | FamilyResult:
    """Fly ``scenario`` (or every member of a family) in closed loop with ``controller``.

    ``controller`` is a controller object (``reset(F0)`` before each run, F0 the initial motor force)
    or a factory taking the model
    parameters (required with ``mismatch``: the factory receives ``mismatch.apply(plant_params)``).
    ``estimator``: ``"vicon"`` (markers → :class:`ViconEstimator`), ``"truth"`` or ``"gps_imu"`` (outdoors).
    ``use_imu`` also feeds the emulated gyro to the estimator. ``wind_sensor`` fills the VICON estimate's wind (NaN:
    not observable from markers) with the true wind, as an ideal anemometer would, so a controller's
    use of the wind can be judged apart from wind estimation. Same seed, same run.
    """
    if isinstance(scenario, ScenarioFamily):
        t0 = time.perf_counter()
        members = []
        for i, member in enumerate(scenario.members):
            res = run_scenario(member, controller, seed=seed, estimator=estimator, plant_params=plant_params,
                               mismatch=mismatch, control_rate_hz=control_rate_hz, physics_rate_hz=physics_rate_hz,
                               vicon=vicon, estimator_config=estimator_config, use_imu=use_imu,
                               wind_sensor=wind_sensor, controller_name=controller_name)
            assert isinstance(res, ScenarioResult)
            members.append(res)
            if progress is not None:
                m = metrics(res)
                pe = m["position_error_m"]
                progress(f"  [{i + 1}/{len(scenario.members)}] {member.name}: position error rms {pe['rms']:.3f} "
                         f"max {pe['max']:.2f} final {pe['final']:.2f} m, held={m.get('held')}, "
                         f"recovered={m.get('recovered')}")
        name = members[0].controller if members else (controller_name or "?")
        return FamilyResult(scenario, name, seed, estimator, members, time.perf_counter() - t0, mismatch)
    return _run_one(scenario, controller, seed=seed, estimator=estimator, plant_params=plant_params,
                    mismatch=mismatch, control_rate_hz=control_rate_hz, physics_rate_hz=physics_rate_hz,
                    vicon=vicon, estimator_config=estimator_config, use_imu=use_imu, wind_sensor=wind_sensor,
                    controller_name=controller_name)


ESTIMATORS = ("vicon", "truth", "gps_imu")
"""What a scenario's station estimates from: VICON markers, the plant's true state, or (outdoors) the emulated
GNSS fixes, IMU and altimeter through the station's GPS/IMU estimator."""
LAB_GEOFENCE = GeofenceConfig(north_m=(-1000.0, 1000.0), east_m=(-1000.0, 1000.0), down_m=(-200.0, 1.0))
"""The scenarios fly in open air (the thesis's 200 s forward flight covers 200 m): the station's geofence
is this box, so a scenario measures the controller, not the lab's walls."""
HARNESS_OPERATOR = "harness"
"""The operator the harness arms and flies as."""


class _TruthEstimator:
    """Stands in for the station's VICON estimator with the plant's true state (``estimator="truth"``).

    The harness sets the truth before each tick; the station reads it as it reads a VICON estimate.
    """

    def __init__(self) -> None:
        self._est: StateEstimate | None = None
        self.stats = ViconEstimator(ViconEstimatorConfig()).stats

    def set(self, estimate: StateEstimate) -> None:
        self._est = estimate

    @property
    def initialised(self) -> bool:
        return self._est is not None

    @property
    def time_ns(self) -> int | None:
        return None if self._est is None else self._est.stamp_ns

    def update(self, markers: ViconMarkers) -> StateEstimate | None:
        return self._est

    def ingest_healthy(self, markers: ViconMarkers) -> bool | None:
        return None if self._est is None else self._est.healthy

    def update_imu(self, imu: ImuSample) -> None:
        return None

    def estimate_at(self, stamp_ns: int) -> StateEstimate | None:
        return None if self._est is None else replace(self._est, stamp_ns=stamp_ns)


class _IdealWindSensor:
    """Stands in for the station's wind observer with the true wind (``wind_sensor=True``)."""

    def __init__(self) -> None:
        self.wind_ned_m_s = np.zeros(3)

    def update(self, estimate: StateEstimate, force_body_n: FloatArray, frozen: bool = False) -> StateEstimate:
        w = self.wind_ned_m_s.tolist()
        return replace(estimate, wind_ned_m_s=(w[0], w[1], w[2]))


def harness_station_config(controller: str, *, control_rate_hz: float, estimator_config: ViconEstimatorConfig,
                           use_imu: bool, fallback: str | None = None) -> GcsConfig:
    """The ground-station config a scenario flies: the product's defaults, the sim clock, no Foxglove, the
    lab's geofence; the runner falls back to ``fallback`` (default: the product's, or the controller itself)."""
    base = GcsConfig()
    fb = fallback or base.runner.fallback
    controllers = tuple(dict.fromkeys((controller, fb)))
    return replace(base, vehicle_id="harness", controller=controller, controllers=controllers, clock="sim",
                   foxglove=False, use_imu=use_imu, estimator=estimator_config,
                   runner=replace(base.runner, rate_hz=control_rate_hz, fallback=fb),
                   supervisor=replace(base.supervisor, geofence=LAB_GEOFENCE))


class Operator(Protocol):
    """The operator of a lockstep flight after the harness armed (``_run_one(operator=...)``).

    Called once per control tick, before the station's tick; returns the operator messages to hand the
    station at that tick (:class:`OperatorTargets` or :class:`OperatorCommand`) and whether the flight is
    over (the loop then stops before this tick).
    """

    def act(self, t_s: float, stamp_ns: int, station: Station, x: FloatArray) -> tuple[list[Any], bool]: ...


Tap = Callable[[str, Any, int], None]
"""``tap(topic, message, stamp_ns)``: every message into and out of the flying station, in order (an MCAP)."""


def _operate(station: Station, msgs: list[Any], stamp: int, tap: Tap | None) -> list[Output]:
    """Hand ``msgs`` (operator targets / commands) to the station; returns what it published."""
    out: list[Output] = []
    for m in msgs:
        if tap is not None:
            tap(m.TOPIC, m, stamp)
        out += station.on_targets(m, stamp) if isinstance(m, OperatorTargets) else station.on_command(m, stamp)
    return out


def _run_one(scenario: Scenario, controller: Controller | ControllerFactory, *, seed: int, estimator: str,
             plant_params: AirshipParams, mismatch: Mismatch | None, control_rate_hz: float, physics_rate_hz: float,
             vicon: ViconConfig | None, estimator_config: ViconEstimatorConfig | None, use_imu: bool,
             wind_sensor: bool, controller_name: str | None, operator: Operator | None = None,
             tap: Tap | None = None, configure: Callable[[GcsConfig], GcsConfig] | None = None) -> ScenarioResult:
    """One scenario flown by the real ground station (:class:`gcs.station.Station`) against the plant.

    Lockstep at the control rate: the plant advances one control period under the last force command,
    its VICON (and IMU) samples and a vehicle report go to the station in stamp order, then the station
    ticks once, as ``blimp gcs --clock sim`` does against the lockstep emulator. The harness plays the
    operator (takes the control lock and arms at the first healthy estimate) and the vehicle (arms on
    the station's order, holds its initial force until then, zero once disarmed). Without ``operator``
    the scenario's reference is flown as guidance's scripted reference; with one, guidance flies the
    targets ``operator.act`` sends (and the flight ends early when it says so). ``tap`` sees every
    message in and out of the station; ``configure`` adjusts the station's config (e.g. guidance).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {estimator!r}")
    n_sub_f = physics_rate_hz / control_rate_hz
    n_sub = round(n_sub_f)
    if n_sub < 1 or abs(n_sub - n_sub_f) > 1e-9 * n_sub_f:
        raise ValueError(f"control_rate_hz={control_rate_hz} must divide physics_rate_hz={physics_rate_hz}")
    dt_ctrl = 1.0 / control_rate_hz
    controller_params = mismatch.apply(plant_params) if mismatch is not None else plant_params
    if isinstance(controller, type) or not hasattr(controller, "step"):
        ctrl: Controller = controller(controller_params)
    else:
        if mismatch is not None:
            raise ValueError("model mismatch needs a controller factory (the controller is built on the "
                             "perturbed parameters)")
        ctrl = controller  # type: ignore[assignment]
    name = str(controller_name or getattr(ctrl, "name", type(ctrl).__name__))

    vicon_cfg = vicon or ViconConfig()
    outdoors = estimator == "gps_imu"  # the station's GPS/IMU estimator on the emulated GNSS, IMU and altimeter
    sensors = SensorsConfig(vicon=replace(vicon_cfg, enabled=not outdoors), imu=ImuConfig(enabled=use_imu or outdoors),
                            gps=GpsConfig(enabled=outdoors), altimeter=AltimeterConfig(enabled=outdoors),
                            mag=MagnetometerConfig(enabled=outdoors))
    x0, f0 = _initial_state(scenario, plant_params)
    sim = PlantSimulator(PlantConfig(physics_rate_hz=physics_rate_hz, seed=seed,
                                     initial_altitude_m=max(0.0, scenario.initial.altitude_m),
                                     wind=scenario.wind, sensors=sensors), plant_params)
    sim.state = x0.copy()
    sim.motor_force_body_n = f0.copy()
    sim.ground_contact = scenario.initial.altitude_m <= 0.0

    # the station, built as the product builds it, on the controller's (possibly mismatched) model
    cfg = harness_station_config(name, control_rate_hz=control_rate_hz, use_imu=use_imu,
                                 estimator_config=estimator_config or ViconEstimatorConfig.from_vicon(vicon_cfg),
                                 fallback=name if name not in REGISTRY else None)
    if outdoors:
        cfg = replace(cfg, estimator_source="gps_imu")
    if configure is not None:
        cfg = configure(cfg)
    built: dict[str, Controller] = {name: ctrl}
    for other in cfg.controllers:
        if other not in built:
            built[other] = build_controller(other, controller_params)
    runner = ControllerRunner(built, {n: review_verdict(n, c) for n, c in built.items()}, name, config=cfg.runner)
    station = Station(cfg, runner, trim_force_body_n(controller_params), params=controller_params)
    truth = _TruthEstimator() if estimator == "truth" else None
    if truth is not None:
        station.estimator = truth  # type: ignore[assignment]
    ideal_wind = _IdealWindSensor() if wind_sensor or truth is not None else None  # truth: the true wind too
    if ideal_wind is not None:
        station.wind = ideal_wind  # type: ignore[assignment]
    if operator is None:
        station.guidance.fly_program(lambda stamp_ns: scenario.reference(stamp_ns * 1e-9))

    n_ticks = math.floor(scenario.duration_s * control_rate_hz + 1e-9)
    K = n_ticks
    t_s = np.arange(K, dtype=float) * dt_ctrl
    xs = np.empty((K, 12))
    vg = np.empty((K, 3))
    refs = np.empty((K, len(REFERENCE_FIELDS)))
    f_cmd = np.empty((K, 3))
    f_app = np.empty((K, 3))
    wind_tick = np.empty((K, 3))
    solve = np.zeros(K)
    iters = np.zeros(K)
    ok = np.full(K, np.nan)
    e_pos = np.full((K, 3), np.nan)
    e_vel = np.full((K, 3), np.nan)
    e_att = np.full((K, 3), np.nan)
    e_ok = np.zeros(K)
    energy = np.zeros(3)
    peak = np.zeros(3)
    failures: list[tuple[float, str]] = []
    cmd = f0.copy()
    wind_now = _deterministic_wind(scenario, 0.0)
    phys_dt = 1.0 / physics_rate_hz
    vehicle_armed = False
    was_armed = False
    asked_to_arm = False

    wall0 = time.perf_counter()
    for k in range(K):
        t = k * dt_ctrl
        stamp = round(t * 1e9)
        x = sim.state
        outputs: list[Output] = []
        if operator is not None and asked_to_arm:
            msgs, done = operator.act(t, stamp, station, x)
            if done:
                K = k
                break
            outputs += _operate(station, msgs, stamp, tap)
        xs[k] = x
        R = R_world_body(x[9], x[10], x[11])
        vg[k] = R @ x[0:3] + wind_now
        wind_tick[k] = wind_now
        if truth is not None:
            truth.set(estimate_from_state(x, stamp, wind_now))
            station.on_vicon(ViconMarkers(stamp, k, (), ()), stamp)  # "a frame came": the truth is the estimate
        if ideal_wind is not None:
            ideal_wind.wind_ned_m_s = wind_now
        status = VehicleStatus(stamp, True, 0.0, vehicle_armed, 4, False, math.nan, math.nan, "", k, 0, False)
        if tap is not None:
            tap(VehicleStatus.TOPIC, status, stamp)
        station.on_vehicle_status(status, stamp)
        seen = station.last_estimate  # the supervisor arms on an estimate a tick has seen
        if not asked_to_arm and seen is not None and seen.healthy:
            outputs += _operate(station, [OperatorCommand(stamp, HARNESS_OPERATOR, "take_lock", ""),
                                          OperatorCommand(stamp, HARNESS_OPERATOR, "arm", "")], stamp, tap)
            asked_to_arm = True
        outputs += station.tick(stamp)
        ref_row: list[float] | None = None
        for topic, msg in outputs:
            if tap is not None:
                tap(topic, msg, stamp)
            if topic == ForceCommand.TOPIC:
                if vehicle_armed:
                    cmd = np.array(msg.force_body_n, dtype=float)
            elif topic == VehicleCommand.TOPIC:
                if msg.action == "arm":
                    vehicle_armed = was_armed = True
                elif msg.action == "disarm":
                    vehicle_armed = False
            elif topic == Reference.TOPIC:
                ref_row = _reference_row(msg)
        if was_armed and not vehicle_armed:
            cmd = np.zeros(3)  # a disarmed vehicle stops its motors
        refs[k] = ref_row if ref_row is not None else _reference_row(scenario.reference(t))
        step = station.last_step
        if step is not None:
            solve[k] = step.solve_time_s
            iters[k] = step.iterations
            ok[k] = 1.0 if step.ok else 0.0
            if not step.ok:
                failures.append((t, step.status))
        estimate = station.last_estimate
        if estimate is not None:
            e_pos[k] = estimate.position_ned_m
            e_vel[k] = estimate.velocity_ned_m_s
            e_att[k] = estimate.attitude_rpy_rad
            e_ok[k] = 1.0 if estimate.healthy else 0.0
        f_cmd[k] = cmd
        chunk = sim.advance(cmd, n_sub)
        af = np.abs(chunk.force_body_n)
        energy += af.sum(axis=0) * phys_dt
        np.maximum(peak, af.max(axis=0), out=peak)
        f_app[k] = chunk.force_body_n.mean(axis=0)
        wind_now = chunk.wind_ned_m_s[-1]
        if truth is None:
            for m in chunk.messages:
                if tap is not None:
                    tap(type(m).TOPIC, m, m.stamp_ns)
                station.on_sensor(m, m.stamp_ns)
    wall = time.perf_counter() - wall0
    kind = estimator + ("+wind" if wind_sensor and estimator == "vicon" else "")
    est_stats = asdict(station.estimator.stats) if truth is None and not outdoors else {}
    cut = slice(0, K)
    return ScenarioResult(
        scenario, name, seed, kind, dt_ctrl, t_s[cut], xs[cut], vg[cut], refs[cut], f_cmd[cut], f_app[cut],
        wind_tick[cut], solve[cut], iters[cut], ok[cut], e_pos[cut], e_vel[cut], e_att[cut], e_ok[cut], energy, peak,
        np.asarray(plant_params.force_limit_n, dtype=float), failures, est_stats, wall, plant_params,
        controller_params, mismatch, station_summary=station.summary())


# ----------------------------------------------------------------------------------------------
# Metrics


def step_response_metrics(t_s: FloatArray, y: FloatArray, t_step_s: float, y_from: float, y_to: float,
                          band: float = 0.02, t_end_s: float = math.inf, steady_window_s: float = 20.0
                          ) -> dict[str, float | None]:
    """Settling time, overshoot, rise time and steady-state error of one step response.

    Considers samples with ``t_step_s <= t < t_end_s``. Settling time: from the step until the output
    enters the band ``±band·|y_to − y_from|`` around ``y_to`` for good (interpolated between samples;
    None if it is outside at the end of the window). Overshoot: largest excursion beyond ``y_to`` in
    the step's direction, % of the step size. Rise time: 10 % to 90 % of the step (None if not
    reached). Steady-state error: mean ``y − y_to`` over the last ``steady_window_s`` of the window
    (at most its last quarter).
    """
    sel = (t_s >= t_step_s - 1e-12) & (t_s < t_end_s)
    t, yy = t_s[sel], y[sel]
    size = y_to - y_from
    out: dict[str, float | None] = {"time_s": float(t_step_s), "from": float(y_from), "to": float(y_to),
                                    "size": float(size)}
    if t.size < 2 or size == 0.0:
        return {**out, "settling_time_s": None, "overshoot_percent": None, "rise_time_s": None,
                "steady_state_error": None}
    err = yy - y_to
    tol = band * abs(size)
    outside = np.abs(err) > tol
    settling: float | None
    if not outside.any():
        settling = 0.0
    elif outside[-1]:
        settling = None
    else:
        i = int(np.flatnonzero(outside)[-1])
        # interpolate where |err| crosses tol between samples i (outside) and i+1 (inside)
        e0, e1 = abs(err[i]), abs(err[i + 1])
        frac = (e0 - tol) / (e0 - e1) if e0 != e1 else 1.0
        settling = float(t[i] + frac * (t[i + 1] - t[i]) - t_step_s)
    direction = math.copysign(1.0, size)
    over = max(0.0, float(np.max(err * direction))) / abs(size) * 100.0
    progress = (yy - y_from) / size
    rise: float | None = None
    i10 = np.flatnonzero(progress >= 0.1)
    i90 = np.flatnonzero(progress >= 0.9)
    if i10.size and i90.size:
        rise = float(t[i90[0]] - t[i10[0]])
    window = min(steady_window_s, 0.25 * (t[-1] - t[0]))
    tail = t >= t[-1] - window
    return {**out, "settling_time_s": settling, "overshoot_percent": over, "rise_time_s": rise,
            "steady_state_error": float(np.mean(err[tail]))}


def _percentile(a: FloatArray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def metrics(result: ScenarioResult | FamilyResult) -> dict[str, Any]:
    """The figures of a run (JSON-ready; None where a figure does not exist, e.g. never settled)."""
    if isinstance(result, FamilyResult):
        return family_metrics(result)
    sc = result.scenario
    t = result.t_s
    dt = result.control_dt_s
    out: dict[str, Any] = {
        "scenario": sc.name, "controller": result.controller, "seed": result.seed, "estimator": result.estimator,
        "mismatch": result.mismatch.as_dict() if result.mismatch is not None else None,
        "duration_s": float(sc.duration_s), "control_rate_hz": 1.0 / dt, "mode": sc.reference.mode,
    }
    if sc.labels:
        out["labels"] = dict(sc.labels)
    outputs: dict[str, Any] = {}
    steps_by_output: dict[str, list[StepEvent]] = {}
    for s in sc.reference.steps:
        before = sc.reference(s.time_s - 1e-6)
        if getattr(before, s.output) != s.value:  # a step that does not change the output is no step
            steps_by_output.setdefault(s.output, []).append(s)
    for name in sc.outputs:
        y = result.output(name)
        r = result.reference_of(name)
        valid = np.isfinite(r) & np.isfinite(y)
        if not valid.any():
            continue
        e = y[valid] - r[valid]
        tail = t[valid] >= t[valid][-1] - sc.steady_window_s
        ref_tail = float(np.mean(r[valid][tail]))
        ss = float(np.mean(e[tail]))
        entry: dict[str, Any] = {
            "rms_error": float(np.sqrt(np.mean(e * e))), "max_abs_error": float(np.max(np.abs(e))),
            "steady_state_error": ss,
            "steady_state_error_percent": abs(ss) / abs(ref_tail) * 100.0 if abs(ref_tail) > 1e-9 else None,
        }
        steps = []
        events = steps_by_output.get(name, [])
        for i, s in enumerate(events):
            y_from = float(getattr(sc.reference(s.time_s - 1e-6), name))
            if not math.isfinite(y_from):
                y_from = float(y[0])
            t_end = events[i + 1].time_s if i + 1 < len(events) else math.inf
            steps.append(step_response_metrics(t, y, s.time_s, y_from, s.value, sc.settle_band, t_end,
                                               sc.steady_window_s))
        if steps:
            entry["steps"] = steps
        outputs[name] = entry
    out["outputs"] = outputs
    # position error (3-D, where the reference commands position)
    dist = result.position_error_m()
    out["position_error_m"] = {"rms": float(np.sqrt(np.mean(dist**2))), "max": float(np.max(dist)),
                               "final": float(dist[-1])}
    limit = result.force_limit_n
    sat = np.abs(result.force_cmd_n) >= limit * (1.0 - 1e-3)
    cmd_steps = np.diff(np.nan_to_num(result.force_cmd_n), axis=0)
    out["forces"] = {
        "energy_n_s": result.energy_n_s.tolist(), "energy_total_n_s": float(result.energy_n_s.sum()),
        "peak_applied_n": result.peak_applied_n.tolist(),
        "peak_command_n": np.max(np.abs(result.force_cmd_n), axis=0).tolist(),
        "saturation_time_s": (sat.sum(axis=0) * dt).tolist(),
        "saturation_fraction": sat.mean(axis=0).tolist(),
        "limit_n": limit.tolist(),
        # chatter: how much the command changes from one control period to the next, per axis
        "step_change_rms_n": (np.sqrt(np.mean(cmd_steps**2, axis=0)) if cmd_steps.size else np.zeros(3)).tolist(),
        "step_change_max_n": (np.max(np.abs(cmd_steps), axis=0) if cmd_steps.size else np.zeros(3)).tolist(),
    }
    called = np.isfinite(result.ok)
    st = result.solve_time_s[called]
    out["solver"] = {
        "median_s": _percentile(st, 50), "p99_s": _percentile(st, 99), "max_s": float(st.max()) if st.size else 0.0,
        "deadline_misses": int(np.sum(st > dt)), "iterations_median": _percentile(result.iterations[called], 50),
    }
    out["controller_failures"] = len(result.failures)
    out["first_failure"] = ({"time_s": result.failures[0][0], "status": result.failures[0][1]}
                            if result.failures else None)
    out["ticks_without_control"] = int(np.sum(~called))
    est_err = np.linalg.norm(result.estimate_position_ned_m - result.x[:, 6:9], axis=1)
    vel_err = np.linalg.norm(result.estimate_velocity_ned_m_s - result.ground_velocity_ned_m_s, axis=1)
    have = np.isfinite(est_err)
    out["estimator"] = {
        "kind": result.estimator,
        "unhealthy_ticks": int(np.sum(result.estimate_healthy < 0.5)),
        "position_rms_error_m": float(np.sqrt(np.mean(est_err[have] ** 2))) if have.any() else None,
        "velocity_rms_error_m_s": float(np.sqrt(np.mean(vel_err[have] ** 2))) if have.any() else None,
        "stats": result.estimator_stats,
    }
    out["wind_max_m_s"] = float(np.max(np.linalg.norm(result.wind_ned_m_s, axis=1)))
    if math.isfinite(sc.hold_radius_m):
        judged = t >= sc.hold_from_s
        finite = bool(np.all(np.isfinite(result.x)))
        within = bool(np.all(dist[judged] <= sc.hold_radius_m)) and finite
        forces_ok = bool(np.all(np.abs(result.force_cmd_n) <= limit + 1e-9))
        # the station skips the controller on a tick without a fresh estimate (a VICON dropout) and coasts:
        # such ticks are counted above, a failsafe (the supervisor took the vehicle) is a loss
        failsafe = any(t.get("to") in ("failsafe", "estop") for t in result.station_summary.get("transitions", ()))
        out["held"] = within and forces_ok and not result.failures and not failsafe
        # not held, but back: blown off (e.g. while turning into a rising wind) and on station at the end
        out["recovered"] = finite and float(dist[-1]) <= sc.hold_radius_m
    out["wall_time_s"] = result.wall_time_s
    out["realtime_factor"] = sc.duration_s / result.wall_time_s if result.wall_time_s > 0 else None
    return out


def hull_drag_limits(params: AirshipParams = THESIS_BLIMP) -> dict[str, float]:
    """Air speeds at which the steady hull drag reaches the force limit: head-on (x) and side-on (y), m/s."""
    c = ModelConstants.from_params(params).values

    def speed(k_quad: float, lin: float, f: float) -> float:
        return (-lin + math.sqrt(lin * lin + 4.0 * k_quad * f)) / (2.0 * k_quad)

    return {"head_on_m_s": speed(float(c[K_KAX]), float(c[K_DLIN]), params.force_limit_n[0]),
            "side_on_m_s": speed(float(c[K_KCR]), float(c[K_DLIN]), params.force_limit_n[1])}


def family_metrics(result: FamilyResult) -> dict[str, Any]:
    """Per member: labels, RMS / max position error, held; per direction: the highest speed held."""
    runs = []
    for m in result.members:
        mm = metrics(m)
        runs.append({**dict(m.scenario.labels), "name": m.scenario.name,
                     "rms_position_error_m": mm["position_error_m"]["rms"],
                     "max_position_error_m": mm["position_error_m"]["max"],
                     "final_position_error_m": mm["position_error_m"]["final"],
                     "held": mm.get("held"), "recovered": mm.get("recovered"),
                     "saturation_fraction": mm["forces"]["saturation_fraction"],
                     "energy_total_n_s": mm["forces"]["energy_total_n_s"],
                     "controller_failures": mm["controller_failures"],
                     "solver_p99_s": mm["solver"]["p99_s"], "solver_max_s": mm["solver"]["max_s"],
                     "deadline_misses": mm["solver"]["deadline_misses"]})
    out: dict[str, Any] = {"scenario": result.family.name, "controller": result.controller, "seed": result.seed,
                           "estimator": result.estimator,
                           "mismatch": result.mismatch.as_dict() if result.mismatch is not None else None,
                           "runs": runs}
    if runs and "from_deg" in runs[0] and "speed_m_s" in runs[0]:
        by_dir: dict[float, list[dict[str, Any]]] = {}
        for r in runs:
            by_dir.setdefault(r["from_deg"], []).append(r)
        held_max: dict[str, float] = {}
        held_any: dict[str, float] = {}
        for d, rs in sorted(by_dir.items()):
            rs = sorted(rs, key=lambda r: r["speed_m_s"])
            best = 0.0
            for r in rs:  # highest speed such that it and every lower tested speed held
                if not r["held"]:
                    break
                best = r["speed_m_s"]
            held_max[f"{d:g}"] = best
            held_any[f"{d:g}"] = max((r["speed_m_s"] for r in rs if r["held"]), default=0.0)
        out["max_held_speed_m_s"] = held_max
        out["max_held_speed_any_m_s"] = held_any
        out["max_held_speed_all_directions_m_s"] = min(held_max.values()) if held_max else 0.0
        out["rms_position_error_at_6_m_s"] = {f"{r['from_deg']:g}": r["rms_position_error_m"] for r in runs
                                              if abs(r["speed_m_s"] - 6.0) < 1e-9}
        plant = result.members[0].plant_params if result.members else THESIS_BLIMP
        out["physical_limit_m_s"] = hull_drag_limits(plant)
    out["wall_time_s"] = result.wall_time_s
    sim_s = sum(m.scenario.duration_s for m in result.members)
    out["realtime_factor"] = sim_s / result.wall_time_s if result.wall_time_s > 0 else None
    return out


# ----------------------------------------------------------------------------------------------
# Output files


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(o: Any) -> Any:
    """Replace non-finite floats by None (strict JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o


def write_json(path: Path, data: Any) -> None:
    """Strict JSON (NaN/inf → null), indented."""
    path.write_text(json.dumps(_clean(data), indent=2, default=_json_default, allow_nan=False) + "\n")


def write_outputs(result: ScenarioResult | FamilyResult, out_dir: str | Path, plots: bool = True) -> dict[str, Any]:
    """Write ``metrics.json`` and the PNG figures into ``out_dir``; return the metrics."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = metrics(result)
    files: list[str] = []
    if plots:
        from studies import plots as plotting

        files = [p.name for p in plotting.plot_result(result, out)]
    m["figures"] = files
    write_json(out / "metrics.json", m)
    return m


def run_named(scenario_name: str, controller_name: str, *, seed: int = 1, truth: bool = False,
              mismatch: Mismatch | None = None, use_imu: bool = False, wind_sensor: bool = False,
              progress: Callable[[str], None] | None = None,
              plant_params: AirshipParams = THESIS_BLIMP,
              settings: Mapping[str, Any] | None = None) -> ScenarioResult | FamilyResult:
    """Build the scenario and controller by name and run (what ``blimp scenario NAME`` does); the plant
    flies ``plant_params`` and the controller is built on them (on the mismatched copy with ``mismatch``),
    with ``settings`` (a ``[gcs.<name>]`` table, as the ground station flies it) over its preset."""
    from studies.scenarios import get_scenario

    scenario = get_scenario(scenario_name)
    build_controller(controller_name, plant_params, settings)  # fail early, with the clear message

    def factory(params: AirshipParams) -> Controller:
        return build_controller(controller_name, params, settings)

    return run_scenario(scenario, factory, seed=seed, estimator="truth" if truth else "vicon", mismatch=mismatch,
                        use_imu=use_imu, wind_sensor=wind_sensor, controller_name=controller_name,
                        progress=progress, plant_params=plant_params)
