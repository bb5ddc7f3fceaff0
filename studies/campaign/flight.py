"""One campaign flight: a :class:`FlightPlan` flown by the real ground station, its figures, its log.

The harness (:func:`studies.harness._run_one`) flies :class:`gcs.station.Station` in lockstep with the
plant. Here the harness plays an operator who, once the vehicle is armed, sends the plan's targets as
one :class:`blimp.wire.OperatorTargets` ("replace"): guidance transits to each and holds it. Guidance's
arrival test is set to the campaign's success radius and hold time, so it moves on to the next target
exactly when the present one has been held; a target not held by ``deadline + hold`` after it became
active is given up (the operator replaces the queue by the targets after it). The flight ends after
the last target (held or given up).

Judged per target (on the station's estimate, as guidance judges it; VICON's error is millimetres):
reached = entered the radius within ``deadline_s`` of activation and stayed ``hold_s``; time to reach;
RMS distance (true position) while holding. Per flight: see :func:`flight_figures`. Every message into
and out of the station is kept in memory; a failed flight's is written as an MCAP with the live
recorder's schemas (:class:`gcs.recorder.McapRecorder`) under the live key space ``blimp/harness/...``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from blimp import wire
from blimp.frames import FloatArray
from blimp.wire import OperatorTargets, StateEstimate
from controllers.base import Controller
from controllers.mpc.linear import enable_design_cache
from controllers.registry import build_controller
from gcs.foxglove_view import FoxgloveView
from gcs.recorder import McapRecorder
from gcs.station import GcsConfig, Station
from plant_emulator.wind import WindConfig
from studies.campaign.blas import one_blas_thread
from studies.campaign.missions import FlightPlan
from studies.campaign.spec import resolve_airframe
from studies.harness import HARNESS_OPERATOR, Mismatch, ScenarioResult, _run_one
from studies.scenarios import InitialState, Scenario, StepProgram, wind_from

HARNESS_ESTIMATOR = {"vicon": "vicon", "gps": "gps_imu", "truth": "truth"}
"""A spec's estimator -> the harness's (``studies.harness.ESTIMATORS``)."""
BLOWN_AWAY_M = 5.0
"""A vehicle farther than this from its active target (and farther than the leg it started) with no
warning said since the target became active is "blown away silently", m."""
CRASH_ENV = "BLIMP_CAMPAIGN_CRASH"
"""Test hook: ``KEY:MARKER_FILE``; the flight KEY kills its process (``os._exit``) once (while MARKER_FILE
does not exist; it is created first); ``KEY:`` (no file): every time."""


@dataclass
class TargetRecord:
    """How one target went."""

    position_ned_m: tuple[float, float, float]
    activated_s: float
    reached: bool = False
    time_to_reach_s: float | None = None
    hold_rms_m: float | None = None
    given_up: bool = False


@dataclass
class TargetOperator:
    """The harness as the operator of a campaign flight (:class:`studies.harness.Operator`)."""

    plan: FlightPlan
    records: list[TargetRecord] = field(default_factory=list)
    blown_away: int = 0
    """Episodes of "blown away silently" (rising edges)."""
    _sent: bool = False
    _arrivals: int = 0
    _current: int = 0
    _leg_m: float = 0.0
    _warnings_at_activation: int = 0
    _away: bool = False

    def _activate(self, i: int, t_s: float, x: FloatArray, warnings: int) -> None:
        self._current = i
        p = self.plan.targets_ned_m[i]
        self.records.append(TargetRecord(p, t_s))
        self._leg_m = float(np.linalg.norm(np.asarray(p) - x[6:9]))
        self._warnings_at_activation = warnings
        self._away = False

    def act(self, t_s: float, stamp_ns: int, station: Station, x: FloatArray) -> tuple[list[Any], bool]:
        """Send the targets once armed; note arrivals; give a target up at its deadline plus hold."""
        targets = self.plan.targets_ned_m
        warnings = count_warnings(station)
        if not self._sent:
            if station.supervisor.state != "armed":
                return [], t_s > 30.0  # never armed in 30 s: the flight is over (every target missed)
            self._sent = True
            self._activate(0, t_s, x, warnings)
            return [_targets_msg(stamp_ns, targets)], False
        arrivals = station.guidance.arrivals
        msgs: list[Any] = []
        while self._arrivals < len(arrivals):
            a = arrivals[self._arrivals]
            self._arrivals += 1
            if a.target.kind != "target":
                continue
            rec = self.records[-1]
            rec.time_to_reach_s = (a.reached_ns - a.activated_ns) * 1e-9
            rec.reached = rec.time_to_reach_s <= self.plan.deadline_s + 1e-9
            rec.hold_rms_m = math.nan  # filled from the true track after the flight
            if self._current + 1 >= len(targets):
                return [], True
            self._activate(self._current + 1, t_s, x, warnings)
        if t_s - self.records[-1].activated_s > self.plan.deadline_s + self.plan.hold_s:
            self.records[-1].given_up = True
            if self._current + 1 >= len(targets):
                return [], True
            self._activate(self._current + 1, t_s, x, warnings)
            msgs.append(_targets_msg(stamp_ns, targets[self._current:]))
        self._check_blown_away(x, warnings, str(station.supervisor.state), bool(station.envelope.active))
        return msgs, False

    def _check_blown_away(self, x: FloatArray, warnings: int, state: str, advising: bool) -> None:
        """Silent: flying normally ("armed", not in a hold or failsafe the status shows), no advisory raised now
        and no warning since the target became active."""
        d = float(np.linalg.norm(np.asarray(self.plan.targets_ned_m[self._current]) - x[6:9]))
        away = (d > max(BLOWN_AWAY_M, self._leg_m + self.plan.radius_m) and state == "armed" and not advising
                and warnings == self._warnings_at_activation)
        if away and not self._away:
            self.blown_away += 1
        self._away = away


def count_warnings(station: Station) -> int:
    """Warnings the station has said so far: supervisor transitions out of flight into anything but "armed"
    (hold, failsafe, estop, landed, disarmed; not the arming steps), the runner's controller fallbacks and the
    envelope's advisories raised (``gcs.envelope``: wind beyond what the airframe holds, blown off the reference)."""
    n = sum(1 for t in station.supervisor.transitions if t.to_state != "armed" and t.from_state != "disarmed")
    return n + sum(1 for e in station.runner.events if "fell back" in e) + station.envelope.raised


