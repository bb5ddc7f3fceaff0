"""Is a lockstep run of the whole stack deterministic? Fly the same short mission twice and compare.

:func:`fly` starts ``blimp router``, ``blimp log record``, ``blimp bridge``, ``blimp gcs --clock sim --repeatable`` and
``blimp emulator --clock lockstep --seed S --duration D`` (real processes through :mod:`stack.launcher`)
and is the operator: before the emulator starts it takes the control lock, sends the targets and an
``arm`` stamped at simulated time ``arm_at_s`` (the station applies an operator message stamped ahead of
its simulated clock when the clock gets there). When the emulator has flown its duration, everything is
stopped and the recorded MCAP is read back. :func:`compare` lines two runs up: the force commands in
order, and every recorded payload with its wall-clock fields masked (:data:`WALL_FIELDS`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from blimp import wire
from blimp.flightlog import read_log
from gcs.process import SIM_STAMP_LIMIT_NS
from stack.launcher import Launcher, blimp_argv, free_port
from stack.operator import OperatorClient

VEHICLE = "det"
OPERATOR = "det"
WALL_FIELDS: dict[str, tuple[str, ...]] = {
    "SupervisorStatus": ("solve_time_ms", "deadline_misses"),
}
"""Fields measured on the wall clock (compute times), masked before payloads are compared."""
WALL_TOPICS = ("vehicle/status",)
"""Topics whose every field is the bridge's wall-clock view of the link (message counts, ages): left out."""


def fly(workdir: Path, sim_seconds: float = 8.0, seed: int = 5, rate_hz: float = 50.0,
        arm_at_s: float = 2.0, targets: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, -1.5),),
        timeout_s: float = 120.0) -> Path:
    """One lockstep flight; the path of its MCAP log."""
    workdir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
    udp = free_port("udp")
    zc = ["--connect", endpoint, "--mode", "client", "--vehicle-id", VEHICLE]
    emu_cfg = workdir / "emulator.toml"
    emu_cfg.write_text(f"[emulator]\ncontrol_period_s = {1.0 / rate_hz!r}\n")
    log = workdir / "flight.mcap"
    launcher = Launcher(workdir, stop_grace_s=10.0)
    blimp = blimp_argv()
    try:
        launcher.start("router", [*blimp, "router", "--listen", endpoint], ready="router listening", timeout_s=90)
        launcher.start("recorder", [*blimp, "log", "record", "--vehicle-id", VEHICLE, "--out", str(log),
                                    "--connect", endpoint, "--mode", "client"], ready="recording", timeout_s=90)
        launcher.start("bridge", [*blimp, "bridge", "--mavlink", f"udpin:127.0.0.1:{udp}", *zc],
                       ready="bridge ready", timeout_s=90)
        launcher.start("gcs", [*blimp, "gcs", "--clock", "sim", "--repeatable", "--rate-hz", f"{rate_hz:g}",
                               "--controller", "pid", "--controllers", "pid", *zc], ready="gcs ready", timeout_s=120)
        with OperatorClient(endpoint, VEHICLE, OPERATOR) as op:
            deadline = time.monotonic() + 30.0
            while True:  # the lock, then the targets and the stamped arm, all before simulated time starts
                op.command("take_lock")
                time.sleep(0.2)
                st = op.get(wire.SupervisorStatus)
                if st is not None and st.lock_holder == OPERATOR:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the station did not give the lock to {OPERATOR!r}: {st}")
            op.put(wire.OperatorTargets(0, OPERATOR, "replace", targets, tuple(0.0 for _ in targets)))
            op.put(wire.OperatorCommand(round(arm_at_s * 1e9), OPERATOR, "arm", ""))
            time.sleep(0.3)
            emu = launcher.start("emulator", [*blimp, "emulator", "--config", str(emu_cfg), "--clock", "lockstep",
                                              "--link", f"udpout:127.0.0.1:{udp}", "--vehicle-id", VEHICLE,
                                              "--zenoh-connect", endpoint, "--zenoh-mode", "client", "--seed",
                                              str(seed), "--duration", f"{sim_seconds:g}"], wait=False)
            end = time.monotonic() + timeout_s
            while not emu.exited():
                if time.monotonic() > end:
                    raise RuntimeError(f"the emulator did not fly {sim_seconds} s within {timeout_s} s")
                time.sleep(0.05)
            time.sleep(0.5)  # the last messages reach the recorder
    finally:
        launcher.stop_all()
    return log


def recorded(log: Path, until_s: float = math.inf, from_s: float = 0.0) -> dict[str, list[Any]]:
    """The log's force commands ``(stamp, force, controller, ok)`` in order and its masked payloads by topic,
    stamped from ``from_s`` to ``until_s`` of simulated time (after the emulator stops, the station's clock
    follows the wall clock).
    A UNIX-time stamp (an operator's) is masked as wall-clock."""
    with log.open("rb") as fh:
        rec = read_log(fh)
    forces: list[Any] = []
    topics: dict[str, list[Any]] = {}
    for key, _, payload in rec:
        topic = key.split("/", 2)[2]
        if topic in WALL_TOPICS:
            continue
        try:
            msg = wire.decode(payload)
        except wire.WireError:
            topics.setdefault(topic, []).append(payload.hex())
            continue
        stamp = getattr(msg, "stamp_ns", 0)
        if stamp < SIM_STAMP_LIMIT_NS and not from_s * 1e9 <= stamp <= until_s * 1e9:
            continue
        body = json.loads(payload)
        for f in WALL_FIELDS.get(type(msg).__name__, ()):
            body[f] = "wall"
        if stamp >= SIM_STAMP_LIMIT_NS:
            body["stamp_ns"] = "wall"
        topics.setdefault(topic, []).append(body)
        if isinstance(msg, wire.ForceCommand):
            forces.append((msg.stamp_ns, msg.force_body_n, msg.controller, msg.ok))
    return {"forces": forces, **{f"topic:{k}": v for k, v in sorted(topics.items())}}


def compare(a: dict[str, list[Any]], b: dict[str, list[Any]]) -> list[str]:
    """Differences between two :func:`recorded` runs, one line each (first mismatch per stream); [] if none."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k, []), b.get(k, [])
        n = min(len(x), len(y))
        i = next((i for i in range(n) if x[i] != y[i]), None)
        if i is not None:
            out.append(f"{k}: item {i} of {len(x)}/{len(y)} differs: {str(x[i])[:300]} vs {str(y[i])[:300]}")
        elif len(x) != len(y):
            out.append(f"{k}: {len(x)} vs {len(y)} items (the first {n} equal)")
    return out
