"""``blimp bench startup``: from the launch of ``blimp demo`` to a served page and an armed hover, cold and warm.

Each run starts ``blimp demo`` (interactive, the hover mission, ``--controller`` as given, the web UI on a free
port) as a subprocess through :mod:`stack.launcher` and watches it from outside:

* **process ready**: the demo's ``NAME pid PID log PATH`` line of each process (router, recorder, emulator,
  bridge, gcs, web: the demo starts each once the previous one is ready);
* **page served**: the first ``GET /`` of the web UI answered 200 with an HTML page (polled from the web
  process's ready line on);
* **armed**: the mission's step after "wait for supervisor state armed" begins (the supervisor said armed);
* **hover**: the step after "arrive within 0.3 m of (0, 0, alt 2)" begins (the vehicle is there, armed).

Times are wall seconds from just before the demo's process is created, at the 0.05 s resolution of the watch.
Then the demo is stopped (SIGTERM: it stops its processes, the last started first) and its exit code kept.

**Cold** is the first run after an install: ``NUMBA_CACHE_DIR`` (and with it the figure cache,
:mod:`blimp.figure_cache`) an empty directory, so every numba kernel compiles and every trim is solved.
**Warm** is the next run on the same directory (two of them). The directory is temporary unless
``--cache-dir`` names one (then "cold" only if it is empty). ``--quick``: one run on this environment's own
caches (numba's beside the modules, the figures in ``~/.cache/blimp``), whatever state they are in.
Also recorded: the RSS of each process at hover (``/proc/PID/status`` VmRSS) and the load average before
and after. Target (issue 15): warm ≤ 5 s to the page.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import signal
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from stack.launcher import Child, Launcher, blimp_argv, free_port

TARGET_WARM_PAGE_S = 5.0
"""Issue 15: a warm start serves the operator's page within this, s."""

_READY = re.compile(r"^(\w+)\s+pid\s+(\d+)\s+log\s")
_STEP = re.compile(r"^mission: step (\d+)/(\d+): (.*)$")


def rss_mb(pid: int) -> float:
    """VmRSS of ``pid``, MB; NaN if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return math.nan


def page_served(port: int, timeout_s: float = 1.0) -> bool:
    """The web UI's ``/`` answers 200 with an HTML page."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=timeout_s) as resp:
            return bool(resp.status == 200 and b"<html" in resp.read(65536).lower())
    except (OSError, urllib.error.URLError, ValueError):
        return False


class DemoWatch:
    """What the demo's output says so far, with the wall time each line was first seen."""

    def __init__(self) -> None:
        self.ready_s: dict[str, float] = {}
        self.pids: dict[str, int] = {}
        self.steps: dict[int, tuple[str, float]] = {}
        self.seen = 0
        self.compile_notice = False

    def feed(self, text: str, t_s: float) -> None:
        """Parse the lines of ``text`` (the whole output so far) not parsed before."""
        lines = text.splitlines()
        complete = lines if text.endswith("\n") else lines[:-1]
        for line in complete[self.seen:]:
            if m := _READY.match(line):
                self.ready_s.setdefault(m.group(1), t_s)
                self.pids.setdefault(m.group(1), int(m.group(2)))
            elif m := _STEP.match(line.strip()):
                self.steps.setdefault(int(m.group(1)), (m.group(3), t_s))
            elif "compiling the numba kernels" in line:
                self.compile_notice = True
        self.seen = len(complete)

    def after(self, prefix: str) -> float:
        """When the mission's step after the first one described as ``prefix...`` began (NaN: not yet)."""
        for k, (what, _) in sorted(self.steps.items()):
            if what.startswith(prefix):
                nxt = self.steps.get(k + 1)
                return nxt[1] if nxt is not None else math.nan
        return math.nan


