"""Scenario harness: metrics on known signals, closed-loop runs with a PD controller, files, options."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from blimp.frames import R_body_world
from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference, StateEstimate
from controllers.base import ControlResult, check_inputs, invalid
from controllers.registry import UnknownControllerError, build_controller
from plant_emulator.wind import WindModel
from studies import scenario_cli
from studies.harness import (
    FamilyResult,
    Mismatch,
    ScenarioResult,
    hull_drag_limits,
    metrics,
    run_scenario,
    step_response_metrics,
    write_outputs,
)
from studies.scenarios import (
    LineTrack,
    Scenario,
    StepEvent,
    StepProgram,
    get_scenario,
    ramped_steady_wind,
    scenario_names,
    station_wind,
    wind_from,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class PdController:
    """World-frame PD toward the target plus the net weight (feed-forward), rotated into the body."""

    name = "pd"

    def __init__(self, params: AirshipParams = THESIS_BLIMP) -> None:
        self.params = params
        self.kp = np.array([0.4, 0.4, 1.5])
        self.kd = np.array([1.2, 1.2, 2.5])
        self.steps = 0

    def reset(self, force_body_n=None) -> None:
        self.steps = 0

    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        why = check_inputs(estimate, reference, dt_s)
        if why:
            return invalid(why)
        self.steps += 1
        p = np.asarray(estimate.position_ned_m)
        v = np.asarray(estimate.velocity_ned_m_s)
        north = reference.north_m if reference.mode == "position" else p[0]
        f_world = self.kp * (np.array([north, reference.east_m, -reference.altitude_m]) - p) - self.kd * v
        f_world[2] -= self.params.net_weight_n
        f_body = R_body_world(*estimate.attitude_rpy_rad) @ f_world
        return ControlResult(np.clip(f_body, -5.0, 5.0), True, solve_time_s=1e-4, iterations=1)


class FixedForce:
    """Always the plant's hover-trim force (independent of its own params): probes the plant."""

    name = "fixed"

    def __init__(self, params: AirshipParams = THESIS_BLIMP) -> None:
        self.params = params
        self.force = hover_trim(AirshipModel(THESIS_BLIMP), 1.0).u

    def reset(self, force_body_n=None) -> None:
        pass

    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        return ControlResult(self.force.copy(), True)


def short_hover(duration_s: float = 20.0) -> Scenario:
    sc = get_scenario("hover")
    assert isinstance(sc, Scenario)
    return replace(sc, duration_s=duration_s)


# ----------------------------------------------------------------------------------------------
# Metrics on synthetic signals


def second_order_step(t: np.ndarray, zeta: float, wn: float) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + phi)


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_settling_time_overshoot_and_rise_of_a_second_order_step(zeta: float) -> None:
    wn = 1.2
    t = np.arange(0.0, 60.0, 0.01)
    y = 2.0 + 3.0 * second_order_step(t - 5.0, zeta, wn) * (t >= 5.0)  # step 2 → 5 at t = 5
    m = step_response_metrics(t, y, 5.0, 2.0, 5.0, band=0.02)
    expected_os = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert m["overshoot_percent"] == pytest.approx(expected_os, abs=0.05)
    # reference settling time from a dense evaluation (last exit of the 2 % band)
    td = np.arange(0.0, 55.0, 1e-5)
    outside = np.abs(second_order_step(td, zeta, wn) - 1.0) > 0.02
    t_settle = td[np.flatnonzero(outside)[-1]]
    assert m["settling_time_s"] == pytest.approx(t_settle, abs=2e-3)
    inside10 = td[np.flatnonzero(second_order_step(td, zeta, wn) >= 0.1)[0]]
    inside90 = td[np.flatnonzero(second_order_step(td, zeta, wn) >= 0.9)[0]]
    assert m["rise_time_s"] == pytest.approx(inside90 - inside10, abs=0.011)
    assert m["steady_state_error"] is not None and abs(m["steady_state_error"]) < 1e-6
    # a response that never settles reports None; a downward step works too
    assert step_response_metrics(t, y, 5.0, 2.0, 8.0)["settling_time_s"] is None
    down = step_response_metrics(t, 7.0 - (y - 2.0), 5.0, 7.0, 4.0)
    assert down["overshoot_percent"] == pytest.approx(expected_os, abs=0.05)


