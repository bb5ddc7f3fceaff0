"""``blimp log``: record a vehicle's key space to MCAP, summarise a log, salvage a truncated one.

* ``blimp log record [--vehicle-id ID] --out FILE [--connect ENDPOINT] [--duration S]``: the recorder
  process (``gcs.recorder.run_recorder``); Foxglove's channels beside the wire channels unless
  ``--no-foxglove`` (``--vehicle``, ``--gcs-config``: what its scene draws).
* ``blimp log info FILE``: duration, start/end, per-topic message count and rate, schema name and
  encoding (:func:`blimp.flightlog.read_info`: a complete file is summarised from its summary section
  without reading the data; a truncated one is read as a stream up to its last complete record).
* ``blimp log salvage IN OUT``: every complete record of IN into a new, chunked, indexed MCAP file OUT
  (:func:`blimp.flightlog.salvage_file`).
* ``blimp log foxglove IN OUT``: IN copied with Foxglove's channels derived from its wire channels, stamped
  with their log times (:func:`blimp.flightlog.add_views_file`, ``gcs.foxglove_view``): for logs recorded
  before the recorder wrote them, or with ``--no-foxglove``.

This module only presents: the reading and salvage are :mod:`blimp.flightlog`'s.

Exit codes: 0 success (``info``: the file is complete); 1 ``info`` on a truncated file (its readable
part summarised); 2 the input is missing, empty, not a regular file or not MCAP, or OUT exists.
Nothing here waits on input: a file is read to its end or to its first broken record.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

from blimp.cli_grammar import add_duration_argument
from blimp.flightlog import FlightLogError, LogInfo, SalvageResult, read_info, salvage_file
from blimp.zenoh_session import add_zenoh_arguments
from gcs.foxglove_cli import add_view_arguments

log = logging.getLogger(__name__)

EXIT_OK, EXIT_TRUNCATED, EXIT_BAD_INPUT = 0, 1, 2

__all__ = ["EXIT_BAD_INPUT", "EXIT_OK", "EXIT_TRUNCATED", "LogFileError", "LogInfo", "SalvageResult", "add_parser",
           "format_info", "read_info", "run", "salvage"]

LogFileError = FlightLogError
"""The file cannot be read as MCAP at all; the text says why (missing, empty, foreign...)."""


def salvage(in_path: str | Path, out_path: str | Path, overwrite: bool = False) -> SalvageResult:
    """``blimp log salvage IN OUT``: :func:`blimp.flightlog.salvage_file`."""
    return salvage_file(in_path, out_path, overwrite)


# ----------------------------------------------------------------------------------------------
# presentation


def _when(ns: int | None) -> str:
    if ns is None:
        return "-"
    if ns >= 946_684_800 * 10**9:  # after 2000-01-01: a UNIX time
        return dt.datetime.fromtimestamp(ns * 1e-9, dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return f"{ns * 1e-9:.3f} s"


def format_info(info: LogInfo) -> str:
    lines = [f"{info.path}: MCAP, {info.size_bytes} bytes, "
             + ("complete" if info.complete else "TRUNCATED")
             + f" ({'summary section' if info.source == 'summary' else 'read as a stream'})"]
    if not info.complete:
        lines.append(f"  truncated: {info.stopped_because or 'no footer'}; a streaming read recovers "
                     f"{info.messages} messages over {info.duration_s:.3f} s from the first {info.readable_bytes} "
                     f"bytes. Run 'blimp log salvage {info.path} OUT.mcap' to write an indexed copy.")
    if info.library:
        lines.append(f"  library: {info.library}" + (f", profile {info.profile}" if info.profile else ""))
    lines.append(f"  start: {_when(info.start_ns)}  end: {_when(info.end_ns)}  duration: {info.duration_s:.3f} s")
    damaged = f" ({info.damaged_chunks} damaged, skipped)" if info.damaged_chunks else ""
    lines.append(f"  messages: {info.messages} on {len(info.channels)} channels, {info.schemas} schemas, "
                 f"{info.chunks} chunks{damaged}")
    if info.channels:
        width = max(len(c.topic) for c in info.channels)
        lines.append(f"  {'topic':<{width}}  {'messages':>9}  {'rate Hz':>9}  schema (encoding) / message encoding")
        d = info.duration_s
        for c in info.channels:
            rate = f"{c.messages / d:9.1f}" if d > 0 else f"{'-':>9}"
            extra = "".join(f"  [{k}={v}]" for k, v in sorted(c.metadata.items()))
            schema = f"{c.schema_name} ({c.schema_encoding})" if c.schema_name else "(no schema)"
            lines.append(f"  {c.topic:<{width}}  {c.messages:>9}  {rate}  {schema} / {c.message_encoding}{extra}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# command line


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "log", help="record a vehicle's topics to MCAP, summarise or salvage a log",
        description="Flight logs: every topic of blimp/<vehicle-id>/** in one chunked, indexed MCAP file "
        "(JSON payloads exactly as on the wire, a JSON schema per type), flushed every second so a crash "
        "loses at most about one second.", formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit codes: 0 ok; 1 'info' on a truncated file; 2 missing, empty or non-MCAP input")
    actions = p.add_subparsers(dest="log_action", metavar="ACTION", required=True)
    r = actions.add_parser("record", help="record blimp/<vehicle-id>/** until Ctrl-C, SIGTERM or --duration")
    add_zenoh_arguments(r, vehicle_id_help="key space blimp/ID/** to record (default blimp1)")
    r.add_argument("--out", required=True, metavar="FILE", help="MCAP file to write (must not exist unless --force)")
    add_duration_argument(r)
    r.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="close the chunk and flush (fsync) the file every S seconds (default 1)")
    r.add_argument("--replayed", choices=("mark", "skip"), default="mark",
                   help="samples marked as replay: record them on replay=1 channels (mark) or drop them")
    r.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    r.add_argument("--no-foxglove", dest="foxglove", action="store_false",
                   help="do not write Foxglove's channels beside the wire channels (docs/foxglove.md)")
    add_view_arguments(r)
    i = actions.add_parser("info", help="summarise an MCAP log (also a truncated one)")
    i.add_argument("file", metavar="FILE")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    s = actions.add_parser("salvage", help="recover every complete record of a truncated log into a valid MCAP")
    s.add_argument("input", metavar="IN")
    s.add_argument("output", metavar="OUT")
    s.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    fx = actions.add_parser("foxglove", help="copy a log with Foxglove's channels added (a log recorded without them)")
    fx.add_argument("input", metavar="IN")
    fx.add_argument("output", metavar="OUT")
    fx.add_argument("--vehicle-id", default=None, metavar="ID", help="only this vehicle's topics (default: every one)")
    add_view_arguments(fx)
    fx.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    return p


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    out = out or sys.stdout
    try:
        if args.log_action == "info":
            info = read_info(args.file)
            if args.json:
                body = {**asdict(info), "duration_s": info.duration_s}
                out.write(json.dumps(body, indent=2) + "\n")
            else:
                out.write(format_info(info) + "\n")
            return EXIT_OK if info.complete else EXIT_TRUNCATED
        if args.log_action == "salvage":
            res = salvage(args.input, args.output, overwrite=args.force)
            if args.json:
                out.write(json.dumps({**asdict(res), "span_s": res.span_s}, indent=2) + "\n")
            else:
                state = ("was complete" if res.input_complete
                         else f"was truncated ({res.stopped_because}); {res.input_bytes - res.readable_bytes} "
                              f"bytes could not be read")
                out.write(f"{args.input} {state}.\nrecovered {res.messages} messages on {res.channels} channels "
                          f"({res.schemas} schemas) spanning {res.span_s:.3f} s ({_when(res.start_ns)} to "
                          f"{_when(res.end_ns)}) into {args.output} (indexed)\n")
                if res.damaged_chunks:
                    out.write(f"skipped {res.damaged_chunks} damaged chunks (CRC or decompression failed)\n")
                if res.skipped_messages:
                    out.write(f"skipped {res.skipped_messages} messages of channels never defined\n")
                if res.messages == 0:
                    out.write("warning: no message could be recovered\n")
            return EXIT_OK
        if args.log_action == "foxglove":
            return _add_foxglove(args, out)
        if args.log_action == "record":
            from blimp.config import ConfigError
            from gcs.recorder import run_recorder

            try:
                view = None
                if args.foxglove:
                    from gcs.foxglove_live import make_view

                    view = make_view(args.vehicle_id, args.vehicle, args.gcs_config)
            except ConfigError as exc:
                sys.stderr.write(f"blimp log record: {exc}\n")
                return EXIT_BAD_INPUT
            result = run_recorder(args.vehicle_id, args.out, mode=args.mode, connect=args.connect, listen=args.listen,
                                  duration_s=args.duration, flush_interval_s=args.flush_interval,
                                  replayed=args.replayed, overwrite=args.force,
                                  zenoh_config=args.zenoh_config, view=view)
            out.write(f"recorded {result.stats.messages} messages on {result.stats.channels} channels to "
                      f"{result.path} in {result.duration_s:.1f} s\n")
            return EXIT_OK
    except (LogFileError, FileExistsError) as exc:
        sys.stderr.write(f"blimp log {args.log_action}: {exc}\n")
        return EXIT_BAD_INPUT
    raise AssertionError(args.log_action)


def _add_foxglove(args: argparse.Namespace, out: IO[str]) -> int:
    """``blimp log foxglove IN OUT``: one view per vehicle found in the keys (or only ``--vehicle-id``)."""
    from blimp.config import ConfigError
    from blimp.flightlog import add_views_file
    from blimp.vehicle import load_vehicle
    from gcs.foxglove_live import gcs_geofence
    from gcs.foxglove_view import FoxgloveView

    try:
        vehicle, fence = load_vehicle(args.vehicle), gcs_geofence(args.gcs_config)
    except ConfigError as exc:
        sys.stderr.write(f"blimp log foxglove: {exc}\n")
        return EXIT_BAD_INPUT
    views: dict[str, FoxgloveView] = {}

    def derive(key: str, payload: bytes, log_time_ns: int) -> list[Any]:
        parts = key.split("/", 2)
        if len(parts) < 3 or parts[0] != "blimp" or (args.vehicle_id and parts[1] != args.vehicle_id):
            return []
        view = views.get(parts[1])
        if view is None:
            view = views[parts[1]] = FoxgloveView(parts[1], vehicle, geofence=fence)
        return [(c.topic, (c.schema_name, c.schema_encoding, c.schema_data), c.message_encoding, m.data, m.log_time_ns)
                for m in view.feed_payload(key, payload, log_time_ns) for c in (m.channel,)]

    res = add_views_file(args.input, args.output, derive, overwrite=args.force)
    out.write(f"{args.output}: {res.messages} messages copied, {res.view_messages} Foxglove messages added for "
              f"{', '.join(sorted(views)) or 'no vehicle'}"
              + (f" ({res.replaced_view_messages} of the input's own view channels replaced)"
                 if res.replaced_view_messages else "") + "\n")
    return EXIT_OK
