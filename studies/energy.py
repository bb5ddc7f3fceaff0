"""Energy at equal tracking error: each controller's front of ∫|F|dt against tracking error.

One design of a controller tracks a scenario with some error and spends some energy; a stiffer
design tracks better and usually spends more. Comparing one design of each controller compares two
points of two curves. So ``blimp scenario energy`` flies a sweep of designs per controller (the MPC's
input-move and input weights, the sliding-mode gains and boundary layer), and for each controller
keeps its *front*: ``E(e)``, the least energy any of its designs spends while tracking with an error
of at most ``e`` (no controller failures). Two controllers are compared on the errors both reach.

Tracking error: the root of the sum of the squared RMS errors of the scenario's outputs (m, and m/s
for the forward speed of the speed mode; the outputs are of similar size in these scenarios, so one
number is kept rather than a weighting nobody agreed on). Energy: ``∫|F|dt`` summed over the three
axes, N s (the harness's ``energy_total_n_s``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import TYPE_CHECKING, Any

from blimp.config import require
from blimp.params import AirshipParams
from controllers.base import Controller, ControllerFactory

if TYPE_CHECKING:
    from controllers.mpc import MpcConfig
    from controllers.smc import SmcConfig


@dataclass(frozen=True)
class Design:
    """One design of a controller in a sweep."""

    controller: str
    label: str
    build: ControllerFactory


@dataclass(frozen=True)
class FrontPoint:
    """What one design did on one scenario."""

    controller: str
    label: str
    error: float
    energy_n_s: float
    failures: int

    @property
    def usable(self) -> bool:
        """Counts for the front: no controller failures and a finite error."""
        return self.failures == 0 and math.isfinite(self.error)


MPC_MOVE_SCALES = (0.3, 1.0, 3.0, 10.0)
"""Multiples of the MPC's input-move weights in the sweep."""
MPC_INPUT_WEIGHTS = (0.0, 1.0)
"""The MPC's weight on the force's deviation from its steady-state target (thesis: 0)."""
SMC_GAIN_SCALES = (0.3, 0.5, 1.0, 2.0)
"""Multiples of the sliding-mode position surfaces' λ and ζ in the sweep."""
SMC_LAYER_SCALES = (1.0, 4.0)
"""Multiples of the sliding-mode boundary layers (thicker: smoother, less chatter)."""


def mpc_designs(params: AirshipParams, move_scales: Sequence[float] = MPC_MOVE_SCALES,
                input_weights: Sequence[float] = MPC_INPUT_WEIGHTS) -> list[Design]:
    """The MPC preset of the airframe with its move weights scaled and an input weight."""
    from controllers.mpc import MpcConfig

    base = MpcConfig.for_airframe(params)
    out = []
    for w in input_weights:
        for s in move_scales:
            fx, fy, fz = base.move_weights
            cfg = replace(base, move_weights=(fx * s, fy * s, fz * s), input_weight=w)
            out.append(Design("mpc", f"move x{s:g}, input {w:g}", partial(_mpc, cfg)))
    return out


def smc_designs(params: AirshipParams, gain_scales: Sequence[float] = SMC_GAIN_SCALES,
                layer_scales: Sequence[float] = SMC_LAYER_SCALES) -> list[Design]:
    """The tuned sliding-mode preset with its position surfaces' λ, ζ and its boundary layers scaled."""
    from controllers.smc import SmcConfig

    base = SmcConfig.tuned()
    out = []
    for b in layer_scales:
        for s in gain_scales:
            cfg = replace(base, lambda_position_1_s=base.lambda_position_1_s * s,
                          zeta_position_1_s=base.zeta_position_1_s * s,
                          boundary_layer_speed=base.boundary_layer_speed * b,
                          boundary_layer_position=base.boundary_layer_position * b,
                          boundary_layer_heading=base.boundary_layer_heading * b)
            out.append(Design("smc", f"gain x{s:g}, layer x{b:g}", partial(_smc, cfg)))
    return out


def _mpc(cfg: MpcConfig, params: AirshipParams) -> Controller:
    from controllers.mpc import mpc_from_config

    return mpc_from_config(cfg, params)


def _smc(cfg: SmcConfig, params: AirshipParams) -> Controller:
    from controllers.smc import SmcController

    return SmcController(cfg, params)


DESIGN_SWEEPS: dict[str, Callable[[AirshipParams], list[Design]]] = {"mpc": mpc_designs, "smc": smc_designs}
"""Controllers ``blimp scenario energy`` can sweep."""


def tracking_error(m: dict[str, Any]) -> float:
    """Root of the sum of squared RMS output errors of a run's metrics (see the module docstring)."""
    vals = [float(v["rms_error"]) for v in m["outputs"].values()]
    require(bool(vals), "the run's metrics have no outputs")
    return math.sqrt(sum(v * v for v in vals))


def point_of(design: Design, m: dict[str, Any]) -> FrontPoint:
    return FrontPoint(design.controller, design.label, tracking_error(m), float(m["forces"]["energy_total_n_s"]),
                      int(m["controller_failures"]))


def least_energy(points: Sequence[FrontPoint], error: float) -> FrontPoint | None:
    """The design spending least energy among those tracking within ``error`` without failures."""
    ok = [p for p in points if p.usable and p.error <= error]
    return min(ok, key=lambda p: p.energy_n_s, default=None)


def front(points: Sequence[FrontPoint]) -> list[FrontPoint]:
    """The designs on the front (none of the others both tracks better and spends less), by error."""
    ok = sorted((p for p in points if p.usable), key=lambda p: (p.error, p.energy_n_s))
    out: list[FrontPoint] = []
    for p in ok:
        if not out or p.energy_n_s < out[-1].energy_n_s:
            out.append(p)
    return out


def compare_at_equal_error(points: Sequence[FrontPoint], a: str, b: str) -> list[dict[str, Any]]:
    """``E_a(e)`` against ``E_b(e)`` at every front error from the best one both reach.

    Each row: the error bound, the least energy of each controller within it (and which design),
    and ``ratio`` = ``E_a / E_b``. Empty when one of them has no design without failures.
    """
    pa = [p for p in points if p.controller == a]
    pb = [p for p in points if p.controller == b]
    fa, fb = front(pa), front(pb)
    if not fa or not fb:
        return []
    floor = max(fa[0].error, fb[0].error)
    errors = sorted({floor, *(p.error for p in fa + fb if p.error >= floor)})
    rows = []
    for e in errors:
        ea, eb = least_energy(pa, e), least_energy(pb, e)
        assert ea is not None and eb is not None  # e >= both fronts' best errors
        rows.append({"error_max": e, a: ea.energy_n_s, b: eb.energy_n_s, f"{a}_design": ea.label,
                     f"{b}_design": eb.label, f"{a}_error": ea.error, f"{b}_error": eb.error,
                     "ratio": ea.energy_n_s / eb.energy_n_s})
    return rows