def synthetic_result(scenario: Scenario, t: np.ndarray, y_by_output: dict[str, np.ndarray],
                     force: np.ndarray | None = None) -> ScenarioResult:
    K = t.size
    x = np.zeros((K, 12))
    for name, y in y_by_output.items():
        col = {"u_m_s": 0, "north_m": 6, "east_m": 7}.get(name)
        if name == "altitude_m":
            x[:, 8] = -y
        else:
            x[:, col] = y
    refs = np.array([[getattr(scenario.reference(tk), f) for f in ("u_m_s", "north_m", "east_m", "altitude_m",
                                                                  "yaw_rad")] for tk in t])
    f = np.zeros((K, 3)) if force is None else force
    z3 = np.zeros((K, 3))
    return ScenarioResult(scenario, "synthetic", 0, "truth", float(t[1] - t[0]), t, x, z3, refs, f, f, z3,
                          np.full(K, 1e-3), np.ones(K), np.ones(K), x[:, 6:9], z3, z3, np.ones(K),
                          np.abs(f).sum(axis=0) * (t[1] - t[0]), np.abs(f).max(axis=0), np.full(3, 5.0))


def test_metrics_rms_max_steady_state_saturation_and_solver_figures_on_synthetic_signals() -> None:
    sc = Scenario("syn", "", 100.0, StepProgram("speed", (("u_m_s", 1.0), ("east_m", 0.0), ("altitude_m", 1.0))),
                  steady_window_s=20.0)
    t = np.arange(0.0, 100.0, 0.1)
    u = 1.0 + 0.1 * np.sin(2 * math.pi * t / 10.0)  # RMS error 0.1/√2, max 0.1, mean 0
    east = np.full_like(t, 0.3)  # constant offset
    alt = 1.0 - 0.02 * (t >= 75.0)  # steady-state error only at the end (window: last 20 s)
    force = np.zeros((t.size, 3))
    force[:, 1] = 5.0 * (t < 10.0)  # saturated for 10 s
    force[:, 0] = 2.0
    r = synthetic_result(sc, t, {"u_m_s": u, "east_m": east, "altitude_m": alt}, force)
    m = metrics(r)
    assert m["outputs"]["u_m_s"]["rms_error"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)
    assert m["outputs"]["u_m_s"]["max_abs_error"] == pytest.approx(0.1, rel=1e-3)
    assert m["outputs"]["east_m"]["rms_error"] == pytest.approx(0.3)
    assert m["outputs"]["altitude_m"]["steady_state_error"] == pytest.approx(-0.02)
    assert m["outputs"]["altitude_m"]["steady_state_error_percent"] == pytest.approx(2.0)
    assert m["forces"]["saturation_time_s"] == pytest.approx([0.0, 10.0, 0.0])
    assert m["forces"]["energy_n_s"] == pytest.approx([200.0, 50.0, 0.0])
    assert m["forces"]["peak_command_n"] == pytest.approx([2.0, 5.0, 0.0])
    assert m["solver"]["median_s"] == pytest.approx(1e-3) and m["solver"]["deadline_misses"] == 0
    # chatter: one 5 N drop in 999 period-to-period changes of fy, none in fx and fz
    assert m["forces"]["step_change_max_n"] == pytest.approx([0.0, 5.0, 0.0])
    assert m["forces"]["step_change_rms_n"] == pytest.approx([0.0, 5.0 / math.sqrt(t.size - 1), 0.0])


