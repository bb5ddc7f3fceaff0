"""Sliding-mode control of the blimp: thesis section 2.4 (eq. (40)-(53)) with the model's own dynamics.

Three sliding variables ``s`` (one per force axis) are driven to zero with the reaching law::

    ṡ_des = −ζ_eff · s − K · sat(s / Φ)

* ``ζ`` is the thesis's ζ (eq. (43), ``V̇ = −sᵀ ζ s``). A sampled law cannot apply ``ṡ = −150 s``
  at 10 Hz (ζ·dt = 15 > 2 overshoots the surface every period), so with ``discrete_reaching``
  (default) the exact discrete-time equivalent is used, ``ζ_eff = (1 − exp(−ζ dt)) / dt``.
* ``K sat(s/Φ)`` is the switching term that rejects model error and disturbances; ``Φ`` is the
  boundary layer against chattering (``Φ = 0``: the discontinuous ``K sign(s)`` of classic SMC).

Equivalent control (the thesis's ``D``/``G`` terms of eq. (47)-(51), taken here from the model
itself instead of being re-derived by hand): the model is affine in the force, ``ẋ = f(x, 0) + B F``
with ``B`` read off ``f`` by unit inputs, so every surface derivative is affine too,
``ṡ = a(x) + G(x) F``, and the law solves ``G F = ṡ_des − a``. ``F_eq = G⁻¹(−a)`` and
``F_sw = G⁻¹ ṡ_des`` are reported separately. The force is limited to ±5 N per axis; when the solve
asks for more, the force within the limits that comes closest to the desired surface rates (rows
normalised) is used instead of clipping each axis, which would break the decoupling.

Two surface designs (``SmcConfig.surface``):

``"thesis"`` — the thesis's surfaces (eq. (40)-(41); errors are output minus reference)::

    s_u = C · e_u                 forward air speed (speed mode)
    s_y = ė_y + λ · e_y           east (speed mode) / lateral (position mode)
    s_z = ė_z + λ · e_z           altitude
    s_a = ė_a + λ · e_a           position along the heading (position mode)
    s_ψ = ψ̇ + λ_ψ · wrap(ψ − ψ_d) heading (cruise, into the wind, toward the target, reference)

  ``[s_u, s_y|s_ψ, s_z]`` in speed mode and ``[s_a, s_y|s_ψ, s_z]`` in position mode; where the tail
  force serves both the lateral position and the heading the middle surface is their weighted sum
  (weights from the shared heading management, :func:`controllers.pid.steer`). Presets
  :meth:`SmcConfig.thesis` (C = 0.6, λ = 0.15, ζ = 8 and 150) and :meth:`SmcConfig.thesis_wind`
  (C = 4, the thesis's wind runs). Limitation: these surfaces constrain only the outputs, so the
  attitude is zero dynamics — the lightly damped roll and pitch pendulums in still air (a 2 m
  sideways step at the thesis's ζ rolls the hull over), and a pitch divergence (Munk moment, about
  0.4 1/s) in head winds above about 2.5 m/s, where they cannot hold station.

``"lqr"`` (default) — the LQR-optimal sliding surface ``s = Bᵀ P (x − x_trim)`` (Utkin & Young):
  ``P`` solves the Riccati equation of the model linearised at the trim of the current operating
  point (hover, the in-wind trim with the nose into the wind, or forward flight at ``u_ref``),
  ``x_trim`` is that trim with the reference position. On ``Bᵀ P x = 0`` the Lyapunov function
  ``xᵀ P x`` decreases at ``−xᵀ Q x``, so the sliding motion — attitude included — is stable by
  construction. The design is computed in the frame of the desired heading (the model is invariant
  to a rotation about the vertical) and cached per operating point (wind and speed rounded to
  ``trim_resolution_m_s``). Position mode drops the heading from the design while the heading is
  free (still air, near the target); speed mode drops the north position (it is not regulated).
  The design is augmented with the integrals of the along (speed mode: ``u``) and down errors, so a
  model error such as a heavier hull leaves no steady-state error (integral sliding surface; the
  integrals stop while the forces saturate). Position and heading errors enter the surface bounded
  (``max_position_error_m``, ``steering.max_heading_error_deg``), so big moves and turns go at a
  bounded rate instead of saturating the forces. Head winds of about 2.4-2.8 m/s have no trim that
  holds the position within ±5 N (the hover trim's nose-down branch ends, a level-hull branch takes
  over above about 2.85 m/s); there the design of the nearest wind that has one is flown; about
  8.35 m/s is the most any trim allows within ±5 N.

Bumpless switching: after ``reset(F)`` the output is ``law + (F − law₀)·exp(−t/bumpless_time_s)``,
so the first output is exactly ``F`` and the difference decays smoothly.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import scipy.linalg
from scipy.optimize import lsq_linear

from blimp.config import require
from blimp.frames import FloatArray, R_world_body
from blimp.linearize import linearize, trim
from blimp.model import ID, IE, IN, IU, IYAW, N_STATES, AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference, StateEstimate
from controllers.base import ControlResult, check_inputs, invalid, model_state, wind_of
from controllers.pid import (
    H_HOLD,
    H_TARGET,
    HEADING_MODES,
    MODE_SPEED,
    S_MAX_HEAD_ERR,
    SteeringConfig,
    reference_vector,
    steer,
    wrap_pi,
)

SURFACES = ("thesis", "lqr")
_PID_STEERING_NOSE_FIRST = SteeringConfig(tail_into_wind=False)
"""The PID's heading management with the nose (not the tail) into the wind, as the thesis assumes."""