def _targets_msg(stamp_ns: int, points: tuple[tuple[float, float, float], ...]) -> OperatorTargets:
    return OperatorTargets(stamp_ns, HARNESS_OPERATOR, "replace", tuple(points), tuple(math.nan for _ in points))


def scenario_of(plan: FlightPlan) -> Scenario:
    """The harness scenario of a plan: its start, its air, its longest duration (the reference is the start
    point: flown only until the operator's targets arrive)."""
    n, e, d = plan.start_ned_m
    steady = wind_from(plan.wind_from_deg, plan.wind_speed_m_s)
    wind = WindConfig(steady_ned_m_s=steady,
                      gusts=plan.gusts,
                      turbulence_sigma_m_s=plan.turbulence_sigma_m_s,
                      turbulence_length_scale_m=plan.turbulence_length_scale_m,
                      turbulence_airspeed_m_s=max(1.0, plan.wind_speed_m_s))
    initial = InitialState(north_m=n, east_m=e, altitude_m=-d, yaw_deg=plan.start_heading_deg,
                           trimmed=plan.start_mode == "air")
    hold = StepProgram("position", (("north_m", n), ("east_m", e), ("altitude_m", max(-d, 1.0))))
    return Scenario(plan.key, f"campaign {plan.campaign} flight {plan.key}", plan.max_duration_s, hold, wind,
                    initial)


@dataclass
class FlownFlight:
    """A flown plan: the harness result, the operator's records and the station's messages."""

    plan: FlightPlan
    result: ScenarioResult
    operator: TargetOperator
    messages: list[tuple[str, Any, int]]
    wall_time_s: float


def fly(plan: FlightPlan) -> FlownFlight:
    """Fly ``plan`` (deterministic: the same plan flies the same flight)."""
    _maybe_crash(plan.key)
    enable_design_cache()  # a worker's flights after its first copy the MPC's designs (identical forces)
    vehicle = resolve_airframe(plan.airframe, plan.airframe_source)
    mismatch = Mismatch(**plan.mismatch)
    op = TargetOperator(plan)
    messages: list[tuple[str, Any, int]] = []

    def tap(topic: str, msg: Any, stamp_ns: int) -> None:
        messages.append((topic, msg, stamp_ns))

    def configure(cfg: GcsConfig) -> GcsConfig:
        g = replace(cfg.guidance, arrival_radius_m=plan.radius_m, dwell_s=plan.hold_s)
        return replace(cfg, guidance=g, foxglove=False, vehicle=vehicle)  # the log's Foxglove view: write_mcap

    def factory(params: Any) -> Controller:
        return build_controller(plan.controller, params, plan.settings)

    t0 = time.perf_counter()
    with one_blas_thread():  # the same arithmetic on any machine, no threads competing with the pool's workers
        res = _run_one(scenario_of(plan), factory, seed=plan.sensor_seed,
                       estimator=HARNESS_ESTIMATOR[plan.estimator],
                       plant_params=vehicle.airship, mismatch=mismatch, control_rate_hz=plan.control_rate_hz,
                       physics_rate_hz=100.0, vicon=None, estimator_config=None, use_imu=False, wind_sensor=False,
                       controller_name=plan.controller, operator=op, tap=tap, configure=configure)
    return FlownFlight(plan, res, op, messages, time.perf_counter() - t0)


