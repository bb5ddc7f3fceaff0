"""The emulator process: the thin I/O loop around the pure plant and the sans-I/O vehicle.

One vehicle link (:mod:`blimp.links`: UDP, TCP client or server, serial; ``select`` with a deadline;
a stream link hands over whole frames), one :class:`PlantSimulator`, one
:class:`Vehicle`, optionally one zenoh session that publishes the VICON markers
(``blimp.wire.key(vehicle_id, ViconMarkers.TOPIC)``, ``blimp.wire.encode``) the way a VICON bridge
would. IMU, GPS and altimeter go over MAVLink (HIGHRES_IMU, GPS_RAW_INT, DISTANCE_SENSOR).

Clocks:

* ``realtime``: physics is paced to ``time.monotonic``; a datagram is handled when it arrives,
  stamped with the current simulated time, and a new setpoint applies from the next physics step.
  After a stall (the loop woke late), the missed steps are run with the datagrams that waited in the
  socket handed over at the step of their arrival (kernel receive stamp), not after the catch-up:
  a clean link never trips the command-loss failsafe because the process was not scheduled.
  If the loop falls more than 0.5 s behind, it drops the lag (counted as ``realtime_overruns``).
* ``lockstep``: at ``t = 0`` and after every control period the emulator has sent all telemetry of
  the period, ending with a LOCAL_POSITION_NED stamped with the period's end (time_boot_ms =
  k · period), and waits for the next force setpoint addressed to it (armed or not; not a late answer to
  a period it already ran on a timeout, :meth:`Emulator._new_answer`) or ``lockstep_wall_timeout_s`` of
  wall time; then it holds that command for one control period of physics (after a timeout: for as
  many periods as fit in the timeout, so a silent GCS sees about real-time pacing and heartbeats).
  Everything the vehicle sees is stamped in simulated time, so a GCS that answers every period gets
  identical telemetry run after run, as fast as both sides can compute.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import time
from collections.abc import Callable, Iterable
from types import FrameType
from typing import Any

import numpy as np

from blimp import vehicle_link as vl
from blimp import wire
from blimp.links import (  # noqa: F401 - PEER_TIMEOUT_S, UdpLink re-exported (tests open the emulator's link)
    PEER_TIMEOUT_S,
    Link,
    UdpLink,
    open_link,
)
from blimp.model import AirshipModel
from blimp.zenoh_session import open_session
from plant_emulator.config import EmulatorConfig
from plant_emulator.sim import PlantSimulator, SimChunk
from plant_emulator.vehicle import Vehicle, VehicleSettings

log = logging.getLogger(__name__)

MAX_REALTIME_LAG_S = 0.5
LOCAL_POSITION_NED_ID = 32


LOCKSTEP_DATAGRAM_BYTES = 1400
"""Lockstep: a period's telemetry goes out as MAVLink packets back to back in datagrams of at most this
size (every receiver here parses several packets per datagram), not one datagram per packet: each
datagram is a wake-up of the bridge, about 0.1 ms on a busy 2-core machine, 5 per period at 50 Hz."""


def coalesce(packets: Iterable[bytes], limit: int = LOCKSTEP_DATAGRAM_BYTES) -> list[bytes]:
    """The packets in order, joined into as few datagrams of at most ``limit`` bytes as fit (a longer packet
    travels alone)."""
    out: list[bytes] = []
    cur = bytearray()
    for p in packets:
        if cur and len(cur) + len(p) > limit:
            out.append(bytes(cur))
            cur.clear()
        cur += p
    if cur:
        out.append(bytes(cur))
    return out


UNANSWERED_PERIODS_KEPT = 1000
"""Lockstep: periods run on a timeout whose late answer is still recognised (20 s at 50 Hz)."""


SILENT_TIMEOUTS_BEFORE_REALTIME = 4
"""Lockstep: after this many wall timeouts in a row without a setpoint the GCS counts as silent and
time moves at about real-time pace (about 1 s at the default 0.25 s timeout)."""


class ZenohPublisher:
    """Publishes wire messages on ``blimp/<vehicle_id>/<topic>``; multicast scouting off."""

    def __init__(self, vehicle_id: str, mode: str, connect: Iterable[str], listen: Iterable[str],
                 config_file: str | None = None) -> None:
        self.vehicle_id = vehicle_id
        self.session = open_session(mode, connect, listen, config_file)
        self._publishers: dict[str, Any] = {}
        self.published = 0

    def publish(self, msg: Any) -> None:
        topic = msg.TOPIC
        pub = self._publishers.get(topic)
        if pub is None:
            pub = self._publishers[topic] = self.session.declare_publisher(wire.key(self.vehicle_id, topic))
        pub.put(wire.encode(msg))
        self.published += 1

    def close(self) -> None:
        for pub in self._publishers.values():
            with contextlib.suppress(Exception):
                pub.undeclare()
        self._publishers.clear()
        self.session.close()


def vehicle_settings(config: EmulatorConfig, signing_key: bytes | None, wall_unix_ns: int) -> VehicleSettings:
    """The vehicle's boot settings from the emulator config (``wall_unix_ns``: UNIX time at sim t = 0)."""
    home = config.plant.home
    return VehicleSettings(
        system_id=config.system_id, component_id=config.component_id, airship=config.airship,
        command_timeout_s=config.command_timeout_s, recover_setpoints=config.recover_setpoints,
        max_abs_force_n=config.max_abs_force_n, home_lat_deg=home.lat_deg, home_lon_deg=home.lon_deg,
        home_alt_m=home.alt_m, rates_hz=config.telemetry.as_rates(), signing_key=signing_key,
        signing_link_id=config.signing_link_id, signing_timestamp0=vl.signing_timestamp(wall_unix_ns),
        unix_time_offset_ns=wall_unix_ns,
        sensors=frozenset(name for name in ("imu", "gps", "altimeter", "mag")
                          if getattr(config.plant.sensors, name).enabled),
    )