def test_step_metrics_are_reported_per_step_event() -> None:
    steps = (StepEvent(10.0, "east_m", 1.0), StepEvent(60.0, "east_m", 3.0))
    sc = Scenario("syn", "", 110.0, StepProgram("speed", (("u_m_s", 0.0), ("east_m", 0.0), ("altitude_m", 1.0)),
                                               steps))
    t = np.arange(0.0, 110.0, 0.1)
    east = np.where(t < 10, 0.0, 1.0 * second_order_step(t - 10, 0.5, 1.0))
    east = np.where(t < 60, east, 1.0 + 2.0 * second_order_step(t - 60, 0.5, 1.0))
    m = metrics(synthetic_result(sc, t, {"east_m": east, "altitude_m": np.ones_like(t)}))
    s1, s2 = m["outputs"]["east_m"]["steps"]
    assert (s1["from"], s1["to"], s2["from"], s2["to"]) == (0.0, 1.0, 1.0, 3.0)
    assert s1["overshoot_percent"] == pytest.approx(16.3, abs=0.1)
    assert s2["settling_time_s"] == pytest.approx(s1["settling_time_s"], abs=0.02)


# ----------------------------------------------------------------------------------------------
# Closed loop


@pytest.fixture(scope="module")
def hover_run() -> ScenarioResult:
    r = run_scenario(short_hover(30.0), PdController, seed=4)
    assert isinstance(r, ScenarioResult)
    return r


def test_closed_loop_hover_writes_metrics_json_and_png_figures(hover_run: ScenarioResult, tmp_path: Path) -> None:
    m = write_outputs(hover_run, tmp_path)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["scenario"] == "hover" and data["controller"] == "pd" and data["estimator"]["kind"] == "vicon"
    for key in ("outputs", "forces", "solver", "controller_failures", "position_error_m", "held"):
        assert key in data
    assert data["held"] is True and data["controller_failures"] == 0
    assert data["position_error_m"]["rms"] < 0.05
    assert data["estimator"]["position_rms_error_m"] < 0.005
    assert data["solver"]["median_s"] == pytest.approx(1e-4) and data["solver"]["deadline_misses"] == 0
    assert set(m["figures"]) == {"outputs.png", "forces.png", "track.png"}  # still air: no wind panel
    for name in m["figures"]:
        blob = (tmp_path / name).read_bytes()
        assert blob.startswith(PNG_MAGIC) and len(blob) > 10_000


def test_energy_of_a_trimmed_hover_is_the_trim_force_times_the_duration(hover_run: ScenarioResult) -> None:
    trim = hover_trim(AirshipModel(), 1.0).u
    expected = np.abs(trim) * hover_run.scenario.duration_s
    np.testing.assert_allclose(hover_run.energy_n_s[[0, 2]], expected[[0, 2]], rtol=0.02)
    m = metrics(hover_run)
    assert m["forces"]["peak_applied_n"][2] == pytest.approx(abs(trim[2]), rel=0.05)
    # 100 Hz integral agrees with the per-period mean force
    np.testing.assert_allclose(np.abs(hover_run.force_applied_n).sum(axis=0) * hover_run.control_dt_s,
                               hover_run.energy_n_s, rtol=0.01, atol=0.05)


def test_runs_are_deterministic_for_a_seed(hover_run: ScenarioResult) -> None:
    again = run_scenario(short_hover(30.0), PdController, seed=4)
    other = run_scenario(short_hover(30.0), PdController, seed=5)
    assert isinstance(again, ScenarioResult) and isinstance(other, ScenarioResult)
    np.testing.assert_array_equal(again.x, hover_run.x)
    np.testing.assert_array_equal(again.force_cmd_n, hover_run.force_cmd_n)
    assert not np.array_equal(other.x, hover_run.x)


def test_control_runs_at_the_fixed_rate_and_the_command_holds_for_a_period() -> None:
    ctrl = PdController()
    r = run_scenario(short_hover(5.0), ctrl, seed=1, control_rate_hz=20.0)
    assert isinstance(r, ScenarioResult)
    assert r.t_s.size == 100 and r.control_dt_s == pytest.approx(0.05)
    assert ctrl.steps >= 97  # every tick from arming: frame, estimate seen, arm, controller (ticks 0-2)
    assert metrics(r)["ticks_without_control"] <= 2  # the station arms on an estimate a tick has seen