@dataclass(frozen=True)
class SmcConfig:
    """Sliding-mode settings (loadable from TOML with ``blimp.config``)."""

    surface: str = "lqr"
    """"lqr" (LQR-optimal surface at the operating point's trim) or "thesis" (thesis eq. (41))."""
    # --- thesis surfaces
    c_speed: float = 0.6
    """Thesis ``C``: speed surface ``s_u = C e_u`` (0.6; 4 in the thesis's wind runs)."""
    lambda_position_1_s: float = 0.15
    """Thesis ``λ``: position surfaces ``s = ė + λ e``, 1/s (the sliding error decays with e^(−λt))."""
    zeta_speed_1_s: float = 8.0
    """Thesis ``ζ`` of the speed surface, 1/s."""
    zeta_position_1_s: float = 150.0
    """Thesis ``ζ`` of the position surfaces, 1/s."""
    thesis_max_position_error_m: float = math.inf
    """Position errors the thesis surfaces act on are limited to this, m (inf: no limit, as in the thesis;
    a limit makes a big move go at about ``λ·limit`` m/s instead of saturating the forces)."""
    lambda_heading_1_s: float = 0.8
    """Heading surface ``s_ψ = ψ̇ + λ_ψ e_ψ``, 1/s (not in the thesis: its blimp had no heading loop)."""
    zeta_heading_1_s: float = 3.0
    """Reaching rate of the heading surface, 1/s."""
    heading_weight_m_rad: float = 1.0
    """Scale of the heading surface where it is summed with the lateral one, m/rad."""
    switching_gain_speed: float = 0.02
    """``K`` of the speed surface (units of ``ṡ_u``: C·m/s²)."""
    switching_gain_position: float = 0.02
    """``K`` of the position surfaces, m/s²."""
    switching_gain_heading: float = 0.02
    """``K`` of the heading surface, rad/s²."""
    boundary_layer_speed: float = 0.05
    """``Φ`` of the speed surface (units of ``s_u``; 0: discontinuous switching)."""
    boundary_layer_position: float = 0.05
    """``Φ`` of the position surfaces, m/s (0: discontinuous switching)."""
    boundary_layer_heading: float = 0.05
    """``Φ`` of the heading surface, rad/s (0: discontinuous switching)."""
    # --- LQR surfaces
    lqr_state_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 10.0, 10.0, 10.0, 10.0, 1.0, 10.0, 10.0, 10.0, 1.0)
    """Diagonal of ``Q`` over the 12 model states (u v w p q r north east down roll pitch yaw), in the
    frame of the desired heading (so "east" is the lateral position). The light lateral and heading
    weights matter in still air and light wind, where the tail force moves the hull sideways and yaws
    it in a fixed ratio (the two are nearly uncontrollable together): heavier weights make the surface
    demand bang-bang tail force there."""
    lqr_input_weight: float = 1.0
    """``R = r I`` on the three forces."""
    lqr_integral_weights: tuple[float, float, float] = (0.1, 0.0, 0.1)
    """``Q`` weights of the integrals of the along (speed mode: ``u``), lateral and down errors, which
    augment the design so that a steady disturbance or model error (a 5 % heavier hull doubles the net
    weight) leaves no steady-state error; 0 leaves that integral out. No lateral integral by default:
    in still air it makes sideways steps overshoot (the tail force moves and yaws the
    hull in a fixed ratio)."""
    lqr_integral_limit_m_s: float = 10.0
    """Bound on each error integral, m s (anti-windup; the integrals also stop while saturated)."""
    zeta_lqr_1_s: float = 2.0
    """Reaching rate of the LQR surfaces, 1/s."""
    switching_gain_lqr: float = 0.05
    """``K`` of the LQR surfaces (units of ``ṡ``)."""
    boundary_layer_lqr: float = 0.05
    """``Φ`` of the LQR surfaces (units of ``s``; 0: discontinuous switching)."""
    max_position_error_m: float = 2.0
    """Position errors the LQR surface acts on are limited to this per axis, m (larger moves then go at
    a bounded speed instead of saturating the forces, which would excite the roll and pitch modes)."""
    trim_resolution_m_s: float = 0.1
    """Wind and speed are rounded to this for the cached surface designs, m/s."""
    # --- common
    roll_damping_n_s_rad: float = 0.0
    """Roll damper added to the tail force, N/(rad/s) (the PID's stability augmentation: the roll pendulum
    is zero dynamics of the thesis surfaces and almost undamped; 0: off, as in the thesis)."""
    pitch_damping_n_s_rad: float = 0.0
    """Pitch damper added against the pitch rate to the forward force, N/(rad/s) (0: off, as in the thesis)."""
    output_filter_s: float = 0.0
    """Time constant of a first-order low-pass on the law's force (before the limits), s (0: off). The
    equivalent control differentiates nothing but acts on the estimated rates and velocities through the
    model's Coriolis and damping terms, so VICON noise reaches the force unfiltered without it."""
    rate_filter_s: float = 0.0
    """Thesis surfaces: time constant of a first-order low-pass on the estimated velocities and rates
    the surfaces and the equivalent control use, s (0: the raw estimate)."""
    wind_filter_s: float = 0.0
    """Time constant of a low-pass on the wind estimate the law uses, s (0: off; the VICON-only wind
    observer is noisy, and the equivalent control and the into-wind heading follow it)."""
    discrete_reaching: bool = True
    """Use ``ζ_eff = (1 − e^(−ζ dt))/dt`` (see the module docstring); False: ζ as given."""
    force_limit_n: tuple[float, float, float] = (5.0, 5.0, 5.0)
    """Output saturation per body axis, ±N."""
    bumpless_time_s: float = 1.0
    """Decay time of the offset that makes a switch onto this controller bumpless, s."""
    steering: SteeringConfig = field(default_factory=lambda: SteeringConfig(crab_rad_per_m=0.0,
                                                                           max_heading_error_deg=20.0,
                                                                           tail_into_wind=False))
    """Heading management (the PID's rules: reference yaw, into the wind, toward the target, hold). No
    crab angle by default: the LQR surface regulates the lateral position itself; heading errors
    limited to 20° (the thesis presets use the PID's steering)."""

    @staticmethod
    def thesis() -> SmcConfig:
        """The thesis's surfaces and values (section 3.2): C = 0.6, λ = 0.15, ζ = 8 and 150."""
        return SmcConfig(surface="thesis", steering=_PID_STEERING_NOSE_FIRST)

    @staticmethod
    def tuned() -> SmcConfig:
        """The thesis's surfaces made to fly our scenarios (what ``blimp scenario --controller smc`` flies).

        Changed from :meth:`thesis` (tuned by hand, see docs/controllers.md): λ = 0.3 (an error time
        constant of 3.3 s on the surface instead of the thesis's 6.7 s), ζ = 3 on the position surfaces
        and 2 on the speed surface (ζ = 150 is dead-beat at 10 Hz and saturates on every step), a gentler
        heading surface (ζ_ψ = 1, λ_ψ = 0.4: stiffer ones make the tail force chatter on the estimate's
        yaw-rate noise), the PID's roll and pitch dampers (the attitude is zero dynamics of these
        surfaces), a 0.1 s low-pass on the estimated velocities and rates, a 3 s one on the wind estimate
        and a 0.6 m/s into-wind threshold (the VICON estimate is noisy, and its wind observer more so),
        and in a wind the hull's axis kept in the air flow past guidance's moving reference rather than along
        its ground track (``SteeringConfig.wind_before_track``; ``blimp campaign
        config/campaigns/indoor.toml --flights 20 --controllers smc``: 19 of 20 flights and 55 of 56 targets,
        against 14 and 48 with the track first).
        """
        return replace(SmcConfig.thesis(), lambda_position_1_s=0.3, zeta_position_1_s=3.0, zeta_speed_1_s=2.0,
                       zeta_heading_1_s=1.0, lambda_heading_1_s=0.4,
                       roll_damping_n_s_rad=10.0, pitch_damping_n_s_rad=5.0, wind_filter_s=3.0,
                       rate_filter_s=0.1, steering=replace(_PID_STEERING_NOSE_FIRST, into_wind_min_m_s=0.6,
                                                           wind_before_track=True, max_heading_error_deg=30.0))

    @staticmethod
    def thesis_wind() -> SmcConfig:
        """The thesis's wind runs: C raised to 4 (section 3.2, Figs. 16-17)."""
        return replace(SmcConfig.thesis(), c_speed=4.0)

    def validate(self) -> None:
        require(self.surface in SURFACES, f"surface must be one of {SURFACES}, got {self.surface!r}")
        for name in ("c_speed", "lambda_position_1_s", "zeta_speed_1_s", "zeta_position_1_s", "lambda_heading_1_s",
                     "zeta_heading_1_s", "heading_weight_m_rad", "bumpless_time_s", "lqr_input_weight",
                     "zeta_lqr_1_s", "trim_resolution_m_s", "max_position_error_m", "lqr_integral_limit_m_s"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0.0, f"{name} must be finite and > 0, got {v!r}")
        require(self.thesis_max_position_error_m > 0.0,
                f"thesis_max_position_error_m must be > 0 (inf: no limit), got {self.thesis_max_position_error_m!r}")
        for name in ("switching_gain_speed", "switching_gain_position", "switching_gain_heading",
                     "boundary_layer_speed", "boundary_layer_position", "boundary_layer_heading",
                     "switching_gain_lqr", "boundary_layer_lqr", "roll_damping_n_s_rad",
                     "pitch_damping_n_s_rad", "wind_filter_s", "output_filter_s",
                     "rate_filter_s"):
            v = getattr(self, name)
            require(math.isfinite(v) and v >= 0.0, f"{name} must be finite and >= 0, got {v!r}")
        require(len(self.lqr_integral_weights) == 3
                and all(math.isfinite(q) and q >= 0.0 for q in self.lqr_integral_weights),
                f"lqr_integral_weights must be 3 finite values >= 0, got {self.lqr_integral_weights!r}")
        require(len(self.lqr_state_weights) == N_STATES
                and all(math.isfinite(q) and q >= 0.0 for q in self.lqr_state_weights),
                f"lqr_state_weights must be {N_STATES} finite values >= 0, got {self.lqr_state_weights!r}")
        require(all(math.isfinite(f) and f > 0.0 for f in self.force_limit_n),
                f"force_limit_n must be finite and > 0, got {self.force_limit_n!r}")
        try:
            self.steering.validate()
        except ValueError as exc:
            raise ValueError(f"steering.{exc}") from None


