"""A campaign's results: Wilson intervals, per-controller figures, ``results.json``, ``report.md``, PNGs.

Success of a flight: every target reached (:mod:`studies.campaign.flight`). Error records (a flight that
crashed twice) count as failures in the rate and are listed apart. Wind bins: steady speed in
``SPEED_BINS`` steps, direction relative to the start heading in eight 45° sectors (0°: wind from
ahead).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from studies.campaign.spec import CampaignSpec

Record = dict[str, Any]
Z95 = 1.959963984540054
SECTORS = 8


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (0, 1) for n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _pct(values: Sequence[float]) -> dict[str, float] | None:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return None
    return {"p10": float(np.percentile(v, 10)), "p50": float(np.percentile(v, 50)),
            "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def _rate(recs: list[Record]) -> dict[str, Any]:
    k, n = sum(bool(r["success"]) for r in recs), len(recs)
    lo, hi = wilson(k, n)
    return {"n": n, "successes": k, "rate": k / n if n else None, "wilson95": [lo, hi]}


def speed_bins(spec: CampaignSpec) -> list[float]:
    """Edges of the wind-speed bins: five across the spec's range (one bin in still air)."""
    lo, hi = spec.wind.speed_m_s
    if hi <= lo:
        return [lo, lo + 1e-9]
    return [float(x) for x in np.linspace(lo, hi, 6)]


def _by_speed(recs: list[Record], edges: list[float]) -> list[dict[str, Any]]:
    out = []
    for i in range(len(edges) - 1):
        last = i == len(edges) - 2
        sel = [r for r in recs if edges[i] <= r["wind_speed_m_s"] < edges[i + 1]
               or (last and r["wind_speed_m_s"] == edges[-1])]
        out.append({"from_m_s": edges[i], "to_m_s": edges[i + 1], **_rate(sel)})
    return out