def test_truth_fed_mode_gives_the_exact_state() -> None:
    r = run_scenario(short_hover(5.0), PdController, seed=1, estimator="truth")
    assert isinstance(r, ScenarioResult)
    np.testing.assert_allclose(r.estimate_position_ned_m, r.x[:, 6:9])
    assert metrics(r)["ticks_without_control"] == 1  # tick 0 sees the estimate, the station arms at tick 1


class WindProbe(PdController):
    def __init__(self, params: AirshipParams = THESIS_BLIMP) -> None:
        super().__init__(params)
        self.winds: list[tuple[float, float, float]] = []

    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        self.winds.append(estimate.wind_ned_m_s)
        return super().step(estimate, reference, dt_s)


def test_vicon_estimate_carries_the_observed_wind_or_the_ideal_sensor() -> None:
    sc = replace(short_hover(3.0), wind=ramped_steady_wind(wind_from(0.0, 2.0), 1.0))
    plain, sensed = WindProbe(), WindProbe()
    run_scenario(sc, plain, seed=1)
    r = run_scenario(sc, sensed, seed=1, wind_sensor=True)
    # markers cannot see the wind: the wind observer (gcs.wind_estimator) fills it, horizontally
    assert all(math.isfinite(w[0]) and math.isfinite(w[1]) and w[2] == 0.0 for w in plain.winds)
    assert plain.winds[-1][0] < -0.1  # already moving toward the true -2 m/s north component
    assert sensed.winds[-1] == pytest.approx((-2.0, 0.0, 0.0), abs=1e-9)
    assert isinstance(r, ScenarioResult) and r.estimator == "vicon+wind"


def test_the_wind_observer_is_fed_the_commanded_force_as_the_ground_station_feeds_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The observer runs the force through the motor lag itself: the station (flown by the harness) gives
    it the force it sent, not the plant's applied force (that would lag it twice, docs/controllers.md)."""
    import gcs.station as station_mod
    from gcs.wind_estimator import WindEstimator

    fed: list[np.ndarray] = []

    class Spy(WindEstimator):
        def update(self, estimate: StateEstimate, applied_force_body_n: np.ndarray,
                   frozen: bool = False) -> StateEstimate:
            fed.append(np.array(applied_force_body_n, dtype=float))
            return super().update(estimate, applied_force_body_n, frozen)

    monkeypatch.setattr(station_mod, "WindEstimator", Spy)
    ystep = get_scenario("ystep")
    assert isinstance(ystep, Scenario)
    sc = replace(ystep, duration_s=20.0)  # the 1 m step at 10 s works the tail hard
    r = run_scenario(sc, PdController(), seed=1)
    assert isinstance(r, ScenarioResult) and len(fed) > 150
    # each update gets the command of the period before it, exactly; the applied (lagged) force differs
    n = len(fed)
    cmds = r.force_cmd_n[-n - 1:-1]
    # (from the tick after arming: before it the station sent nothing and feeds the observer zero)
    assert np.array_equal(np.array(fed[3:]), cmds[3:])
    assert float(np.max(np.abs(r.force_applied_n[-n - 1:-1] - cmds))) > 0.05