def run_once(cache_dir: Path | None, workdir: Path, controller: str, timeout_s: float) -> dict[str, Any]:
    """One ``blimp demo`` from launch to hover on ``cache_dir`` (None: this environment's own caches, cold or
    warm as they are: ``"cold": null``); its figures (see the module docstring)."""
    cold: bool | None = None
    env: dict[str, str] = {}
    if cache_dir is not None:
        cache_dir.mkdir(parents=True, exist_ok=True)
        cold = not any(cache_dir.iterdir())
        env = {"NUMBA_CACHE_DIR": str(cache_dir), "BLIMP_CACHE_DIR": str(cache_dir / "blimp-figures")}
    port = free_port("tcp")
    log_dir = workdir / "demo"
    launcher = Launcher(workdir, env=env, stop_grace_s=60.0)  # the demo stops six processes in turn
    watch = DemoWatch()
    page_s = armed_s = hover_s = math.nan
    rss: dict[str, float] = {}
    failure = ""
    load_before = os.getloadavg()
    t0 = time.monotonic()
    demo: Child = launcher.start("demo", [*blimp_argv(), "demo", "--controller", controller, "--web-port", str(port),
                                          "--log-dir", str(log_dir), "--scenario", "hover"], wait=False)
    try:
        while True:
            now = time.monotonic() - t0
            watch.feed(demo.text(), now)
            if math.isnan(page_s) and "web" in watch.ready_s and page_served(port):
                page_s = time.monotonic() - t0
            armed_s = watch.after("wait for supervisor state armed")
            hover_s = watch.after("arrive within")
            if math.isfinite(hover_s) and math.isfinite(page_s):
                rss = {name: rss_mb(pid) for name, pid in watch.pids.items()}
                break
            if demo.exited():
                failure = f"the demo exited ({demo.returncode}) before the hover:\n{demo.tail(2000)}"
                break
            if now > timeout_s:
                failure = f"no hover and page within {timeout_s:g} s:\n{demo.tail(2000)}"
                break
            time.sleep(0.05)
    finally:
        t_stop = time.monotonic()
        codes = launcher.stop_all()
        stop_s = time.monotonic() - t_stop
    if codes.get("demo") != 0 and not failure:  # a demo killed at the end of its grace: say what it was doing
        failure = (f"the demo did not exit cleanly ({codes.get('demo')}) {stop_s:.1f} s after SIGTERM:\n"
                   f"{demo.tail(3000)}")
    return {"cold": cold, "controller": controller, "compile_notice": watch.compile_notice,
            "process_ready_s": watch.ready_s, "page_served_s": page_s, "armed_s": armed_s, "hover_s": hover_s,
            "rss_at_hover_mb": rss, "demo_exit_code": codes.get("demo"), "demo_stop_s": stop_s, "failure": failure,
            "load_average_before": list(load_before), "load_average_after": list(os.getloadavg())}


def run_startup(controller: str = "mpc", warm_runs: int = 2, cache_dir: Path | None = None,
                timeout_s: float = 600.0, own_caches: bool = False) -> dict[str, Any]:
    """A cold run on an empty cache directory (``cache_dir``, default a temporary one; not cold if it is not
    empty) and ``warm_runs`` warm ones after it; ``own_caches``: ``warm_runs`` runs on this environment's
    caches instead (``--quick``: what a user who ran the stack before sees)."""
    with tempfile.TemporaryDirectory(prefix="blimp-startup-") as tmp:
        cache = None if own_caches else (cache_dir if cache_dir is not None else Path(tmp) / "cache")
        runs = []
        for k in range(warm_runs + (0 if own_caches else 1)):
            work = Path(tmp) / f"run{k}"
            runs.append(run_once(cache, work, controller, timeout_s))
            if runs[-1]["failure"]:
                break
    warm = [r for r in runs if r["cold"] is not True]
    best = min((r["page_served_s"] for r in warm if math.isfinite(r["page_served_s"])), default=math.nan)
    return {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                        "platform": platform.platform()},
            "target_warm_page_s": TARGET_WARM_PAGE_S, "runs": runs,
            "warm_page_served_s_best": best,
            "target_met": bool(math.isfinite(best) and best <= TARGET_WARM_PAGE_S)}


def format_report(r: dict[str, Any]) -> str:
    lines = []
    for run in r["runs"]:
        kind = {True: "cold", False: "warm", None: "this environment's caches"}[run["cold"]]
        ready = ", ".join(f"{n} {t:.1f}" for n, t in run["process_ready_s"].items())
        lines.append(f"startup {kind} (blimp demo --controller {run['controller']}): page served "
                     f"{run['page_served_s']:.1f} s, armed {run['armed_s']:.1f} s, hover {run['hover_s']:.1f} s "
                     f"after launch; load {run['load_average_before'][0]:.2f} -> {run['load_average_after'][0]:.2f}")
        lines.append(f"  ready (s): {ready}")
        if run["rss_at_hover_mb"]:
            lines.append("  RSS at hover (MB): " + ", ".join(f"{n} {v:.0f}" for n, v in run["rss_at_hover_mb"].items()))
        if run["failure"]:
            lines.append(f"  FAILED: {run['failure']}")
    verdict = "PASS" if r["target_met"] else "MISS"
    lines.append(f"target: warm page served <= {r['target_warm_page_s']:g} s: {verdict} "
                 f"(best warm {r['warm_page_served_s_best']:.1f} s)")
    return "\n".join(lines)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGTERM, _interrupt)  # unwinds through run_once's finally: the demo is stopped
    r = run_startup(controller=getattr(args, "controller", None) or "mpc", warm_runs=1 if args.quick else 2,
                    cache_dir=Path(args.cache_dir) if getattr(args, "cache_dir", None) else None,
                    own_caches=bool(args.quick))
    print(format_report(r))  # noqa: T201 - the benchmark's output
    out = Path(args.out) if args.out else Path("out/bench_startup.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1))
    print(f"wrote {out}")  # noqa: T201
    failed = [run["failure"] for run in r["runs"] if run["failure"]]
    if failed:
        print("a run did not reach the page and the hover", file=sys.stderr)  # noqa: T201
    return 1 if failed else 0
