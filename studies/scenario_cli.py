"""``blimp scenario``: fly a named scenario with a named controller, or compare every controller.

::

    blimp scenario list
    blimp scenario FILE.toml [--controller C] [--out DIR] [--seed N]      (a scenario file: docs/missions.md)
    blimp scenario NAME --controller C --out DIR [--seed N] [--truth] [--mismatch [SPEC]] [--imu] [--wind-sensor]
                        [--gcs-config FILE]
    blimp scenario compare --out DIR [--controllers pid,smc,mpc,tvmpc] [--scenarios ...] [--seed N]
    blimp scenario energy --out DIR [--controllers mpc,smc] [--scenarios forward,track] [--seed N]

A run writes ``DIR/metrics.json`` and PNG figures (``studies.plots``). ``compare`` writes one
sub-directory per controller and scenario plus ``DIR/compare.md`` and ``DIR/compare.json`` (one
table: every controller on every scenario), ``DIR/compare_<scenario>.png`` (every controller on one
figure per scenario) and prints the table. ``energy`` flies a sweep of designs of each controller
(``studies.energy``) and writes ``DIR/energy.json``, ``DIR/energy.md`` and ``DIR/energy_<scenario>.png``:
the least energy each spends at equal tracking error. Progress lines go to stdout.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from blimp.config import require
from blimp.params import FINNED_BLIMP, THESIS_BLIMP
from controllers.registry import CONTROLLER_NAMES, REGISTRY, UnknownControllerError, build_controller
from studies.energy import DESIGN_SWEEPS, FrontPoint, compare_at_equal_error, front, point_of
from studies.harness import (
    Mismatch,
    run_named,
    write_json,
    write_outputs,
)
from studies.progress import ProgressLine
from studies.scenarios import COMPARE_SCENARIOS, ScenarioFamily, get_scenario, scenario_names

ENERGY_SCENARIOS = ("forward", "track")
"""``blimp scenario energy``'s default scenarios: the two the thesis flew where both controllers track."""

AIRFRAMES = {"thesis": THESIS_BLIMP, "finned": FINNED_BLIMP}
"""``--airframe`` choices: the plant (and controller) model of a run."""


def add_parser(subparsers: Any) -> None:
    """Register ``blimp scenario`` on the top-level sub-parsers."""
    p = subparsers.add_parser(
        "scenario", help="closed-loop scenario on the emulated blimp (metrics.json + PNG figures)",
        description="Fly a scenario in closed loop on the nonlinear model with wind, sensor noise and the "
        "VICON estimator in the loop. NAME is a scenario file (config/scenarios/*.toml: a mission, wind, start, "
        "airframe and estimator; docs/missions.md) or one of: " + ", ".join(scenario_names()) +
        "; 'compare' runs every controller on every scenario; 'energy' sweeps designs of the MPC and the "
        "sliding-mode controller and compares their energy at equal tracking error; 'list' lists the scenarios.")
    p.add_argument("name", metavar="NAME", help="scenario file, scenario name, 'compare', 'energy' or 'list'")
    p.add_argument("--controller", "-c", default=None,
                   help=f"controller ({', '.join(REGISTRY)}; default pid, or a scenario file's own)")
    p.add_argument("--out", "-o", type=Path, default=None, help="output directory (default: scenario_out/NAME)")
    p.add_argument("--seed", type=int, default=1, help="seed of wind and sensor noise (default 1)")
    p.add_argument("--truth", action="store_true", help="feed the controller the true state instead of the estimate")
    p.add_argument("--imu", action="store_true", help="also feed the emulated gyro to the estimator")
    p.add_argument("--wind-sensor", action="store_true",
                   help="give the controller the true wind with the VICON estimate (an ideal anemometer; "
                   "markers alone cannot observe the wind)")
    p.add_argument("--mismatch", nargs="?", const="", default=None, metavar="SPEC",
                   help="perturb the controller's model: optional 'mass=1.02,added_mass=1.2,drag=0.8' "
                   "(these are the defaults)")
    p.add_argument("--controllers", default=None,
                   help="compare: comma-separated controllers (default: all); energy: the two to sweep "
                   f"({', '.join(DESIGN_SWEEPS)}; default mpc,smc)")
    p.add_argument("--scenarios", default=None,
                   help=f"compare: comma-separated scenarios (default {','.join(COMPARE_SCENARIOS)}); energy: "
                   f"default {','.join(ENERGY_SCENARIOS)}")
    p.add_argument("--gcs-config", metavar="FILE", default=None,
                   help="build the controllers with the [gcs.pid], [gcs.smc], [gcs.mpc], [gcs.tvmpc] tables of this "
                   "gcs TOML file over their presets, as 'blimp gcs --config FILE' flies them (e.g. what 'blimp tune "
                   "pid --out FILE' wrote); NAME and compare, not energy (it sweeps its own designs)")
    p.add_argument("--no-plots", action="store_true", help="write metrics only")
    p.add_argument("--airframe", choices=tuple(AIRFRAMES), default="thesis",
                   help="plant model (and the controllers' model): 'thesis' (default; the controllers are tuned on "
                   "it) or 'finned' (tail fins, no added-mass couplings in the Kirchhoff terms: head-wind trims to "
                   "7 m/s; docs/model.md)")