def test_mismatch_perturbs_the_controllers_params_not_the_plants() -> None:
    seen: list[AirshipParams] = []

    def factory(params: AirshipParams) -> FixedForce:
        seen.append(params)
        return FixedForce(params)

    mm = Mismatch(mass=1.05, added_mass=1.3, drag=0.7)
    with_mm = run_scenario(short_hover(5.0), factory, seed=2, mismatch=mm)
    without = run_scenario(short_hover(5.0), factory, seed=2)
    assert isinstance(with_mm, ScenarioResult) and isinstance(without, ScenarioResult)
    assert seen[0].mass_kg == pytest.approx(THESIS_BLIMP.mass_kg * 1.05)
    assert seen[0].added_A1[1][1] == pytest.approx(THESIS_BLIMP.added_A1[1][1] * 1.3)
    assert seen[0].cd_crossflow == pytest.approx(THESIS_BLIMP.cd_crossflow * 0.7)
    assert seen[1] == THESIS_BLIMP
    assert with_mm.plant_params == THESIS_BLIMP and with_mm.controller_params == seen[0]
    np.testing.assert_array_equal(with_mm.x, without.x)  # same plant, same commands: same flight
    assert metrics(with_mm)["mismatch"] == {"mass": 1.05, "added_mass": 1.3, "drag": 0.7}
    assert Mismatch.parse("mass=1.1, drag=0.9") == Mismatch(mass=1.1, drag=0.9)
    with pytest.raises(ValueError):
        Mismatch.parse("weight=2")
    with pytest.raises(ValueError, match="factory"):
        run_scenario(short_hover(1.0), FixedForce(), mismatch=mm)


def test_a_run_in_wind_gets_its_wind_panel(hover_run: ScenarioResult, tmp_path: Path) -> None:
    import dataclasses

    from studies.plots import plot_result

    windy = dataclasses.replace(hover_run, wind_ned_m_s=hover_run.wind_ned_m_s + np.array([0.5, -0.2, 0.0]))
    assert [p.name for p in plot_result(windy, tmp_path)] == ["outputs.png", "forces.png", "wind.png", "track.png"]
    assert (tmp_path / "wind.png").read_bytes().startswith(PNG_MAGIC)


