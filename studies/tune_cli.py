"""``blimp tune pid``: particle-swarm tuning of the PID gains on the nonlinear model.

Prints one line per iteration (best cost and gains), then the wall time, the initial and best cost,
an independent re-score of the best gains through the Python :class:`controllers.pid.PidController`,
the step metrics of each scenario, and writes the best gains as a ``[gcs.pid]`` table: a ground-station
config file that ``blimp gcs --config FILE`` and ``blimp scenario NAME --gcs-config FILE`` fly (or paste
the tables into ``config/gcs.toml``). ``--initial`` takes such a file, or a PID config of top-level keys.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``tune`` with ``blimp``'s subparsers."""
    p = subparsers.add_parser(
        "tune", help="tune controller gains by particle-swarm optimisation on the nonlinear model",
        description="Particle-swarm optimisation of the PID gains: every particle is scored by a compiled "
        "closed-loop simulation of the PID law with the nonlinear 6-DOF model, motor lag and the ±5 N "
        "saturation (10 Hz control, 100 Hz physics); the whole swarm is simulated in parallel.")
    p.add_argument("controller", choices=["pid", "mpc"], help="controller to tune (mpc: its weights, with --campaign "
                   "only)")
    p.add_argument("--scenario", default="y_step_2m",
                   help="comma-separated scenario names (default: y_step_2m, the thesis's hover y-step in "
                   "position mode); see --list")
    p.add_argument("--list", action="store_true", help="list the scenarios and the tunable gains, then exit")
    p.add_argument("--particles", type=int, default=30, help="swarm size (default 30)")
    p.add_argument("--iterations", type=int, default=50, help="iterations (default 50)")
    p.add_argument("--seed", type=int, default=0, help="random seed: same seed, same gains (default 0)")
    p.add_argument("--cost", choices=["itae", "ise"], default="itae", help="cost function (default itae)")
    p.add_argument("--overshoot-weight", type=float, default=100.0,
                   help="added cost per unit overshoot of each step (default 100; 0: pure ITAE/ISE)")
    p.add_argument("--gains", default=None,
                   help="gains to tune with bounds, NAME=LOW:HIGH,... (default: the position loops, heading "
                   "damping and attitude dampers)")
    p.add_argument("--initial", type=Path, default=None,
                   help="gains to start from: a gcs TOML file's [gcs.pid] table (what --out writes) or a PID "
                   "config of top-level keys (default: the built-in preset)")
    p.add_argument("--out", type=Path, default=Path("pid_tuned.toml"),
                   help="where to write the best gains, as a [gcs.pid] table that 'blimp gcs --config FILE' flies "
                   "(default pid_tuned.toml)")
    p.add_argument("--campaign", type=Path, default=None, metavar="SPEC",
                   help="robust tuning: the cost is a campaign's success, excursion and energy (each particle flies "
                   "--flights flights of SPEC with the real ground station); keep --particles/--iterations small")
    p.add_argument("--flights", type=int, default=4, help="--campaign: flights per particle (default 4)")
    p.add_argument("--validate", type=int, default=0, metavar="N",
                   help="--campaign: then fly N held-out flights with the initial and the best settings side by side "
                   "(does the tuning pay off?) and write OUT.json")
    p.add_argument("--workers", type=int, default=None, help="--campaign: local pool size (default all cores)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="--campaign: fly the particles' flights on Ray (auto, HOST:PORT, or a local Ray)")
    p.add_argument("--airframe", choices=("thesis", "finned"), default="thesis",
                   help="plant model the swarm flies: 'thesis' (default) or 'finned' (blimp.params.FINNED_BLIMP)")
    return p


def _parse_bounds(text: str) -> tuple[Any, ...]:
    from studies.pso import GainBound

    bounds = []
    for item in text.split(","):
        name, _, rng = item.strip().partition("=")
        lo, _, hi = rng.partition(":")
        try:
            bounds.append(GainBound(name.strip(), float(lo), float(hi)))
        except ValueError:
            raise ValueError(f"--gains item {item!r} must look like NAME=LOW:HIGH") from None
    return tuple(bounds)


def _fmt_gains(gains: dict[str, float]) -> str:
    return " ".join(f"{k}={v:.4g}" for k, v in gains.items())


def load_initial(path: Path, params: Any) -> Any:
    """The PidConfig of ``--initial``: a gcs file's ``[gcs.pid]`` table over the preset, else top-level keys."""
    import tomllib

    from blimp.config import ConfigError, load_toml
    from controllers.pid import PidConfig

    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return load_toml(PidConfig, path)  # names the missing or unreadable file
    if "gcs" not in doc:
        return load_toml(PidConfig, path)
    from controllers.registry import controller_config
    from gcs.station import load_config

    settings = load_config(str(path)).controller_settings
    if "pid" not in settings:
        raise ConfigError(f"config file {path}: no [gcs.pid] table to start from")
    return controller_config("pid", params, settings["pid"], path="gcs.pid")


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    from blimp.config import ConfigError

    if args.controller == "mpc" and getattr(args, "campaign", None) is None:
        print("blimp tune: mpc is tuned on a campaign only: give --campaign SPEC", file=sys.stderr)  # noqa: T201
        return 2
    if getattr(args, "campaign", None) is not None:
        from studies.campaign import tune as campaign_tune
        from studies.campaign.spec import SpecError

        try:
            return campaign_tune.run(args)
        except (SpecError, ValueError) as exc:
            print(f"blimp tune: {exc}", file=sys.stderr)  # noqa: T201
            return 2
    from blimp.params import FINNED_BLIMP, THESIS_BLIMP
    from controllers.pid import PidConfig, gains_vector
    from studies.progress import ProgressLine
    from studies.pso import (
        DEFAULT_BOUNDS,
        SCALAR_GAINS,
        SCENARIOS,
        CostConfig,
        PsoConfig,
        PsoIteration,
        SwarmEvaluator,
        pid_config_toml,
        score_controller,
        step_metrics,
        tune_pid,
    )

    params = FINNED_BLIMP if args.airframe == "finned" else THESIS_BLIMP
    out = out if out is not None else sys.stdout
    if args.list:
        for name, sc in SCENARIOS.items():
            print(f"{name}: mode {sc.mode}, {sc.duration_s:g} s, steps {list(sc.steps)}, wind {sc.wind_ned_m_s}",
                  file=out)
        print("tunable gains: LOOP.kp|ki|kd for LOOP in speed_u, lateral, altitude, along, heading; "
              + ", ".join(SCALAR_GAINS), file=out)
        print("default: " + ",".join(f"{b.name}={b.low:g}:{b.high:g}" for b in DEFAULT_BOUNDS), file=out)
        return 0
    try:
        scenarios = [SCENARIOS[n.strip()] for n in args.scenario.split(",")]
    except KeyError as exc:
        print(f"unknown scenario {exc}; choose from {', '.join(SCENARIOS)}", file=sys.stderr)  # noqa: T201
        return 2
    try:
        initial = load_initial(args.initial, params) if args.initial else PidConfig()
        bounds = _parse_bounds(args.gains) if args.gains else DEFAULT_BOUNDS
        cost = CostConfig(kind=args.cost, overshoot_weight=args.overshoot_weight)
        pso = PsoConfig(particles=args.particles, iterations=args.iterations, seed=args.seed, cost=cost,
                        bounds=bounds)
        pso.validate()
    except (ConfigError, ValueError) as exc:
        print(f"blimp tune: {exc}", file=sys.stderr)  # noqa: T201
        return 2

    print(f"tuning {len(bounds)} gains of the PID on {', '.join(s.name for s in scenarios)}: "
          f"{pso.particles} particles × {pso.iterations} iterations, seed {pso.seed}, cost {cost.kind}"
          f" + {cost.overshoot_weight:g}·overshoot", file=out, flush=True)
    t0 = time.perf_counter()
    SwarmEvaluator(scenarios[:1], params, cost=cost).costs(gains_vector(initial, params))  # JIT (once per process)
    t1 = time.perf_counter()

    eta = ProgressLine(pso.iterations)

    def progress(rec: PsoIteration) -> None:
        print(f"iter {rec.iteration:3d}/{pso.iterations}  best {rec.best_cost:10.4f}  mean {rec.mean_cost:10.4f}  "
              f"{_fmt_gains(rec.best_gains)}  ({eta.timing(rec.iteration)})", file=out, flush=True)

    result = tune_pid(scenarios, pso, initial, params=params, progress=progress)
    t2 = time.perf_counter()
    rescore = score_controller(result.config, scenarios, cost, params)
    print(f"wall time {t2 - t0:.2f} s: JIT compilation {t1 - t0:.2f} s, swarm {t2 - t1:.2f} s for "
          f"{result.evaluations} particle evaluations × {len(scenarios)} scenario(s) "
          f"({(t2 - t1) / result.evaluations * 1e3:.1f} ms per particle)", file=out)
    print(f"cost: initial {result.initial_cost:.4f} → best {result.best_cost:.4f} "
          f"(re-scored through the Python PidController: {rescore:.4f})", file=out)
    evaluator = SwarmEvaluator(scenarios, params, cost=cost)
    _, runs = evaluator.evaluate(gains_vector(result.config, params))
    for sc, r in zip(scenarios, runs[0], strict=True):
        peak = abs(r.force_cmd_body_n).max(axis=0)
        print(f"{sc.name}: peak |F| body = {peak.round(3).tolist()} N", file=out)
        col = {"speed": 0, "position": 6}[sc.mode]
        ends = [s[0] for s in sc.steps[2:]] + [math.inf]
        for a, b, t_end in zip(sc.steps, sc.steps[1:], ends, strict=False):
            for j, (name, idx, sign) in enumerate((("first", col, 1.0), ("east", 7, 1.0), ("altitude", 8, -1.0))):
                if a[1 + j] == b[1 + j]:
                    continue
                m = step_metrics(r.t_s, sign * r.x[:, idx], b[0], a[1 + j], b[1 + j], t_end_s=t_end)
                settle = "never" if math.isinf(m.settling_time_s) else f"{m.settling_time_s:.1f} s"
                print(f"  {name} step {a[1 + j]:g} → {b[1 + j]:g} at t = {b[0]:g} s: settles (2 %) in {settle}, "
                      f"overshoot {100 * m.overshoot_fraction:.2f} %, steady-state error {m.steady_state_error:.4f}",
                      file=out)
    header = [f"PID gains tuned by `blimp tune pid` (PSO {pso.particles}×{pso.iterations}, seed {pso.seed}, "
              f"cost {cost.kind} + {cost.overshoot_weight:g}·overshoot, {args.airframe} airframe)",
              f"scenarios: {', '.join(s.name for s in scenarios)}; best cost {result.best_cost:.6g} "
              f"(initial {result.initial_cost:.6g})",
              f"fly them: blimp gcs --config {args.out}; blimp scenario NAME --controller pid --gcs-config "
              f"{args.out}; or paste the [gcs.pid] tables into config/gcs.toml"]
    args.out.write_text(pid_config_toml(result.config, header, table="gcs.pid"))
    print(f"wrote {args.out}", file=out)
    return 0
