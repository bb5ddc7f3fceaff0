"""PNG figures of scenario runs in the style of the thesis's figures 8-19 (matplotlib, Agg, no display).

* ``outputs.png``: one panel per tracked output (u or north, east = the thesis's py, altitude = pz)
  against its reference, over time (thesis Figs. 8, 10, 12, 14, 16, 18, 19);
* ``forces.png``: the commanded and applied forces Fx, Fy, Fz with the ±limit lines (Figs. 9, 11,
  15, 17);
* ``wind.png``: the wind components and speed (not drawn in still air);
* ``track.png``: the path in the horizontal plane (north up, east right) with the reference;
* families (station keeping in wind): ``station_wind.png``, the highest wind speed held per
  direction against the hull-drag limits, the RMS position error per direction and speed, and the
  error over time at the highest speed;
* ``energy_<scenario>.png`` (``blimp scenario energy``): energy against tracking error of every
  design of two controllers, with each one's least energy within an error.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot, no global backend).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from studies.energy import FrontPoint, front, least_energy
from studies.harness import FamilyResult, ScenarioResult, family_metrics

_LABELS = {"u_m_s": "u (m/s)", "north_m": "x = north (m)", "east_m": "y = east (m)", "altitude_m": "z = altitude (m)"}


def _title(result: ScenarioResult) -> str:
    extra = ", mismatch" if result.mismatch is not None else ""
    return f"{result.scenario.name} — {result.controller} ({result.estimator} estimate{extra}, seed {result.seed})"


def plot_outputs(result: ScenarioResult, path: Path) -> Path:
    names = result.scenario.outputs
    fig = Figure(figsize=(9, 2.4 * len(names) + 0.6), layout="constrained")
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, names, strict=True):
        ax.plot(result.t_s, result.output(name), color="C0", lw=1.3, label="output")
        ax.plot(result.t_s, result.reference_of(name), color="C3", lw=1.0, ls="--", label="reference")
        ax.set_ylabel(_LABELS.get(name, name))
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(_title(result), fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_forces(result: ScenarioResult, path: Path) -> Path:
    fig = Figure(figsize=(9, 7.8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for i, (ax, label) in enumerate(zip(axes, ("Fx forward (N)", "Fy side / tail (N)", "Fz down (N)"), strict=True)):
        lim = float(result.force_limit_n[i])
        ax.step(result.t_s, result.force_cmd_n[:, i], where="post", color="C0", lw=1.0, label="command")
        ax.plot(result.t_s, result.force_applied_n[:, i], color="C2", lw=0.9, alpha=0.8, label="applied (mean)")
        for sign in (1.0, -1.0):
            ax.axhline(sign * lim, color="C3", ls="--", lw=0.9)
        ax.set_ylim(-1.15 * lim, 1.15 * lim)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    e = result.energy_n_s
    fig.suptitle(f"{_title(result)}\n∫|F|dt = {e[0]:.1f}, {e[1]:.1f}, {e[2]:.1f} N·s (x, y, z); "
                 f"limits ±{result.force_limit_n[0]:g} N", fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_wind(result: ScenarioResult, path: Path) -> Path:
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax = fig.subplots()
    w = result.wind_ned_m_s
    for i, label in enumerate(("north", "east", "down")):
        ax.plot(result.t_s, w[:, i], lw=1.0, label=label)
    ax.plot(result.t_s, np.linalg.norm(w, axis=1), color="k", lw=1.2, label="speed")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("wind (m/s, NED, where it blows to)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncols=4)
    fig.suptitle(_title(result), fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_track(result: ScenarioResult, path: Path) -> Path:
    fig = Figure(figsize=(6.5, 6.5), layout="constrained")
    ax = fig.subplots()
    ax.plot(result.x[:, 7], result.x[:, 6], color="C0", lw=1.3, label="path")
    rn, re = result.reference_of("north_m"), result.reference_of("east_m")
    if np.isfinite(rn).any():
        ax.plot(np.where(np.isfinite(re), re, 0.0), rn, color="C3", ls="--", lw=1.0, label="reference")
    elif np.isfinite(re).any():
        ax.plot(re, result.x[:, 6], color="C3", ls="--", lw=1.0, label="reference east")
    ax.plot(result.x[0, 7], result.x[0, 6], "o", color="C0", ms=5, label="start")
    # heading ticks every ~10 % of the run
    step = max(1, result.t_s.size // 10)
    yaw = result.x[::step, 11]
    span = max(1.0, float(np.ptp(result.x[:, 6:8])) if result.x.size else 1.0)
    ax.quiver(result.x[::step, 7], result.x[::step, 6], np.sin(yaw), np.cos(yaw), angles="xy",
              scale_units="xy", scale=10.0 / span, width=0.004, color="C1", label="heading")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(_title(result), fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_family(result: FamilyResult, path: Path, fm: dict[str, Any] | None = None) -> Path:
    fm = fm or family_metrics(result)
    runs = fm["runs"]
    fig = Figure(figsize=(12, 9.0), layout="constrained")
    ax_polar: Any = fig.add_subplot(2, 2, 1, projection="polar")
    ax_grid = fig.add_subplot(2, 2, 2)
    ax_time = fig.add_subplot(2, 1, 2)
    dirs = sorted({r["from_deg"] for r in runs})
    speeds = sorted({r["speed_m_s"] for r in runs})
    held = fm.get("max_held_speed_m_s", {})
    theta = np.radians(dirs + dirs[:1])
    vals = [held.get(f"{d:g}", 0.0) for d in dirs]
    ax_polar.set_theta_zero_location("N")
    ax_polar.set_theta_direction(-1)
    ax_polar.plot(theta, vals + vals[:1], "o-", color="C0", label="highest speed held")
    ax_polar.fill(theta, vals + vals[:1], color="C0", alpha=0.15)
    lim = fm.get("physical_limit_m_s", {})
    circle = np.linspace(0, 2 * math.pi, 200)
    if lim:
        ax_polar.plot(circle, np.full_like(circle, lim["head_on_m_s"]), "--", color="C2", lw=0.9,
                      label=f"drag = 5 N head-on ({lim['head_on_m_s']:.1f} m/s)")
        ax_polar.plot(circle, np.full_like(circle, lim["side_on_m_s"]), "--", color="C3", lw=0.9,
                      label=f"drag = 5 N side-on ({lim['side_on_m_s']:.1f} m/s)")
    ax_polar.set_rmax(max([*speeds, lim.get("head_on_m_s", 0.0)]) * 1.1)
    ax_polar.set_title("wind from (deg) — highest steady speed held (m/s)", fontsize=9)
    ax_polar.legend(loc="upper left", bbox_to_anchor=(-0.45, 1.12), fontsize=7)
    grid = np.full((len(speeds), len(dirs)), np.nan)
    verdict = np.full(grid.shape, "", dtype=object)
    for r in runs:
        i, j = speeds.index(r["speed_m_s"]), dirs.index(r["from_deg"])
        grid[i, j] = r["rms_position_error_m"]
        verdict[i, j] = ("held" if r["held"] else
                         f"back\nmax {r['max_position_error_m']:.1f} m" if r.get("recovered") else "lost")
    im = ax_grid.imshow(np.log10(np.maximum(grid, 1e-3)), origin="lower", aspect="auto", cmap="viridis_r",
                        vmin=-2, vmax=1.5)
    for i in range(len(speeds)):
        for j in range(len(dirs)):
            if np.isfinite(grid[i, j]):
                ax_grid.text(j, i, f"{grid[i, j]:.2f}\n{verdict[i, j]}", ha="center", va="center",
                             fontsize=7, color="w" if grid[i, j] > 0.3 else "k")
    ax_grid.set_xticks(range(len(dirs)), [f"{d:g}" for d in dirs])
    ax_grid.set_yticks(range(len(speeds)), [f"{s:g}" for s in speeds])
    ax_grid.set_xlabel("wind from (deg)")
    ax_grid.set_ylabel("wind speed (m/s)")
    ax_grid.set_title("RMS position error (m)", fontsize=9)
    fig.colorbar(im, ax=ax_grid, label="log10 RMS error (m)")
    # how each direction went at the highest speed flown: off the point over time (and back?)
    top = max(speeds)
    for member in result.members:
        lab = dict(member.scenario.labels)
        if lab.get("speed_m_s") != top:
            continue
        ax_time.plot(member.t_s, member.position_error_m(), lw=1.0, label=f"from {lab['from_deg']:g}°")
    ax_time.set_yscale("symlog", linthresh=1.0)
    ax_time.set_xlabel("time (s)")
    ax_time.set_ylabel("distance from the point (m)")
    ax_time.set_title(f"position error at {top:g} m/s (wind ramped up from 0 at the start)", fontsize=9)
    ax_time.grid(True, alpha=0.3)
    ax_time.legend(loc="upper right", fontsize=7, ncol=4)
    fig.suptitle(f"{result.family.name} — {result.controller} ({result.estimator} estimate, seed {result.seed})",
                 fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_result(result: ScenarioResult | FamilyResult, out_dir: Path) -> list[Path]:
    """Every figure of a run into ``out_dir``; returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if isinstance(result, FamilyResult):
        return [plot_family(result, out_dir / f"{result.family.name}.png")]
    paths = [plot_outputs(result, out_dir / "outputs.png"), plot_forces(result, out_dir / "forces.png")]
    if float(np.abs(result.wind_ned_m_s).max(initial=0.0)) > 0.0:  # still air: no empty wind panel
        paths.append(plot_wind(result, out_dir / "wind.png"))
    return [*paths, plot_track(result, out_dir / "track.png")]


