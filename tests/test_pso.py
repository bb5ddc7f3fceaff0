"""PSO tuning: the compiled closed loop matches the Python PID, seeded runs repeat, tuning helps."""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pytest

from controllers.pid import LoopGains, PidConfig, PidController, SteeringConfig, gains_vector
from gcs.station import build_runner, load_config
from studies import tune_cli
from studies.pso import (
    SCENARIOS,
    CostConfig,
    GainBound,
    PsoConfig,
    Scenario,
    SwarmEvaluator,
    run_cost,
    score_controller,
    simulate_compiled,
    simulate_controller,
    step_metrics,
    tune_pid,
)

SHORT = Scenario("y_step_short", duration_s=25.0, steps=((0.0, 0.0, 0.0, 1.0), (2.0, 0.0, 2.0, 1.0)))
# poor lateral gains, and the heading error unbounded as when the figures below were measured (the default
# bounds it at 30° since; the swarm then gains less on the 2 m step: 201 against 249)
POOR = dataclasses.replace(PidConfig(), lateral=LoopGains(kp=0.8, ki=0.0, kd=1.0), roll_damping_n_s_rad=0.0,
                           steering=SteeringConfig())
SMALL_BOUNDS = (GainBound("lateral.kp", 0.1, 8.0), GainBound("lateral.kd", 0.0, 20.0),
                GainBound("roll_damping_n_s_rad", 0.0, 15.0))


WIND_1_5 = Scenario("wind_1_5", wind_ned_m_s=(-1.0, -1.1, 0.0), start_in_wind_trim=True,
                    steps=((0.0, 0.0, 0.0, 1.0), (5.0, 1.0, -1.0, 1.5)))


@pytest.mark.parametrize("sc", [SCENARIOS["y_step_2m"], SCENARIOS["forward_1m_s"], SCENARIOS["y_step_2m_speed"],
                                SCENARIOS["y_steps"], WIND_1_5], ids=lambda sc: sc.name)
def test_compiled_and_python_pid_agree_step_by_step(sc: Scenario) -> None:
    cfg = PidConfig()
    compiled = simulate_compiled(gains_vector(cfg), sc)
    python = simulate_controller(PidController(cfg), sc)
    # the same arithmetic in another order: rounding differences (1e-15) grow to 2e-9 N over the 2 m y step's
    # 60 s since the default bounds the heading error (30°)
    np.testing.assert_allclose(compiled.force_cmd_body_n, python.force_cmd_body_n, atol=1e-8, rtol=0)
    np.testing.assert_allclose(compiled.x, python.x, atol=1e-8, rtol=0)
    assert run_cost(compiled, sc) == pytest.approx(run_cost(python, sc), rel=1e-9)


def test_batch_scores_each_particle_like_a_single_run() -> None:
    ev = SwarmEvaluator([SHORT, SCENARIOS["forward_1m_s"]])
    G = np.stack([gains_vector(PidConfig()), gains_vector(POOR)])
    cost = ev.costs(G)
    single = [sum(run_cost(simulate_compiled(g, sc), sc) for sc in ev.scenarios) for g in G]
    np.testing.assert_allclose(cost, single, rtol=1e-12)
    assert cost[0] < cost[1]


def test_same_seed_same_gains_and_other_seed_other_gains() -> None:
    pso = PsoConfig(particles=6, iterations=3, seed=3, bounds=SMALL_BOUNDS)
    a = tune_pid([SHORT], pso, POOR)
    b = tune_pid([SHORT], pso, POOR)
    c = tune_pid([SHORT], dataclasses.replace(pso, seed=4), POOR)
    assert a.best_gains == b.best_gains and a.best_cost == b.best_cost
    assert [h.best_cost for h in a.history] == [h.best_cost for h in b.history]
    assert a.best_gains != c.best_gains
    assert a.evaluations == 6 * 4


