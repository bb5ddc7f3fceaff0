"""``blimp health``: is a deployed process able to do its job? One line per check, exit 0 only if all pass.

What each check shows (a container's healthcheck picks the ones that fit its service, docker-compose.yml):

* ``--connect ENDPOINT`` (with ``--zenoh-config FILE``: the service's own TLS and credentials): a zenoh
  client session opens and the router is among its peers, so the router answers, TLS verifies and the
  router accepts these credentials.
* ``--expect TOPIC`` (repeatable, needs ``--connect``): a sample of ``blimp/<vehicle-id>/TOPIC`` arrives
  within ``--timeout``, so the service's inputs flow (e.g. the gcs's ``vehicle/status`` from the bridge).
  The router's access control applies: expect only what these credentials may read.
* ``--http URL``: the URL answers with a 2xx status (the web dashboard).
* ``--fresh-log DIR``: the newest ``*.mcap`` in DIR was written within ``--max-age`` seconds (the
  recorder flushes every second while samples arrive).

Exit codes: 0 every check passed; 1 a check failed (its line says which and why); 2 no check given.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import IO, Any

from blimp.zenoh_session import add_zenoh_arguments

EXIT_OK, EXIT_UNHEALTHY, EXIT_USAGE = 0, 1, 2


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("health", help="health check of a deployed process (router, inputs, web, recorder)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_zenoh_arguments(p, modes=("client",), mode_default="client",
                        vehicle_id_help="key space blimp/ID/... of --expect (default blimp1)")
    p.add_argument("--expect", action="append", default=[], metavar="TOPIC",
                   help="a sample of blimp/ID/TOPIC must arrive within --timeout (repeatable; needs --connect)")
    p.add_argument("--http", metavar="URL", help="the URL must answer with a 2xx status")
    p.add_argument("--fresh-log", metavar="DIR", help="the newest *.mcap in DIR must be written within --max-age")
    p.add_argument("--max-age", type=float, default=10.0, metavar="S", help="for --fresh-log (default 10)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="for each zenoh or HTTP check (default 5)")


def check_zenoh(connect: list[str], config_file: str | None, vehicle_id: str, expect: list[str],
                timeout_s: float) -> list[tuple[bool, str]]:
    """The router answers these credentials, then each expected topic delivers a sample."""
    from blimp import wire
    from blimp.zenoh_session import open_session

    try:
        session = open_session("client", connect, (), config_file)
    except Exception as exc:  # ZenohConnectError, ValueError (config file), zenoh.ZError
        return [(False, f"zenoh: {exc}")]
    results: list[tuple[bool, str]] = []
    try:
        routers = list(session.info.routers_zid())
        results.append((bool(routers), f"zenoh: session open at {', '.join(connect)}, "
                                       f"{len(routers)} router(s) connected"))
        if not expect:
            return results
        got: dict[str, threading.Event] = {t: threading.Event() for t in expect}
        subs: list[Any] = []
        for topic in expect:
            event = got[topic]
            subs.append(session.declare_subscriber(wire.key(vehicle_id, topic), lambda _s, e=event: e.set()))
        deadline = time.monotonic() + timeout_s
        for topic in expect:
            t0 = time.monotonic()
            ok = got[topic].wait(max(0.0, deadline - t0))
            key = wire.key(vehicle_id, topic)
            results.append((ok, f"zenoh: {key} " + (f"received after {time.monotonic() - t0:.2f} s" if ok else
                                                    f"no sample within {timeout_s:g} s")))
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    return results


def check_http(url: str, timeout_s: float) -> tuple[bool, str]:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as resp:
            status = int(resp.status)
    except (urllib.error.URLError, OSError, ValueError) as exc:
        return False, f"http: {url}: {exc}"
    return 200 <= status < 300, f"http: {url} answered {status}"


def check_fresh_log(directory: str, max_age_s: float, now: float | None = None) -> tuple[bool, str]:
    d = Path(directory)
    if not d.is_dir():
        return False, f"log: {d} is not a directory"
    logs = [p for p in d.glob("*.mcap") if p.is_file()]
    if not logs:
        return False, f"log: no *.mcap in {d}"
    newest = max(logs, key=lambda p: p.stat().st_mtime)
    age = (time.time() if now is None else now) - newest.stat().st_mtime
    return age <= max_age_s, f"log: {newest.name} written {age:.1f} s ago (limit {max_age_s:g} s)"


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    out = out or sys.stdout
    if args.expect and not args.connect:
        sys.stderr.write("blimp health: --expect needs --connect ENDPOINT (the router to ask)\n")
        return EXIT_USAGE
    if not (args.connect or args.http or args.fresh_log):
        sys.stderr.write("blimp health: nothing to check: give --connect, --http or --fresh-log\n")
        return EXIT_USAGE
    results: list[tuple[bool, str]] = []
    if args.connect:
        results += check_zenoh(args.connect, args.zenoh_config, args.vehicle_id, args.expect, args.timeout)
    if args.http:
        results.append(check_http(args.http, args.timeout))
    if args.fresh_log:
        results.append(check_fresh_log(args.fresh_log, args.max_age))
    for ok, line in results:
        out.write(f"{'ok' if ok else 'FAIL'}: {line}\n")
    return EXIT_OK if all(ok for ok, _ in results) else EXIT_UNHEALTHY


def main(argv: list[str] | None = None) -> int:
    """``python -m blimp.health_cli ARGS`` is ``blimp health ARGS`` without loading every other subcommand:
    the container healthchecks run it every 30 s, so it imports only zenoh (about 0.3 s, not seconds)."""
    parser = argparse.ArgumentParser(prog="blimp")
    add_parser(parser.add_subparsers(dest="command"))
    return run(parser.parse_args(["health", *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    sys.exit(main())
