"""``blimp link-check``: check a vehicle's MAVLink link on its own: arm it, hold altitude, print telemetry.

No zenoh, no ground station: it talks to the vehicle (the emulator or the real blimp) over MAVLink 2 on any
link of :mod:`blimp.links` (UDP, TCP, a serial radio) the way the bridge does, so a link can be checked
before the stack is started. It waits for the vehicle's heartbeat, arms it, sends force setpoints
(``blimp.vehicle_link``) at 10 Hz from a PD hover law with the trim force as feed-forward, prints one
telemetry line per second, and disarms at the end of ``--duration``. ``blimp hover`` is its old, deprecated name.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from blimp.cli_grammar import add_duration_argument, add_mavlink_argument
from blimp.frames import FloatArray, R_body_world


@dataclass(frozen=True)
class HoverGains:
    """PD gains of the scripted hover (world NED), chosen for the thesis blimp."""

    kp_xy_n_m: float = 0.4
    kd_xy_n_s_m: float = 1.2
    kp_z_n_m: float = 1.5
    kd_z_n_s_m: float = 2.5
    force_limit_n: float = 5.0


def hover_force_body_n(position_ned_m: FloatArray, velocity_ned_m_s: FloatArray, roll_rad: float,
                       pitch_rad: float, yaw_rad: float, target_ned_m: FloatArray, net_weight_n: float,
                       gains: HoverGains = HoverGains()) -> FloatArray:
    """Pure PD law: world force toward the target plus the net weight, rotated into body FRD."""
    err = np.asarray(target_ned_m) - np.asarray(position_ned_m)
    vel = np.asarray(velocity_ned_m_s)
    f_world = np.array([
        gains.kp_xy_n_m * err[0] - gains.kd_xy_n_s_m * vel[0],
        gains.kp_xy_n_m * err[1] - gains.kd_xy_n_s_m * vel[1],
        gains.kp_z_n_m * err[2] - gains.kd_z_n_s_m * vel[2] - net_weight_n,
    ])
    f_body = R_body_world(roll_rad, pitch_rad, yaw_rad) @ f_world
    return np.clip(f_body, -gains.force_limit_n, gains.force_limit_n)


def run_link_check(link_url: str, altitude_m: float, duration_s: float, print_fn: Any = print) -> dict[str, Any]:
    """Check the link by flying the scripted hover; returns a summary (final altitude, max error, counts)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from blimp.links import open_link
    from blimp.model import AirshipModel
    from blimp.vehicle_link import DatagramDecoder, encode_force_setpoint, pack

    net_weight = AirshipModel().params.net_weight_n
    link = open_link(link_url, udp_reply="last")
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    decoder = DatagramDecoder(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190))
    heard = False
    target = np.array([0.0, 0.0, -altitude_m])
    pos = np.zeros(3)
    vel = np.zeros(3)
    roll = pitch = yaw = 0.0
    armed = False
    status = 0
    t_boot_ms = 0
    start = time.monotonic()
    next_cmd = start
    next_print = start
    next_hb = start
    arm_sent = 0.0
    errors: list[float] = []
    summary: dict[str, Any] = {"received": 0}

    def send(msg: Any) -> None:
        link.send([pack(mav, msg)])

    try:
        while True:
            now = time.monotonic()
            if now - start > duration_s:
                break
            link.wait_readable(max(0.0, min(next_cmd, next_print) - now))
            for frame in link.receive_all():
                heard = True
                for msg in decoder.decode(frame).messages:
                    summary["received"] += 1
                    kind = msg.get_type()
                    if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                        armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                        status = msg.system_status
                    elif kind == "LOCAL_POSITION_NED":
                        pos = np.array([msg.x, msg.y, msg.z])
                        vel = np.array([msg.vx, msg.vy, msg.vz])
                        t_boot_ms = msg.time_boot_ms
                    elif kind == "ATTITUDE":
                        roll, pitch, yaw = msg.roll, msg.pitch, msg.yaw
            now = time.monotonic()
            if not heard:
                continue
            if now >= next_hb:
                send(mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                next_hb = now + 1.0
            if not armed and now - arm_sent > 1.0:
                send(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
                arm_sent = now
            if now >= next_cmd:
                force = hover_force_body_n(pos, vel, roll, pitch, yaw, target, net_weight)
                send(encode_force_setpoint(mav, t_boot_ms, 1, 1, force.tolist()))
                next_cmd += 0.1
                if armed:
                    errors.append(float(np.linalg.norm(target - pos)))
            if now >= next_print:
                print_fn(
                    f"t={t_boot_ms / 1000:7.1f}s {'ARMED' if armed else 'disarmed'} status={status} "
                    f"alt={-pos[2]:6.2f}m n={pos[0]:6.2f} e={pos[1]:6.2f} "
                    f"roll={math.degrees(roll):6.1f} pitch={math.degrees(pitch):6.1f} "
                    f"yaw={math.degrees(yaw):6.1f}deg"
                )
                next_print += 1.0
        if heard:
            send(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    finally:
        link.close()
    summary.update(final_altitude_m=float(-pos[2]), armed=armed, link=link.status(),
                   max_error_last_10s_m=max(errors[-100:]) if errors else math.nan)
    return summary


DESCRIPTION = """\
Check a vehicle's MAVLink link on its own (no zenoh, no ground station): listen for the vehicle (the
emulator or the real blimp) on a MAVLink link (UDP, TCP or a serial radio), arm it, hold a hover at
--altitude with a PD law plus trim feed-forward, print telemetry once per second, and disarm at the end."""

EPILOG = """\
examples:
  blimp emulator &                       # sends to udpout:127.0.0.1:14540
  blimp link-check --duration 20         # listens on udpin:127.0.0.1:14540

'blimp hover' is the old, deprecated name of this command; --link the old name of --mavlink."""


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_mavlink_argument(p, default=os.environ.get("BLIMP_GCS_LINK", "udpin:127.0.0.1:14540"), legacy=("--link",),
                         help="the vehicle's link: udpin:HOST:PORT where to listen (default udpin:127.0.0.1:14540, "
                         "the PX4 SITL layout; environment BLIMP_GCS_LINK), udpout:, tcp:HOST:PORT, tcpin:HOST:PORT "
                         "or serial:DEVICE:BAUD")
    p.add_argument("--altitude", type=float, default=2.0, help="hover altitude above home, m (default 2)")
    add_duration_argument(p, default=math.inf)


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("link-check", help="check a vehicle's MAVLink link: arm, hold altitude, print telemetry",
                              description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(p)
    # the old name, hidden from 'blimp --help' (no help=): same options, a deprecation line when run
    old = subparsers.add_parser("hover", description=DESCRIPTION + "\n\nDeprecated: use 'blimp link-check'.",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(old)


def run(args: argparse.Namespace) -> int:
    from blimp.links import parse_link_url

    if getattr(args, "command", None) == "hover":
        print("blimp hover is deprecated: use 'blimp link-check'", file=sys.stderr)  # noqa: T201
    try:
        parse_link_url(args.mavlink)
    except ValueError as exc:
        print(f"blimp link-check: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    try:
        summary = run_link_check(args.mavlink, args.altitude, args.duration)
    except OSError as exc:
        print(f"blimp link-check: cannot open {args.mavlink}: {exc}", file=sys.stderr)  # noqa: T201
        return 1
    print(f"link check finished: {summary['received']} messages received, "  # noqa: T201
          f"final altitude {summary['final_altitude_m']:.2f} m, "
          f"max position error over the last 10 s {summary['max_error_last_10s_m']:.2f} m")
    return 0
