"""Several controllers flown in turn, handed over bumplessly at given flight times."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from blimp.frames import FloatArray
from blimp.wire import StateEstimate
from controllers.base import Controller, ControlResult


class SwitchingController:
    """Flies a sequence of controllers, handing over at given flight times (a run-time switch, bumpless).

    ``segments``: ``(start_s, controller)`` pairs, the first starting at 0. At the first step at or
    after ``start_s`` (flight time summed from the ``dt_s`` of the steps: no clock) the next controller
    is ``reset`` with the force last commanded, so its first output continues from it; the result's
    diagnostics carry ``active_controller`` and, on the step of a switch, ``switched_from``.
    """

    def __init__(self, segments: list[tuple[float, Controller]]) -> None:
        if not segments or segments[0][0] != 0.0:
            raise ValueError("segments must start at 0 s")
        times = [t for t, _ in segments]
        if times != sorted(times) or len(set(times)) != len(times):
            raise ValueError(f"segment start times must increase, got {times}")
        self.segments = list(segments)
        self.name = "->".join(str(getattr(c, "name", type(c).__name__)) for _, c in segments)
        self._index = 0
        self._t_s = 0.0
        self._last_force = np.zeros(3)
        self.switch_times_s: list[float] = []

    @property
    def active(self) -> Controller:
        """The controller flying now."""
        return self.segments[self._index][1]

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        self._index = 0
        self._t_s = 0.0
        self.switch_times_s = []
        self._last_force = np.zeros(3) if force_body_n is None else np.asarray(force_body_n, dtype=float).copy()
        self.active.reset(force_body_n)

    def step(self, estimate: StateEstimate, reference: Any, dt_s: float) -> ControlResult:
        switched_from = None
        while self._index + 1 < len(self.segments) and self._t_s >= self.segments[self._index + 1][0] - 1e-9:
            switched_from = getattr(self.active, "name", "?")
            self._index += 1
            self.active.reset(self._last_force.copy())
            self.switch_times_s.append(self._t_s)
        result = self.active.step(estimate, reference, dt_s)
        if math.isfinite(dt_s) and dt_s > 0.0:
            self._t_s += dt_s
        if result.ok:
            self._last_force = np.asarray(result.force_body_n, dtype=float).copy()
        result.diagnostics["active_controller"] = getattr(self.active, "name", "?")
        if switched_from is not None:
            result.diagnostics["switched_from"] = switched_from
        return result
