"""Running a campaign's flights: a local process pool (default) or Ray; resumable; a crash retried once.

Every flight is one task (:func:`flight_task`: plan in, record out). Each finished flight's record is
appended to ``DIR/flights.jsonl`` at once, so an interrupted campaign resumes: on start the flights
already recorded there are skipped (their plans must equal the spec's, else the directory belongs to
another spec and is refused). A task whose worker died (``os._exit``, a signal, out of memory) or that
raised is flown once more; a second failure becomes an ``"error"`` record, not a missing flight. A
flight the station refuses to start (the controller, built on the flight's mismatched model, fails its
design review: ``gcs.runner``) is a ``"refused"`` record: a failure, flown once.

Local pool: :class:`LocalPool`, ``workers`` processes started by ``forkserver`` (cheap: the flight
code is preloaded; safe: nothing forks a process that runs Ray's threads), one task at a time per
worker, so a dead worker names the flight it was flying. Ray: ``ray.remote`` tasks (``max_retries=0``:
the retry is ours, the same for both engines), on a cluster at an address or a local one.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from studies.campaign.flight import CRASH_ENV, flight_figures, fly, write_mcap
from studies.campaign.missions import FlightPlan, all_plans
from studies.campaign.spec import CampaignSpec
from studies.harness import _clean
from studies.progress import ProgressLine

JSONL = "flights.jsonl"
LOGS = "logs"
Record = dict[str, Any]
TaskArgs = tuple[dict[str, Any], str, str]
"""(plan as a dict, logs folder, crash hook): what a worker needs for one flight."""


def flight_task(args: TaskArgs) -> Record:
    """Fly one plan (in a worker) and return its record; a failed flight leaves ``LOGS/<key>.mcap``."""
    plan_d, logs_dir, hook = args
    # the station's advisories and events are counted in the record; in a worker they are not for the terminal
    logging.getLogger("gcs").setLevel(logging.ERROR)
    if hook:
        os.environ[CRASH_ENV] = hook
    plan = FlightPlan.from_dict(plan_d)
    try:
        flown = fly(plan)
    except ValueError as exc:
        if "failed its design review" not in str(exc):
            raise
        # the station refuses to fly this controller on this (mismatched) model: a failed flight, not a crash
        return _record(plan, "refused", error=str(exc))
    figures = flight_figures(flown)
    log = None
    if not figures["success"]:
        path = Path(logs_dir) / f"{plan.key}.mcap"
        write_mcap(flown, path)
        log = f"{LOGS}/{path.name}"
    return _record(plan, "ok", figures=figures, log=log)


def _record(plan: FlightPlan, status: str, *, figures: dict[str, Any] | None = None, log: str | None = None,
            error: str | None = None, attempts: int = 1) -> Record:
    return {"key": plan.key, "controller": plan.controller, "index": plan.index, "status": status,
            "attempts": attempts, "success": bool(figures and figures["success"]),
            "wind_speed_m_s": plan.wind_speed_m_s, "wind_relative_deg": plan.wind_relative_deg,
            "figures": figures, "log": log, "error": error, "plan": plan.to_dict()}


WALL_CLOCK_FIGURES = ("wall_s", "solve_time_p99_ms", "deadline_misses")
"""Figures measured on the machine's clock, not flown: the flight's wall time, and the solver's own timing of its
steps (OSQP's ``solve_time``: the MPC's p99 and its steps longer than the control period)."""


def comparable(record: Record) -> Record:
    """A record as JSON would give it back (NaN: None), without what may differ between two flights of the same
    plan (attempts, :data:`WALL_CLOCK_FIGURES`)."""
    out = {k: v for k, v in record.items() if k != "attempts"}
    if out.get("figures"):
        out["figures"] = {k: v for k, v in out["figures"].items() if k not in WALL_CLOCK_FIGURES}
    result: Record = json.loads(json.dumps(_clean(out)))
    return result


# ----------------------------------------------------------------------------------------------
# the local pool


@dataclass
class _Worker:
    process: Any
    conn: Connection
    task: int | None = None


def _worker_main(conn: Connection) -> None:
    """A pool worker: (task id, args) in, (task id, "ok"|"raised", record or traceback) out, until None."""
    while True:
        item = conn.recv()
        if item is None:
            return
        tid, args = item
        try:
            conn.send((tid, "ok", flight_task(args)))
        except Exception:
            conn.send((tid, "raised", traceback.format_exc(limit=8)))


Outcome = tuple[int, str, Any]
"""(task id, "ok" | "raised" | "died", record | traceback | exit text)."""


class LocalPool:
    """``workers`` processes flying one task each at a time (see the module docstring)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.ctx = mp.get_context("forkserver")
        self.ctx.set_forkserver_preload(["studies.campaign.engine"])
        self.workers = [self._start() for _ in range(workers)]

    def _start(self) -> _Worker:
        ours, theirs = self.ctx.Pipe()
        p = self.ctx.Process(target=_worker_main, args=(theirs,), daemon=True)
        p.start()
        theirs.close()
        return _Worker(p, ours)

    def run(self, tasks: Iterable[tuple[int, TaskArgs]]) -> Iterator[Outcome]:
        """Fly ``tasks``; yields each outcome as it comes (a died worker is replaced)."""
        queue = list(tasks)
        queue.reverse()
        busy = 0
        while queue or busy:
            for w in self.workers:
                if w.task is None and queue:
                    w.task, args = queue.pop()
                    w.conn.send((w.task, args))
                    busy += 1
            ready = wait([w.conn for w in self.workers if w.task is not None]
                         + [w.process.sentinel for w in self.workers if w.task is not None])
            for i, w in enumerate(self.workers):
                if w.task is None or (w.conn not in ready and w.process.sentinel not in ready):
                    continue
                tid = w.task
                outcome: Outcome | None = None
                if w.conn.poll():
                    try:
                        outcome = w.conn.recv()
                    except (EOFError, OSError):  # it died while (or instead of) answering
                        outcome = None
                if outcome is None and w.process.is_alive() and w.conn not in ready:
                    continue  # the sentinel fired spuriously: still flying
                busy -= 1
                if outcome is not None:
                    w.task = None
                    yield outcome
                    continue
                w.process.join(timeout=5)
                code = w.process.exitcode
                w.conn.close()
                self.workers[i] = self._start()
                yield tid, "died", f"worker process died (exit code {code})"

    def close(self) -> None:
        """Stop every worker (they are ours: asked first, then terminated)."""
        for w in self.workers:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        for w in self.workers:
            w.process.join(timeout=5)
            if w.process.is_alive():
                w.process.terminate()
                w.process.join(timeout=5)
            w.conn.close()


