"""``blimp demo``: the whole stack against the emulator, as separate processes, on embedded defaults.

Starts, each as its own process with its log in ``--log-dir``: the zenoh router (``blimp router``;
skipped when ``--connect`` names an external one), the plant emulator (MAVLink 2 on loopback UDP,
VICON markers on zenoh), the bridge, the ground station, the MCAP recorder and (unless
``--headless``) the web UI, and with ``--foxglove [PORT]`` the live Foxglove endpoint;
``--forward udpout:127.0.0.1:14550`` lets QGroundControl (or MAVProxy, MAVSDK) watch the flight beside
the station through the bridge (arming stays with the station). It then acts as an operator over the
same ``operator/*`` topics the web UI uses: runs a mission from
:mod:`gcs.missions` and prints one telemetry line per second.

Interactive (default): take off to a hover with ``--controller``, then release the control lock so
an operator can take over in the browser. ``--headless --duration S --scenario NAME`` runs a
mission unattended and exits with a summary (exit 1 if the mission failed), for CI and HIL tests.
Ctrl-C stops everything; every process is stopped by its PID (SIGTERM, then SIGKILL), the last started
first. The processes are started through :mod:`stack.launcher`, each with a death signal: a demo that is
itself killed (SIGKILL, a crash) takes them with it. Each one's PID is printed when it is ready
(``NAME pid PID log PATH``).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from blimp import wire
from blimp.cli_grammar import DEFAULT_VEHICLE_ID, add_duration_argument, add_forward_argument
from blimp.config import ConfigError
from bridge.cli import check_forward
from gcs.missions import MissionRunner, load_mission, mission_names
from stack.launcher import READY_TIMEOUT_S, Child, ChildNotReadyError, Launcher, blimp_argv, free_port
from stack.operator import OperatorClient

log = logging.getLogger(__name__)

def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the whole stack against the emulator (router, emulator, bridge, gcs, recorder, web UI)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--headless", action="store_true", help="no web UI; run --scenario unattended and exit")
    p.add_argument("--scenario", default=None, choices=mission_names(),
                   help="shipped operator mission, config/missions/NAME.toml (default: hover; headless default: "
                   "two_targets)")
    p.add_argument("--mission", default=None, metavar="FILE",
                   help="fly this mission file instead (docs/missions.md; e.g. one the dashboard saved)")
    add_duration_argument(p, default=math.inf,
                          until="interactive: until Ctrl-C; headless: when the mission ends")
    p.add_argument("--controller", default="mpc", help="controller to fly with (default mpc)")
    p.add_argument("--seed", type=int, default=1, help="emulator seed (wind and sensor noise)")
    p.add_argument("--wind", type=float, nargs=3, default=None, metavar=("N", "E", "D"),
                   help="steady wind, NED m/s (default still air)")
    p.add_argument("--vehicle-id", default=DEFAULT_VEHICLE_ID, metavar="ID",
                   help="zenoh key space blimp/ID/... (default blimp1)")
    p.add_argument("--connect", dest="zenoh", default=None, metavar="ENDPOINT",
                   help="use the zenoh router at ENDPOINT (e.g. tcp/127.0.0.1:7447, 'blimp router' or zenohd) "
                   "instead of starting one; every process of the stack is its client")
    p.add_argument("--zenoh", dest="zenoh", default=argparse.SUPPRESS, help=argparse.SUPPRESS)  # the old name
    p.add_argument("--zenoh-config-dir", default=None, metavar="DIR",
                   help="run the stack secured: each process with DIR/client-<user>.json5 (the embedded router "
                        "with DIR/router.json5, TLS on 127.0.0.1), the demo's missions as user web; e.g. "
                        "config/zenoh after config/zenoh/make-certs.sh (docs/security.md)")
    p.add_argument("--web-port", type=int, default=8080, help="web UI port on 127.0.0.1 (default 8080)")
    add_forward_argument(p)  # the bridge's: e.g. --forward udpout:127.0.0.1:14550 and QGroundControl watches
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="also serve the flight live to Foxglove on ws://127.0.0.1:PORT (default 8765; "
                        "'blimp foxglove', docs/foxglove.md)")
    p.add_argument("--log-dir", default="out/demo", help="process logs and the flight log go here (default out/demo)")


def stack(args: argparse.Namespace, endpoint: str, log_dir: Path, blimp: list[str], launcher: Launcher) -> list[Child]:
    """The processes of the stack, in start order (each waits for the previous one's readiness line), as
    children of ``launcher`` not yet started; their logs are ``log_dir/NAME.log``."""
    vid = ["--vehicle-id", args.vehicle_id]
    zc = ["--connect", endpoint, "--mode", "client"]

    def secured(user: str) -> list[str]:  # the process's own credentials file, when the stack is secured
        return ["--zenoh-config", zenoh_config_file(args, user)] if args.zenoh_config_dir else []

    def child(name: str, argv: list[str], ready: str) -> Child:
        return launcher.child(name, argv, ready=ready, log_path=log_dir / f"{name}.log")

    mav_port = free_port("udp")
    children: list[Child] = []
    if args.zenoh is None:
        children.append(child("router", [*blimp, "router", "--listen", endpoint, *secured("router")],
                              "router listening"))
    # the recorder first, so the log holds the whole flight from the first sample
    children.append(child("recorder", [*blimp, "log", "record", *vid, "--out", str(log_dir / "flight.mcap"), "--force",
                                       *zc, *secured("recorder")], "recording"))
    emu = [*blimp, "emulator", "--link", f"udpout:127.0.0.1:{mav_port}", "--seed", str(args.seed), *vid,
           "--zenoh-connect", endpoint, "--zenoh-mode", "client", *secured("emulator")]
    if args.wind is not None:
        config = log_dir / "emulator-wind.toml"
        wind = ", ".join(str(float(w)) for w in args.wind)
        config.write_text(f"[emulator.plant.wind]\nsteady_ned_m_s = [{wind}]\n")
        emu += ["--config", str(config)]
    children += [
        child("emulator", emu, "emulator"),
        child("bridge", [*blimp, "bridge", "--mavlink", f"udpin:127.0.0.1:{mav_port}", *vid, *zc, *secured("bridge"),
                         *(a for url in getattr(args, "forward", []) for a in ("--forward", url))], "bridge ready"),
        child("gcs", [*blimp, "gcs", "--controller", args.controller, *vid, *zc, *secured("gcs")], "gcs ready"),
    ]
    if args.foxglove is not None:
        children.append(child("foxglove", [*blimp, "foxglove", "--port", str(args.foxglove), *vid, *zc,
                                           *secured("recorder")], "foxglove endpoint ready"))
    if not args.headless:
        children.append(child("web", [*blimp, "web", "--port", str(args.web_port), "--log-dir", str(log_dir),
                                      "--mission-dir", str(log_dir / "missions"), *vid,
                                      *zc, *secured("web")], "web ready"))
    return children


def zenoh_config_file(args: argparse.Namespace, user: str) -> str:
    """``DIR/router.json5`` or ``DIR/client-<user>.json5`` of ``--zenoh-config-dir`` (must exist)."""
    path = Path(args.zenoh_config_dir) / ("router.json5" if user == "router" else f"client-{user}.json5")
    if not path.is_file():
        raise FileNotFoundError(f"--zenoh-config-dir {args.zenoh_config_dir}: no {path.name} for the {user} process")
    return str(path)


class Telemetry:
    """The latest status, estimate and vehicle status, fed from zenoh callbacks."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.status: wire.SupervisorStatus | None = None
        self.estimate: wire.StateEstimate | None = None
        self.vehicle: wire.VehicleStatus | None = None
        self.transitions: list[str] = []
        self.max_error_m = 0.0

    def on_message(self, msg: Any, arrived: float) -> None:
        """Fed by the operator client, on its zenoh callback thread."""
        with self.lock:
            if isinstance(msg, wire.SupervisorStatus):
                if self.status is None or (msg.state, msg.reason) != (self.status.state, self.status.reason):
                    self.transitions.append(f"{msg.state}: {msg.reason}")
                self.status = msg
            elif isinstance(msg, wire.StateEstimate):
                self.estimate = msg
            elif isinstance(msg, wire.VehicleStatus):
                self.vehicle = msg

    def line(self, t_s: float) -> str:
        with self.lock:
            st, est, veh = self.status, self.estimate, self.vehicle
        parts = [f"t={t_s:6.1f}s"]
        if est is not None:
            n, e, d = est.position_ned_m
            parts.append(f"pos N {n:6.2f} E {e:6.2f} alt {-d:5.2f} m yaw {math.degrees(est.attitude_rpy_rad[2]):6.1f}°")
        if st is not None:
            parts.append(f"{st.state.upper()} {st.controller} {st.solve_time_ms:.2f} ms misses {st.deadline_misses}")
            tgt = st.active_target_ned_m
            if all(math.isfinite(v) for v in tgt):
                parts.append(f"target ({tgt[0]:g}, {tgt[1]:g}, alt {-tgt[2]:g})")
        if veh is not None:
            parts.append(("link ok" if veh.link_ok else "LINK LOST") + (" ARMED" if veh.armed else "")
                         + (" FAILSAFE" if veh.failsafe else "") + f" batt {veh.battery_remaining_pct:.0f}%")
        return "  ".join(parts)


def run(args: argparse.Namespace) -> int:
    try:
        check_forward(getattr(args, "forward", []), None)
    except ValueError as exc:
        print(f"blimp demo: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    if args.foxglove is not None and not 1 <= args.foxglove <= 65535:
        print(f"blimp demo: --foxglove {args.foxglove} is not a TCP port (1-65535)", file=sys.stderr)  # noqa: T201
        return 2
    if args.mission is not None and args.scenario is not None:
        print("blimp demo: give --scenario NAME or --mission FILE, not both", file=sys.stderr)  # noqa: T201
        return 2
    scenario = args.mission or args.scenario or ("two_targets" if args.headless else "hover")
    try:  # a bad file fails here, before anything starts, with one line naming the key
        mission = MissionRunner.of(load_mission(scenario))
    except ConfigError as exc:
        print(f"blimp demo: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    scheme = "tls" if args.zenoh_config_dir else "tcp"  # the secured router accepts TLS only
    endpoint = args.zenoh or f"{scheme}/127.0.0.1:{free_port('tcp')}"
    blimp = blimp_argv()
    # each child in its own session: Ctrl-C at the terminal reaches the demo only, which stops them in order
    launcher = Launcher(log_dir, new_session=True)
    try:
        children = stack(args, endpoint, log_dir, blimp, launcher)
        operator_config = zenoh_config_file(args, "web") if args.zenoh_config_dir else None
    except FileNotFoundError as exc:
        print(f"blimp demo: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    operator: OperatorClient | None = None
    t0 = time.monotonic()
    try:
        for child in children:
            try:
                child.start().wait_ready(READY_TIMEOUT_S, abort=stop.is_set)
            except ChildNotReadyError as exc:
                print(exc, file=sys.stderr)  # noqa: T201
                return 1
            print(f"{child.name:9s} pid {child.pid:>7}  log {child.log_path}", flush=True)  # noqa: T201
        telemetry = Telemetry()
        operator = OperatorClient(  # the operator: user web
            endpoint, args.vehicle_id, "demo", config_file=operator_config, on_message=telemetry.on_message,
            topics=(wire.SupervisorStatus.TOPIC, wire.StateEstimate.TOPIC, wire.VehicleStatus.TOPIC))
        if not args.headless:
            print(f"web UI: http://127.0.0.1:{args.web_port}   zenoh router: {endpoint}   "  # noqa: T201
                  f"flight log: {log_dir / 'flight.mcap'}")
        if args.foxglove is not None:
            print(f"Foxglove: ws://127.0.0.1:{args.foxglove} (layout config/foxglove/blimp_layout.json)",  # noqa: T201
                  flush=True)
        print(f"flying mission {scenario!r} with {args.controller}; Ctrl-C stops everything", flush=True)  # noqa: T201
        printed = 0
        next_line = time.monotonic() + 1.0
        released = False
        t_fly = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            with telemetry.lock:
                status, estimate = telemetry.status, telemetry.estimate
            for msg in mission.tick(time.time_ns(), status, estimate):
                operator.put(msg)
            for entry in mission.log[printed:]:
                print(f"mission: {entry}", flush=True)  # noqa: T201
            printed = len(mission.log)
            if mission.done and not released:
                released = True
                if mission.failed:
                    print(f"mission failed: {mission.failed}", flush=True)  # noqa: T201
                else:
                    print(f"mission {scenario!r} complete after {now - t_fly:.1f} s", flush=True)  # noqa: T201
                if not args.headless:
                    operator.command("release_lock")
                    print("control lock released: take control in the web UI", flush=True)  # noqa: T201
            if now >= next_line:
                next_line += 1.0
                print(telemetry.line(now - t0), flush=True)  # noqa: T201
            for child in launcher.exited():
                print(f"{child.name} exited unexpectedly ({child.returncode}); see {child.log_path}",  # noqa: T201
                      file=sys.stderr)
                stop.set()
            if (args.headless and mission.done) or now - t0 >= args.duration:
                break
            stop.wait(0.02)
        for sub in operator.subscribers:
            sub.undeclare()
        operator.subscribers = []
        ok = _summary(scenario, mission, telemetry, log_dir)
        if launcher.exited():
            return 1
        return 0 if ok or not args.headless else 1
    finally:
        if operator is not None:
            operator.close()
        launcher.stop_all()
        for s, h in old.items():
            signal.signal(s, h)


def _summary(scenario: str, mission: MissionRunner, telemetry: Telemetry, log_dir: Path) -> bool:
    with telemetry.lock:
        transitions = list(telemetry.transitions)
        est = telemetry.estimate
    print("supervisor transitions: " + (" -> ".join(transitions) or "none"))  # noqa: T201
    if est is not None:
        n, e, d = est.position_ned_m
        print(f"final estimate: N {n:.2f} E {e:.2f} alt {-d:.2f} m")  # noqa: T201
    ok = mission.done and not mission.failed
    verdict = "complete" if ok else (mission.failed or "not finished")
    print(f"demo finished: mission {scenario!r} {verdict}; flight log {log_dir / 'flight.mcap'}", flush=True)  # noqa: T201
    return ok