def _by_direction(recs: list[Record]) -> list[dict[str, Any]]:
    width = 360.0 / SECTORS
    sector = lambda r: int(((r["wind_relative_deg"] + width / 2) % 360.0) // width)  # noqa: E731
    return [{"centre_deg": i * width, **_rate([r for r in recs if sector(r) == i])} for i in range(SECTORS)]


def _figures_of(recs: list[Record], name: str) -> list[float]:
    return [r["figures"][name] for r in recs if r.get("figures") and r["figures"].get(name) is not None]


def _flat(recs: list[Record], name: str) -> list[float]:
    return [v for r in recs if r.get("figures") for v in r["figures"][name] if v is not None]


def controller_summary(recs: list[Record], edges: list[float]) -> dict[str, Any]:
    """One controller's figures over its flights."""
    ok = [r for r in recs if r["status"] == "ok"]
    return {
        **_rate(recs), "errors": [r["key"] for r in recs if r["status"] == "error"],
        "refused": [r["key"] for r in recs if r["status"] == "refused"],
        "targets": sum(r["figures"]["targets"] for r in ok),
        "targets_reached": sum(r["figures"]["targets_reached"] for r in ok),
        "time_to_reach_s": _pct(_flat(ok, "time_to_reach_s")), "hold_rms_m": _pct(_flat(ok, "hold_rms_m")),
        "max_excursion_m": _pct(_figures_of(ok, "max_excursion_m")), "energy_n_s": _pct(_figures_of(ok, "energy_n_s")),
        "saturated_s": _pct(_figures_of(ok, "saturated_s")),
        "solver_failures": sum(_figures_of(ok, "solver_failures")),
        "deadline_misses": sum(_figures_of(ok, "deadline_misses")),
        "wind_estimate_rms_m_s": _pct(_figures_of(ok, "wind_estimate_rms_m_s")),
        **{f"estimate_{name}": _pct([r["figures"]["estimate_error"][name] for r in ok
                                     if r["figures"].get("estimate_error")])
           for name in ("position_rms_m", "position_max_m", "height_rms_m", "yaw_rms_deg")},
        "warnings": sum(_figures_of(ok, "warnings")),
        "final_states": {st: sum(1 for r in ok if r["figures"]["final_state"] == st)
                         for st in sorted({r["figures"]["final_state"] for r in ok})},
        "blown_away_silently": sum(_figures_of(ok, "blown_away_silently")),
        "wall_s_per_flight": _pct(_figures_of(ok, "wall_s")), "flight_s": _pct(_figures_of(ok, "flight_s")),
        "by_wind_speed": _by_speed(recs, edges), "by_relative_direction": _by_direction(recs),
    }


def summarize(spec: CampaignSpec, records: list[Record]) -> dict[str, Any]:
    """Per controller (the spec's order): :func:`controller_summary`."""
    edges = speed_bins(spec)
    return {c: controller_summary([r for r in records if r["controller"] == c], edges) for c in spec.controllers
            if any(r["controller"] == c for r in records)}


# ----------------------------------------------------------------------------------------------
# files


def write_results(path: Path, spec: CampaignSpec, records: list[Record], summary: dict[str, Any],
                  run: dict[str, Any]) -> None:
    """``results.json``: the spec, the run, the summary and one record per flight (each with its plan)."""
    from dataclasses import asdict

    doc = {"spec": asdict(spec), "run": run, "summary": summary, "flights": records}
    path.write_text(json.dumps(doc, indent=1, default=str) + "\n")


def _fmt(p: dict[str, float] | None, unit: str = "", digits: int = 2) -> str:
    if not p:
        return "-"
    return f"{p['p50']:.{digits}f} [{p['p10']:.{digits}f}, {p['p90']:.{digits}f}] {unit}".rstrip()


def write_report(path: Path, spec: CampaignSpec, summary: dict[str, Any], records: list[Record],
                 figures: list[str], run: dict[str, Any]) -> None:
    """``report.md``: the campaign, a side-by-side table, success by wind, the worst flights, the figures."""
    cs = list(summary)
    L = [f"# Campaign {spec.name}", "", spec.description, "",
         f"Airframe {spec.airframe}, estimator {spec.estimator}, {spec.flights_per_controller} flights per controller, "
         f"master seed {spec.seed}; engine {run.get('engine')}, {run.get('flown')} flown in this run "
         f"({run.get('wall_s', 0):.0f} s wall).", "",
         "Success: every target entered within its radius by its deadline and held for the hold time. "
         "Figures: median [p10, p90].", "",
         "| figure | " + " | ".join(cs) + " |", "|---|" + "---|" * len(cs)]

    def row(name: str, f: Any) -> None:
        L.append(f"| {name} | " + " | ".join(f(summary[c]) for c in cs) + " |")

    row("success", lambda s: f"{s['successes']}/{s['n']} = {100 * (s['rate'] or 0):.0f} % "
        f"(95 % CI {100 * s['wilson95'][0]:.0f}–{100 * s['wilson95'][1]:.0f} %)")
    row("targets reached", lambda s: f"{s['targets_reached']}/{s['targets']}")
    row("time to reach, s", lambda s: _fmt(s["time_to_reach_s"], digits=1))
    row("RMS while holding, m", lambda s: _fmt(s["hold_rms_m"], digits=3))
    row("largest excursion, m", lambda s: _fmt(s["max_excursion_m"]))
    row("energy ∫\\|F\\|dt, N s", lambda s: _fmt(s["energy_n_s"], digits=0))
    row("time saturated, s", lambda s: _fmt(s["saturated_s"], digits=1))
    row("solver failures", lambda s: str(s["solver_failures"]))
    row("deadline misses", lambda s: str(s["deadline_misses"]))
    row("wind-estimate RMS error, m/s", lambda s: _fmt(s["wind_estimate_rms_m_s"]))
    row("state estimate vs truth: position RMS, m", lambda s: _fmt(s["estimate_position_rms_m"], digits=3))
    row("state estimate vs truth: largest position error, m", lambda s: _fmt(s["estimate_position_max_m"], digits=3))
    row("state estimate vs truth: height RMS, m", lambda s: _fmt(s["estimate_height_rms_m"], digits=3))
    row("state estimate vs truth: yaw RMS, deg", lambda s: _fmt(s["estimate_yaw_rms_deg"], digits=2))
    row("station warnings", lambda s: str(s["warnings"]))
    row("blown away silently", lambda s: str(s["blown_away_silently"]))
    row("station state at the end", lambda s: ", ".join(f"{k} {v}" for k, v in s["final_states"].items()))
    row("wall time per flight, s", lambda s: _fmt(s["wall_s_per_flight"]))
    row("refused by the station (design review)", lambda s: f"{len(s['refused'])}: " + ", ".join(s["refused"])
        if s["refused"] else "none")
    row("error records (crashed twice)", lambda s: ", ".join(s["errors"]) or "none")
    L += ["", "## Success against steady wind speed", "", "| wind, m/s | " + " | ".join(cs) + " |",
          "|---|" + "---|" * len(cs)]
    for i, b in enumerate(summary[cs[0]]["by_wind_speed"]):
        L.append(f"| {b['from_m_s']:.2f}–{b['to_m_s']:.2f} | " + " | ".join(
            _cell(summary[c]["by_wind_speed"][i]) for c in cs) + " |")
    L += ["", "## Success against wind direction relative to the start heading (0°: from ahead)", "",
          "| sector | " + " | ".join(cs) + " |", "|---|" + "---|" * len(cs)]
    for i, b in enumerate(summary[cs[0]]["by_relative_direction"]):
        L.append(f"| {b['centre_deg']:.0f}° | " + " | ".join(
            _cell(summary[c]["by_relative_direction"][i]) for c in cs) + " |")
    L += ["", "## Worst flights", "", "| flight | targets | excursion, m | wind, m/s | log |", "|---|---|---|---|---|"]
    for r in worst(records, 8):
        f = r.get("figures") or {}
        where = r.get("log") or (r.get("error") or "").strip().splitlines()[-1:] or ""
        where = where if isinstance(where, str) else where[0]
        L.append(f"| {r['key']} | {f.get('targets_reached', '-')}/{f.get('targets', '-')} | "
                 f"{f.get('max_excursion_m', math.nan):.2f} | {r['wind_speed_m_s']:.2f} | {where} |")
    L += ["", "Re-fly one: `blimp campaign SPEC --out DIR --flight KEY`.", "", "## Figures", ""]
    L += [f"![{f}]({f})" for f in figures]
    path.write_text("\n".join(L) + "\n")


def _cell(b: dict[str, Any]) -> str:
    if not b["n"]:
        return "-"
    return f"{b['successes']}/{b['n']} ({100 * b['wilson95'][0]:.0f}–{100 * b['wilson95'][1]:.0f} %)"


def worst(records: list[Record], n: int) -> list[Record]:
    """The ``n`` worst flights: errors first, then fewest targets reached, then largest excursion."""
    def badness(r: Record) -> tuple[float, float, float]:
        f = r.get("figures")
        if not f:
            return (0.0, 0.0, 0.0)
        return (1.0, f["targets_reached"] / max(1, f["targets"]), -f["max_excursion_m"])
    return sorted(records, key=badness)[:n]


# ----------------------------------------------------------------------------------------------
# PNGs


def plot_all(out: Path, spec: CampaignSpec, summary: dict[str, Any], records: list[Record]) -> list[str]:
    """The four PNGs (matplotlib, Agg); returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    cs = list(summary)
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in cs:
        bins = [b for b in summary[c]["by_wind_speed"] if b["n"]]
        x = [(b["from_m_s"] + b["to_m_s"]) / 2 for b in bins]
        y = [b["rate"] for b in bins]
        # clamped: at a rate of 0 or 1 the interval's end meets the rate up to rounding (1e-17 below it)
        err = [[max(0.0, b["rate"] - b["wilson95"][0]) for b in bins],
               [max(0.0, b["wilson95"][1] - b["rate"]) for b in bins]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=c)
    ax.set(xlabel="steady wind speed, m/s", ylabel="success rate (95 % Wilson)", ylim=(-0.05, 1.05),
           title=f"{spec.name}: success against wind speed")
    ax.legend()
    names.append(_save(fig, out / "success_vs_wind_speed.png"))
    fig = plt.figure(figsize=(5.5, 5.5))
    pax: Any = fig.add_subplot(projection="polar")
    pax.set_theta_zero_location("N")
    pax.set_theta_direction(-1)
    for c in cs:
        bins = summary[c]["by_relative_direction"]
        th = [math.radians(b["centre_deg"]) for b in bins] + [0.0]
        r = [b["rate"] if b["rate"] is not None else np.nan for b in bins]
        pax.plot(th, [*r, r[0]], marker="o", label=c)
    pax.set_ylim(0, 1)
    pax.set_title(f"{spec.name}: success by wind direction\nrelative to the start heading (0°: from ahead)")
    pax.legend(loc="lower right", fontsize=8)
    names.append(_save(fig, out / "success_vs_relative_wind.png"))
    fig, ax = plt.subplots(figsize=(7, 4))
    data = [_flat([r for r in records if r["controller"] == c and r.get("figures")], "time_to_reach_s") for c in cs]
    reached = [(c, d) for c, d in zip(cs, data, strict=True) if d]
    if reached:  # (a controller that reached nothing has no bar; all NaN had no range to bin and raised)
        ax.hist([d for _, d in reached], bins=20, label=[c for c, _ in reached])
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no target was reached", ha="center", va="center", transform=ax.transAxes)
    ax.set(xlabel="time to reach a target, s", ylabel="targets", title=f"{spec.name}: time to reach")
    names.append(_save(fig, out / "time_to_reach.png"))
    names.append(_plot_worst(plt, out / "worst_tracks.png", records))
    return names


def _plot_worst(plt: Any, path: Path, records: list[Record]) -> str:
    fig, ax = plt.subplots(figsize=(7, 7))
    for r in worst([r for r in records if r.get("figures")], 4):
        tr = np.asarray(r["figures"]["track_ned_m"], dtype=float)
        if tr.size:
            line, = ax.plot(tr[:, 1], tr[:, 0], label=f"{r['key']} ({r['figures']['targets_reached']}/"
                            f"{r['figures']['targets']}, wind {r['wind_speed_m_s']:.1f} m/s)")
            tg = np.asarray(r["plan"]["targets_ned_m"], dtype=float)
            ax.plot(tg[:, 1], tg[:, 0], "x", color=line.get_color(), ms=10)
            ax.plot(tr[0, 1], tr[0, 0], "o", color=line.get_color())
    ax.set(xlabel="east, m", ylabel="north, m", title="worst flights: true track (o start, x targets)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return _save(fig, path)


def _save(fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name