# ----------------------------------------------------------------------------------------------
# Comparison figures (``blimp scenario compare``)


def plot_compare_outputs(results: dict[str, ScenarioResult], path: Path, dpi: int = 80) -> Path:
    """One scenario flown by several controllers: each tracked output against the reference, and the
    force magnitude, one line per controller."""
    first = next(iter(results.values()))
    names = first.scenario.outputs
    fig = Figure(figsize=(8, 1.9 * (len(names) + 1) + 0.5), layout="constrained")
    axes = fig.subplots(len(names) + 1, 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, names, strict=False):
        ax.plot(first.t_s, first.reference_of(name), color="k", lw=1.0, ls="--", label="reference")
        for i, (c, r) in enumerate(results.items()):
            ax.plot(r.t_s, r.output(name), color=f"C{i}", lw=1.1, label=c)
        ax.set_ylabel(_LABELS.get(name, name), fontsize=8)
        ax.grid(True, alpha=0.3)
    for i, (c, r) in enumerate(results.items()):
        axes[-1].plot(r.t_s, np.abs(r.force_cmd_n).max(axis=1), color=f"C{i}", lw=0.8, label=c)
    axes[-1].axhline(float(first.force_limit_n[0]), color="C3", ls=":", lw=0.9)
    axes[-1].set_ylabel("max |F| (N)", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    axes[-1].grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=7, ncols=len(results) + 1)
    fig.suptitle(f"{first.scenario.name} — {', '.join(results)} ({first.estimator} estimate, seed {first.seed})",
                 fontsize=9)
    fig.savefig(path, dpi=dpi)
    return path