def run(args: argparse.Namespace, print_fn: Callable[[str], None] = print) -> int:
    if not getattr(args, "verbose", 0):  # the flying station's transitions are in each run's station summary
        logging.getLogger("gcs").setLevel(logging.WARNING)
    if args.name == "list":
        for name in scenario_names():
            sc = get_scenario(name)
            print_fn(f"{name:13s} {sc.description}")
        from studies.scenario_file import load_scenario_file, shipped_scenarios

        for path in shipped_scenarios().values():
            print_fn(f"{path}  {load_scenario_file(path).description}")
        return 0
    try:
        mismatch = Mismatch.parse(args.mismatch) if args.mismatch is not None else None
    except ValueError as exc:
        print_fn(f"error: {exc}")
        return 2
    try:
        settings = controller_settings(getattr(args, "gcs_config", None))
    except ValueError as exc:  # ConfigError: the file and key named
        print_fn(f"error: {exc}")
        return 2
    if args.name == "energy":
        controllers = _names(args.controllers, ("mpc", "smc"))
        if len(controllers) != 2 or any(c not in DESIGN_SWEEPS for c in controllers):
            print_fn(f"error: energy compares two of {', '.join(DESIGN_SWEEPS)}, got {','.join(controllers)}")
            return 2
        try:
            scenarios = _names(args.scenarios, ENERGY_SCENARIOS)
            for s in scenarios:
                require(not isinstance(get_scenario(s), ScenarioFamily),
                        f"energy needs single scenarios, {s!r} is a family")
        except ValueError as exc:
            print_fn(f"error: {exc}")
            return 2
        return energy(controllers[0], controllers[1], scenarios, args.out or Path("scenario_out") / "energy",
                      seed=args.seed, truth=args.truth, plots=not args.no_plots, print_fn=print_fn,
                      airframe=args.airframe)
    if args.name == "compare":
        out = args.out or Path("scenario_out") / "compare"
        return compare(_names(args.controllers, CONTROLLER_NAMES), _names(args.scenarios, COMPARE_SCENARIOS),
                       out, seed=args.seed, truth=args.truth, mismatch=mismatch, use_imu=args.imu,
                       wind_sensor=args.wind_sensor, plots=not args.no_plots, print_fn=print_fn,
                       airframe=args.airframe, settings=settings)
    if args.name.endswith(".toml") or Path(args.name).is_file():
        return run_file(Path(args.name), args.controller, args.out, seed=args.seed, settings=settings,
                        plots=not args.no_plots, print_fn=print_fn)
    if args.name not in scenario_names():
        print_fn(f"error: unknown scenario {args.name!r}; choose from {', '.join(scenario_names())}, compare, list, "
                 "or give a scenario file")
        return 2
    out = args.out or Path("scenario_out") / args.name
    args.controller = args.controller or "pid"
    try:
        m = run_one(args.name, args.controller, out, seed=args.seed, truth=args.truth, mismatch=mismatch,
                    use_imu=args.imu, wind_sensor=args.wind_sensor, plots=not args.no_plots, print_fn=print_fn,
                    airframe=args.airframe, settings=settings.get(args.controller))
    except UnknownControllerError as exc:
        print_fn(f"error: {exc}")
        return 2
    print_fn(summary_line(m))
    print_fn(f"wrote {out / 'metrics.json'}" + (f" and {', '.join(m['figures'])}" if m.get("figures") else ""))
    return 0


