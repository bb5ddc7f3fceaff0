"""``blimp replay LOG.mcap --resim --controller C``: a recorded flight through another controller (``gcs.resim``).

The arguments are parsed by ``bridge.replay_cli`` (one ``blimp replay`` grammar); the ``blimp`` command hands
a ``--resim`` run here, since re-simulating flies the ground station, which the bridge does not import.
"""

from __future__ import annotations

import argparse
import sys


def run(args: argparse.Namespace) -> int:
    """``blimp replay LOG --resim --controller C``: the arguments are ``bridge.replay_cli``'s."""
    from pathlib import Path

    from blimp.flightlog import FlightLogError, load_log
    from gcs.resim import resimulate, write_with_resim
    from gcs.station import load_config

    if not args.controller:
        sys.stderr.write("blimp replay: --resim needs --controller NAME\n")
        return 2
    log_path = Path(args.log)
    out = Path(args.out) if args.out else log_path.with_name(f"{log_path.stem}-resim-{args.controller}.mcap")
    try:
        log = load_log(log_path)
        config = load_config(args.config) if args.config else None
        result = resimulate(log, args.controller, config)
    except (FlightLogError, ValueError) as exc:
        sys.stderr.write(f"blimp replay: {exc}\n")
        return 2
    n = write_with_resim(log_path, out, result)
    sys.stdout.write(result.summary() + "\n")
    sys.stdout.write(f"wrote {n} messages to {out} (re-simulated commands on "
                     f"blimp/{result.vehicle_id}/resim/force_cmd)\n")
    return 0
