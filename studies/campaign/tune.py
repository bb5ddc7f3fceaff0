"""``blimp tune pid --campaign SPEC``: robust PSO of the PID gains whose cost is a campaign's outcome.

Each particle flies the spec's first ``flights`` flights (the same draws for every particle and
iteration: common random numbers, so particles are compared on the same missions, air and model
errors) with its gains as the controller's settings table; all particles' flights of one iteration
are one batch of tasks on the campaign engine (local pool or Ray). Cost of a particle::

    10 · (1 − success rate) + mean(min(largest excursion, 20 m)) / 5 m + mean(energy) / 1000 N s

(lower is better; a refused or crashed flight counts as a failure with a 20 m excursion and 1000 N s).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tomllib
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


def _plans(spec: CampaignSpec, flights: int, configs: list[PidConfig], tag: str) -> list[list[FlightPlan]]:
    return [[replace(sample_plan(spec, "pid", i), settings=settings_of(c), tag=f"{tag}p{j}") for i in range(flights)]
            for j, c in enumerate(configs)]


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
        groups = _plans(spec, flights, configs, f"i{calls[0]}")
        calls[0] += 1
        res = run_campaign(spec, out_dir, workers=workers, use_ray=ray is not None, ray_address=ray,
                           plans=[p for g in groups for p in g], progress=_Quiet(0))
        flown[0] += res.flown
        by_key = {r["key"]: r for r in res.records}
        return np.array([campaign_cost([by_key[p.key] for p in g]) for g in groups])

    x0 = np.array([gain_value(initial, b.name) for b in bounds])
    return pso_search(score, x0, pso, initial, progress), flown[0]


class _Quiet(Progress):
    """A progress sink (the swarm prints one line per iteration instead)."""

    def update(self, record: Record) -> None:
        return None


def _say(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    """``blimp tune pid --campaign SPEC``: print one line per iteration, write the best gains as ``[gcs.pid]``."""
    spec = load_spec(args.campaign)
    bounds: tuple[GainBound, ...] = DEFAULT_BOUNDS[:3] + DEFAULT_BOUNDS[6:9]
    if args.gains:
        from studies.tune_cli import _parse_bounds

        bounds = _parse_bounds(args.gains)
    pso = PsoConfig(particles=args.particles, iterations=args.iterations, seed=args.seed, bounds=bounds)
    pso.validate()
    flights = args.flights
    _say(f"tuning {len(bounds)} PID gains on campaign {spec.name}: {pso.particles} particles × {pso.iterations} "
         f"iterations × {flights} flights each ({pso.particles * (pso.iterations + 1) * flights} flights)")

    eta = ProgressLine(pso.iterations)

    def progress(rec: PsoIteration) -> None:
        gains = ", ".join(f"{k}={v:.3g}" for k, v in rec.best_gains.items())
        _say(f"iter {rec.iteration}/{pso.iterations}  best cost {rec.best_cost:.3f}  mean {rec.mean_cost:.3f}  {gains}"
             f"  ({eta.timing(rec.iteration)})")

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tune-campaign-") as tmp:
        result, flown = tune_on_campaign(spec, pso, flights, Path(tmp), workers=args.workers, ray=args.ray,
                                         progress=progress)
    wall = time.perf_counter() - t0
    _say(f"{flown} flights in {wall:.0f} s; cost initial {result.initial_cost:.3f} → best {result.best_cost:.3f}")
    header = [f"PID gains tuned by `blimp tune pid --campaign {args.campaign}` (PSO {pso.particles}×{pso.iterations}, "
              f"{flights} flights per particle, seed {pso.seed}); cost {result.best_cost:.4g} "
              f"(initial {result.initial_cost:.4g})"]
    args.out.write_text(pid_config_toml(result.config, header, table="gcs.pid"))
    _say(f"wrote {args.out}")
    return 0
