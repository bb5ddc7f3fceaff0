"""Force arbitration: which force the station sends this tick, and the slew limit, in one pure piece.

The supervisor's decision and the vehicle's situation pick a :class:`ForceSource`; :func:`arbitrate`
turns the wanted force into the force to send. Every source but ``zero`` goes through the one slew
limit (``force_rate_limit_n_s`` × the control period, per axis, from the force applied now), so no
hand-over (controller switch, lift-off, hold, coast) can jump; ``zero`` (failsafe, disarm, e-stop)
cuts at once. Pure: arrays in, array out.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from blimp.frames import FloatArray


class ForceSource(StrEnum):
    """Where this tick's force comes from (the ``controller`` field of a ForceCommand for the non-controller ones)."""

    CONTROLLER = "controller"
    """The active controller's output (force-limited by the runner)."""
    LIFT_OFF = "lift_off"
    """Resting on the floor with the reference climbing: straight up, the hover trim's magnitude plus a margin."""
    SIT = "sit"
    """Resting on the floor, the reference not climbing: nothing."""
    COAST = "coast"
    """A brief unhealthy estimate (within the hold time): the force applied now."""
    TRIM = "trim"
    """The supervisor's hold: the hover trim force."""
    ZERO = "zero"
    """Failsafe, disarm, e-stop: zero at once."""
    NONE = "none"
    """Nothing is sent (disarmed)."""


def slew(wanted: FloatArray, applied: FloatArray, step_max_n: float) -> FloatArray:
    """``wanted`` moved at most ``step_max_n`` per axis from ``applied``."""
    a = np.asarray(applied, dtype=float)
    return np.asarray(np.clip(np.asarray(wanted, dtype=float), a - step_max_n, a + step_max_n), dtype=float)


def arbitrate(source: ForceSource, wanted: FloatArray | None, applied: FloatArray,
              step_max_n: float) -> FloatArray | None:
    """The force to send for ``source`` (None: send nothing); ``wanted`` is ignored for ZERO and NONE."""
    if source is ForceSource.NONE:
        return None
    if source is ForceSource.ZERO:
        return np.zeros(3)
    if wanted is None:
        raise ValueError(f"force source {source} needs a wanted force")
    return slew(wanted, applied, step_max_n)