def _bounded(error: float, rate: float, limit: float) -> tuple[float, float]:
    """``(error, its rate)`` with the error limited to ±``limit`` (a clipped error is constant: rate 0)."""
    if abs(error) <= limit:
        return error, rate
    return math.copysign(limit, error), 0.0


def _switch(s: FloatArray, gain: FloatArray, layer: FloatArray) -> FloatArray:
    """``K sat(s/Φ)`` per surface, ``K sign(s)`` where ``Φ = 0``."""
    out = np.empty_like(s)
    for i in range(s.shape[0]):
        if layer[i] <= 0.0:
            out[i] = gain[i] * np.sign(s[i])
        else:
            out[i] = gain[i] * min(1.0, max(-1.0, s[i] / layer[i]))
    return out


class _Surfaces(NamedTuple):
    """Sliding variables and their affine dynamics ``ṡ = a + G F``, with the reaching parameters."""

    s: FloatArray
    a: FloatArray
    G: FloatArray
    zeta: FloatArray
    gain: FloatArray
    layer: FloatArray
    extra: dict[str, object]


@dataclass(frozen=True)
class _Design:
    """A cached LQR surface: trim state and force, and ``S = Bᵀ P`` (3 × 12)."""

    x_trim: FloatArray
    u_trim: FloatArray
    S: FloatArray
    S_z: FloatArray
    """Surface weights of the error integrals (3 × 3)."""
    C_z: FloatArray
    """Which state errors are integrated (3 × 12): along (or u), lateral, down."""
    free_heading: bool
    """True when the heading is left out of the design (its column of ``S`` is zero)."""


