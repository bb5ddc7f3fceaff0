"""The operator's side of a running stack: one zenoh client session on a vehicle's key space.

:class:`OperatorClient` is what the demo, the soak bench and the end-to-end tests each had a copy of: it
subscribes to ``blimp/<vehicle>/<topic>`` (every topic by default), keeps the latest message of each wire type
with its wall arrival time, and publishes the operator topics (``operator/command``, ``operator/targets``) as
the web UI does. Subclasses (or an ``on_message`` callback) see every decoded message as it arrives, on the
zenoh callback thread, under :attr:`OperatorClient.lock`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from types import TracebackType
from typing import Any

from blimp import wire


class OperatorClient:
    """A zenoh client session watching ``blimp/<vehicle>/**`` (or ``topics``) and publishing as ``operator``."""

    def __init__(self, endpoint: str, vehicle: str, operator: str, topics: Iterable[str] = ("**",),
                 config_file: str | None = None,
                 on_message: Callable[[Any, float], None] | None = None) -> None:
        from blimp.zenoh_session import open_session

        self.vehicle = vehicle
        self.operator = operator
        self.lock = threading.Lock()
        self.latest: dict[type, tuple[float, Any]] = {}
        """Wire type -> (wall arrival time, epoch s; the latest message of that type)."""
        self.any_at = 0.0
        self._on_message = on_message
        self.session = open_session("client", connect=[endpoint], config_file=config_file)
        self.subscribers = [self.session.declare_subscriber(wire.key(vehicle, t), self._on_sample) for t in topics]
        self.cmd_pub = self.session.declare_publisher(wire.key(vehicle, wire.OperatorCommand.TOPIC))
        self.tgt_pub = self.session.declare_publisher(wire.key(vehicle, wire.OperatorTargets.TOPIC))

    def __enter__(self) -> OperatorClient:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _on_sample(self, sample: Any) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        now = time.time()
        with self.lock:
            self.any_at = now
            self.latest[type(msg)] = (now, msg)
            self.on_message(msg, now)

    def on_message(self, msg: Any, arrived: float) -> None:
        """Every decoded message (``arrived``: wall time, epoch s), under :attr:`lock`; calls ``on_message``."""
        if self._on_message is not None:
            self._on_message(msg, arrived)

    def get(self, cls: type) -> Any:
        """The latest message of ``cls`` (None if none arrived)."""
        with self.lock:
            got = self.latest.get(cls)
        return None if got is None else got[1]

    def arrived(self, cls: type) -> float:
        """Wall time (epoch s) of the latest message of ``cls`` (0 if none)."""
        with self.lock:
            got = self.latest.get(cls)
        return 0.0 if got is None else got[0]

    def put(self, msg: Any) -> None:
        """Publish an ``OperatorCommand`` or ``OperatorTargets`` built by the caller (e.g. a mission)."""
        pub = {wire.OperatorCommand: self.cmd_pub, wire.OperatorTargets: self.tgt_pub}[type(msg)]
        pub.put(wire.encode(msg))

    def command(self, action: str, argument: str = "") -> None:
        """``operator/command``: take_lock, arm, disarm, release_lock, ... as this operator."""
        self.put(wire.OperatorCommand(time.time_ns(), self.operator, action, argument))

    def targets(self, *points: tuple[float, float, float], yaws_rad: Sequence[float] | None = None,
                mode: str = "replace") -> None:
        """``operator/targets``: NED points (m), with their headings (rad; NaN: free, the default)."""
        yaws = tuple(yaws_rad) if yaws_rad is not None else tuple(math.nan for _ in points)
        self.put(wire.OperatorTargets(time.time_ns(), self.operator, mode, points, yaws))

    def close(self) -> None:
        for s in self.subscribers:
            s.undeclare()
        self.subscribers = []
        self.session.close()
