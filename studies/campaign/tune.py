"""``blimp tune pid|mpc --campaign SPEC``: robust PSO of the PID gains or the MPC's weights whose cost is a
campaign's outcome.

Each particle flies the spec's first ``flights`` flights (the same draws for every particle and
iteration: common random numbers, so particles are compared on the same missions, air and model
errors) with its gains as the controller's settings table; all particles' flights of one iteration
are one batch of tasks on the campaign engine (local pool or Ray). Cost of a particle::

    10 · (1 − success rate) + mean(min(largest excursion, 20 m)) / 5 m + mean(energy) / 1000 N s

(lower is better; a refused or crashed flight counts as a failure with a 20 m excursion and 1000 N s).

The MPC's weights (:data:`MPC_WEIGHTS`, position mode: horizontal and vertical position, yaw, the input
moves, the body rates and the attitude) are tuned the same way. Whether a tuning pays off is measured, not
assumed: ``--validate N`` flies N further flights of the spec (not those the swarm saw) with the initial and the
best settings side by side and prints both success rates with their Wilson intervals.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from blimp.frames import FloatArray
from controllers.pid import PidConfig
from studies.campaign.engine import Progress, Record, run_campaign
from studies.campaign.missions import FlightPlan, sample_plan
from studies.campaign.spec import CampaignSpec, load_spec
from studies.progress import ProgressLine
from studies.pso import DEFAULT_BOUNDS, GainBound, PsoConfig, PsoIteration, config_with, pid_config_toml, pso_search

EXCURSION_CAP_M = 20.0
MPC_WEIGHTS: tuple[GainBound, ...] = (
    GainBound("position_horizontal", 0.2, 5.0), GainBound("position_vertical", 0.2, 5.0),
    GainBound("position_yaw", 0.05, 2.0), GainBound("move", 0.3, 10.0),
    GainBound("rates", 0.0, 2.0), GainBound("attitude", 0.0, 1.0))
"""The MPC weights ``blimp tune mpc --campaign`` searches (``MpcConfig``: ``position_output_weights`` north and
east, altitude, yaw; every ``move_weights``; ``state_weights`` of the body rates and of roll, pitch and yaw)."""


def mpc_weight_values(config: Any, names: tuple[str, ...]) -> FloatArray:
    """The current value of each named MPC weight of ``config`` (an ``MpcConfig``)."""
    pw, mw, sw = config.position_output_weights, config.move_weights, config.state_weights
    now = {"position_horizontal": pw[0], "position_vertical": pw[2], "position_yaw": pw[3], "move": mw[0],
           "rates": sw[3], "attitude": sw[9]}
    return np.array([float(now[n]) for n in names])


def mpc_settings(config: Any, names: tuple[str, ...], values: FloatArray) -> dict[str, Any]:
    """A ``[gcs.mpc]`` settings table: ``config``'s weights with the named ones set to ``values``."""
    pw, mw, sw = list(config.position_output_weights), list(config.move_weights), list(config.state_weights)
    for name, v in zip(names, (float(x) for x in values), strict=True):
        if name == "position_horizontal":
            pw[0] = pw[1] = v
        elif name == "position_vertical":
            pw[2] = v
        elif name == "position_yaw":
            pw[3] = v
        elif name == "move":
            mw = [v] * 3
        elif name == "rates":
            sw[3:6] = [v] * 3
        elif name == "attitude":
            sw[9:12] = [v] * 3
        else:
            raise ValueError(f"unknown MPC weight {name!r}; known: {', '.join(b.name for b in MPC_WEIGHTS)}")
    return {"position_output_weights": pw, "move_weights": mw, "state_weights": sw}


def _mpc_initial(spec: CampaignSpec) -> Any:
    from controllers.registry import controller_config
    from studies.campaign.spec import resolve_airframe

    plan = sample_plan(spec, "mpc", 0)
    return controller_config("mpc", resolve_airframe(plan.airframe, plan.airframe_source).airship)


