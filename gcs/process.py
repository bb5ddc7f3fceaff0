"""The ground-station process: zenoh in, :class:`gcs.station.Station` at the control rate, zenoh out.

Zenoh callbacks (zenoh's own threads) only append ``(topic, payload, replay, arrival ns)`` to a
queue; one loop thread decodes, feeds the station and calls :meth:`Station.tick` each period.

Clocks:

* ``realtime``: the station clock is ``time.monotonic_ns``; ticks are paced by it, whatever arrives.
  So a silent VICON ages the estimate by wall time (the watchdog is the pacing itself).
* ``sim`` (lockstep runs): the station clock is the sensors' simulated time. It follows the VICON
  stamps plus one frame interval (a period's frames are stamped from its start to its end minus one
  frame, so its last frame completes it), and the IMU stamps (outdoors, and so that it keeps moving when
  VICON stops but the vehicle still talks): one control period behind them while VICON is at most a period
  behind the IMU (the IMU must not tick a period before its frames came), else plus one sample interval
  (like VICON), so that a tick's stamp is the period it answers (a lockstep emulator tells late answers by
  it). The loop ticks each time it crosses the next multiple of the control period, which the lockstep
  emulator waits for (the force command of that period). If no sensor sample arrives for
  ``sim_watchdog_s`` of wall time, the clock follows the wall clock, so the stale-estimate failsafe still
  fires. The vehicle status is re-fed every tick while it is younger
  than ``link_timeout_s`` of wall time (the bridge reports at about 2 Hz of wall time, which is many
  simulated seconds when lockstep runs fast). An operator message stamped in simulated time ahead of the
  clock (a stamp below :data:`SIM_STAMP_LIMIT_NS`; an operator's UNIX stamps are far above it) waits
  until the clock gets there and applies just before that tick, so a scripted mission acts at the same
  simulated instant run after run (``studies.lockstep_check``).
  With ``--repeatable`` (``ProcessOptions.repeatable``) two more things make a lockstep run repeat
  exactly (off by default: the start of tests/test_gcs_e2e.py's flight got slower with them, so that its
  link timed out once before arming; see docs/architecture.md). The tick of period k waits (up to
  :data:`SIM_GATE_WALL_S` of wall time) for the bridge's IMU sample that ends the period, when IMU samples
  flow: everything the bridge forwarded of the period (the vehicle's armed report, ...) came before it on
  the same session, and VICON, which comes straight from the emulator, would otherwise win or lose that
  race by chance. And a station that commands no force this tick (disarmed) sends a zero
  ``ForceCommand`` with controller "" (a pacing setpoint; a disarmed vehicle ignores it), so the lockstep
  emulator keeps in step with it instead of pacing itself on its wall-clock timeout.
"""

from __future__ import annotations

import collections
import contextlib
import heapq
import json
import logging
import math
import signal
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from blimp import wire
from blimp.wire import (
    AltimeterSample,
    ForceCommand,
    GpsFix,
    HomePosition,
    ImuSample,
    MagnetometerSample,
    OperatorCommand,
    OperatorTargets,
    VehicleCommand,
    VehicleStatus,
    ViconMarkers,
)
from blimp.zenoh_session import in_order, is_replay, open_session
from gcs.station import GcsConfig, Output, Station, make_station

log = logging.getLogger("gcs")

INPUTS: dict[str, type] = {
    ViconMarkers.TOPIC: ViconMarkers,
    ImuSample.TOPIC: ImuSample,
    GpsFix.TOPIC: GpsFix,
    AltimeterSample.TOPIC: AltimeterSample,
    MagnetometerSample.TOPIC: MagnetometerSample,
    VehicleStatus.TOPIC: VehicleStatus,
    HomePosition.TOPIC: HomePosition,
    OperatorTargets.TOPIC: OperatorTargets,
    OperatorCommand.TOPIC: OperatorCommand,
}


_COMMAND_TOPICS = (ForceCommand.TOPIC, VehicleCommand.TOPIC)