def plot_compare_station(family: dict[str, dict[str, Any]], path: Path, dpi: int = 80) -> Path:
    """Station keeping in wind: per controller, the RMS position error against wind direction for each
    speed (log scale; filled markers where the run held within the radius)."""
    fig = Figure(figsize=(9, 3.4), layout="constrained")
    axes = fig.subplots(1, len(family), sharey=True, squeeze=False)[0]
    for ax, (c, fm) in zip(axes, family.items(), strict=True):
        runs = fm["runs"]
        speeds = sorted({r["speed_m_s"] for r in runs})
        for i, s in enumerate(speeds):
            rs = sorted((r for r in runs if r["speed_m_s"] == s), key=lambda r: r["from_deg"])
            d = [r["from_deg"] for r in rs]
            e = [max(1e-3, r["rms_position_error_m"]) for r in rs]
            ax.plot(d, e, "-", color=f"C{i}", lw=0.9, label=f"{s:g} m/s")
            held = [r["held"] for r in rs]
            ax.scatter([x for x, h in zip(d, held, strict=True) if h], [y for y, h in zip(e, held, strict=True) if h],
                       color=f"C{i}", s=18, zorder=3)
            ax.scatter([x for x, h in zip(d, held, strict=True) if not h],
                       [y for y, h in zip(e, held, strict=True) if not h], facecolors="none", edgecolors=f"C{i}", s=18)
        ax.set_yscale("log")
        ax.set_xticks([0, 90, 180, 270])
        ax.set_title(c, fontsize=9)
        ax.set_xlabel("wind from (deg)", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("RMS position error (m)", fontsize=8)
    axes[0].legend(fontsize=7)
    fig.suptitle("station keeping in steady wind (filled: held within 1 m)", fontsize=9)
    fig.savefig(path, dpi=dpi)
    return path


def plot_energy_fronts(points: Sequence[FrontPoint], controllers: Sequence[str], scenario: str, path: Path,
                       dpi: int = 90) -> Path:
    """``blimp scenario energy``: every design's tracking error against its energy, and each controller's
    least energy within an error (its front, a step curve); designs with failures hollow."""
    fig = Figure(figsize=(8, 5.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    top = max((p.error for p in points if p.usable), default=1.0) * 1.1
    for i, c in enumerate(controllers):
        mine = [p for p in points if p.controller == c]
        good = [p for p in mine if p.usable]
        ax.scatter([p.error for p in good], [p.energy_n_s for p in good], color=f"C{i}", s=22, label=f"{c} designs")
        bad = [p for p in mine if p not in good and math.isfinite(p.error)]
        if bad:
            ax.scatter([p.error for p in bad], [p.energy_n_s for p in bad], facecolors="none", edgecolors=f"C{i}",
                       s=22, label=f"{c} with failures")
        f = front(mine)
        if f:
            es = np.linspace(f[0].error, top, 200)
            ax.step(es, [least_energy(mine, e).energy_n_s for e in es],  # type: ignore[union-attr]
                    where="post", color=f"C{i}", lw=1.2, label=f"{c}: least energy within the error")
    ax.set_xscale("log")
    ax.set_xlabel("tracking error (root-sum-square of the outputs' RMS errors)")
    ax.set_ylabel("energy ∫|F|dt (N s)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{scenario}: energy at equal tracking error", fontsize=10)
    fig.savefig(path, dpi=dpi)
    return path