# ----------------------------------------------------------------------------------------------
# Ray


def import_ray() -> Any:
    """``ray``, or a clear error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("the Ray engine needs ray: pip install 'blimp-gcs[campaign]' (ray>=2.9)") from None
    return ray


def ray_connect(address: str | None) -> Any:
    """Connect to Ray: an initialised session as is; "local": a local cluster of os.cpu_count() CPUs;
    "auto" or "HOST:PORT" / "ray://...": that cluster."""
    ray = import_ray()
    if not ray.is_initialized():
        if address in (None, "", "local"):
            ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    return ray


def ray_run(ray: Any, tasks: Iterable[tuple[int, TaskArgs]]) -> Iterator[Outcome]:
    """Fly ``tasks`` as Ray tasks; yields each outcome as it comes."""
    remote = ray.remote(max_retries=0, num_cpus=1)(flight_task)
    pending = {remote.remote(args): tid for tid, args in tasks}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            tid = pending.pop(ref)
            try:
                yield tid, "ok", ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                yield tid, "raised", str(exc)[-2000:]
            except ray.exceptions.RayError as exc:  # the worker died (WorkerCrashedError, ...)
                yield tid, "died", f"{type(exc).__name__}: {str(exc)[:500]}"


# ----------------------------------------------------------------------------------------------
# progress


@dataclass
class Progress(ProgressLine):
    """The campaign's progress line on stderr (:class:`studies.progress.ProgressLine`): done/total flights,
    running success rate, errors, elapsed, ETA."""

    label: str = "campaign"
    unit: str = "flights"
    successes: int = 0
    errors: int = 0

    def update(self, record: Record) -> None:
        self.successes += bool(record.get("success"))
        self.errors += record.get("status") == "error"
        done = int(self.done) + 1
        rate = f"{100.0 * self.successes / done:.0f}%"
        err = f", {self.errors} error(s)" if self.errors else ""
        self.set(done, f"success {self.successes}/{done} ({rate}){err}")


# ----------------------------------------------------------------------------------------------
# the campaign


def read_jsonl(path: Path) -> dict[str, Record]:
    """The records already in ``flights.jsonl`` by key (a torn last line, from a kill, is ignored)."""
    out: dict[str, Record] = {}
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        out[rec["key"]] = rec
    return out


def _append(path: Path, record: Record) -> None:
    with path.open("a") as f:
        f.write(json.dumps(record, allow_nan=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


@dataclass
class CampaignRun:
    """What :func:`run_campaign` did."""

    records: list[Record]
    """Every flight's record (old and new), in the campaign's order."""
    flown: int
    """Flights flown in this run (not resumed)."""
    complete: bool
    wall_s: float
    engine: str


def _check_resumed(plans: dict[str, FlightPlan], old: dict[str, Record], where: Path) -> None:
    for key, rec in old.items():
        if key in plans and rec["plan"] != json.loads(json.dumps(plans[key].to_dict())):
            raise ValueError(f"{where}: flight {key} was recorded from another spec (its plan differs); "
                             "use another --out or delete the directory")


def run_campaign(spec: CampaignSpec, out_dir: str | Path, *, workers: int | None = None, ray_address: str | None = None,
                 use_ray: bool = False, max_flights: int | None = None, plans: list[FlightPlan] | None = None,
                 progress: Progress | None = None, on_record: Callable[[Record], None] | None = None) -> CampaignRun:
    """Fly every flight of ``spec`` not yet in ``out_dir/flights.jsonl`` (at most ``max_flights`` new ones).

    ``use_ray``: Ray (``ray_address``: see :func:`ray_connect`), else the local pool of ``workers``
    processes (default ``os.cpu_count()``). ``plans``: fly these instead of the spec's (PSO, ``--flight``).
    """
    out = Path(out_dir)
    (out / LOGS).mkdir(parents=True, exist_ok=True)
    jsonl = out / JSONL
    plans = plans if plans is not None else all_plans(spec)
    by_key = {p.key: p for p in plans}
    old = read_jsonl(jsonl)
    _check_resumed(by_key, old, jsonl)
    todo = [p for p in plans if p.key not in old]
    if max_flights is not None:
        todo = todo[:max_flights]
    hook = os.environ.get(CRASH_ENV, "")
    args = {i: (p.to_dict(), str(out / LOGS), hook) for i, p in enumerate(todo)}
    attempts = dict.fromkeys(args, 0)
    new: dict[str, Record] = {}
    prog = progress if progress is not None else Progress(len(todo))
    t0 = time.perf_counter()
    engine = "ray" if use_ray else "local"
    pool = None if use_ray else LocalPool(min(workers or os.cpu_count() or 1, max(1, len(todo))))
    ray = ray_connect(ray_address) if use_ray else None
    try:
        batch: list[int] = list(args)
        while batch:
            retry: list[int] = []
            stream = ray_run(ray, [(i, args[i]) for i in batch]) if ray is not None else \
                pool.run([(i, args[i]) for i in batch])  # type: ignore[union-attr]
            for tid, status, payload in stream:
                attempts[tid] += 1
                if status != "ok" and attempts[tid] < 2:
                    retry.append(tid)
                    continue
                plan = todo[tid]
                rec = payload if status == "ok" else _record(plan, "error", error=f"{status}: {payload}")
                rec["attempts"] = attempts[tid]
                new[plan.key] = rec
                _append(jsonl, rec)
                prog.update(rec)
                if on_record is not None:
                    on_record(rec)
            batch = retry
    finally:
        if pool is not None:
            pool.close()
    records = [new.get(p.key) or old[p.key] for p in plans if p.key in new or p.key in old]
    return CampaignRun(records, len(new), len(records) == len(plans), time.perf_counter() - t0, engine)