def _maybe_crash(key: str) -> None:
    hook = os.environ.get(CRASH_ENV, "")
    if not hook:
        return
    want, _, marker = hook.partition(":")
    if want != key:
        return
    if not marker:
        os._exit(17)
    if not Path(marker).exists():
        Path(marker).write_text(f"{key} crashed here once (pid {os.getpid()})\n")
        os._exit(17)


# ----------------------------------------------------------------------------------------------
# figures


def _hold_rms(res: ScenarioResult, target: tuple[float, float, float], from_s: float, to_s: float) -> float | None:
    sel = (res.t_s >= from_s - 1e-9) & (res.t_s <= to_s + 1e-9)
    if not sel.any():
        return None
    d = np.linalg.norm(res.x[sel, 6:9] - np.asarray(target), axis=1)
    return float(np.sqrt(np.mean(d * d)))


def _wind_error(flown: FlownFlight) -> float | None:
    """RMS |estimated − true| wind over the ticks the station had a finite wind estimate, m/s."""
    res = flown.result
    est = {s: m.wind_ned_m_s for t, m, s in flown.messages if t == StateEstimate.TOPIC}
    errs = []
    for k, t in enumerate(res.t_s):
        w = est.get(round(t * 1e9))
        if w is not None and all(math.isfinite(v) for v in w):
            errs.append(float(np.linalg.norm(np.asarray(w) - res.wind_ned_m_s[k])))
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else None


def _estimate_error(flown: FlownFlight) -> dict[str, float | None]:
    """The station's state estimate against the plant's truth over the ticks it had one: RMS and largest
    position error, RMS horizontal and height error (m), RMS yaw error (deg). Outdoors (the GPS/IMU EKF) this
    is the GPS-grade error a target radius must allow for; indoors (VICON) millimetres."""
    res = flown.result
    est = {s: m for t, m, s in flown.messages if t == StateEstimate.TOPIC}
    rows = []
    for k, t in enumerate(res.t_s):
        m = est.get(round(t * 1e9))
        if m is None or not all(math.isfinite(v) for v in m.position_ned_m):
            continue
        d = np.asarray(m.position_ned_m) - res.x[k, 6:9]
        yaw = math.remainder(m.attitude_rpy_rad[2] - res.x[k, 11], math.tau)
        rows.append((float(np.linalg.norm(d)), math.hypot(d[0], d[1]), abs(float(d[2])), abs(yaw)))
    if not rows:
        return {"position_rms_m": None, "position_max_m": None, "horizontal_rms_m": None, "height_rms_m": None,
                "yaw_rms_deg": None}
    a = np.asarray(rows)
    rms = np.sqrt(np.mean(a * a, axis=0))
    return {"position_rms_m": float(rms[0]), "position_max_m": float(a[:, 0].max()),
            "horizontal_rms_m": float(rms[1]), "height_rms_m": float(rms[2]), "yaw_rms_deg": math.degrees(rms[3])}


def _excursion(res: ScenarioResult) -> float:
    """Largest distance between the true position and guidance's reference while it was flown, m."""
    ref = np.column_stack([res.reference[:, 1], res.reference[:, 2], -res.reference[:, 3]])
    d = np.linalg.norm(res.x[:, 6:9] - ref, axis=1)
    d = d[np.isfinite(d)]
    return float(d.max()) if d.size else 0.0


