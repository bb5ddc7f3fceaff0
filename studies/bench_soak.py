"""``blimp bench soak``: the whole stack in lockstep for a long simulated run; memory growth and latency drift.

Processes (each a real ``blimp`` subprocess started through :mod:`stack.launcher`: stopped by PID, and
dying with the bench if it is killed): ``blimp router``, ``blimp emulator
--clock lockstep`` (control period 0.02 s), ``blimp bridge``, ``blimp gcs --clock sim --rate-hz 50``
and ``blimp log record``. This process is the operator: it takes the lock, arms, and flies a loop of
four targets at heading 0 (the next one when the current one is reached or after 60 simulated seconds). It samples
every second of wall time the RSS of every process (``/proc/PID/status`` VmRSS), and from zenoh the
gcs's controller solve time (``gcs/status``) and the command latency (wall time from the VICON frame
that completes a control period to the force command of that period, both as seen on the router).

Reported: per process, RSS growth (least-squares slope after the first 10 % warm-up) in MB per
simulated hour and per wall hour; latency and solve time, median of the first vs the last 10 % of the
run. It lives beside ``bench_faults`` in ``plant_emulator`` because it drives the emulator's lockstep
clock and the ``bench`` dispatch is here; it imports nothing of the gcs (it only talks zenoh to it).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from blimp import wire
from stack.launcher import Child, Launcher, blimp_argv, free_port
from stack.operator import OperatorClient
from studies.progress import ProgressLine

LOOP_NED_M = ((0.0, 0.0, -1.5), (2.0, 0.0, -1.5), (2.0, 0.0, -2.0), (0.0, 0.0, -2.0))
"""The loop, flown at heading 0 (north and back tail first, up and down). The soak measures memory and
latency, so its flight must not end on the floor: the earlier square (sideways legs at a free heading,
the hard case at hover: docs/controllers.md) made the PID at 50 Hz hit the floor every few minutes
and the station fail safe; in-process this loop flew 600 s × 3 seeds without a floor contact."""
LOOP_YAW_RAD = 0.0
TARGET_DWELL_SIM_S = 60.0
OPERATOR = "soak"
OPERATOR_TOPICS = (wire.ViconMarkers.TOPIC, wire.ForceCommand.TOPIC, wire.SupervisorStatus.TOPIC,
                   wire.StateEstimate.TOPIC)
"""What the bench's operator reads (latency, state, the loop's arrivals). Not ``**``: the stack's every message
decoded once more in this process, and sent once more by the router, cost the 2-core machine about 0.35 ms of
CPU per 50 Hz period (an eighth of the stack's), which the stack under test then did not have."""
VEHICLE = "soak"


def rss_mb(pid: int) -> float:
    """Resident set size of process ``pid`` from ``/proc/PID/status`` (VmRSS), MB; NaN if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError, ValueError):
        pass
    return math.nan


def shared_split_mb(pid: int) -> dict[str, float]:
    """``pss_mb`` (the proportional set size: each shared page divided among the processes mapping it, from
    ``/proc/PID/smaps_rollup``) and ``anon_mb`` (RssAnon: the process's own pages) of ``pid``, MB; NaN if gone.
    VmRSS counts a shared library's pages in full in every process: numba's LLVM (``libllvmlite.so``, about
    100 MB resident) in both the gcs and the emulator."""
    out = {"pss_mb": math.nan, "anon_mb": math.nan}
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                out["pss_mb"] = int(line.split()[1]) / 1024.0
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("RssAnon:"):
                out["anon_mb"] = int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return out


def slope_per_hour(t_s: list[float], y: list[float]) -> float:
    """Least-squares slope of ``y`` over ``t_s`` (seconds), per hour; NaN with fewer than 3 points."""
    pts = [(t, v) for t, v in zip(t_s, y, strict=True) if math.isfinite(v)]
    if len(pts) < 3:
        return math.nan
    mt = statistics.fmean(t for t, _ in pts)
    mv = statistics.fmean(v for _, v in pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    return math.nan if den == 0 else 3600.0 * sum((t - mt) * (v - mv) for t, v in pts) / den


def first_last_median(values: list[float], fraction: float = 0.1) -> tuple[float, float]:
    """Median of the first and of the last ``fraction`` of ``values`` (NaN when empty)."""
    if not values:
        return math.nan, math.nan
    n = max(1, int(len(values) * fraction))
    return statistics.median(values[:n]), statistics.median(values[-n:])


class _Operator(OperatorClient):
    """Zenoh side of the bench: watch the vehicle, fly the loop, collect latency and solve times."""

    def __init__(self, endpoint: str) -> None:
        self.vicon_arrivals: dict[int, float] = {}
        self.vicon_max_stamp = 0
        self.latency_ms: list[tuple[float, float]] = []  # (sim s, ms)
        self.solve_ms: list[tuple[float, float]] = []
        self.deadline_misses = 0
        """The station's count of controller steps longer than the period (its status), the largest seen."""
        super().__init__(endpoint, VEHICLE, OPERATOR, topics=OPERATOR_TOPICS)

    def on_message(self, msg: Any, arrived: float) -> None:
        now = time.monotonic()
        if isinstance(msg, wire.ViconMarkers):
            self.vicon_arrivals[msg.stamp_ns] = now
            self.vicon_max_stamp = max(self.vicon_max_stamp, msg.stamp_ns)
            if len(self.vicon_arrivals) > 400:
                for k in sorted(self.vicon_arrivals)[:200]:
                    del self.vicon_arrivals[k]
        elif isinstance(msg, wire.ForceCommand) and msg.controller:
            # the period's last VICON frame is stamped just before the command's tick
            earlier = [k for k in self.vicon_arrivals if k < msg.stamp_ns]
            if earlier:
                self.latency_ms.append((msg.stamp_ns * 1e-9, (now - self.vicon_arrivals[max(earlier)]) * 1e3))
        elif isinstance(msg, wire.SupervisorStatus) and msg.state == "armed" and math.isfinite(msg.solve_time_ms):
            self.solve_ms.append((msg.stamp_ns * 1e-9, msg.solve_time_ms))
            self.deadline_misses = max(self.deadline_misses, msg.deadline_misses)

    def sim_s(self) -> float:
        with self.lock:
            return self.vicon_max_stamp * 1e-9

    def target(self, point: tuple[float, float, float]) -> None:
        self.targets(point, yaws_rad=(LOOP_YAW_RAD,))


def run_soak(sim_seconds: float, workdir: Path, wall_limit_s: float | None = None,
             progress: Callable[[str], None] | None = None, progress_period_s: float = 60.0,
             with_web: bool = False, profile_dir: Path | None = None, rate_hz: float = 50.0,
             realtime: bool = False, gcs_clock: str = "sim", repeatable: bool = False) -> dict[str, Any]:
    """Run the soak; return the figures (see the module docstring). ``progress`` gets one line every
    ``progress_period_s`` wall seconds: simulated seconds flown, speed, supervisor state, total RSS.
    ``with_web``: also run ``blimp web`` (the operator's dashboard, a zenoh client) and report its memory.
    ``profile_dir``: every process writes a cProfile of its main thread there (``BLIMP_PROFILE_DIR``).
    ``realtime``: the emulator and the gcs on the wall clock instead of in lockstep (the issue's latency run:
    VICON frame -> force command and deadline misses at the real rate; simulated = wall seconds). ``gcs_clock``:
    the gcs's loop clock, "sim" (a tick when the sensor stamps cross each period: right after the frame that
    ends it, in real time too) or "realtime" (its own monotonic timer, at a phase unrelated to the frames).
    ``repeatable``: ``blimp gcs --repeatable`` (the IMU gate and the pacing setpoints that make a lockstep run
    repeat exactly: the configuration tests/test_lockstep_determinism_e2e.py flies)."""
    endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
    udp = free_port("udp")
    zc = ["--connect", endpoint, "--mode", "client", "--vehicle-id", VEHICLE]
    emu_cfg = workdir / "emulator.toml"
    emu_cfg.write_text(f"[emulator]\ncontrol_period_s = {1.0 / rate_hz!r}\n")
    launcher = Launcher(workdir, stop_grace_s=10.0,
                        env={"BLIMP_PROFILE_DIR": str(profile_dir)} if profile_dir is not None else None)
    procs: dict[str, Child] = {}

    def start(name: str, argv: list[str], ready: str | None) -> None:
        procs[name] = launcher.start(name, argv, ready=ready, timeout_s=90)

    op: _Operator | None = None
    samples: list[dict[str, Any]] = []
    shared: dict[str, dict[str, float]] = {}
    t_wall0 = time.monotonic()
    try:
        blimp = blimp_argv()
        start("router", [*blimp, "router", "--listen", endpoint], "router listening")
        start("recorder", [*blimp, "log", "record", "--vehicle-id", VEHICLE, "--out", str(workdir / "soak.mcap"),
                           "--connect", endpoint, "--mode", "client"], "recording")
        start("bridge", [*blimp, "bridge", "--mavlink", f"udpin:127.0.0.1:{udp}", *zc], "bridge ready")
        clock = ["--clock", gcs_clock, *(["--repeatable"] if repeatable else [])]
        start("gcs", [*blimp, "gcs", *clock, "--rate-hz", f"{rate_hz:g}", "--controller", "pid",
                      "--controllers", "pid", "--stats-out", str(workdir / "gcs_stats.json"), *zc], "gcs ready")
        if with_web:
            start("web", [*blimp, "web", "--port", str(free_port("tcp")), *zc], "web ready")
        op = _Operator(endpoint)
        start("emulator", [*blimp, "emulator", "--config", str(emu_cfg), "--clock",
                           "realtime" if realtime else "lockstep", "--link",
                           f"udpout:127.0.0.1:{udp}", "--vehicle-id", VEHICLE, "--zenoh-connect", endpoint,
                           "--zenoh-mode", "client", "--seed", "5", "--duration", str(sim_seconds + 600.0)], None)
        t_start_sim: float | None = None
        wall_armed = math.nan
        eta = ProgressLine(sim_seconds)  # its clock starts with the flight
        k = 0
        target_since = 0.0
        next_sample = time.monotonic()
        next_progress = next_sample + progress_period_s
        next_arm = 0.0
        while True:
            now = time.monotonic()
            if wall_limit_s is not None and now - t_wall0 > wall_limit_s:
                break
            for name, p in procs.items():
                if p.exited() and not (name == "emulator" and t_start_sim is not None
                                       and op.sim_s() - t_start_sim >= sim_seconds):
                    raise RuntimeError(f"{name} exited ({p.returncode}):\n{p.tail(2000)}")
            st, est = op.get(wire.SupervisorStatus), op.get(wire.StateEstimate)
            sim = op.sim_s()
            if st is not None and st.state != "armed" and now >= next_arm:
                next_arm = now + 1.0
                if st.lock_holder != OPERATOR:
                    op.command("take_lock")
                elif st.estimator_healthy and st.link_ok:
                    op.target(LOOP_NED_M[k])
                    op.command("disarm" if st.state == "failsafe" else "arm")
            if st is not None and st.state == "armed":
                if t_start_sim is None:
                    t_start_sim, target_since = sim, sim
                    wall_armed = now
                    eta.t0 = now
                    op.target(LOOP_NED_M[k])
                at = est is not None and math.dist(est.position_ned_m, LOOP_NED_M[k]) < 0.4
                if (at and sim - target_since > 10.0) or sim - target_since > TARGET_DWELL_SIM_S:
                    k = (k + 1) % len(LOOP_NED_M)
                    target_since = sim
                    op.target(LOOP_NED_M[k])
            if now >= next_sample:
                next_sample = now + 1.0
                samples.append({"wall_s": now - t_wall0, "sim_s": sim, "flying": t_start_sim is not None,
                                "rss_mb": {n: rss_mb(p.pid or 0) for n, p in procs.items()}})
            if progress is not None and now >= next_progress and samples:
                next_progress = now + progress_period_s
                flown = 0.0 if t_start_sim is None else sim - t_start_sim
                rss = sum(v for v in samples[-1]["rss_mb"].values() if math.isfinite(v))
                progress(f"soak: {flown:7.0f} / {sim_seconds:.0f} simulated s after {now - t_wall0:6.0f} wall s "
                         f"({flown / max(now - t_wall0, 1e-9):.2f}x real time), state "
                         f"{st.state if st is not None else '-'}, RSS total {rss:.0f} MB, {eta.timing(flown)}")
            if t_start_sim is not None and sim - t_start_sim >= sim_seconds:
                break
            time.sleep(0.02)
        shared = {n: shared_split_mb(p.pid or 0) for n, p in procs.items()}  # once, at the end of the flight
        t_end = time.monotonic()
        wall = t_end - t_wall0
        wall_flying = t_end - wall_armed
        sim_flown = 0.0 if t_start_sim is None else op.sim_s() - t_start_sim
    finally:
        if op is not None:
            op.close()
        codes = launcher.stop_all()  # emulator, gcs, bridge, recorder, router: the last started first
    assert op is not None
    # growth from the flight's samples after their first 10 %: before the first arming a process may still be
    # starting (a loaded machine once caught the emulator at 1.1 MB, just forked, inside the old first-10 % cut)
    flying = [s for s in samples if s["flying"]] or samples
    warm = flying[len(flying) // 10:]
    memory = {}
    for name in procs:
        sim_t = [s["sim_s"] for s in warm]
        wall_t = [s["wall_s"] for s in warm]
        rss = [s["rss_mb"][name] for s in warm]
        finite = [v for v in rss if math.isfinite(v)]
        memory[name] = {"rss_first_mb": finite[0] if finite else math.nan,
                        "rss_last_mb": finite[-1] if finite else math.nan,
                        "rss_max_mb": max(finite) if finite else math.nan,
                        "pss_last_mb": shared.get(name, {}).get("pss_mb", math.nan),
                        "anon_last_mb": shared.get(name, {}).get("anon_mb", math.nan),
                        "growth_mb_per_sim_h": slope_per_hour(sim_t, rss),
                        "growth_mb_per_wall_h": slope_per_hour(wall_t, rss)}
    lat = [v for _, v in op.latency_ms]
    solve = [v for _, v in op.solve_ms]
    lat_first, lat_last = first_last_median(lat)
    solve_first, solve_last = first_last_median(solve)
    stats_path = workdir / "gcs_stats.json"
    gcs_stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    return {
        "clock": "realtime" if realtime else "lockstep", "gcs_clock": gcs_clock, "repeatable": repeatable,
        "sim_seconds_requested": sim_seconds, "rate_hz": rate_hz, "sim_seconds_flown": sim_flown, "wall_s": wall,
        "speed_x_realtime": sim_flown / wall if wall > 0 else math.nan,
        "speed_flying_x_realtime": sim_flown / wall_flying if wall_flying > 0 else math.nan,
        "wall_flying_s": wall_flying,
        "samples": len(samples), "memory": memory,
        "command_latency_ms": {"n": len(lat), "first_10pct_median": lat_first, "last_10pct_median": lat_last,
                               "drift": lat_last - lat_first,
                               "p99": sorted(lat)[int(0.99 * (len(lat) - 1))] if lat else math.nan},
        "solve_time_ms": {"n": len(solve), "first_10pct_median": solve_first, "last_10pct_median": solve_last,
                          "drift": solve_last - solve_first},
        "gcs_step_time_ms": gcs_stats.get("step_time_ms"),
        "deadline_misses": op.deadline_misses, "late_ticks": gcs_stats.get("late_ticks"),
        "latency_over_period": sum(1 for v in lat if v > 1e3 / rate_hz),
        "exit_codes": codes,
        "rss_series": [{"sim_s": round(s["sim_s"], 2), **{k: round(v, 2) for k, v in s["rss_mb"].items()}}
                       for s in samples[:: max(1, len(samples) // 200)]],
    }


def format_report(r: dict[str, Any]) -> str:
    lines = [f"soak ({r.get('clock', 'lockstep')}, gcs clock {r.get('gcs_clock', 'sim')}"
             f"{', repeatable' if r.get('repeatable') else ''}, {r['rate_hz']:g} Hz): "
             f"{r['sim_seconds_flown']:.0f} simulated s "
             f"in {r['wall_s']:.0f} wall s "
             f"({r['speed_x_realtime']:.1f}x real time; {r['speed_flying_x_realtime']:.1f}x from the first arming, "
             f"start-up excluded), {r['samples']} RSS samples"]
    for name, m in r["memory"].items():
        lines.append(f"  {name:9s} RSS {m['rss_first_mb']:7.1f} -> {m['rss_last_mb']:7.1f} MB "
                     f"(max {m['rss_max_mb']:.1f}; at the end PSS {m.get('pss_last_mb', math.nan):6.1f}, "
                     f"own {m.get('anon_last_mb', math.nan):6.1f})"
                     f"  growth {m['growth_mb_per_sim_h']:+8.2f} MB/sim-h  {m['growth_mb_per_wall_h']:+8.2f} MB/wall-h")
    c, s = r["command_latency_ms"], r["solve_time_ms"]
    lines.append(f"  command latency (VICON frame -> force cmd, {c['n']} cmds): median first 10 % "
                 f"{c['first_10pct_median']:.2f} ms, last 10 % {c['last_10pct_median']:.2f} ms "
                 f"(drift {c['drift']:+.2f} ms), p99 {c['p99']:.2f} ms")
    lines.append(f"  controller solve time ({s['n']} ticks): median first 10 % {s['first_10pct_median']:.3f} ms, "
                 f"last 10 % {s['last_10pct_median']:.3f} ms (drift {s['drift']:+.3f} ms)")
    lines.append(f"  deadline misses (controller step > period) {r.get('deadline_misses')}, late ticks (the gcs "
                 f"behind its clock) {r.get('late_ticks')}, commands later than a period after their frame "
                 f"{r.get('latency_over_period')}")
    lines.append(f"  gcs step time: {json.dumps(r['gcs_step_time_ms'])}; exit codes {r['exit_codes']}")
    return "\n".join(lines)


def profile_report(profile_dir: Path, top: int = 12) -> str:
    """The functions with the most own time in each process's profile (``--profile DIR``)."""
    import io
    import pstats

    lines = []
    for path in sorted(profile_dir.glob("*.prof")):
        buf = io.StringIO()
        stats = pstats.Stats(str(path), stream=buf)
        lines.append(f"== {path.name}: {stats.total_tt:.1f} s in the main thread")  # type: ignore[attr-defined]
        stats.sort_stats("tottime").print_stats(top)
        text = buf.getvalue().splitlines()
        head = next((i for i, ln in enumerate(text) if "ncalls" in ln), len(text))
        lines += [ln for ln in text[head:] if ln.strip()][:top + 1]
    return "\n".join(lines)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> int:
    # SIGTERM unwinds like Ctrl-C, so run_soak's finally stops every process it started (a killed soak
    # left its router and bridge running)
    signal.signal(signal.SIGTERM, _interrupt)
    sim_s = float(args.sim_seconds) if getattr(args, "sim_seconds", None) else (120.0 if args.quick else 3600.0)
    with tempfile.TemporaryDirectory(prefix="blimp-soak-") as tmp:
        r = run_soak(sim_s, Path(tmp), wall_limit_s=getattr(args, "wall_limit_s", None),
                     progress=lambda line: print(line, file=sys.stderr, flush=True),  # noqa: T201
                     progress_period_s=min(60.0, max(5.0, sim_s / 12.0)), with_web=getattr(args, "web", False),
                     profile_dir=Path(args.profile) if getattr(args, "profile", None) else None,
                     rate_hz=getattr(args, "rate_hz", None) or 50.0, realtime=getattr(args, "realtime", False),
                     gcs_clock=getattr(args, "gcs_clock", None) or "sim",
                     repeatable=getattr(args, "repeatable", False))
    print(format_report(r))  # noqa: T201 - the benchmark's output
    if getattr(args, "profile", None):
        print(profile_report(Path(args.profile)))  # noqa: T201
    out = Path(args.out) if args.out else Path("out/bench_soak.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1))
    print(f"wrote {out}")  # noqa: T201
    bad = [n for n, c in r["exit_codes"].items() if c != 0]
    if bad:
        print(f"processes that did not stop cleanly: {bad}", file=sys.stderr)  # noqa: T201
    return 1 if bad or r["sim_seconds_flown"] <= 0 else 0