SIM_GATE_WALL_S = 1.0
"""Clock "sim": longest wall wait of a tick for the bridge's IMU sample that ends the period, s (as long as the
IMU counts as flowing: ``sim_watchdog_s``, 1 s by default; a loaded machine delayed it past 0.5 s)."""
SIM_STAMP_LIMIT_NS = 365 * 86_400 * 10**9
"""Clock "sim": operator stamps below this (a year) are simulated time, above it UNIX time (now)."""


@dataclass(frozen=True)
class ProcessOptions:
    """Process-level settings (the rest is :class:`gcs.station.GcsConfig`)."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    duration_s: float | None = None
    """Stop after this many seconds of the loop's clock (``blimp.cli_grammar.DURATION_HELP``): wall seconds with
    clock "realtime", station-clock (simulated) seconds from the first sensor sample with clock "sim"; None:
    until SIGINT/SIGTERM."""
    stats_out: str | None = None
    """Write the exit summary (step times, transitions, arrivals) to this JSON file."""
    status_period_s: float = 1.0
    zenoh_config: str | None = None
    """Zenoh JSON5 config file under the session (TLS, credentials; blimp.zenoh_session.session_config)."""
    repeatable: bool = False
    """Clock "sim": tick in an order that repeats run after run (``--repeatable``: the IMU gate and the
    pacing setpoints of the module docstring)."""


class _Inbox:
    """What the zenoh callbacks hand to the loop (deque append/popleft are atomic)."""

    def __init__(self) -> None:
        self.items: collections.deque[tuple[str, bytes, bool, int]] = collections.deque()
        self.wake = threading.Event()

    def callback(self, topic: str) -> Any:
        def on_sample(sample: Any) -> None:
            att = sample.attachment
            self.items.append((topic, sample.payload.to_bytes(), is_replay(None if att is None else att.to_bytes()),
                               time.monotonic_ns()))
            self.wake.set()
        return on_sample


class GcsProcess:
    """The loop (see the module docstring)."""

    def __init__(self, config: GcsConfig, options: ProcessOptions, station: Station | None = None) -> None:
        self.config = config
        self.options = options
        self.station = station or make_station(config, stopwatch=time.perf_counter)
        self.inbox = _Inbox()
        self._stop = threading.Event()
        self._session: Any = None
        self._publishers: dict[str, Any] = {}
        self._subscribers: list[Any] = []
        self.decode_errors: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.unpublished: list[Output] = []
        self.period_ns = round(1e9 / config.runner.rate_hz)
        self._vicon_lead_ns = round(config.sim_vicon_period_s * 1e9)
        # sim clock
        self._clock_ns: int | None = None
        self._first_clock_ns: int | None = None
        self._next_tick_ns: int | None = None
        self._last_sensor_wall = time.monotonic()
        self._last_sensor_clock_ns = 0
        self._status: VehicleStatus | None = None
        self._status_wall = -math.inf
        self.late_ticks = 0
        self._imu_stamp_ns = -1
        self._vicon_clock_ns = -1
        """Clock "sim": the latest VICON stamp plus its lead (where VICON has brought the clock)."""
        self._imu_interval_ns = 0
        self._imu_wall = -math.inf
        self._gate_since: float | None = None
        self._held: collections.deque[tuple[str, bytes, bool, int]] = collections.deque()
        self._scheduled: list[tuple[int, int, OperatorTargets | OperatorCommand]] = []
        """Clock "sim": operator messages stamped ahead of the clock (stamp, arrival order, message)."""

    def stop(self) -> None:
        self._stop.set()
        self.inbox.wake.set()

    # -- zenoh ------------------------------------------------------------------------------------

    def open(self) -> None:
        o = self.options
        self._session = open_session(o.mode, o.connect, o.listen, o.zenoh_config)
        vid = self.config.vehicle_id
        for topic in INPUTS:
            # one thread for all topics, in arrival order (blimp.zenoh_session.in_order)
            self._subscribers.append(self._session.declare_subscriber(wire.key(vid, topic),
                                                                      in_order(self.inbox.callback(topic))))

    def close(self) -> None:
        for s in [*self._subscribers, *self._publishers.values()]:
            with contextlib.suppress(Exception):
                s.undeclare()
        self._subscribers.clear()
        self._publishers.clear()
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None

    def publish(self, outputs: Iterable[Output]) -> None:
        if self._session is None:  # not opened (tests drive the loop without zenoh): keep what would go out
            self.unpublished.extend(outputs)
            return
        for topic, msg in outputs:
            pub = self._publishers.get(topic)
            if pub is None:
                pub = self._publishers[topic] = self._session.declare_publisher(wire.key(self.config.vehicle_id, topic))
            try:
                pub.put(msg if isinstance(msg, bytes) else wire.encode(msg))
                self.published[topic] = self.published.get(topic, 0) + 1
            except Exception as exc:  # a zenoh hiccup must not stop the loop
                log.warning("publish on %s failed: %s", topic, exc)

    # -- inputs -----------------------------------------------------------------------------------

    def _dispatch(self, topic: str, payload: bytes, replay: bool, rx_mono_ns: int) -> None:
        try:
            msg = wire.decode(payload, INPUTS[topic])
        except wire.WireError as exc:
            n = self.decode_errors[topic] = self.decode_errors.get(topic, 0) + 1
            if n == 1 or n % 100 == 0:
                log.warning("bad %s sample (%d so far): %s", topic, n, exc)
            return
        st = self.station
        sim = self.config.clock == "sim"
        if isinstance(msg, ViconMarkers | ImuSample):
            if sim:
                if isinstance(msg, ViconMarkers):
                    shift = self._vicon_lead_ns
                    self._vicon_clock_ns = max(self._vicon_clock_ns, msg.stamp_ns + shift)
                else:  # IMU (module docstring): one period behind while VICON drives the clock, else one
                    # sample interval ahead, so the period's last sample completes it; behind (outdoors and once
                    # VICON stopped, before issue 15), a tick answering the emulator's period k+1 was stamped k,
                    # a period the emulator may have run on a timeout: taken for a late answer to it, the
                    # emulator waited out its timeout every period (plant_emulator.process, _new_answer)
                    if msg.stamp_ns > self._imu_stamp_ns:
                        if self._imu_stamp_ns >= 0:
                            self._imu_interval_ns = msg.stamp_ns - self._imu_stamp_ns
                        self._imu_stamp_ns = msg.stamp_ns
                    self._imu_wall = time.monotonic()
                    drives = (self.config.estimator_source != "gps_imu"
                              and self._vicon_clock_ns >= msg.stamp_ns - self.period_ns)
                    shift = -self.period_ns if drives else min(self._imu_interval_ns, self.period_ns)
                self._advance_clock(msg.stamp_ns + shift)
                self._last_sensor_wall = time.monotonic()
            rx = msg.stamp_ns if sim else rx_mono_ns
            if isinstance(msg, ViconMarkers):
                st.on_vicon(msg, rx, replay)
            else:
                st.on_imu(msg, rx, replay)
            return
        now = self._now_ns() if sim else rx_mono_ns
        if isinstance(msg, GpsFix | AltimeterSample | MagnetometerSample):
            st.on_sensor(msg, msg.stamp_ns if sim else rx_mono_ns, replay)
            return
        if isinstance(msg, VehicleStatus):
            self._status, self._status_wall = msg, time.monotonic()
            st.on_vehicle_status(msg, now, replay)
        elif isinstance(msg, HomePosition):
            st.on_home(msg, now, replay)
        elif isinstance(msg, OperatorTargets | OperatorCommand):
            if sim and now < msg.stamp_ns < SIM_STAMP_LIMIT_NS:  # for a simulated instant still to come
                heapq.heappush(self._scheduled, (msg.stamp_ns, len(self._scheduled), msg))
                return
            self._operate(msg, now, replay)

    def _operate(self, msg: OperatorTargets | OperatorCommand, now: int, replay: bool = False) -> None:
        st = self.station
        if isinstance(msg, OperatorTargets):
            self.publish(st.on_targets(msg, now, replay))
        else:
            log.info("operator command %s %r from %r", msg.action, msg.argument, msg.operator)
            self.publish(st.on_command(msg, now, replay))

    def _elapsed_s(self, wall_s: float) -> float:
        """Seconds of the loop's own clock so far (``--duration``): wall, or sim since the first sensor sample."""
        if self.config.clock == "realtime":
            return wall_s
        if self._clock_ns is None or self._first_clock_ns is None:
            return 0.0
        return (self._clock_ns - self._first_clock_ns) * 1e-9

    def _now_ns(self) -> int:
        return self._clock_ns if self._clock_ns is not None else 0

    def _advance_clock(self, t_ns: int) -> None:
        if self._first_clock_ns is None:
            self._first_clock_ns = t_ns
        if self._clock_ns is None or t_ns > self._clock_ns:
            self._clock_ns = t_ns
            self._last_sensor_clock_ns = t_ns
        if self._next_tick_ns is None:  # the first tick after simulated time 0, whichever sensor came first
            self._next_tick_ns = max(-(-t_ns // self.period_ns) * self.period_ns, self.period_ns)

    def _drain(self) -> None:
        items = self.inbox.items
        if self.config.clock != "sim":
            while items:
                self._dispatch(*items.popleft())
            return
        held = self._held
        while items or (held and not self._tick_due()):
            if held and not self._tick_due():  # the tick ran: the VICON frames it waited behind, in order
                self._dispatch(*held.popleft())
            else:
                item = items.popleft()
                if item[0] == ViconMarkers.TOPIC and self._tick_due():
                    held.append(item)  # a tick waits for the bridge: later frames must not reach it first
                    continue
                self._dispatch(*item)
            self._sim_step()  # tick as soon as a sample crosses the period, before later samples

    def _tick_due(self) -> bool:
        """Clock "sim": a tick is due but waits (for the bridge's IMU sample ending its period)."""
        return self._next_tick_ns is not None and self._clock_ns is not None and self._clock_ns >= self._next_tick_ns

    # -- the loop ---------------------------------------------------------------------------------

    def _tick(self, now_ns: int) -> None:
        # the vehicle's commands first (their order kept): a lockstep emulator computes its next period
        # while the estimate, the Foxglove views and the status go out (about 0.3 ms per put on a busy machine)
        out = sorted(self.station.tick(now_ns), key=lambda o: o[0] not in _COMMAND_TOPICS)
        if (self.config.clock == "sim" and self.options.repeatable
                and not self.station.replay  # (a replayed stream commands nothing)
                and not any(topic == ForceCommand.TOPIC for topic, _ in out)):
            out.append((ForceCommand.TOPIC, ForceCommand(now_ns, (0.0, 0.0, 0.0), "", True)))  # pacing (docstring)
        self.publish(out)

    def _bridge_behind(self, t_ns: int, wall: float) -> bool:
        """Clock "sim": whether tick ``t_ns`` should still wait for the bridge's IMU sample ending its period."""
        live = (self.options.repeatable and wall - self._imu_wall <= self.config.sim_watchdog_s
                and self._imu_interval_ns > 0)
        imu, interval = self._imu_stamp_ns, self._imu_interval_ns
        # The period's last sample is stamped one interval before the period's end when samples come faster than
        # the periods: the plant stamps an IMU sample at the start of its physics step (100 Hz samples at 10 Hz
        # control: k·P + 10 ... k·P + 90 ms reach the station). The strict test alone waited for the next
        # period's first sample, which comes only after the lockstep emulator's 0.25 s timeout: a repeatable
        # 10 Hz soak ran at 0.78x real time, every other period timed out (issue 15). One sample a period or
        # fewer (50 Hz control): the strict test, as before.
        if not live or imu > t_ns - interval or (interval < self.period_ns and imu >= t_ns - interval):
            self._gate_since = None
            return False
        if self._gate_since is None:
            self._gate_since = wall
        if wall - self._gate_since > SIM_GATE_WALL_S:
            self._gate_since = None
            return False
        return True

    def run(self) -> int:
        start = time.monotonic()
        next_status = start + self.options.status_period_s
        d = self.options.duration_s
        if self.config.clock == "realtime":
            next_tick = time.monotonic_ns() + self.period_ns
        while not self._stop.is_set():
            wall = time.monotonic()
            if d is not None and self._elapsed_s(wall - start) >= d:
                break
            if wall >= next_status:
                next_status = wall + self.options.status_period_s
                self._status_line()
            if self.config.clock == "realtime":
                self.inbox.wake.clear()
                self._drain()
                now = time.monotonic_ns()
                if now >= next_tick:
                    self._tick(now)
                    next_tick += self.period_ns
                    if time.monotonic_ns() > next_tick:  # fell behind: skip, do not burst
                        self.late_ticks += 1
                        next_tick = time.monotonic_ns() + self.period_ns
                    continue
                self.inbox.wake.wait(max(0.0, min((next_tick - now) * 1e-9, 0.05)))
            else:
                self.inbox.wake.clear()
                self._drain()
                self._sim_step()
                if not self.inbox.items and not (self._held and not self._tick_due()):
                    self.inbox.wake.wait(0.02)
        self._status_line()
        return 0

    def _sim_step(self) -> None:
        wall = time.monotonic()
        if wall - self._last_sensor_wall > self.config.sim_watchdog_s and self._clock_ns is not None:
            # nothing from the sensors for a while: follow the wall clock so the failsafe fires
            self._clock_ns = max(self._clock_ns,
                                 self._last_sensor_clock_ns + round((wall - self._last_sensor_wall) * 1e9))
        if self._clock_ns is None or self._next_tick_ns is None:
            return
        while self._clock_ns >= self._next_tick_ns:
            t = self._next_tick_ns
            if self._bridge_behind(t, wall):
                return
            while self._scheduled and self._scheduled[0][0] <= t:
                stamp, _, msg = heapq.heappop(self._scheduled)
                self._operate(msg, stamp)
            if self._status is not None and wall - self._status_wall <= self.config.supervisor.link_timeout_s:
                self.station.on_vehicle_status(self._status, t)
            self._tick(t)
            self._next_tick_ns += self.period_ns

    def _status_line(self) -> None:
        snap = self.station.snapshot(self._now_ns() if self.config.clock == "sim" else time.monotonic_ns())
        log.info("gcs %s ctrl=%s ok=%s step med=%.2f ms misses=%d pos NED=(%.2f, %.2f, %.2f) age=%.2f s link=%s "
                 "lock=%s vicon=%d ticks=%d forces=%d%s%s%s", snap.state, snap.controller, snap.controller_ok,
                 snap.step_median_ms, snap.deadline_misses, *snap.position_ned_m, snap.estimate_age_s,
                 "up" if snap.link_up else "down", snap.lock_holder or "-", snap.stats.vicon_frames, snap.stats.ticks,
                 snap.stats.force_commands, " REPLAY" if snap.replay else "",
                 f" decode_errors={self.decode_errors}" if self.decode_errors else "",
                 f" ADVISORY: {snap.advisory}" if snap.advisory else "")

    def write_stats(self) -> None:
        if not self.options.stats_out:
            return
        summary = self.station.summary()
        summary.update(published=self.published, decode_errors=self.decode_errors, late_ticks=self.late_ticks,
                       clock=self.config.clock, rate_hz=self.config.runner.rate_hz)
        path = Path(self.options.stats_out)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=1, default=_json_default))
        tmp.replace(path)


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def run_gcs(config: GcsConfig, options: ProcessOptions, ready: Any = print) -> int:
    """Build the station, open zenoh, print the readiness line, loop until a signal or the duration."""
    stop_early = threading.Event()
    holder: list[GcsProcess] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop_early.set()
        for p in holder:
            p.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    try:
        proc = GcsProcess(config, options)  # builds and reviews the controllers (seconds for an MPC)
    except BaseException:
        for s, h in old.items():
            signal.signal(s, h)
        raise
    holder.append(proc)
    build_s = time.monotonic() - t0
    if stop_early.is_set():
        proc.stop()
    try:
        proc.open()
        r = proc.station.runner
        ready(f"gcs ready: vehicle {config.vehicle_id}, controller {r.active}, controllers "
              + ", ".join(f"{n}={r.reviews[n]}" for n in r.names)
              + f", rate {config.runner.rate_hz:g} Hz, clock {config.clock} (built in {build_s:.1f} s)", flush=True)
        return proc.run()
    finally:
        proc.close()
        proc.write_stats()
        log.info("gcs stopped: %s", json.dumps(proc.station.runner.step_time_stats_ms()))
        for s, h in old.items():
            signal.signal(s, h)
