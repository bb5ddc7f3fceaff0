"""``blimp bench campaign``: a campaign's throughput on this machine, local pool (1 and 2 workers) and Ray.

Flies the same flights (a spec's first ``flights`` per controller) three times in one run: the local
pool with 1 worker, with 2 workers, and on a local Ray of 2 CPUs; prints and writes as JSON the flights
per second, simulated seconds per wall second per core, the 2-worker scaling efficiency, and Ray's
overhead per flight against the 2-worker pool. A benchmark, not a timed test: the figures depend on
what else the machine runs (the load average is recorded before and after).
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from studies.campaign.engine import comparable, run_campaign
from studies.campaign.spec import load_spec

DEFAULT_SPEC = Path(__file__).resolve().parents[2] / "config" / "campaigns" / "indoor.toml"


def _measure(label: str, spec: Any, workers: int, use_ray: bool) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    with tempfile.TemporaryDirectory(prefix=f"bench-campaign-{label}-") as out:
        t0 = time.perf_counter()
        res = run_campaign(spec, out, workers=workers, use_ray=use_ray)
        wall = time.perf_counter() - t0
    sim_s = sum(r["figures"]["flight_s"] for r in res.records if r.get("figures"))
    n = len(res.records)
    walls = sorted(r["figures"]["wall_s"] for r in res.records if r.get("figures"))  # not refused or error records
    return {"engine": label, "workers": workers, "flights": n, "wall_s": wall, "flights_per_s": n / wall,
            "sim_s": sim_s, "sim_s_per_wall_s_per_core": sim_s / wall / workers,
            "flight_wall_s_median": walls[len(walls) // 2] if walls else float("nan")}, res.records


def run_campaign_bench(spec_path: Path = DEFAULT_SPEC, flights: int = 6, controllers: tuple[str, ...] = ("pid",),
                       ray: bool = True) -> dict[str, Any]:
    """Every measurement (see the module docstring); Ray is skipped when it is not installed."""
    spec = replace(load_spec(spec_path), flights_per_controller=flights, controllers=controllers)
    out: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                                       "load_before": list(os.getloadavg())},
                           "spec": str(spec_path), "controllers": list(controllers), "flights_per_controller": flights}
    one, rec1 = _measure("local", spec, 1, False)
    two, rec2 = _measure("local", spec, 2, False)
    out["local_1"], out["local_2"] = one, two
    out["scaling_efficiency_2"] = two["flights_per_s"] / one["flights_per_s"] / 2.0
    out["identical_1_vs_2"] = [comparable(a) for a in rec1] == [comparable(b) for b in rec2]
    if ray:
        try:
            import ray as ray_mod
        except ImportError:
            out["ray"] = "not installed (pip install 'blimp-gcs[campaign]')"
        else:
            t0 = time.perf_counter()
            ray_mod.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            start = time.perf_counter() - t0
            try:
                r, rec3 = _measure("ray", spec, 2, True)
            finally:
                ray_mod.shutdown()
            r["ray_init_s"] = start
            r["overhead_per_flight_s"] = (r["wall_s"] - two["wall_s"]) / max(1, r["flights"])
            out["ray"] = r
            out["identical_ray_vs_local"] = [comparable(a) for a in rec1] == [comparable(b) for b in rec3]
    out["machine"]["load_after"] = list(os.getloadavg())
    return out


MPC250_FLIGHTS = 200
"""The issue's figure: a campaign of this many 250 s MPC flights on this machine."""
MPC250_SIM_S = 250.0


