"""``blimp demo``: the whole stack against the emulator, on embedded defaults.

For now the stack is the plant emulator (a separate process, MAVLink 2 over UDP on loopback) and
the scripted hover (``gcs.scripted_hover``) in this process, printing live telemetry. Ctrl-C stops
everything; the emulator is stopped by its PID.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the whole stack against the emulator (emulator + scripted hover), live telemetry",
        description="Start the plant emulator as a MAVLink vehicle on loopback and fly a scripted hover "
        "against it, printing telemetry once per second. Ctrl-C stops everything.",
    )
    p.add_argument("--altitude", type=float, default=2.0, help="hover altitude, m (default 2)")
    p.add_argument("--duration", type=float, default=math.inf, help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--seed", type=int, default=1, help="emulator seed")
    p.add_argument("--log-dir", default="out", help="where the emulator's log goes (default out/)")


def run(args: argparse.Namespace) -> int:
    from gcs.scripted_hover import run_hover

    port = _free_udp_port()
    cmd = [sys.executable, "-m", "blimp.cli", "emulator", "--link", f"udpout:127.0.0.1:{port}",
           "--seed", str(args.seed), "--no-zenoh"]
    if math.isfinite(args.duration):
        cmd += ["--duration", str(args.duration + 5.0)]
    log_path = Path(args.log_dir) / "demo-emulator.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as log_file:
        emulator = subprocess.Popen(cmd, start_new_session=True, stdout=log_file, stderr=subprocess.STDOUT)
    print(f"emulator started (pid {emulator.pid}, log {log_path}), sending MAVLink to 127.0.0.1:{port}; "  # noqa: T201
          f"flying a scripted hover at {args.altitude} m. Ctrl-C to stop.")
    try:
        summary = run_hover(f"udpin:127.0.0.1:{port}", args.altitude, args.duration)
        print(f"demo finished: final altitude {summary['final_altitude_m']:.2f} m, "  # noqa: T201
              f"max position error over the last 10 s {summary['max_error_last_10s_m']:.2f} m")
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        if emulator.poll() is None:
            os.killpg(emulator.pid, signal.SIGTERM)
            try:
                emulator.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(emulator.pid, signal.SIGKILL)
                emulator.wait()