def test_tuned_gains_score_better_than_the_initial_ones_on_the_nonlinear_model() -> None:
    pso = PsoConfig(particles=8, iterations=4, seed=0, bounds=SMALL_BOUNDS)
    res = tune_pid([SHORT], pso, POOR)
    assert res.best_cost < 0.65 * res.initial_cost  # measured 136 vs 249
    # an independent re-score through the Python controller agrees with the swarm's own figures
    assert score_controller(POOR, [SHORT]) == pytest.approx(res.initial_cost, rel=1e-9)
    assert score_controller(res.config, [SHORT]) == pytest.approx(res.best_cost, rel=1e-9)
    assert all(b.low <= res.best_gains[b.name] <= b.high for b in SMALL_BOUNDS)
    costs = [h.best_cost for h in res.history]
    assert costs == sorted(costs, reverse=True)  # the best never gets worse


def test_ise_and_overshoot_options_change_the_cost() -> None:
    run = simulate_compiled(gains_vector(POOR), SHORT)
    itae = run_cost(run, SHORT, CostConfig(overshoot_weight=0.0))
    ise = run_cost(run, SHORT, CostConfig(kind="ise", overshoot_weight=0.0))
    with_os = run_cost(run, SHORT, CostConfig(overshoot_weight=100.0))
    over = step_metrics(run.t_s, run.x[:, 7], 2.0, 0.0, 2.0).overshoot_fraction
    assert itae != ise
    assert with_os - itae == pytest.approx(100.0 * over, rel=1e-6)


def test_diverging_gains_get_the_divergence_cost() -> None:
    wild = dataclasses.replace(PidConfig(), altitude=LoopGains(kp=0.0, ki=0.0, kd=0.0), lateral=LoopGains(kp=50.0))
    cost = SwarmEvaluator([SHORT], cost=CostConfig(divergence_m=0.5)).costs(gains_vector(wild))
    assert cost[0] >= 1e9


def test_step_metrics_on_a_known_response() -> None:
    t = np.arange(0.0, 20.0, 0.1)
    y = np.where(t < 1.0, 0.0, 2.0 * (1.0 - np.exp(-(t - 1.0))))
    m = step_metrics(t, y, 1.0, 0.0, 2.0, band=0.02)
    assert m.overshoot_fraction == 0.0
    assert m.settling_time_s == pytest.approx(-math.log(0.02), abs=0.11)
    assert m.steady_state_error < 1e-6


def test_cli_tune_prints_progress_and_writes_a_loadable_config(tmp_path, capsys) -> None:
    parser = argparse.ArgumentParser()
    tune_cli.add_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "pid.toml"
    args = parser.parse_args(["tune", "pid", "--particles", "4", "--iterations", "2", "--seed", "5",
                              "--gains", "lateral.kp=0.5:8,lateral.kd=0:15", "--out", str(out)])
    assert tune_cli.run(args) == 0
    text = capsys.readouterr().out
    assert "iter   1/2" in text and "iter   2/2" in text and "lateral.kp=" in text
    assert "wall time" in text and "settles (2 %)" in text
    # the file is a ground-station config: [gcs.pid] loads into GcsConfig and builds the tuned gains
    gcs = load_config(str(out))
    built = build_runner(dataclasses.replace(gcs, controllers=("pid",))).controllers["pid"]
    cfg = built.config  # type: ignore[attr-defined]
    assert 0.5 <= cfg.lateral.kp <= 8.0 and 0.0 <= cfg.lateral.kd <= 15.0
    assert cfg.altitude == PidConfig().altitude  # untuned gains keep their initial values
    same = tune_pid([SCENARIOS["y_step_2m"]], PsoConfig(particles=4, iterations=2, seed=5, cost=CostConfig(),
                                                         bounds=tune_cli._parse_bounds("lateral.kp=0.5:8,lateral.kd=0:15")))
    assert cfg == same.config  # exactly the swarm's best, through the TOML round trip
    assert tune_cli.load_initial(out, gcs.airship) == cfg  # --initial takes the file back


def test_cli_rejects_bad_arguments(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    tune_cli.add_parser(parser.add_subparsers(dest="command"))
    for argv in (["tune", "pid", "--scenario", "nope"], ["tune", "pid", "--gains", "lateral.kq=0:1"],
                 ["tune", "pid", "--gains", "lateral.kp=2:1"]):
        assert tune_cli.run(parser.parse_args([*argv, "--out", str(tmp_path / "x.toml")])) == 2
