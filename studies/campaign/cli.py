"""``blimp campaign SPEC.toml --out DIR``: fly a campaign, write its report; ``--flight KEY`` re-flies one flight.

Output in DIR: ``flights.jsonl`` (one record per finished flight, appended as it finishes: the resume
point), ``results.json`` (the spec, the summary, every record with its plan), ``report.md``, the PNGs,
and ``logs/KEY.mcap`` for every failed flight (``blimp log info``, ``blimp web --replay``, Foxglove).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``campaign`` with ``blimp``'s subparsers."""
    p = subparsers.add_parser(
        "campaign", help="fly a campaign: many station-flown flights drawn from a spec, with a report",
        description="Fly every flight of a campaign spec (docs/campaigns.md) with the real ground station in "
        "lockstep with the emulated blimp, on a local process pool or Ray; resumes from DIR/flights.jsonl.")
    p.add_argument("spec", type=Path, help="campaign spec (TOML), e.g. config/campaigns/indoor.toml")
    p.add_argument("--out", type=Path, required=True, help="output directory (resumed if it holds flights)")
    p.add_argument("--workers", type=int, default=None, help="local pool size (default os.cpu_count())")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run on Ray: 'auto' (the cluster of 'ray start'), HOST:PORT, or no value: a local Ray")
    p.add_argument("--flights", type=int, default=None, help="override flights_per_controller")
    p.add_argument("--controllers", default=None, help="override the spec's controllers (comma-separated)")
    p.add_argument("--max-flights", type=int, default=None,
                   help="fly at most this many new flights, then stop (resume later)")
    p.add_argument("--flight", default=None, metavar="KEY",
                   help="re-fly one flight of DIR/results.json (KEY such as pid-0003, or its position) and compare")
    return p


def _spec(args: argparse.Namespace) -> Any:
    from studies.campaign.spec import load_spec

    spec = load_spec(args.spec)
    if args.flights is not None:
        if args.flights < 1:
            raise ValueError(f"--flights must be >= 1, got {args.flights}")
        spec = replace(spec, flights_per_controller=args.flights)
    if args.controllers:
        from studies.campaign.spec import spec_from_mapping

        names = [c.strip() for c in args.controllers.split(",") if c.strip()]
        spec_from_mapping({"campaign": {"controllers": names}})  # validates the names, naming the field
        spec = replace(spec, controllers=tuple(names))
    return spec


def run(args: argparse.Namespace) -> int:
    from studies.campaign.spec import SpecError

    try:
        spec = _spec(args)
        if args.flight is not None:
            return refly(args.out, args.flight)
        return run_and_report(spec, args.out, workers=args.workers, ray=args.ray, max_flights=args.max_flights)
    except (SpecError, ValueError, RuntimeError, FileNotFoundError) as exc:
        print(f"blimp campaign: {exc}", file=sys.stderr)  # noqa: T201
        return 2


def run_and_report(spec: Any, out: Path, *, workers: int | None = None, ray: str | None = None,
                   max_flights: int | None = None) -> int:
    """Fly the campaign (resuming), then write results.json, report.md and the PNGs; prints the summary."""
    from studies.campaign.engine import run_campaign
    from studies.campaign.report import plot_all, summarize, write_report, write_results

    res = run_campaign(spec, out, workers=workers, use_ray=ray is not None, ray_address=ray,
                       max_flights=max_flights)
    if not res.complete:
        print(f"{len(res.records)} flights recorded in {out}/flights.jsonl; run again to fly the rest")  # noqa: T201
        return 0
    summary = summarize(spec, res.records)
    info = {"engine": res.engine, "flown": res.flown, "wall_s": res.wall_s, "workers": workers or os.cpu_count()}
    write_results(out / "results.json", spec, res.records, summary, info)  # first: a figure that fails loses nothing
    figures = plot_all(out, spec, summary, res.records)
    write_report(out / "report.md", spec, summary, res.records, figures, info)
    for c, s in summary.items():
        lo, hi = s["wilson95"]
        print(f"{c}: success {s['successes']}/{s['n']} = {100 * (s['rate'] or 0):.0f} % "  # noqa: T201
              f"(95 % Wilson {100 * lo:.1f}–{100 * hi:.1f} %), errors {len(s['errors'])}")
    print(f"wrote {out}/results.json, {out}/report.md, {len(figures)} figures")  # noqa: T201
    return 0


def refly(out: Path, which: str) -> int:
    """Re-fly one recorded flight from its stored plan; prints whether its figures are identical."""
    from studies.campaign.engine import JSONL, comparable, flight_task, read_jsonl

    path = out / "results.json"
    records = json.loads(path.read_text())["flights"] if path.exists() else list(read_jsonl(out / JSONL).values())
    if not records:
        raise FileNotFoundError(f"no flights recorded in {out} (results.json / {JSONL})")
    by_key = {r["key"]: r for r in records}
    rec = by_key.get(which) or (records[int(which)] if which.isdigit() and int(which) < len(records) else None)
    if rec is None:
        raise ValueError(f"--flight {which}: not in {out}; keys look like {records[0]['key']}")
    logging.getLogger("gcs").setLevel(logging.WARNING)  # the station's per-event lines: not for a re-fly
    again = flight_task((rec["plan"], str(out / "refly"), ""))
    same = comparable(again) == comparable(json.loads(json.dumps(rec)))
    f = again["figures"]
    print(f"{rec['key']}: success {f['success']}, {f['targets_reached']}/{f['targets']} targets, "  # noqa: T201
          f"excursion {f['max_excursion_m']:.3f} m, energy {f['energy_n_s']:.1f} N s, wall {f['wall_s']:.1f} s; "
          f"{'identical to the recorded flight' if same else 'DIFFERS from the recorded flight'}")
    if again.get("log"):
        print(f"log: {out}/refly/{Path(again['log']).name}")  # noqa: T201
    return 0 if same else 1