def flight_figures(flown: FlownFlight) -> dict[str, Any]:
    """The per-flight figures (JSON-ready)."""
    res, op, plan = flown.result, flown.operator, flown.plan
    for rec, a in zip(op.records, [a for a in res.station_summary["arrivals"] if a["kind"] == "target"],
                      strict=False):
        rec.hold_rms_m = _hold_rms(res, rec.position_ned_m, a["reached_ns"] * 1e-9, a["done_ns"] * 1e-9)
    dt = res.control_dt_s
    limit = res.force_limit_n
    sat = np.any(np.abs(res.force_cmd_n) >= limit * (1.0 - 1e-3), axis=1)
    called = np.isfinite(res.ok)
    reached = [r for r in op.records if r.reached]
    n_targets = len(plan.targets_ned_m)
    return {
        "success": len(reached) == n_targets, "targets": n_targets, "targets_reached": len(reached),
        "time_to_reach_s": [r.time_to_reach_s for r in reached],
        "hold_rms_m": [r.hold_rms_m for r in reached],
        "max_excursion_m": _excursion(res), "energy_n_s": float(res.energy_n_s.sum()),
        "saturated_s": float(sat.sum() * dt), "solver_failures": len(res.failures),
        "deadline_misses": int(np.sum(res.solve_time_s[called] > dt)),
        "solve_time_p99_ms": float(np.percentile(res.solve_time_s[called], 99) * 1e3) if called.any() else None,
        "wind_estimate_rms_m_s": _wind_error(flown), "estimate_error": _estimate_error(flown),
        "warnings": count_warnings_summary(res.station_summary),
        "advisories": int(res.station_summary.get("advisories_raised", 0)),
        "blown_away_silently": op.blown_away, "final_state": str(res.station_summary["state"]),
        "flight_s": float(len(res.t_s) * dt), "wall_s": flown.wall_time_s,
        "per_target": [{"position_ned_m": list(r.position_ned_m), "activated_s": r.activated_s, "reached": r.reached,
                        "time_to_reach_s": r.time_to_reach_s, "hold_rms_m": r.hold_rms_m, "given_up": r.given_up}
                       for r in op.records],
        "track_ned_m": _track(res),
    }


def count_warnings_summary(summary: dict[str, Any]) -> int:
    """:func:`count_warnings` from a station summary (transitions into anything but "armed", fallbacks)."""
    n = sum(1 for t in summary["transitions"] if t["to"] != "armed" and t["from"] != "disarmed")
    return n + sum(1 for e in summary["events"] if "fell back" in e["text"]) + int(summary.get("advisories_raised", 0))


def _track(res: ScenarioResult, every_s: float = 1.0) -> list[list[float]]:
    """The true position every ``every_s`` (north, east, down; mm), for the worst flights' plots."""
    step = max(1, round(every_s / res.control_dt_s))
    return [[round(float(v), 3) for v in p] for p in res.x[::step, 6:9]]


# ----------------------------------------------------------------------------------------------
# the log


def write_mcap(flown: FlownFlight, path: Path, vehicle_id: str = "harness", *, foxglove_views: bool = False) -> int:
    """Write every message into and out of the flying station as the live recorder would; returns the count.

    Keys ``blimp/<vehicle_id>/<topic>``, payloads as on the wire (``blimp.wire.encode``), log time = the message's
    simulated stamp: the live stack's channels and JSON schemas, which ``blimp web`` replay reads and Foxglove
    opens. ``foxglove_views``: also the recorder's Foxglove view channels (``gcs.foxglove_view``: Foxglove's
    own schemas). Off by default, as they more than double the time to write a failed flight's log (a 250 s
    MPC flight: 1.86 s against 0.79 s) and most flights of a hard campaign fail; ``blimp log foxglove IN
    OUT`` adds them to a log afterwards, the same bytes.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".mcap.part")
    view = (FoxgloveView(vehicle_id, resolve_airframe(flown.plan.airframe, flown.plan.airframe_source))
            if foxglove_views else None)
    with tmp.open("wb") as f:
        rec = McapRecorder(f, view=view)
        with rec:
            n = _write_messages(rec, flown, vehicle_id)
    tmp.replace(path)
    return n


def _write_messages(rec: McapRecorder, flown: FlownFlight, vehicle_id: str) -> int:
    n = last = 0
    keys: dict[str, str] = {}
    encode = wire.encode
    for topic, msg, stamp in flown.messages:
        decoded = not isinstance(msg, bytes)
        payload = encode(msg) if decoded else msg
        last = max(last, stamp)  # log time never goes back (samples are handed over in stamp order)
        key = keys.get(topic)
        if key is None:
            key = keys[topic] = wire.key(vehicle_id, topic)
        rec.write(key, payload, last, message=msg if decoded else None)
        n += 1
    return n
