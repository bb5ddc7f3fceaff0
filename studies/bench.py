"""``blimp bench emulator``: how fast the pure plant runs, with figures printed and written as JSON.

Measures, on this machine, in one run:

* real-time factor of one vehicle (model + actuators + wind + sensors at 100 Hz physics, no I/O),
  advanced in control periods of 0.1 s (as the emulator's loop does) and in 60 s chunks;
* throughput of a batch of vehicles integrated at once (tuning sweeps, Monte Carlo), in
  vehicle-seconds per second;
* cost of one linearisation (A, B at an operating point) and of linearisation plus ZOH
  discretisation;
* the same right-hand side run interpreted (numba's ``py_func``, i.e. plain Python/numpy) as the peer,
  so every speed is also reported as a ratio.

Targets from the issue: one vehicle ≥ 1000× real time, a batch of 64 ≥ 10,000 vehicle-s/s, one
linearisation < 1 ms.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def _timeit(fn: Any, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def run_emulator_bench(sim_seconds: float = 60.0, batch: int = 64, batch_seconds: float = 60.0,
                       repeat: int = 5) -> dict[str, Any]:
    """Run every measurement and return the figures (also used by the test-suite's smoke test)."""
    from blimp.linearize import discretize, hover_trim, linearize
    from blimp.model import AirshipModel, rhs_into
    from plant_emulator.sim import PlantConfig, PlantSimulator
    from plant_emulator.wind import WindConfig

    model = AirshipModel()
    hover = hover_trim(model, altitude_m=2.0)
    dt = 0.01
    results: dict[str, Any] = {
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "physics_rate_hz": 1.0 / dt,
    }

    # --- one vehicle, model + sensors + turbulent wind, as the emulator runs it
    wind = WindConfig(steady_ned_m_s=(1.0, 0.5, 0.0), turbulence_sigma_m_s=0.3)
    cfg = PlantConfig(initial_altitude_m=2.0, wind=wind)

    def one_vehicle(chunk_steps: int) -> tuple[float, int]:
        sim = PlantSimulator(cfg)
        sim.state = hover.x.copy()
        sim.advance(hover.u, chunk_steps)  # warm-up (compilation is cached on disk)
        n_chunks = max(1, round(sim_seconds / (chunk_steps * dt)))
        messages = 0
        t0 = time.perf_counter()
        for _ in range(n_chunks):
            messages += len(sim.advance(hover.u, chunk_steps).messages)
        wall = time.perf_counter() - t0
        return n_chunks * chunk_steps * dt / wall, messages

    for label, chunk in (("control_period_0.1s", 10), ("chunk_60s", round(60.0 / dt))):
        rtfs = []
        msgs = 0
        for _ in range(max(1, repeat // 2)):
            rtf, msgs = one_vehicle(chunk)
            rtfs.append(rtf)
        results[f"single_vehicle_rtf_{label}"] = {"median": statistics.median(rtfs), "max": max(rtfs),
                                                  "sensor_messages": msgs}
        log.info("one vehicle, %s: %.0fx real time (median of %d)", label, statistics.median(rtfs), len(rtfs))

    # --- model only (no sensors), and the interpreted peer
    n = round(sim_seconds / dt)
    cmd = np.tile(hover.u, (n, 1))
    model.simulate(hover.x, cmd[:10], dt)
    t_model = min(_timeit(lambda: model.simulate(hover.x, cmd, dt), repeat))
    results["model_only_rtf"] = sim_seconds / t_model

    x = hover.x.copy()
    out = np.empty(12)
    z3 = np.zeros(3)
    c = model.constants
    calls = 20000
    t_rhs = min(_timeit(lambda: [rhs_into(x, hover.u, z3, z3, c, out) for _ in range(calls)], 3)) / calls
    py_calls = 2000
    t_rhs_py = min(_timeit(lambda: [rhs_into.py_func(x, hover.u, z3, z3, c, out) for _ in range(py_calls)],
                           3)) / py_calls
    results["rhs_call_us"] = {"compiled": t_rhs * 1e6, "interpreted_peer": t_rhs_py * 1e6,
                              "ratio": t_rhs_py / t_rhs, "note": "compiled figure includes the Python call overhead"}

    # --- batch
    x0 = np.tile(hover.x, (batch, 1))
    nb_steps = round(batch_seconds / dt)
    rng = np.random.default_rng(0)
    bcmd = hover.u + rng.normal(0.0, 0.2, size=(batch, nb_steps, 3))
    model.simulate_batch(x0[:2], bcmd[:2, :10], dt)
    t_batch = min(_timeit(lambda: model.simulate_batch(x0, bcmd, dt), max(1, repeat // 2)))
    results["batch"] = {"vehicles": batch, "sim_seconds_each": batch_seconds,
                        "vehicle_seconds_per_second": batch * batch_seconds / t_batch, "wall_s": t_batch}
    log.info("batch of %d: %.0f vehicle-s/s", batch, batch * batch_seconds / t_batch)

    # --- linearisation
    linearize(model, hover.x, hover.u)
    lin_times = _timeit(lambda: linearize(model, hover.x, hover.u), 2000)
    lin_d_times = _timeit(lambda: discretize(linearize(model, hover.x, hover.u), 0.1), 500)

    def interpreted_linearize() -> None:
        # the same central differences, right-hand side interpreted
        f1, f2 = np.empty(12), np.empty(12)
        for j in range(15):
            for sgn in (1.0, -1.0):
                xp, up = hover.x.copy(), hover.u.copy()
                if j < 12:
                    xp[j] += sgn * 1e-6
                else:
                    up[j - 12] += sgn * 1e-6
                rhs_into.py_func(xp, up, z3, z3, c, f1 if sgn > 0 else f2)

    py_lin = _timeit(interpreted_linearize, 20)
    results["linearization_ms"] = {
        "median": statistics.median(lin_times) * 1e3, "p99": _percentile(lin_times, 99) * 1e3,
        "with_zoh_median": statistics.median(lin_d_times) * 1e3,
        "with_zoh_p99": _percentile(lin_d_times, 99) * 1e3,
        "interpreted_peer_median": statistics.median(py_lin) * 1e3,
        "ratio": statistics.median(py_lin) / statistics.median(lin_times),
        "thesis_s": 2.0,
    }
    single = results["single_vehicle_rtf_control_period_0.1s"]["median"]
    results["targets"] = {
        "single_vehicle_rtf>=1000": single >= 1000.0,
        "batch64_vehicle_s_per_s>=10000": results["batch"]["vehicle_seconds_per_second"] >= 10000.0,
        "linearization<1ms": results["linearization_ms"]["median"] < 1.0,
    }
    return results


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"machine: {r['machine']['cpu_count']} cores, Python {r['machine']['python']}",
        f"one vehicle (model+wind+sensors, 100 Hz), 0.1 s chunks: "
        f"{r['single_vehicle_rtf_control_period_0.1s']['median']:.0f}x real time",
        f"one vehicle, 60 s chunks:                              "
        f"{r['single_vehicle_rtf_chunk_60s']['median']:.0f}x real time",
        f"model only (no sensors):                               {r['model_only_rtf']:.0f}x real time",
        f"right-hand side: {r['rhs_call_us']['compiled']:.2f} us compiled vs "
        f"{r['rhs_call_us']['interpreted_peer']:.1f} us interpreted ({r['rhs_call_us']['ratio']:.0f}x)",
        f"batch of {r['batch']['vehicles']}: "
        f"{r['batch']['vehicle_seconds_per_second']:.0f} vehicle-seconds per second",
        f"linearisation: {r['linearization_ms']['median'] * 1e3:.1f} us median, "
        f"{r['linearization_ms']['p99'] * 1e3:.1f} us p99; "
        f"with ZOH {r['linearization_ms']['with_zoh_median'] * 1e3:.1f} us; "
        f"interpreted peer {r['linearization_ms']['interpreted_peer_median']:.2f} ms "
        f"({r['linearization_ms']['ratio']:.0f}x); thesis: >= 2 s",
        "targets: " + ", ".join(f"{k} {'PASS' if v else 'MISS'}" for k, v in r["targets"].items()),
    ]
    return "\n".join(lines)


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "bench",
        help="benchmarks that print figures and write JSON",
        description="Benchmarks. 'blimp bench emulator' measures the pure plant: real-time factor of one "
        "vehicle with sensors, batch throughput, and the cost of one linearisation, each against an "
        "interpreted peer. 'blimp bench controllers' measures every controller's step time on the thesis "
        "MPC size over a closed-loop run against its own QP solve time, the MPCs' QPs through DAQP against "
        "OSQP, and the same MPC through cvxpy.",
    )
    p.add_argument("target", choices=["emulator", "controllers", "faults", "soak", "campaign", "wire", "startup"],
                   help="what to benchmark "
                   "('campaign': flights per second and simulated s per wall s per core, local pool with 1 and 2 "
                   "workers and Ray; "
                   "('faults': fuzzed inputs and rejections, failsafe and recovery times through a UDP fault proxy; "
                   "'soak': the whole stack in lockstep for --sim-seconds, memory growth and latency drift; "
                   "'wire': the wire codec against stdlib json, orjson and msgspec per message type; "
                   "'startup': 'blimp demo' from launch to a served page and an armed hover, cold and warm)")
    p.add_argument("--out", type=Path, default=None, help="JSON file to write (default out/bench_TARGET.json)")
    p.add_argument("--quick", action="store_true", help="short run (CI smoke test)")
    p.add_argument("--duration-s", type=float, default=60.0, help="closed-loop run length for 'controllers', s")
    p.add_argument("--no-peer", action="store_true", help="skip the cvxpy peer ('controllers')")
    p.add_argument("--sim-seconds", type=float, default=None,
                   help="simulated run length for 'soak', s (default 3600; --quick 120)")
    p.add_argument("--wall-limit-s", type=float, default=None, help="'soak': stop after this much wall time, s")
    p.add_argument("--web", action="store_true", help="'soak': also run the web UI and report its memory")
    p.add_argument("--realtime", action="store_true", help="'soak': the emulator and the gcs on the wall clock "
                   "(latency and deadline misses in real time; --sim-seconds is then wall seconds of flight)")
    p.add_argument("--gcs-clock", choices=("sim", "realtime"), default=None, help="'soak': the gcs's loop clock "
                   "(default sim: a tick right after the frame that ends each period; realtime: its own timer)")
    p.add_argument("--repeatable", action="store_true", help="'soak': the gcs with --repeatable (the IMU gate and "
                   "pacing setpoints of a lockstep run that repeats exactly, as the determinism test flies it)")
    p.add_argument("--profile", metavar="DIR", help="'soak': cProfile every process into DIR and print the top")
    p.add_argument("--rate-hz", type=float, default=None, help="'soak': control rate of the gcs and period of the "
                   "lockstep emulator (default 50 Hz; issue 15's targets are for 10 and 50 Hz)")
    p.add_argument("--controller", default=None, help="'startup': the demo's controller (default mpc, as 'blimp demo')")
    p.add_argument("--cache-dir", default=None, metavar="DIR", help="'startup': the numba and figure cache of the "
                   "runs (default a temporary one: the first run is cold)")
    p.add_argument("--mpc250", type=int, default=None, metavar="N",
                   help="'campaign': fly N five-target MPC flights on --workers (2) and give the wall time of a "
                        "200-flight campaign of 250 s MPC flights from their simulated s per wall s")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="'campaign --mpc250': the pool's workers (default 2; the 200-flight figure is for N workers)")


def run(args: argparse.Namespace) -> int:
    if args.out is None:
        args.out = Path(f"out/bench_{args.target}.json")
    if args.target == "controllers":
        from studies import bench_controllers as controller_bench

        return controller_bench.run(args)
    if args.target == "faults":
        from studies import bench_faults

        return bench_faults.run(args)
    if args.target == "campaign":
        from studies.campaign import bench as campaign_bench

        return campaign_bench.run(args)
    if args.target == "wire":
        from studies import bench_wire

        return bench_wire.run(args)
    if args.target == "startup":
        from studies import bench_startup

        return bench_startup.run(args)
    if args.target == "soak":
        from studies import bench_soak

        return bench_soak.run(args)
    if args.quick:
        r = run_emulator_bench(sim_seconds=5.0, batch=8, batch_seconds=5.0, repeat=2)
    else:
        r = run_emulator_bench()
    print(format_report(r))  # noqa: T201 - a command's output
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(r, indent=2))
    print(f"wrote {args.out}")  # noqa: T201
    return 0