def run_mpc250_bench(flights: int = 20, workers: int = 2, spec_path: Path = DEFAULT_SPEC) -> dict[str, Any]:
    """``flights`` MPC flights of five targets each (up to 255 s simulated: a flight ends when its last target is
    held) on the local pool; the simulated seconds per wall second measured give the wall time of
    :data:`MPC250_FLIGHTS` flights of 250 s, the issue's campaign, without flying all of it."""
    base = load_spec(spec_path)
    spec = replace(base, name="mpc250", controllers=("mpc",), flights_per_controller=flights,
                   mission=replace(base.mission, targets=(5, 5)))
    load_before = list(os.getloadavg())
    r, records = _measure("local", spec, workers, False)
    flown = [rec["figures"]["wall_s"] for rec in records if rec.get("figures")]
    per_250 = float(sum(flown) / max(1e-9, r["sim_s"]) * MPC250_SIM_S)  # a worker's wall time per 250 s flown
    # what the pool costs besides flying: starting the workers (numba's cache, the first MPC build of each) and
    # the last flights' imbalance; paid once per campaign, not per flight
    overhead = max(0.0, r["wall_s"] - sum(flown) / workers)
    return {"machine": {"cpu_count": os.cpu_count(), "load_before": load_before, "load_after": list(os.getloadavg())},
            "run": r, "mean_flight_sim_s": r["sim_s"] / max(1, r["flights"]),
            "flight_wall_s_per_250_sim_s": per_250, "pool_overhead_s": overhead,
            "campaign_flights": MPC250_FLIGHTS,
            "campaign_wall_min": (overhead + MPC250_FLIGHTS * per_250 / workers) / 60.0,
            "campaign_wall_min_at_this_runs_rate": MPC250_FLIGHTS * MPC250_SIM_S / (r["sim_s"] / r["wall_s"]) / 60.0}


def format_mpc250(r: dict[str, Any]) -> str:
    x, m = r["run"], r["machine"]
    return "\n".join([
        f"machine: {m['cpu_count']} cores, load average before {m['load_before'][0]:.2f}, "
        f"after {m['load_after'][0]:.2f}",
        f"{x['flights']} MPC flights of 5 targets on {x['workers']} worker(s): {x['sim_s']:.0f} simulated s in "
        f"{x['wall_s']:.1f} s wall ({x['sim_s'] / x['wall_s']:.1f} simulated s per wall s; mean flight "
        f"{r['mean_flight_sim_s']:.0f} s simulated, {r['flight_wall_s_per_250_sim_s']:.2f} s wall per 250 s "
        f"in a worker)",
        f"pool overhead (worker start, first builds, the last flights' imbalance) {r['pool_overhead_s']:.1f} s, once",
        f"so a campaign of {r['campaign_flights']} flights of 250 s takes {r['campaign_wall_min']:.1f} min "
        f"(target <= 10 min; {r['campaign_wall_min_at_this_runs_rate']:.1f} min at this short run's overall rate)"])


def format_report(r: dict[str, Any]) -> str:
    """The figures as lines."""
    m = r["machine"]
    lines = [f"machine: {m['cpu_count']} cores, Python {m['python']}, load average before "
             f"{m['load_before'][0]:.2f}, after {m['load_after'][0]:.2f}",
             f"flights: {r['flights_per_controller']} per controller of {', '.join(r['controllers'])} from {r['spec']}"]
    runs = [r["local_1"], r["local_2"]] + ([r["ray"]] if isinstance(r.get("ray"), dict) else [])
    for x in runs:
        lines.append(f"{x['engine']:5s} {x['workers']} worker(s): {x['flights']} flights in {x['wall_s']:.1f} s = "
                     f"{x['flights_per_s']:.3f} flights/s, {x['sim_s_per_wall_s_per_core']:.1f} simulated s per wall s "
                     f"per core (median flight {x['flight_wall_s_median']:.1f} s wall)")
    lines.append(f"scaling efficiency, 2 workers: {100 * r['scaling_efficiency_2']:.0f} %; identical per-flight "
                 f"results 1 vs 2 workers: {r['identical_1_vs_2']}")
    if isinstance(r.get("ray"), dict):
        lines.append(f"ray: init {r['ray']['ray_init_s']:.1f} s; overhead vs the 2-worker pool "
                     f"{r['ray']['overhead_per_flight_s']:+.2f} s per flight; identical to local: "
                     f"{r['identical_ray_vs_local']}")
    else:
        lines.append(f"ray: {r.get('ray')}")
    return "\n".join(lines)


def run(args: Any) -> int:
    """``blimp bench campaign`` (``--mpc250 N``: the 200-flight MPC figure from N flights)."""
    if getattr(args, "mpc250", None):
        m = run_mpc250_bench(flights=args.mpc250, workers=getattr(args, "workers", 2))
        print(format_mpc250(m))  # noqa: T201 - a command's output
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(m, indent=2))
        print(f"wrote {args.out}")  # noqa: T201
        return 0
    flights = 2 if args.quick else 6
    r = run_campaign_bench(flights=flights, ray=not getattr(args, "no_ray", False))
    print(format_report(r))  # noqa: T201 - a command's output
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(r, indent=2))
    print(f"wrote {args.out}")  # noqa: T201
    return 0
