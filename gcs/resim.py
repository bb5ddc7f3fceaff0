"""Re-simulation: a recorded flight's sensor and operator stream through another controller, offline.

``blimp replay LOG.mcap --resim --controller C [--out OUT.mcap]`` feeds every recorded input of the
ground station (VICON markers, IMU, GPS, altimeter, vehicle status, operator targets and commands) in
log order into a fresh :class:`gcs.station.Station` flying ``C`` on the sim clock (ticks when the
VICON stamps cross each control period, as ``blimp gcs --clock sim`` does), and collects the force
commands it would have sent. The vehicle's response is the recorded one (open loop: the plant is
not re-simulated), so the comparison answers "what would C have commanded on this flight", not "how
would the flight have gone".

Output: a copy of the log with the would-be commands beside the recorded ones, on
``blimp/<id>/resim/force_cmd`` (``ForceCommand`` whose ``controller`` is ``C``), plus a summary:
commands recorded and produced, and the per-axis RMS and max difference at matching control ticks.
Operator input recorded before the first vehicle status (a recorder started after the ground station)
is held until that status arrives, so an "arm" is judged with the link state the live station had.
Nothing is published on zenoh. Pure apart from reading and writing the files (through
:mod:`blimp.flightlog`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from blimp import wire
from blimp.flightlog import FlightLogWriter, RecordedLog, load_log
from gcs.recorder import McapRecorder

RESIM_TOPIC = "resim/force_cmd"


@dataclass
class ResimResult:
    """What a re-simulation produced and how it compares with the recorded commands."""

    vehicle_id: str
    controller: str
    inputs: int = 0
    """Recorded messages fed to the station."""
    ticks: int = 0
    recorded_commands: int = 0
    resim_commands: int = 0
    matched: int = 0
    """Re-simulated commands paired with a recorded one (nearest stamp within half a control period)."""
    rms_diff_n: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """RMS of (re-simulated - recorded) force per body axis at matched ticks, N."""
    max_diff_n: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    transitions: list[str] = field(default_factory=list)
    commands: list[tuple[int, wire.ForceCommand]] = field(default_factory=list)
    """(log time of the input that caused the tick, command) for every re-simulated command."""

    def summary(self) -> str:
        f = lambda v: "(" + ", ".join(f"{x:.3f}" for x in v) + ")"  # noqa: E731
        return (f"resim of {self.vehicle_id} with {self.controller}: {self.inputs} inputs, {self.ticks} ticks; "
                f"commands recorded {self.recorded_commands}, re-simulated {self.resim_commands}, matched "
                f"{self.matched}; difference RMS {f(self.rms_diff_n)} N, max {f(self.max_diff_n)} N")


_INPUTS = (wire.ViconMarkers, wire.ImuSample, wire.GpsFix, wire.AltimeterSample, wire.VehicleStatus,
           wire.OperatorTargets, wire.OperatorCommand)


def _vehicle_of(keys: list[str]) -> str:
    ids = {k.split("/")[1] for k in keys if k.startswith(wire.KEY_PREFIX + "/") and k.count("/") >= 2}
    if len(ids) != 1:
        raise ValueError(f"the log must hold exactly one vehicle's key space, found {sorted(ids) or 'none'}")
    return ids.pop()


def resimulate(log: Any, controller: str, config: Any = None) -> ResimResult:
    """Run the recorded inputs of ``log`` (a :class:`blimp.flightlog.RecordedLog`) through ``controller``."""
    from gcs.station import GcsConfig, make_station

    vid = _vehicle_of(log.keys)
    base = config or GcsConfig()
    controllers = tuple(dict.fromkeys((controller, base.runner.fallback)))
    cfg = replace(base, vehicle_id=vid, controller=controller, controllers=controllers, clock="sim", foxglove=False)
    station = make_station(cfg)
    period_ns = round(station.runner.period_s * 1e9)
    res = ResimResult(vid, controller)
    by_stamp: dict[int, wire.ForceCommand] = {}
    recorded: dict[int, wire.ForceCommand] = {}
    clock_ns: int | None = None
    next_tick: int | None = None
    pending: list[Any] = []
    seen_status = False
    prefix = f"{wire.KEY_PREFIX}/{vid}/"
    for i in range(len(log)):
        key = log.keys[log.key_index[i]]
        if not key.startswith(prefix):
            continue
        topic = key[len(prefix):]
        try:
            msg = wire.decode(log.payloads[i])
        except wire.WireError:
            continue  # foreign or future types: not an input of this build's station
        if isinstance(msg, wire.ForceCommand) and topic == wire.ForceCommand.TOPIC:
            recorded[msg.stamp_ns] = msg
            continue
        if not isinstance(msg, _INPUTS):
            continue
        res.inputs += 1
        if isinstance(msg, wire.ViconMarkers):
            clock_ns = msg.stamp_ns if clock_ns is None else max(clock_ns, msg.stamp_ns)
            station.on_vicon(msg, msg.stamp_ns)
            if next_tick is None:
                next_tick = -(-clock_ns // period_ns) * period_ns
            while next_tick is not None and clock_ns >= next_tick - cfg.sim_vicon_period_s * 1e9 + 1:
                res.ticks += 1
                for t, out in station.tick(next_tick):
                    if t == wire.ForceCommand.TOPIC:
                        cmd = replace(out, controller=controller)
                        by_stamp[cmd.stamp_ns] = cmd
                        res.commands.append((log.log_times_ns[i], cmd))
                next_tick += period_ns
            continue
        now = clock_ns if clock_ns is not None else 0
        if isinstance(msg, wire.ImuSample | wire.GpsFix | wire.AltimeterSample):
            station.on_sensor(msg, msg.stamp_ns)
        elif isinstance(msg, wire.VehicleStatus):
            station.on_vehicle_status(msg, now)
            for held in pending:  # operator input recorded before the station's first link report
                _operate(station, held, now)
            pending.clear()
            seen_status = True
        elif isinstance(msg, wire.OperatorTargets | wire.OperatorCommand):
            if not seen_status:
                pending.append(msg)
            else:
                _operate(station, msg, now)
    res.transitions = [f"{t.from_state} -> {t.to_state}: {t.reason}" for t in station.supervisor.transitions]
    res.recorded_commands, res.resim_commands = len(recorded), len(by_stamp)
    # a live station ticks on its wall clock, so its stamps are not on the period grid: pair each
    # re-simulated command with the recorded one nearest in stamp, within half a period
    rec_stamps = np.array(sorted(recorded), dtype=np.int64)
    pairs: list[tuple[int, int]] = []
    if len(rec_stamps):
        for s_ns in sorted(by_stamp):
            j = int(np.searchsorted(rec_stamps, s_ns))
            near = [int(rec_stamps[k]) for k in (j - 1, j) if 0 <= k < len(rec_stamps)]
            best = min(near, key=lambda r: abs(r - s_ns))
            if abs(best - s_ns) <= period_ns // 2:
                pairs.append((s_ns, best))
    res.matched = len(pairs)
    if pairs:
        d = np.array([np.subtract(by_stamp[a].force_body_n, recorded[b].force_body_n) for a, b in pairs])
        rms, mx = np.sqrt(np.mean(d * d, axis=0)), np.abs(d).max(axis=0)
        res.rms_diff_n = (float(rms[0]), float(rms[1]), float(rms[2]))
        res.max_diff_n = (float(mx[0]), float(mx[1]), float(mx[2]))
    return res


def _operate(station: Any, msg: Any, now: int) -> None:
    if isinstance(msg, wire.OperatorTargets):
        station.on_targets(msg, now)
    elif msg.action != "select_controller":  # the re-simulation flies its controller throughout
        station.on_command(msg, now)


def write_with_resim(log_path: str | Path, out_path: str | Path, result: ResimResult) -> int:
    """Copy the log to ``out_path`` with the re-simulated commands added; returns messages written."""
    log = load_log(log_path)
    key = wire.key(result.vehicle_id, RESIM_TOPIC)
    extra = sorted(((t, wire.encode(c)) for t, c in result.commands), key=lambda tc: tc[0])
    with Path(out_path).open("wb") as f, McapRecorder(f) as rec:
        return merge_into(rec, log, key, extra)


def merge_into(writer: FlightLogWriter, log: RecordedLog, key: str, extra: list[tuple[int, bytes]]) -> int:
    """Write ``log`` and the ``(log time, payload)`` messages of ``extra`` (sorted, on ``key``) in log-time
    order (an extra message before a recorded one of the same time); returns messages written."""
    n = j = 0
    for k, t, payload in log:
        while j < len(extra) and extra[j][0] <= t:
            writer.write(key, extra[j][1], extra[j][0])
            j += 1
            n += 1
        writer.write(k, payload, t)
        n += 1
    for t, payload in extra[j:]:
        writer.write(key, payload, t)
        n += 1
    return n