def run_file(path: Path, controller: str | None, out: Path | None, *, seed: int = 1,
             settings: Mapping[str, Mapping[str, Any]] | None = None, plots: bool = True,
             print_fn: Callable[[str], None] = print) -> int:
    """``blimp scenario FILE``: fly a scenario file; write ``metrics.json`` (the harness's figures plus the
    mission's verdict and steps) and the figures. 0 if the mission completed, 1 if not, 2 on a bad file."""
    from blimp.config import ConfigError
    from studies.scenario_file import fly_scenario_file, load_scenario_file

    try:
        sf = load_scenario_file(path)
    except ConfigError as exc:
        print_fn(f"error: {exc}")
        return 2
    name = controller or sf.controller
    out = out or Path("scenario_out") / sf.name
    print_fn(f"{sf.name} ({path}) with {name}: mission {sf.mission.name!r} ({len(sf.mission.steps)} steps), "
             f"seed {seed}, {sf.estimator} estimate, {sf.airframe} airframe, start {sf.start.mode}, "
             f"at most {sf.duration_s:g} s")
    t0 = time.perf_counter()
    try:
        flown = fly_scenario_file(sf, name, seed=seed, settings=(settings or {}).get(name))
    except (UnknownControllerError, ValueError) as exc:
        print_fn(f"error: {exc}")
        return 2
    for line in flown.runner.log:
        print_fn(f"    mission: {line}")
    m = write_outputs(flown.result, out, plots=plots)
    m.update(scenario_file=str(path), mission=sf.mission.name, mission_verdict=flown.verdict,
             mission_steps=list(flown.runner.log), flight_s=float(len(flown.result.t_s) * flown.result.control_dt_s),
             wall_time_total_s=time.perf_counter() - t0)
    write_json(out / "metrics.json", m)
    print_fn(f"{sf.name} / {name}: mission {flown.verdict} after {m['flight_s']:.1f} s of flight; "
             f"energy {_fmt(m['forces']['energy_total_n_s'], '.1f')} N s; wrote {out / 'metrics.json'}")
    return 0 if flown.ok else 1