def test_station_wind_reports_each_direction_and_the_highest_speed_held(tmp_path: Path) -> None:
    fam = station_wind(speeds_m_s=(1.0, 6.0), directions_deg=(0.0, 90.0), duration_s=20.0, ramp_s=5.0)
    r = run_scenario(fam, PdController, seed=1)
    assert isinstance(r, FamilyResult) and len(r.members) == 4
    m = write_outputs(r, tmp_path)
    assert {(run["from_deg"], run["speed_m_s"]) for run in m["runs"]} == {(0, 1), (0, 6), (90, 1), (90, 6)}
    for run in m["runs"]:
        assert isinstance(run["held"], bool) and run["rms_position_error_m"] >= 0.0
    assert set(m["max_held_speed_m_s"]) == {"0", "90"}
    assert all(v in (0.0, 1.0, 6.0) for v in m["max_held_speed_m_s"].values())
    limits = m["physical_limit_m_s"]
    assert limits == hull_drag_limits() and 8.0 < limits["head_on_m_s"] < 10.0 and 2.0 < limits["side_on_m_s"] < 2.5
    assert (tmp_path / "station_wind.png").read_bytes().startswith(PNG_MAGIC)
    # the wind of a member is what its labels say (from 90° = blowing west), ramped from zero
    member = fam.members[3]
    assert dict(member.labels) == {"from_deg": 90.0, "speed_m_s": 6.0}
    wind, _ = WindModel(member.wind, 0.01, 0).sample(np.arange(0, 1000) * 0.01)
    np.testing.assert_allclose(wind[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(wind[600], wind_from(90.0, 6.0), atol=1e-12)
    np.testing.assert_allclose(wind_from(90.0, 6.0), (0.0, -6.0, 0.0), atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Scenarios, controllers by name, CLI


def test_registered_scenarios_and_their_reference_programs() -> None:
    assert set(scenario_names()) >= {"forward", "ystep", "ystep_wind", "track", "station_wind", "targets3d"}
    for name in scenario_names():
        get_scenario(name)
    fwd = get_scenario("forward")
    assert isinstance(fwd, Scenario) and fwd.duration_s == 200.0 and fwd.outputs == ("u_m_s", "east_m", "altitude_m")
    ref = fwd.reference(50.0)
    assert (ref.mode, ref.u_m_s, ref.east_m, ref.altitude_m) == ("speed", 1.0, 0.0, 1.0)
    ys = get_scenario("ystep")
    assert isinstance(ys, Scenario)
    assert [ys.reference(t).east_m for t in (5.0, 15.0, 75.0, 135.0)] == [0.0, 1.0, 3.0, 7.0]
    sizes = np.diff([0.0, *(s.value for s in ys.reference.steps)])
    assert list(sizes) == [1.0, 2.0, 4.0]
    yw = get_scenario("ystep_wind")
    assert isinstance(yw, Scenario)
    peak = max(math.hypot(*g.amplitude_ned_m_s) for g in yw.wind.gusts)
    assert peak == pytest.approx(6.0)
    tr = get_scenario("track")
    assert isinstance(tr, Scenario) and isinstance(tr.reference, LineTrack)
    r = tr.reference(12.5)
    assert (r.mode, r.north_m, r.velocity_ned_m_s) == ("position", 12.5, (1.0, 0.0, 0.0))
    t3 = get_scenario("targets3d")
    assert isinstance(t3, Scenario) and t3.reference(50.0).east_m == 5.0
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("nope")
    with pytest.raises(ValueError):
        StepProgram("speed", (("bogus", 1.0),))
    assert ramped_steady_wind((0.0, 0.0, 0.0), 5.0).gusts == ()


def test_build_controller_names_what_is_missing() -> None:
    with pytest.raises(UnknownControllerError, match="unknown controller 'foo'; choose from pid, smc, mpc"):
        build_controller("foo")


def test_cli_compare_marks_unavailable_controllers_and_writes_one_table(tmp_path: Path, capsys) -> None:
    assert scenario_cli.main(["compare", "--controllers", "nosuch", "--scenarios", "hover,ystep",
                              "--out", str(tmp_path)]) == 0
    table = (tmp_path / "compare.md").read_text()
    assert table.count("unavailable") == 2
    data = json.loads((tmp_path / "compare.json").read_text())
    assert [r["scenario"] for r in data["rows"]] == ["hover", "ystep"]
    out = capsys.readouterr().out
    assert "skipping nosuch" in out and "| scenario |" in out
    assert scenario_cli.main(["list"]) == 0
    assert scenario_cli.main(["nope"]) == 2


def test_compare_table_row_from_metrics(hover_run: ScenarioResult) -> None:
    row = scenario_cli.table_row("hover", "pd", metrics(hover_run), "ok")
    assert row["status"] == "ok" and row["rms error"].startswith("x ") and row["wind held"] == "held"
    assert scenario_cli.markdown_table([row]).count("\n") == 3


@dataclass
class _Args:
    name: str = "hover"
    controller: str = "nosuch"
    out: Path | None = None
    seed: int = 1
    truth: bool = False
    imu: bool = False
    wind_sensor: bool = False
    mismatch: str | None = None
    controllers: str = ""
    scenarios: str = ""
    no_plots: bool = True
    airframe: str = "thesis"


def test_cli_single_run_with_an_unavailable_controller_fails_cleanly(tmp_path: Path) -> None:
    lines: list[str] = []
    assert scenario_cli.run(_Args(out=tmp_path), print_fn=lines.append) == 2  # type: ignore[arg-type]
    assert "unknown controller 'nosuch'" in lines[-1]


def test_compare_writes_one_figure_per_scenario_with_every_controller(tmp_path: Path) -> None:
    family = station_wind(speeds_m_s=(1.0,), directions_deg=(0.0, 180.0), duration_s=5.0, ramp_s=2.0)
    runs: dict[str, dict[str, object]] = {"hover": {}, "station_wind": {}}
    for c in ("pid", "smc"):
        hover = run_scenario(replace(get_scenario("hover"), duration_s=5.0),  # type: ignore[arg-type]
                             build_controller(c), estimator="truth")
        runs["hover"][c] = hover
        runs["station_wind"][c] = run_scenario(family, build_controller(c), estimator="truth")
    names = scenario_cli.compare_figures(runs, tmp_path)
    assert names == ["compare_hover.png", "compare_station_wind.png"]
    for n in names:
        assert (tmp_path / n).read_bytes().startswith(PNG_MAGIC)