def gain_value(config: PidConfig, name: str) -> float:
    """A gain of ``config`` by its bound name (``lateral.kp``, ``steering.x``, a scalar gain)."""
    head, _, term = name.partition(".")
    v = getattr(getattr(config, head), term) if term else getattr(config, head)
    return float(v)


def settings_of(config: PidConfig) -> dict[str, Any]:
    """The config as a settings table (what ``[gcs.pid]`` holds)."""
    return tomllib.loads(pid_config_toml(config))


def campaign_cost(records: list[Record]) -> float:
    """The particle cost of its flights' records (see the module docstring)."""
    ok = [r for r in records if r.get("figures")]
    rate = sum(bool(r["success"]) for r in records) / max(1, len(records))
    missing = len(records) - len(ok)
    exc = [min(r["figures"]["max_excursion_m"], EXCURSION_CAP_M) for r in ok] + [EXCURSION_CAP_M] * missing
    energy = [r["figures"]["energy_n_s"] for r in ok] + [1000.0] * missing
    return 10.0 * (1.0 - rate) + float(np.mean(exc)) / 5.0 + float(np.mean(energy)) / 1000.0


def _plans(spec: CampaignSpec, flights: int, settings: list[dict[str, Any]], tag: str, controller: str = "pid",
           first: int = 0) -> list[list[FlightPlan]]:
    return [[replace(sample_plan(spec, controller, i), settings=st, tag=f"{tag}p{j}")
             for i in range(first, first + flights)] for j, st in enumerate(settings)]


def _fly_groups(spec: CampaignSpec, groups: list[list[FlightPlan]], out_dir: Path, workers: int | None,
                ray: str | None) -> tuple[list[list[Record]], int]:
    """Fly every group's plans as one batch on the engine; each group's records, and the flights flown."""
    res = run_campaign(spec, out_dir, workers=workers, use_ray=ray is not None, ray_address=ray,
                       plans=[p for g in groups for p in g], progress=_Quiet(0))
    by_key = {r["key"]: r for r in res.records}
    return [[by_key[p.key] for p in g] for g in groups], res.flown


def tune_mpc_on_campaign(spec: CampaignSpec, pso: PsoConfig, flights: int, out_dir: Path, *,
                         workers: int | None = None, ray: str | None = None, progress: Any = None,
                         ) -> tuple[Any, int, Any]:
    """The swarm over the MPC's weights; returns (``studies.pso.PsoResult`` whose config is the best settings
    table, flights flown, the initial ``MpcConfig``)."""
    initial = _mpc_initial(spec)
    names = tuple(b.name for b in pso.bounds)
    calls = [0]
    flown = [0]

    def score(P: FloatArray) -> FloatArray:
        groups = _plans(spec, flights, [mpc_settings(initial, names, p) for p in P], f"i{calls[0]}", "mpc")
        calls[0] += 1
        records, n = _fly_groups(spec, groups, out_dir, workers, ray)
        flown[0] += n
        return np.array([campaign_cost(r) for r in records])

    x0 = mpc_weight_values(initial, names)
    result = pso_search(score, x0, pso, initial, progress, build=lambda v: mpc_settings(initial, names, v))
    return result, flown[0], initial


def validate_settings(spec: CampaignSpec, controller: str, candidates: dict[str, dict[str, Any] | None],
                      first: int, flights: int, out_dir: Path, *, workers: int | None = None,
                      ray: str | None = None) -> dict[str, dict[str, Any]]:
    """Fly ``flights`` flights from index ``first`` (held out from the swarm) with each named settings table;
    per name: successes, flights, Wilson 95 % interval, targets reached, median energy."""
    from studies.campaign.report import wilson

    names = list(candidates)
    groups = _plans(spec, flights, [candidates[n] or {} for n in names], "v", controller, first)
    records, _ = _fly_groups(spec, groups, out_dir, workers, ray)
    out = {}
    for name, recs in zip(names, records, strict=True):
        ok = sum(bool(r["success"]) for r in recs)
        figs = [r["figures"] for r in recs if r.get("figures")]
        out[name] = {"successes": ok, "flights": len(recs), "wilson95": wilson(ok, len(recs)),
                     "targets_reached": sum(f["targets_reached"] for f in figs),
                     "targets": sum(f["targets"] for f in figs),
                     "energy_n_s_median": float(np.median([f["energy_n_s"] for f in figs])) if figs else None}
    return out