class Emulator:
    """Wires the plant, the vehicle, the socket and zenoh together; :meth:`run` is the loop."""

    def __init__(self, config: EmulatorConfig, link: Link, publisher: ZenohPublisher | None = None,
                 signing_key: bytes | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        config.validate()
        self.config = config
        self.link = link
        self.publisher = publisher
        self.clock = clock
        self.sim = PlantSimulator(config.plant, config.airship)
        self.vehicle = Vehicle(vehicle_settings(config, signing_key, time.time_ns()))
        self._model_revision = self.vehicle.model_revision
        self.vehicle.update_plant(self.sim.t_ns, self.sim.state, np.zeros(3), self.sim.motor_force_body_n,
                                  self.sim.ground_contact)
        self._stop = False
        self.counters: dict[str, int] = {"lockstep_timeouts": 0, "realtime_overruns": 0, "zenoh_errors": 0}
        self._publish_all = config.zenoh_publish_sensors
        self._next_status = 0.0
        self._period_ns = round(config.steps_per_control_period * self.sim.dt_s * 1e9)
        self._setpoints_seen = 0
        self._unanswered: dict[int, None] = {}
        """Lockstep: the periods (index k, from k · period) run on a timeout, no setpoint for them seen yet."""

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop = True

    # -- the loop

    def run(self) -> int:
        c = self.config
        log.info("emulator: system %d/%d on %s (local %s:%s), clock %s, physics %g Hz, zenoh %s",
                 c.system_id, c.component_id, c.link_url, *self.link.local_address, c.clock,
                 c.plant.physics_rate_hz,
                 "off" if self.publisher is None else f"on as {wire.key(c.vehicle_id, wire.ViconMarkers.TOPIC)}")
        self._next_status = self.clock()
        if c.clock == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime()
        self._status_line()
        log.info("emulator stopped at t=%.2f s", self.sim.t_s)
        return 0

    def _done(self) -> bool:
        d = self.config.duration_s
        return self._stop or (d is not None and self.sim.t_s >= d - 1e-9)

    def _run_realtime(self) -> None:
        dt = self.sim.dt_s
        self.link.send(self.vehicle.poll(self.sim.t_ns))
        t0 = self.clock() - self.sim.step_index * dt
        while not self._done():
            now = self.clock()
            due = int((now - t0) / dt) - self.sim.step_index
            if due * dt > MAX_REALTIME_LAG_S:
                self.counters["realtime_overruns"] += 1
                log.warning("emulator is %.2f s behind real time; dropping the lag", due * dt)
                t0 = now - self.sim.step_index * dt
                due = 1
            if due > 1:  # late (a stall): what arrived meanwhile is handled at its arrival
                self._catch_up(due, t0)
            elif due > 0:
                self._advance(due)
            self._maybe_status()
            deadline = t0 + (self.sim.step_index + 1) * dt
            self._service_until(deadline)

    def _catch_up(self, due: int, t0: float) -> None:
        """Run ``due`` missed physics steps, handing each datagram that waited in the socket to the
        vehicle at the step it arrived (so a clean link does not look lost to the failsafe clock and a
        setpoint sent during the stall applies from when it was sent)."""
        dt = self.sim.dt_s
        end = self.sim.step_index + due
        waiting = sorted(self.link.receive_all_stamped(), key=lambda item: item[1])
        for datagram, arrival in waiting:
            at = min(end, max(self.sim.step_index, math.ceil((arrival - t0) / dt - 1e-9)))
            if at > self.sim.step_index:
                self._advance(at - self.sim.step_index)
            self.link.send(self.vehicle.receive(datagram, self.sim.t_ns))
        if end > self.sim.step_index:
            self._advance(end - self.sim.step_index)

    def _run_lockstep(self) -> None:
        t_ns = self.sim.t_ns
        self.link.send(self.vehicle.poll(t_ns, exclude=(LOCAL_POSITION_NED_ID,))
                       + self.vehicle.emit(LOCAL_POSITION_NED_ID, t_ns))
        # a silent GCS (disarmed: no setpoints) gets about real-time pacing, not one period per timeout:
        # at 0.02 s periods and a 0.25 s timeout that was 0.08x real time, heartbeats 12 s apart on the
        # wall clock, and the bridge declared the link lost, so the station could never re-arm (soak)
        # (only once it has been silent for SILENT_TIMEOUTS_BEFORE_REALTIME timeouts in a row: a station
        # that is merely slow for a moment keeps one period per timeout, as before)
        periods_on_timeout = max(1, int(self.config.lockstep_wall_timeout_s / self.config.control_period_s))
        silent = 0
        while not self._done():
            answered = self._wait_for_setpoint()
            if self._stop:
                break
            silent = 0 if answered else silent + 1
            for _ in range(periods_on_timeout if silent > SILENT_TIMEOUTS_BEFORE_REALTIME else 1):
                self._run_period(answered)
                if self._done():
                    break
            self._maybe_status()

    def _run_period(self, answered: bool) -> None:
        """Lockstep: one control period of physics, noted as run on a timeout unless ``answered``."""
        if not answered:
            self._unanswered[round(self.sim.t_ns / self._period_ns)] = None
            while len(self._unanswered) > UNANSWERED_PERIODS_KEPT:
                del self._unanswered[next(iter(self._unanswered))]
        self._advance(self.config.steps_per_control_period, period_marker=True)

    def _wait_for_setpoint(self) -> bool:
        """Serve the link until a force setpoint answers (True, :meth:`_new_answer`) or the lockstep wall
        timeout (False)."""
        self._new_answer()  # (nothing arrives while a period runs; what came before answered the last wait)
        deadline = self.clock() + self.config.lockstep_wall_timeout_s
        while not self._stop:
            if self._new_answer():
                return True
            if self.clock() >= deadline:
                self.counters["lockstep_timeouts"] += 1
                return False
            self._service_until(deadline, stop_on_setpoint=True)
        return True

    def _new_answer(self) -> bool:
        """Lockstep: whether a setpoint that came since the last call starts the next period.

        Not one stamped (``time_boot_ms``, within half a period) at the start of a period this loop ran on a
        timeout: that is the station's late answer to that period. It is held like any setpoint, but it
        does not start the next one. Counted, it did (issue 15): the emulator then ran a period ahead of the
        station for the rest of the run, every command applied a period later, and how many periods it ran
        ahead was up to the wall clock at start-up (the bridge refuses setpoints until its link is up), so
        two lockstep runs differed. The bridge stamps a sim-clock station's command with its tick
        (bridge.mavlink_bridge); an unstamped setpoint (0) and any setpoint without a timeout before it
        count as before (so a station a period behind still paces it: the sim-clock station once was, on the IMU).
        """
        v = self.vehicle
        new = v.setpoint_count - self._setpoints_seen
        self._setpoints_seen = v.setpoint_count
        if new <= 0:
            return False
        if new > len(v.setpoint_stamps_ms):
            return True
        answered = False
        for ms in list(v.setpoint_stamps_ms)[-new:]:
            k = round(ms * 1_000_000 / self._period_ns)
            if ms != 0 and k in self._unanswered:
                del self._unanswered[k]
            else:
                answered = True
        return answered

    def _service_until(self, deadline: float, stop_on_setpoint: bool = False) -> None:
        """Handle datagrams until the wall-clock deadline (or the first setpoint if asked)."""
        before = self.vehicle.setpoint_count
        while not self._stop:
            remaining = deadline - self.clock()
            if remaining <= 0:
                return
            if not self.link.wait_readable(remaining):
                return
            for datagram in self.link.receive_all():
                self.link.send(self.vehicle.receive(datagram, self.sim.t_ns))
            if stop_on_setpoint and self.vehicle.setpoint_count != before:
                return

    def _advance(self, n_steps: int, period_marker: bool = False) -> None:
        """Hold the vehicle's force command for ``n_steps`` physics steps; feed, poll and publish per step.

        With ``period_marker`` the last message sent is a LOCAL_POSITION_NED stamped with the end time.
        """
        if self.vehicle.model_revision != self._model_revision:
            self.sim.model = AirshipModel(self.vehicle.airship)
            self._model_revision = self.vehicle.model_revision
            log.info("model parameters changed: plant rebuilt (revision %d)", self._model_revision)
        k0 = self.sim.step_index
        cmd = np.asarray(self.vehicle.force_command_body_n(self.sim.t_ns))
        chunk = self.sim.advance(cmd, n_steps)
        self._feed(chunk, k0, n_steps, period_marker)

    def _feed(self, chunk: SimChunk, k0: int, n_steps: int, period_marker: bool) -> None:
        dt = self.sim.dt_s
        msgs = chunk.messages
        j = 0
        out: list[bytes] = []
        for i in range(n_steps):
            t_ns = round((k0 + i + 1) * dt * 1e9)
            start = j
            while j < len(msgs) and msgs[j].stamp_ns <= t_ns:
                j += 1
            step_msgs = msgs[start:j] if i < n_steps - 1 else msgs[start:]
            last = i == n_steps - 1
            ground = self.sim.ground_contact if last else bool(chunk.x[i, 8] >= 0.0)
            self.vehicle.update_plant(t_ns, chunk.x[i], chunk.wind_ned_m_s[i], chunk.force_body_n[i], ground,
                                      step_msgs)
            if last and period_marker:
                out.extend(self.vehicle.poll(t_ns, exclude=(LOCAL_POSITION_NED_ID,)))
                out.extend(self.vehicle.emit(LOCAL_POSITION_NED_ID, t_ns))
            else:
                out.extend(self.vehicle.poll(t_ns))
            self._publish(step_msgs)
        self.link.send(coalesce(out) if self.config.clock == "lockstep" else out)

    def _publish(self, msgs: Iterable[Any]) -> None:
        if self.publisher is None:
            return
        for m in msgs:
            if isinstance(m, wire.ViconMarkers) or self._publish_all:
                try:
                    self.publisher.publish(m)
                except Exception as exc:  # zenoh errors must not stop the vehicle
                    self.counters["zenoh_errors"] += 1
                    if self.counters["zenoh_errors"] == 1:
                        log.warning("zenoh publish failed: %s (further ones are only counted)", exc)

    # -- status

    def _maybe_status(self) -> None:
        period = self.config.status_period_s
        if period <= 0:
            return
        now = self.clock()
        if now >= self._next_status:
            self._next_status = now + period
            self._status_line()

    def _status_line(self) -> None:
        v, x = self.vehicle, self.sim.state
        cmd = v.force_command_body_n(self.sim.t_ns)
        interesting = {k: n for k, n in v.counters.items()
                       if k not in ("rx_messages", "rx_datagrams", "tx_messages", "rx_heartbeats", "commands",
                                    "setpoints_accepted")}
        interesting.update({k: n for k, n in self.counters.items() if n})
        log.info("t=%.1fs %s%s pos NED=(%.2f, %.2f, %.2f) m yaw=%.0f° cmd=(%.1f, %.1f, %.1f) N rx=%d tx=%d "
                 "peers=%d %s", self.sim.t_s, "ARMED" if v.armed else "disarmed",
                 " FAILSAFE" if v.failsafe else "", x[6], x[7], x[8], math.degrees(x[11]), *cmd,
                 v.counters["rx_messages"], v.counters["tx_messages"], len(self.link.peers),
                 " ".join(f"{k}={n}" for k, n in sorted(interesting.items()))
                 + (f" link: {self.link.status()}" if getattr(self.link, "stream", False) else ""))


def run_emulator(config: EmulatorConfig) -> int:
    """Open the socket and zenoh, run until the duration or SIGINT/SIGTERM, close everything."""
    config.validate()
    key = None if config.signing_key_file is None else vl.load_signing_key(config.signing_key_file)
    link = open_link(config.link)
    publisher = None
    try:
        if config.zenoh_enabled:
            publisher = ZenohPublisher(config.vehicle_id, config.zenoh_mode, config.zenoh_connect, config.zenoh_listen,
                                       config.zenoh_config_file)
        emulator = Emulator(config, link, publisher, signing_key=key)

        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("signal %d: stopping", signum)
            emulator.stop()

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return emulator.run()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    finally:
        if publisher is not None:
            publisher.close()
        link.close()