def run_one(scenario: str, controller: str, out: Path, *, seed: int = 1, truth: bool = False,
            mismatch: Mismatch | None = None, use_imu: bool = False, wind_sensor: bool = False, plots: bool = True,
            print_fn: Callable[[str], None] = print, keep: list[Any] | None = None,
            airframe: str = "thesis", settings: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One scenario with one controller (``settings``: its ``[gcs.<name>]`` table over the preset); writes the
    files and returns the metrics (the run itself is appended to ``keep`` when given)."""
    sc = get_scenario(scenario)
    n = len(getattr(sc, "members", ())) or 1
    print_fn(f"{scenario} with {controller}: {n} run{'s' if n > 1 else ''}, seed {seed}, "
             f"{'truth' if truth else 'vicon'} estimate{' + wind sensor' if wind_sensor and not truth else ''}"
             f"{', model mismatch' if mismatch else ''}{f', {airframe} airframe' if airframe != 'thesis' else ''}"
             f"{f', settings {dict(settings)}' if settings else ''}")
    t0 = time.perf_counter()
    result = run_named(scenario, controller, seed=seed, truth=truth, mismatch=mismatch, use_imu=use_imu,
                       wind_sensor=wind_sensor, progress=print_fn, plant_params=AIRFRAMES[airframe],
                       settings=settings)
    m = write_outputs(result, out, plots=plots)
    if keep is not None:
        keep.append(result)
    m["wall_time_total_s"] = time.perf_counter() - t0
    write_json(out / "metrics.json", m)
    return m


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, spec)


def summary_line(m: dict[str, Any]) -> str:
    """One line per run: RMS errors, settling, energy, solver and failures."""
    if "runs" in m:
        held = m.get("max_held_speed_m_s", {})
        return (f"{m['scenario']} / {m['controller']}: highest steady wind held per direction "
                f"{', '.join(f'{d}°: {v:g}' for d, v in held.items())} m/s (all directions: "
                f"{_fmt(m.get('max_held_speed_all_directions_m_s'))} m/s)")
    outs = ", ".join(f"{k} rms {_fmt(v['rms_error'])}" for k, v in m["outputs"].items())
    return (f"{m['scenario']} / {m['controller']}: {outs}; energy {_fmt(m['forces']['energy_total_n_s'], '.1f')} N s; "
            f"solve median {_fmt(m['solver']['median_s'] * 1e3)} ms; failures {m['controller_failures']}; "
            f"{_fmt(m['realtime_factor'], '.0f')}× real time")


SHORT_OUTPUT_NAMES = {"u_m_s": "u", "north_m": "x", "east_m": "y", "altitude_m": "z"}
"""Output names as the tables print them."""
DIVERGED_M = 5.0
"""A run whose final position error, or whose steady-state error in any tracked output, exceeds this
(m, or m/s for speed) diverged: it is reported as such, never as "ok"."""


def verdict(m: dict[str, Any]) -> str:
    """What a run's figures say in one word or a few: ``ok``, ``diverged``, ``not settled: y+4``,
    ``lost 5 of 24`` (a family), ``failures: 12`` (controller failures with the run otherwise fine)."""
    if "runs" in m:
        lost = [r for r in m["runs"] if r.get("held") is False]
        return "ok" if not lost else f"lost {len(lost)} of {len(m['runs'])}"
    final = m.get("position_error_m", {}).get("final")
    ss = [abs(v["steady_state_error"]) for v in m["outputs"].values()]
    if (final is not None and (not math.isfinite(final) or final > DIVERGED_M)) or any(
            not math.isfinite(e) or e > DIVERGED_M for e in ss):
        return "diverged"
    if m.get("held") is False:
        return "lost" + (", back at the end" if m.get("recovered") else "")
    short = SHORT_OUTPUT_NAMES
    unsettled = [f"{short.get(k, k)}{s['size']:+g}" for k, v in m["outputs"].items() for s in v.get("steps", [])
                 if s.get("settling_time_s") is None]
    if unsettled:
        return "not settled: " + ", ".join(unsettled[:4]) + (" …" if len(unsettled) > 4 else "")
    if m.get("controller_failures"):
        return f"failures: {m['controller_failures']}"
    return "ok"


COLUMNS = ("scenario", "controller", "status", "rms error", "settling (s)", "overshoot (%)", "ss error",
           "energy (N s)", "peak |F| (N)", "saturated (s)", "solve med/p99 (ms)", "misses", "failures", "wind held")


def table_row(scenario: str, controller: str, m: dict[str, Any] | None, status: str) -> dict[str, str]:
    """One row of the comparison table (strings) from a run's metrics."""
    row = dict.fromkeys(COLUMNS, "—")
    row.update(scenario=scenario, controller=controller, status=status)
    if m is None:
        return row
    if "runs" in m:
        runs = m["runs"]
        held = m.get("max_held_speed_m_s", {})
        row["wind held"] = (f"min {_fmt(m.get('max_held_speed_all_directions_m_s'))} / max "
                            f"{_fmt(max(held.values()) if held else None)} m/s")
        six = m.get("rms_position_error_at_6_m_s") or {}
        row["rms error"] = (f"pos @6 m/s worst {_fmt(max(six.values()), '.2f')} m" if six else "—")
        row["energy (N s)"] = _fmt(sum(r["energy_total_n_s"] for r in runs) / max(1, len(runs)), ".0f") + " avg"
        row["solve med/p99 (ms)"] = f"p99 max {_fmt(max((r['solver_p99_s'] for r in runs), default=0) * 1e3)}"
        row["misses"] = str(sum(r["deadline_misses"] for r in runs))
        row["failures"] = str(sum(r["controller_failures"] for r in runs))
        return row
    short = SHORT_OUTPUT_NAMES
    row["rms error"] = " ".join(f"{short.get(k, k)} {_fmt(v['rms_error'], '.3f')}" for k, v in m["outputs"].items())
    settle, over = [], []
    for k, v in m["outputs"].items():
        for s in v.get("steps", []):
            settle.append(f"{short.get(k, k)}{s['size']:+g}: {_fmt(s['settling_time_s'], '.1f')}")
            over.append(f"{_fmt(s['overshoot_percent'], '.1f')}")
    if settle:
        row["settling (s)"] = "; ".join(settle[:6]) + (" …" if len(settle) > 6 else "")
        row["overshoot (%)"] = "/".join(over[:6]) + (" …" if len(over) > 6 else "")
    ss = []
    for k, v in m["outputs"].items():
        pct = v.get("steady_state_error_percent")
        ss.append(f"{short.get(k, k)} {_fmt(v['steady_state_error'], '.2g')}" + (f" ({pct:.2g} %)" if pct is not None
                                                                                  and k == "u_m_s" else ""))
    row["ss error"] = " ".join(ss)
    f = m["forces"]
    row["energy (N s)"] = _fmt(f["energy_total_n_s"], ".0f")
    row["peak |F| (N)"] = _fmt(max(f["peak_command_n"]), ".2f")
    row["saturated (s)"] = _fmt(sum(f["saturation_time_s"]), ".1f")
    row["solve med/p99 (ms)"] = f"{_fmt(m['solver']['median_s'] * 1e3)}/{_fmt(m['solver']['p99_s'] * 1e3)}"
    row["misses"] = str(m["solver"]["deadline_misses"])
    row["failures"] = str(m["controller_failures"])
    if "held" in m:
        row["wind held"] = "held" if m["held"] else "lost"
    return row


def markdown_table(rows: list[dict[str, str]]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(r[c].replace("|", "/") for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def compare(controllers: list[str], scenarios: list[str], out: Path, *, seed: int = 1, truth: bool = False,
            mismatch: Mismatch | None = None, use_imu: bool = False, wind_sensor: bool = False, plots: bool = True,
            print_fn: Callable[[str], None] = print, airframe: str = "thesis",
            settings: Mapping[str, Mapping[str, Any]] | None = None) -> int:
    """Every controller on every scenario (``settings``: controller name -> its ``[gcs.<name>]`` table);
    one table as markdown + JSON, printed. Returns 0."""
    settings = settings or {}
    for s in scenarios:
        get_scenario(s)  # unknown names fail before anything runs
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, str]] = []
    results: dict[str, dict[str, Any]] = {}
    runs: dict[str, dict[str, Any]] = {}  # scenario -> controller -> ScenarioResult / FamilyResult
    total = len(controllers) * len(scenarios)
    i = 0
    t0 = time.perf_counter()
    eta = ProgressLine(total)
    for c in controllers:
        try:
            build_controller(c, AIRFRAMES[airframe], settings.get(c))
            available, reason = True, ""
        except UnknownControllerError as exc:
            available, reason = False, str(exc)
            print_fn(f"skipping {c}: {reason}")
        for s in scenarios:
            i += 1
            if not available:
                rows.append(table_row(s, c, None, "unavailable"))
                results.setdefault(c, {})[s] = {"status": "unavailable", "reason": reason}
                continue
            print_fn(f"[{i}/{total}] {s} with {c} ({eta.timing(i - 1)})")
            kept: list[Any] = []
            try:
                m = run_one(s, c, out / c / s, seed=seed, truth=truth, mismatch=mismatch, use_imu=use_imu,
                            wind_sensor=wind_sensor, plots=plots, print_fn=lambda line: print_fn("    " + line),
                            keep=kept, airframe=airframe, settings=settings.get(c))
            except Exception as exc:  # a controller crashing must not stop the comparison
                print_fn(f"    failed: {type(exc).__name__}: {exc}")
                rows.append(table_row(s, c, None, f"error: {type(exc).__name__}"))
                results.setdefault(c, {})[s] = {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
                continue
            print_fn("    " + summary_line(m))
            status = verdict(m)
            rows.append(table_row(s, c, m, status))
            results.setdefault(c, {})[s] = {"status": status, "metrics": m}
            runs.setdefault(s, {})[c] = kept[0]
    figures = compare_figures(runs, out) if plots else []
    table = markdown_table(rows)
    header = (f"# Scenario comparison\n\nseed {seed}, {'truth' if truth else 'vicon'} estimate"
              f"{' + wind sensor' if wind_sensor and not truth else ''}"
              f"{', model mismatch ' + str(mismatch) if mismatch else ''}; "
              f"{time.perf_counter() - t0:.0f} s wall time.\n\n")
    (out / "compare.md").write_text(header + table)
    write_json(out / "compare.json", {"seed": seed, "estimator": "truth" if truth else "vicon", "figures": figures,
                                      "wind_sensor": wind_sensor,
                                      "mismatch": None if mismatch is None else mismatch.__dict__,
                                      "columns": list(COLUMNS), "rows": rows, "results": results})
    print_fn(table)
    print_fn(f"wrote {out / 'compare.md'} and {out / 'compare.json'}")
    return 0


def controller_settings(gcs_config: str | None) -> dict[str, Mapping[str, Any]]:
    """The controller tables (``[gcs.pid]``, ...) of a gcs TOML file, checked as ``blimp gcs`` checks them
    ({} without a file); raises ``blimp.config.ConfigError`` naming the file or the key."""
    if gcs_config is None:
        return {}
    from gcs.station import load_config

    return dict(load_config(gcs_config).controller_settings)


def _names(arg: str | None, default: Sequence[str]) -> list[str]:
    return list(default) if arg is None else [n for n in arg.split(",") if n]


def energy(a: str, b: str, scenarios: list[str], out: Path, *, seed: int = 1, truth: bool = False,
           plots: bool = True, print_fn: Callable[[str], None] = print, airframe: str = "thesis") -> int:
    """Sweep designs of controllers ``a`` and ``b`` on each scenario; their energy at equal error. Returns 0."""
    from studies.harness import metrics, run_scenario

    params = AIRFRAMES[airframe]
    estimator = "truth" if truth else "vicon"
    designs = [*DESIGN_SWEEPS[a](params), *DESIGN_SWEEPS[b](params)]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    total = len(designs) * len(scenarios)
    report: dict[str, Any] = {"seed": seed, "estimator": estimator, "airframe": airframe,
                              "controllers": [a, b], "scenarios": {}}
    lines = [f"# Energy at equal tracking error ({a} against {b})\n",
             f"seed {seed}, {estimator} estimate, {airframe} airframe. E(e): the least "
             "∫|F|dt (N s) of any design tracking within e (root-sum-square of the outputs' RMS errors).\n"]
    k = 0
    eta = ProgressLine(total)
    for s in scenarios:
        sc = get_scenario(s)
        points: list[FrontPoint] = []
        for d in designs:
            k += 1
            res = run_scenario(sc, d.build, seed=seed, estimator=estimator, plant_params=params,
                               controller_name=d.controller)
            pt = point_of(d, metrics(res))
            points.append(pt)
            print_fn(f"[{k}/{total}] {s} {d.controller} {d.label}: error {pt.error:.3f}, energy "
                     f"{pt.energy_n_s:.1f} N s, failures {pt.failures} ({eta.timing(k)})")
        rows = compare_at_equal_error(points, a, b)
        report["scenarios"][s] = {"points": [p.__dict__ for p in points], "rows": rows,
                                  "fronts": {c: [p.__dict__ for p in front([q for q in points if q.controller == c])]
                                             for c in (a, b)}}
        lines.append(f"\n## {s}\n")
        if not rows:
            lines.append(f"no common error: one of {a}, {b} failed in every design\n")
        else:
            lines.append(f"| error ≤ | E {a} (N s) | design | E {b} (N s) | design | {a} / {b} |")
            lines.append("|---|---|---|---|---|---|")
            for r in rows:
                lines.append(f"| {r['error_max']:.3f} | {r[a]:.1f} | {r[a + '_design']} | {r[b]:.1f} | "
                             f"{r[b + '_design']} | {r['ratio']:.3f} |")
        if plots:
            from studies import plots as plotting

            name = f"energy_{s}.png"
            plotting.plot_energy_fronts(points, (a, b), s, out / name)
            report["scenarios"][s]["figure"] = name
    table = "\n".join(lines) + "\n"
    (out / "energy.md").write_text(table)
    write_json(out / "energy.json", report)
    print_fn(table)
    print_fn(f"wrote {out / 'energy.md'} and {out / 'energy.json'} ({time.perf_counter() - t0:.0f} s)")
    return 0


def compare_figures(runs: dict[str, dict[str, Any]], out: Path) -> list[str]:
    """``compare_<scenario>.png``: every controller on one figure per scenario (station keeping: the RMS
    error against wind direction and speed per controller). Returns the file names."""
    from studies import plots as plotting
    from studies.harness import FamilyResult, family_metrics

    names = []
    for s, by_controller in runs.items():
        path = out / f"compare_{s}.png"
        if all(isinstance(r, FamilyResult) for r in by_controller.values()):
            plotting.plot_compare_station({c: family_metrics(r) for c, r in by_controller.items()}, path)
        else:
            plotting.plot_compare_outputs({c: r for c, r in by_controller.items() if not isinstance(r, FamilyResult)},
                                          path)
        names.append(path.name)
    return names


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m studies.scenario_cli ...``) until ``blimp`` registers it."""
    parser = argparse.ArgumentParser(prog="blimp")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["scenario", *(sys.argv[1:] if argv is None else argv)])
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