def tune_on_campaign(spec: CampaignSpec, pso: PsoConfig, flights: int, out_dir: Path, *, workers: int | None = None,
                     ray: str | None = None, initial: PidConfig | None = None,
                     progress: Any = None) -> tuple[Any, int]:
    """The swarm; returns (``studies.pso.PsoResult``, flights flown)."""
    initial = initial or PidConfig()
    bounds = pso.bounds
    calls = [0]
    flown = [0]

    def score(P: FloatArray) -> FloatArray:
        configs = [config_with(initial, bounds, p) for p in P]
        groups = _plans(spec, flights, [settings_of(c) for c in configs], f"i{calls[0]}")
        calls[0] += 1
        records, n = _fly_groups(spec, groups, out_dir, workers, ray)
        flown[0] += n
        return np.array([campaign_cost(r) for r in records])

    x0 = np.array([gain_value(initial, b.name) for b in bounds])
    return pso_search(score, x0, pso, initial, progress), flown[0]


class _Quiet(Progress):
    """A progress sink (the swarm prints one line per iteration instead)."""

    def update(self, record: Record) -> None:
        return None


def _say(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def _announce(what: str, spec: CampaignSpec, pso: PsoConfig, flights: int) -> Callable[[PsoIteration], None]:
    """Say what the swarm will fly; return its per-iteration line (best and mean cost, gains, ETA)."""
    _say(f"tuning {len(pso.bounds)} {what} on campaign {spec.name}: {pso.particles} particles × {pso.iterations} "
         f"iterations × {flights} flights each ({pso.particles * (pso.iterations + 1) * flights} flights)")
    eta = ProgressLine(pso.iterations)

    def progress(rec: PsoIteration) -> None:
        gains = ", ".join(f"{k}={v:.3g}" for k, v in rec.best_gains.items())
        _say(f"iter {rec.iteration}/{pso.iterations}  best cost {rec.best_cost:.3f}  mean {rec.mean_cost:.3f}  {gains}"
             f"  ({eta.timing(rec.iteration)})")
    return progress


def _toml_table(table: str, settings: dict[str, Any], header: list[str]) -> str:
    lines = [f"# {h}" for h in header] + [f"[{table}]"]
    lines += [f"{k} = [{', '.join(repr(float(x)) for x in v)}]" for k, v in settings.items()]
    return "\n".join(lines) + "\n"


def _say_validation(val: dict[str, dict[str, Any]], first: int) -> None:
    for name, v in val.items():
        lo, hi = v["wilson95"]
        _say(f"held-out flights {first}-{first + v['flights'] - 1}, {name}: success {v['successes']}/{v['flights']} "
             f"= {100 * v['successes'] / max(1, v['flights']):.0f} % (95 % CI {100 * lo:.0f}-{100 * hi:.0f} %), "
             f"targets {v['targets_reached']}/{v['targets']}, energy median {v['energy_n_s_median']:.0f} N s")


def run_mpc(args: argparse.Namespace, spec: CampaignSpec) -> int:
    """``blimp tune mpc --campaign SPEC``: the MPC's weights; write the best as ``[gcs.mpc]``; ``--validate N``."""
    bounds: tuple[GainBound, ...] = MPC_WEIGHTS
    if args.gains:
        from studies.tune_cli import _parse_bounds

        bounds = _parse_bounds(args.gains)
    known = {b.name for b in MPC_WEIGHTS}
    for b in bounds:
        if b.name not in known:
            raise ValueError(f"--gains: {b.name!r} is not an MPC weight; known: {', '.join(sorted(known))}")
        if not 0.0 <= b.low < b.high:
            raise ValueError(f"--gains: bounds of {b.name} must satisfy 0 <= low < high, got {b.low}, {b.high}")
    pso = PsoConfig(particles=args.particles, iterations=args.iterations, seed=args.seed, bounds=bounds)
    flights = args.flights
    progress = _announce("MPC weights", spec, pso, flights)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tune-campaign-") as tmp:
        result, flown, _ = tune_mpc_on_campaign(spec, pso, flights, Path(tmp), workers=args.workers, ray=args.ray,
                                                progress=progress)
        _say(f"{flown} flights in {time.perf_counter() - t0:.0f} s; cost initial {result.initial_cost:.3f} → best "
             f"{result.best_cost:.3f}")
        val = None
        if args.validate:
            val = validate_settings(spec, "mpc", {"initial": None, "tuned": result.config}, flights, args.validate,
                                    Path(tmp) / "validate", workers=args.workers, ray=args.ray)
            _say_validation(val, flights)
    header = [f"MPC weights tuned by `blimp tune mpc --campaign {args.campaign}` "
              f"(PSO {pso.particles}×{pso.iterations}, {flights} flights per particle, seed {pso.seed}); "
              f"cost {result.best_cost:.4g} "
              f"(initial {result.initial_cost:.4g})"]
    if val is not None:
        header += [f"held-out {name}: {v['successes']}/{v['flights']} flights" for name, v in val.items()]
    args.out.write_text(_toml_table("gcs.mpc", result.config, header))
    _say(f"wrote {args.out}")
    if val is not None:
        _write_validation(args.out, result, val)
    return 0


def _write_validation(out: Path, result: Any, val: dict[str, dict[str, Any]]) -> None:
    """``OUT.json``: the best gains and costs beside the held-out flights' figures."""
    import json

    report = out.with_suffix(".json")
    report.write_text(json.dumps({"best_gains": result.best_gains, "best_cost": result.best_cost,
                                  "initial_cost": result.initial_cost, "validation": val}, indent=1))
    _say(f"wrote {report}")


def run(args: argparse.Namespace) -> int:
    """``blimp tune pid --campaign SPEC``: print one line per iteration, write the best gains as ``[gcs.pid]``;
    ``--validate N``."""
    spec = load_spec(args.campaign)
    if getattr(args, "controller", "pid") == "mpc":
        return run_mpc(args, spec)
    bounds: tuple[GainBound, ...] = DEFAULT_BOUNDS[:3] + DEFAULT_BOUNDS[6:9]
    if args.gains:
        from studies.tune_cli import _parse_bounds

        bounds = _parse_bounds(args.gains)
    pso = PsoConfig(particles=args.particles, iterations=args.iterations, seed=args.seed, bounds=bounds)
    pso.validate()
    flights = args.flights
    progress = _announce("PID gains", spec, pso, flights)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tune-campaign-") as tmp:
        result, flown = tune_on_campaign(spec, pso, flights, Path(tmp), workers=args.workers, ray=args.ray,
                                         progress=progress)
        _say(f"{flown} flights in {time.perf_counter() - t0:.0f} s; cost initial {result.initial_cost:.3f} → best "
             f"{result.best_cost:.3f}")
        val = None
        if args.validate:
            val = validate_settings(spec, "pid", {"initial": None, "tuned": settings_of(result.config)}, flights,
                                    args.validate, Path(tmp) / "validate", workers=args.workers, ray=args.ray)
            _say_validation(val, flights)
    header = [f"PID gains tuned by `blimp tune pid --campaign {args.campaign}` (PSO {pso.particles}×{pso.iterations}, "
              f"{flights} flights per particle, seed {pso.seed}); cost {result.best_cost:.4g} "
              f"(initial {result.initial_cost:.4g})"]
    if val is not None:
        header += [f"held-out {name}: {v['successes']}/{v['flights']} flights" for name, v in val.items()]
    args.out.write_text(pid_config_toml(result.config, header, table="gcs.pid"))
    _say(f"wrote {args.out}")
    if val is not None:
        _write_validation(args.out, result, val)
    return 0
