"""Replay inside the dashboard: an MCAP log read in-process drives the scene and plots (publishes nothing).

A thin loop over :mod:`blimp.flightlog` (``load_log`` reads the file, ``ReplayPlan`` says what is due when). The
messages the dashboard shows are decoded once when the log is opened; the scene's clock in replay
is the log's time (``log_time`` of the recorder, seconds), so staleness and trail fading follow the
recording, not the wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from blimp import wire
from blimp.flightlog import FlightLogError, ReplayPlan, load_log
from web.scene import DashboardState

LogReadError = FlightLogError
"""The log cannot be opened for replay; the text says why."""

SHOWN_TYPES = (wire.StateEstimate, wire.SupervisorStatus, wire.Reference, wire.ForceCommand, wire.VehicleStatus,
               wire.Advisory, wire.NedOrigin)
SHOWN_TOPICS = {cls.TOPIC: cls for cls in SHOWN_TYPES}

__all__ = ["LogReadError", "ReplaySession", "list_logs"]


def list_logs(log_dir: str | Path, limit: int = 200) -> list[Path]:
    """MCAP files under ``log_dir`` (recursively), newest first."""
    d = Path(log_dir)
    if not d.is_dir():
        return []
    files = sorted(d.rglob("*.mcap"), key=lambda p: p.stat().st_mtime, reverse=True)
    return files[:limit]


@dataclass
class _Item:
    t_s: float
    msg: object


class ReplaySession:
    """One opened log: its shown messages in time order and a plan (play, pause, speed, seek)."""

    def __init__(self, path: str | Path, vehicle_id: str, now_s: float, speed: float = 1.0) -> None:
        recorded = load_log(path)
        self.path = Path(path)
        prefix = wire.key(vehicle_id, "")
        self.items: list[_Item] = []
        self.skipped = 0
        for k, t_ns, payload in recorded:
            cls = SHOWN_TOPICS.get(k[len(prefix):]) if k.startswith(prefix) else None
            if cls is None:
                continue
            try:
                self.items.append(_Item(t_ns * 1e-9, wire.decode(payload, cls)))
            except wire.WireError:
                self.skipped += 1
        if not self.items:
            raise LogReadError(f"{path}: no dashboard messages for vehicle {vehicle_id!r} "
                               f"(topics: {', '.join(sorted(set(recorded.keys))[:8]) or 'none'})")
        self.plan = ReplayPlan([round(i.t_s * 1e9) for i in self.items], now_s, speed)
        self.plan.pause(now_s)

    @property
    def duration_s(self) -> float:
        return self.items[-1].t_s - self.items[0].t_s

    @property
    def start_s(self) -> float:
        return self.items[0].t_s

    def time_s(self, now_s: float) -> float:
        """Replay time (log seconds) now."""
        return self.plan.replay_time_ns(now_s) * 1e-9

    def offset_s(self, now_s: float) -> float:
        return self.time_s(now_s) - self.start_s

    @property
    def finished(self) -> bool:
        return self.plan.cursor >= len(self.items)

    def step(self, state: DashboardState, now_s: float) -> int:
        """Feed the messages due now into ``state``; returns how many."""
        due = self.plan.due(now_s)
        for i in due:
            item = self.items[i]
            state.on_message(item.msg, item.t_s)
        return len(due)

    def seek(self, state: DashboardState, offset_s: float, now_s: float, history_s: float = 30.0) -> None:
        """Jump to ``offset_s`` after the start: the state is rebuilt from the ``history_s`` before it."""
        offset_s = min(max(0.0, offset_s), self.duration_s)
        target = self.start_s + offset_s
        state.clear()
        for item in self.items:
            if item.t_s > target:
                break
            if item.t_s >= target - history_s:
                state.on_message(item.msg, item.t_s)
        self.plan.seek(round(target * 1e9) + 1, now_s)

    def play(self, now_s: float) -> None:
        if self.finished:
            return
        self.plan.resume(now_s)

    def pause(self, now_s: float) -> None:
        self.plan.pause(now_s)

    @property
    def paused(self) -> bool:
        return self.plan.clock.paused

    def set_speed(self, speed: float, now_s: float) -> None:
        if not speed > 0:
            raise ValueError(f"dashboard replay speed must be > 0, got {speed!r}")
        self.plan.set_speed(speed, now_s)