def _rotate_z(v: FloatArray, yaw: float) -> FloatArray:
    """World NED vector expressed in the frame turned by ``yaw`` about the vertical."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


class SmcController:
    """The sliding-mode law behind the :class:`controllers.base.Controller` interface."""

    name = "smc"

    def __init__(self, config: SmcConfig = SmcConfig(), params: AirshipParams = THESIS_BLIMP) -> None:
        config.validate()
        self.config = config
        self.model = AirshipModel(params)
        self._steer_vec = config.steering.vector()
        self._limit = np.asarray(config.force_limit_n, dtype=float)
        self._steer_state = np.array([-1.0, 0.0])
        self._steer_out = np.zeros(6)
        self._pending: FloatArray | None = None
        self._offset = np.zeros(3)
        self._last_output: FloatArray | None = None
        """The last force sent and its heading mode: a bumpless offset is re-based when the mode changes."""
        self._last_hmode = -1
        self._zero3 = np.zeros(3)
        self._designs: OrderedDict[tuple[float, ...], _Design | str] = OrderedDict()
        self._integral = np.zeros(3)
        self._z_dot_world = np.zeros(3)
        self._integral_mode = -1
        self._design_note = ""
        self._wind_lp: FloatArray | None = None
        self._law_lp: FloatArray | None = None
        self._nu_lp: FloatArray | None = None

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        """Forget history; with ``force_body_n`` the first output equals it (bumpless switching)."""
        self._steer_state[:] = (-1.0, 0.0)
        self._offset[:] = 0.0
        self._pending = None
        self._last_output = None
        self._last_hmode = -1
        self._integral[:] = 0.0
        self._integral_mode = -1
        self._wind_lp = None
        self._law_lp = None
        self._nu_lp = None
        if force_body_n is not None:
            f = np.asarray(force_body_n, dtype=float).reshape(3)
            if not np.all(np.isfinite(f)) or np.any(np.abs(f) > self._limit):
                raise ValueError(f"bumpless reset needs a finite force within the limits, got {f}")
            self._pending = f.copy()

    def _filtered_wind(self, wind: FloatArray, dt_s: float) -> FloatArray:
        """The wind estimate low-passed with ``wind_filter_s`` (the first one passes through)."""
        tau = self.config.wind_filter_s
        if self._wind_lp is None or tau <= 0.0:
            self._wind_lp = wind.copy()
        else:
            self._wind_lp = self._wind_lp + dt_s / (tau + dt_s) * (wind - self._wind_lp)
        return self._wind_lp.copy()

    def _zeta(self, zeta: FloatArray, dt: float) -> FloatArray:
        if self.config.discrete_reaching:
            return (1.0 - np.exp(-zeta * dt)) / dt
        return zeta

    def _affine(self, x: FloatArray, wind: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``f(x, 0)`` and ``B`` with ``ẋ = f(x, 0) + B F`` (exact: the model is affine in F)."""
        f0 = self.model.f(x, self._zero3, wind)
        B = np.empty((N_STATES, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1.0
            B[:, j] = self.model.f(x, e, wind) - f0
        return f0, B

    # ------------------------------------------------------------------------------------------
    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        reason = check_inputs(estimate, reference, dt_s)
        if reason is not None:
            return invalid(reason)
        x = model_state(estimate)
        wind = self._filtered_wind(wind_of(estimate), dt_s)
        v_ground = np.asarray(estimate.velocity_ned_m_s, dtype=float)
        tau_nu = self.config.rate_filter_s
        if tau_nu > 0.0 and self.config.surface == "thesis":
            # the VICON estimate's velocities and rates are noisy and these surfaces act on them at a
            # high gain: a first-order filter, as the PID's on its derivative terms
            nu = np.concatenate([x[0:6], v_ground])
            if self._nu_lp is None:
                self._nu_lp = nu.copy()
            else:
                self._nu_lp = self._nu_lp + dt_s / (tau_nu + dt_s) * (nu - self._nu_lp)
            x = x.copy()
            x[0:6] = self._nu_lp[0:6]
            v_ground = self._nu_lp[6:9].copy()
        mode, ref = reference_vector(reference)
        steer_state = self._steer_state.copy()
        steer(mode, ref, x, wind, self._steer_vec, steer_state, self._steer_out)
        hmode = int(self._steer_out[0])
        if mode != self._integral_mode:
            self._integral[:] = 0.0  # the integrals of one reference mode mean nothing in the other
        self._z_dot_world[:] = 0.0
        if self.config.surface == "thesis":
            out = self._thesis_surfaces(x, wind, v_ground, mode, ref, hmode)
        else:
            out = self._lqr_surfaces(x, wind, mode, ref, hmode)
            if isinstance(out, str):
                # no LQR design anywhere near this operating point: the thesis surfaces need no trim
                note = out
                out = self._thesis_surfaces(x, wind, np.asarray(estimate.velocity_ned_m_s, dtype=float), mode, ref,
                                            hmode)
                self._design_note = f"{note}; flying the thesis surfaces"
        if isinstance(out, str):  # pragma: no cover - the thesis surfaces always exist
            return invalid(out)
        s, a, G, zeta, gain, layer, extra = out
        s_dot_des = -self._zeta(zeta, dt_s) * s - _switch(s, gain, layer)
        cond = float(np.linalg.cond(G))
        if math.isfinite(cond) and cond <= 1e10:
            f_eq = np.linalg.solve(G, -a)
            f_sw = np.linalg.solve(G, s_dot_des)
        else:
            # a surface the forces cannot move (e.g. a heading weight of 0 at a singular attitude): the
            # least-squares force, so the other surfaces are still served
            f_eq = np.linalg.lstsq(G, -a, rcond=1e-10)[0]
            f_sw = np.linalg.lstsq(G, s_dot_des, rcond=1e-10)[0]
        law = f_eq + f_sw
        damper = np.array([-self.config.pitch_damping_n_s_rad * x[4], self.config.roll_damping_n_s_rad * x[3], 0.0])
        law = law + damper
        tau_out = self.config.output_filter_s
        if tau_out > 0.0 and self._law_lp is not None:
            law = self._law_lp + dt_s / (tau_out + dt_s) * (law - self._law_lp)
        offset = self._pending - law if self._pending is not None else self._offset
        if (self._pending is None and self._last_output is not None and hmode != self._last_hmode
                and np.any(np.abs(offset) > 1e-3)):
            # the heading mode changed while a reset's offset still decays: that offset was taken against
            # the other mode's law (tens of newtons apart when one mixes heading and lateral surfaces, e.g.
            # the arming heading hold, then the operator's first target a step later); re-base it on this
            # law so the output stays continuous instead of saturating for the rest of the window
            offset = self._last_output - law
        want = law + offset
        saturated = bool(np.any(np.abs(want) > self._limit))
        if saturated:
            # the force within the limits closest to the desired surface rates (rows normalised, so no
            # surface dominates by its units); clipping each axis would break the decoupling
            norms = np.linalg.norm(G, axis=1)
            norms[norms == 0.0] = 1.0
            sol = lsq_linear(G / norms[:, None], (G @ want) / norms, bounds=(-self._limit, self._limit),
                             method="bvls")
            force = np.clip(sol.x, -self._limit, self._limit)
        else:
            force = want
        if not np.all(np.isfinite(force)):
            return invalid("smc: non-finite output")
        self._pending = None
        self._last_output = force.copy()
        self._last_hmode = hmode
        self._law_lp = law.copy()
        self._offset = offset * math.exp(-dt_s / self.config.bumpless_time_s)
        self._steer_state = steer_state
        if not saturated:  # conditional integration: no windup while the forces are at their limits
            zmax = self.config.lqr_integral_limit_m_s
            self._integral = np.clip(self._integral + dt_s * self._z_dot_world, -zmax, zmax)
        self._integral_mode = mode
        diagnostics = {
            "surface_kind": self.config.surface,
            "surfaces": [float(v) for v in s],
            "surface_rates_desired": [float(v) for v in s_dot_des],
            "equivalent_force_body_n": [float(v) for v in f_eq],
            "switching_force_body_n": [float(v) for v in f_sw],
            "bumpless_offset_n": [float(v) for v in offset],
            "yaw_setpoint_rad": float(self._steer_out[1]),
            "heading_mode": HEADING_MODES[hmode],
            "surface_matrix_condition": cond,
            "saturated": saturated,
            "design_fallback": self._design_note,
            **extra,
        }
        return ControlResult(force, True, "ok" if not self._design_note else "ok (design fallback)",
                             diagnostics=diagnostics)

    # ------------------------------------------------------------------------------------------
    def _thesis_surfaces(self, x: FloatArray, wind: FloatArray, v_g: FloatArray, mode: int, ref: FloatArray,
                         hmode: int) -> _Surfaces | str:
        """Thesis eq. (41) surfaces plus the heading surface."""
        cfg = self.config
        yaw_d, sigma, w_lat = float(self._steer_out[1]), float(self._steer_out[2]), float(self._steer_out[3])
        if mode != MODE_SPEED:  # position errors move with the reference's own velocity (feed-forward)
            v_g = v_g - np.where(np.isfinite(ref[4:7]), ref[4:7], 0.0)
        f0, B = self._affine(x, wind)
        roll, pitch, yaw = x[9], x[10], x[11]
        R = R_world_body(roll, pitch, yaw)
        v_air, omega = x[0:3], x[3:6]
        acc0 = R @ (f0[0:3] + np.cross(omega, v_air))  # ground acceleration, world NED (steady wind)
        acc_b = R @ B[0:3, :]
        sf, cf = math.sin(roll), math.cos(roll)
        st, ct = math.sin(pitch), math.cos(pitch)
        q, r = omega[1], omega[2]
        yaw_rate = (q * sf + r * cf) / ct
        roll_rate, pitch_rate = f0[9], f0[10]  # Euler rates do not depend on the force
        yaw_acc0 = ((f0[4] * sf + f0[5] * cf) / ct + (q * cf - r * sf) * roll_rate / ct
                    + (q * sf + r * cf) * st * pitch_rate / (ct * ct))
        yaw_acc_b = (B[4, :] * sf + B[5, :] * cf) / ct
        lam = cfg.lambda_position_1_s
        emax = cfg.thesis_max_position_error_m
        s = np.zeros(3)
        a = np.zeros(3)
        G = np.zeros((3, 3))
        zp, kp, fp = cfg.zeta_position_1_s, cfg.switching_gain_position, cfg.boundary_layer_position
        zeta = np.array([zp, zp, zp])
        gain = np.array([kp, kp, kp])
        layer = np.array([fp, fp, fp])
        # altitude (third row)
        climb = -v_g[2]
        e_z, r_z = _bounded(-x[8] - ref[2], climb, emax)
        s[2] = climb + lam * e_z
        a[2] = -acc0[2] + lam * r_z
        G[2] = -acc_b[2]
        # heading surface
        # bounded like the LQR surface's (steering.max_heading_error_deg): a large turn goes at a bounded rate
        e_psi, r_psi = _bounded(float(wrap_pi(yaw - yaw_d)), yaw_rate, float(self._steer_vec[S_MAX_HEAD_ERR]))
        s_psi = yaw_rate + cfg.lambda_heading_1_s * e_psi
        a_psi = yaw_acc0 + cfg.lambda_heading_1_s * r_psi
        if mode == MODE_SPEED:
            s[0] = cfg.c_speed * (x[0] - ref[0])
            a[0] = cfg.c_speed * f0[0]
            G[0] = cfg.c_speed * B[0]
            zeta[0], gain[0], layer[0] = cfg.zeta_speed_1_s, cfg.switching_gain_speed, cfg.boundary_layer_speed
            e_y = x[7] - ref[1]
            e_y, r_y = _bounded(e_y, v_g[1], emax)
            s_lat, a_lat, G_lat = v_g[1] + lam * e_y, acc0[1] + lam * r_y, acc_b[1]
            w = 1.0 - sigma
        else:
            cp, sp = math.cos(yaw), math.sin(yaw)
            d_n, d_e = x[6] - ref[0], x[7] - ref[1]
            va = cp * v_g[0] + sp * v_g[1]
            e_a, r_a = _bounded(cp * d_n + sp * d_e, va, emax)
            s[0] = va + lam * e_a
            a[0] = cp * acc0[0] + sp * acc0[1] + lam * r_a
            G[0] = cp * acc_b[0] + sp * acc_b[1]
            vl = -sp * v_g[0] + cp * v_g[1]
            e_l, r_l = _bounded(-sp * d_n + cp * d_e, vl, emax)
            s_lat = vl + lam * e_l
            a_lat = -sp * acc0[0] + cp * acc0[1] + lam * r_l
            G_lat = -sp * acc_b[0] + cp * acc_b[1]
            w = 1.0 if hmode == H_HOLD else (0.0 if hmode == H_TARGET else w_lat)
        k = cfg.heading_weight_m_rad
        s[1] = w * s_lat + (1.0 - w) * k * s_psi
        a[1] = w * a_lat + (1.0 - w) * k * a_psi
        G[1] = w * G_lat + (1.0 - w) * k * yaw_acc_b
        zeta[1] = w * zp + (1.0 - w) * cfg.zeta_heading_1_s
        gain[1] = w * kp + (1.0 - w) * k * cfg.switching_gain_heading
        layer[1] = w * fp + (1.0 - w) * k * cfg.boundary_layer_heading
        extra: dict[str, object] = {"lateral_weight": w, "heading_error_rad": e_psi}
        return _Surfaces(s, a, G, zeta, gain, layer, extra)

    # ------------------------------------------------------------------------------------------
    def _design(self, mode: int, wind_c: FloatArray, u_ref: float, free_heading: bool) -> _Design | str:
        """The LQR surface at the trim for the (canonical-frame) operating point, cached."""
        cfg = self.config
        res = cfg.trim_resolution_m_s
        w = np.round(np.asarray(wind_c) / res) * res
        u = round(u_ref / res) * res if mode == MODE_SPEED else 0.0
        key = (float(mode), *map(float, w), u, float(free_heading))
        hit = self._designs.get(key)
        if hit is not None:
            self._designs.move_to_end(key)
            return hit
        design = self._new_design(mode, w, u, free_heading)
        self._designs[key] = design
        if len(self._designs) > 256:
            self._designs.popitem(last=False)
        return design

    def _new_design(self, mode: int, wind_c: FloatArray, u_ref: float, free_heading: bool) -> _Design | str:
        cfg = self.config
        free = ("u_m_s", "v_m_s", "w_m_s", "roll_rad", "pitch_rad") if mode != MODE_SPEED else \
            ("v_m_s", "w_m_s", "roll_rad", "pitch_rad")
        fixed = {"east_m": 0.0, "altitude_m": 1.0, "yaw_rad": 0.0}
        if mode == MODE_SPEED:
            fixed["u_m_s"] = u_ref
        else:
            fixed["north_m"] = 0.0
        guess = np.zeros(N_STATES)
        guess[0] = u_ref if mode == MODE_SPEED else -float(wind_c[0])
        t = trim(self.model, fixed, free_states=free, wind_ned_m_s=wind_c, x_guess=guess)
        if not t.ok or np.any(np.abs(t.u) > self._limit):
            return (f"smc: no trim within the force limits for wind {np.round(wind_c, 2).tolist()} m/s "
                    f"(relative to the desired heading)" + (f" at u = {u_ref:g} m/s" if mode == MODE_SPEED else ""))
        lin = linearize(self.model, t.x, t.u, wind_ned_m_s=wind_c)
        error = ""
        # in still air near hover the heading and the lateral position are nearly uncontrollable
        # together and the Riccati solve can fail with the heading in the design: leave it free then
        for free_yaw in ((True,) if free_heading else (False, True)):
            keep = np.ones(N_STATES, dtype=bool)
            if mode == MODE_SPEED:
                keep[IN] = False
            if free_yaw:
                keep[IYAW] = False
            n = int(keep.sum())
            # augmented with the integrals of the regulated errors (ż = C_z x): integral action
            Cz = np.zeros((3, N_STATES))
            Cz[0, IU if mode == MODE_SPEED else IN] = 1.0
            Cz[1, IE] = 1.0
            Cz[2, ID] = 1.0
            qz = np.asarray(cfg.lqr_integral_weights, dtype=float)
            used = qz > 0.0
            m = int(used.sum())
            A = np.zeros((n + m, n + m))
            A[:n, :n] = lin.A[np.ix_(keep, keep)]
            A[n:, :n] = Cz[np.ix_(used, keep)]
            B = np.zeros((n + m, 3))
            B[:n] = lin.B[keep]
            Q = np.diag(np.concatenate([np.asarray(cfg.lqr_state_weights, dtype=float)[keep], qz[used]]))
            R = cfg.lqr_input_weight * np.eye(3)
            try:
                P = scipy.linalg.solve_continuous_are(A, B, Q, R)
            except (np.linalg.LinAlgError, ValueError) as exc:
                error = str(exc)
                continue
            SP = B.T @ P
            S = np.zeros((3, N_STATES))
            S[:, keep] = SP[:, :n]
            S_z = np.zeros((3, 3))
            S_z[:, used] = SP[:, n:]
            return _Design(t.x.copy(), t.u.copy(), S, S_z, Cz, free_yaw)
        return f"smc: no LQR surface at this operating point ({error})"

    def _lqr_surfaces(self, x: FloatArray, wind: FloatArray, mode: int, ref: FloatArray,
                      hmode: int) -> _Surfaces | str:
        """``s = S (x − x_trim)`` in the frame of the desired heading."""
        cfg = self.config
        yaw_d = float(self._steer_out[1])
        if mode == MODE_SPEED:
            # the frame of the track (the thesis flies along north); its lateral axis carries east_m
            frame_yaw = float(ref[3]) if math.isfinite(ref[3]) else float(self._steer_vec[0])
        else:
            frame_yaw = yaw_d
        free_heading = mode != MODE_SPEED and hmode == H_HOLD
        wind_c = _rotate_z(wind, frame_yaw)
        # below the into-wind threshold the heading is not managed for the wind, and no trim holds a
        # fixed heading in a crosswind (the tail force that balances the side drag also yaws the
        # hull): design for still air there; the equivalent control still sees the wind
        still_air = mode != MODE_SPEED and hmode in (H_HOLD, H_TARGET)
        design_wind = np.zeros(3) if still_air else wind_c
        design = self._design(mode, design_wind, float(ref[0]), free_heading)
        self._design_note = ""
        if isinstance(design, str):
            # no trim at this operating point (a head wind of about 2.25-2.9 m/s, where the nose-down
            # hover branch ends; a crosswind on a held heading; a noisy first wind estimate): fly on the
            # design of the nearest wind speed that has one, else the still-air design (best effort, the
            # equivalent control still sees the real wind) rather than give up: a valid input always
            # gets a force
            reason = design
            candidates = [wind_c * scale for scale in (1.1, 0.9, 1.2, 0.8, 1.3, 0.7, 0.5, 0.25)] + [np.zeros(3)]
            for w_try in candidates:
                fallback = self._design(mode, w_try, float(ref[0]), free_heading)
                if not isinstance(fallback, str):
                    design, design_wind = fallback, w_try
                    break
            if isinstance(design, str) and mode == MODE_SPEED:
                for u_try in (0.5 * float(ref[0]), 0.0):
                    fallback = self._design(mode, np.zeros(3), u_try, free_heading)
                    if not isinstance(fallback, str):
                        design, design_wind = fallback, np.zeros(3)
                        break
            if isinstance(design, str):
                return design
            self._design_note = f"{reason}; flying the design for wind {np.round(design_wind, 2).tolist()} m/s"
        xc = x.copy()
        if mode == MODE_SPEED:
            d_ne = np.array([0.0, x[7] - ref[1], 0.0])
        else:
            d_ne = np.array([x[6] - ref[0], x[7] - ref[1], 0.0])
        rel = _rotate_z(d_ne, frame_yaw)
        xc[6], xc[7] = rel[0], rel[1]
        xc[8] = x[8] + ref[2] - 1.0  # the design trims at 1 m; the model does not depend on altitude
        xc[11] = float(wrap_pi(x[11] - frame_yaw))
        dx = xc - design.x_trim
        if mode != MODE_SPEED:
            # a moving reference (line track): the surface regulates the velocity relative to the
            # reference's own velocity, not to rest (else the bounded position error caps the speed)
            v_ref = np.where(np.isfinite(ref[4:7]), ref[4:7], 0.0)
            if np.any(v_ref != 0.0):
                dx[0:3] -= R_world_body(x[9], x[10], x[11]).T @ v_ref
        # bounded errors: a large move or turn goes at a bounded rate instead of saturating the forces
        # (which would excite the roll and pitch pendulums); a clipped component is constant, so it
        # drops out of the surface's derivative
        lim = np.full(N_STATES, np.inf)
        lim[6:9] = cfg.max_position_error_m
        lim[IYAW] = float(self._steer_vec[S_MAX_HEAD_ERR])
        mask = (np.abs(dx) <= lim).astype(float)
        dx = np.clip(dx, -lim, lim)
        if design.free_heading:
            dx[IYAW], mask[IYAW] = 0.0, 0.0
        if mode == MODE_SPEED:
            dx[IN], mask[IN] = 0.0, 0.0
        f0, B = self._affine(xc, wind_c)
        S = design.S
        # error integrals, kept in the world frame (north, east, down; speed mode: u, east, down)
        z_c = self._integral.copy()
        if mode != MODE_SPEED:
            z_c[:2] = _rotate_z(np.array([z_c[0], z_c[1], 0.0]), frame_yaw)[:2]
        z_dot = design.C_z @ dx
        s = S @ dx + design.S_z @ z_c
        a = S @ (mask * f0) + design.S_z @ z_dot
        G = S @ (mask[:, None] * B)
        self._z_dot_world = z_dot.copy()
        if mode != MODE_SPEED:
            c, sn = math.cos(frame_yaw), math.sin(frame_yaw)
            self._z_dot_world[0] = c * z_dot[0] - sn * z_dot[1]
            self._z_dot_world[1] = sn * z_dot[0] + c * z_dot[1]
        n = np.full(3, cfg.zeta_lqr_1_s)
        extra: dict[str, object] = {"trim_force_body_n": [float(v) for v in design.u_trim],
                                    "trim_pitch_rad": float(design.x_trim[10]),
                                    "heading_in_design": not design.free_heading,
                                    "error_integrals": [float(v) for v in self._integral],
                                    "design_wind_m_s": [float(v) for v in design_wind]}
        return _Surfaces(s, a, G, n, np.full(3, cfg.switching_gain_lqr), np.full(3, cfg.boundary_layer_lqr), extra)
