"""The airship's parameters: one typed, documented set, values from the thesis appendix.

Every value below is given in this project's frames (body FRD at the centre of volume, world NED,
SI units; see ``blimp.frames``). Where the thesis gives a z-up value it is converted here, once.

Thesis values (appendix, ``blimp_model8_SMC`` and MPC scripts):

* ``M = 3.964`` kg structural mass (envelope, gondola, motors, electronics; helium excluded).
* ``V = 3.553`` m³ hull volume, ``rho_air = 1.225``, ``rho_h = 0.1624`` kg/m³, ``g = 9.8`` m/s².
* ``It`` (diagonal 0.232, 0.473, 0.805 kg m²) inertia about the centre of volume.
* ``A1, A2, M1, M2``: added mass, added inertia and their couplings (negative by the thesis's sign:
  the aerodynamic force is ``A1 U̇ + A2 ω̇`` and the moment ``M1 ω̇ + M2 U̇``).
* ``rhocm = [0.05, 0, 0.2]`` m, z-down: the centre of mass is 0.2 m *below* the centre of volume
  (pendulum-stable) and 5 cm forward.
* ``L_fp = [0.03936, 0, -0.81836]`` and ``L_bp = [-1.4795, 0.012, -0.56128]`` m, z-up (x forward,
  y left): both propellers hang *below* the hull. Converted to FRD with ``flu_to_frd``.

Modelling choices that go beyond the thesis (documented in docs/model.md):

* The helium (``rho_h V`` = 0.577 kg) moves with the hull: it adds to the inertial mass but not to
  the first moment (it sits at the centre of volume). Net weight
  ``(M + rho_h V - rho_air V) g = 1.85 N``, as in the thesis's ``FG``.
* The added-mass coupling blocks ``A2`` and ``M2ᵀ`` differ in the thesis; a physical (Kirchhoff)
  fluid has a symmetric generalised mass matrix, so the model uses their mean. This keeps kinetic
  energy conserved without drag and produces the Munk moment from the added mass.
* The Munk moment comes out of the Kirchhoff equations; a viscous correction keeps
  ``munk_efficiency`` of it (see that field).
* Hull aerodynamics ``A0, M0`` (missing in the thesis): quadratic axial and cross-flow drag and
  rotational damping of a prolate ellipsoid (length 3 m, volume 3.553 m³), plus laminar linear terms
  that dominate at very low speed. Sources are given on each field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from blimp.frames import FloatArray, flu_to_frd

THESIS_A1 = ((-0.359794831666667, 0.0, 0.0), (0.0, -4.968457900000000, 0.0), (0.0, 0.0, -4.80976731666667))
THESIS_A2 = ((0.0, 0.0, 0.0), (0.355178378333333, 0.0, 16.4143768833333), (0.0, -15.9469609833333, 0.0))
THESIS_M1 = (
    (-1.48481119230769, 0.0, -0.405937170512821),
    (0.0, -34.6123027564103, 0.0),
    (-0.405937170512821, 0.0, -35.1560676923077),
)
THESIS_M2 = ((0.0, 0.136607068589744, 0.0), (0.0, 0.0, -6.13344653205128), (0.0, 6.31322187820513, 0.0))
THESIS_IT = ((0.232221359481588, 0.0, 0.0), (0.0, 0.473303439663614, 0.0), (0.0, 0.0, 0.804876866745891))
THESIS_L_FP_FLU = (0.03936, 0.0, -0.81836)
THESIS_L_BP_FLU = (-1.4795, 0.012, -0.56128)

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vector3 = tuple[float, float, float]


def _vec(v: Any) -> Vector3:
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class AirshipParams:
    """Physical parameters of the blimp. Units in names; vectors in body FRD at the centre of volume."""

    mass_kg: float = 3.964
    """Structural mass (everything but the lifting gas), kg. Thesis ``M``."""
    volume_m3: float = 3.553
    """Hull (envelope) volume, m³. Thesis ``V``."""
    rho_air_kg_m3: float = 1.225
    """Air density, kg/m³."""
    rho_gas_kg_m3: float = 0.1624
    """Lifting-gas (helium) density, kg/m³."""
    gravity_m_s2: float = 9.8
    """Gravitational acceleration, m/s² (the thesis uses 9.8)."""
    rho_cm_frd_m: Vector3 = (0.05, 0.0, 0.2)
    """Centre of mass of the structural mass relative to the centre of volume, body FRD, m."""
    inertia_kg_m2: Matrix3 = THESIS_IT
    """Inertia about the centre of volume, body FRD, kg m². Thesis ``It`` (= ``Im``)."""
    added_A1: Matrix3 = THESIS_A1
    """Added mass, thesis sign (force = A1 U̇), kg."""
    added_A2: Matrix3 = THESIS_A2
    """Force-from-angular-acceleration coupling, thesis sign, kg m."""
    added_M1: Matrix3 = THESIS_M1
    """Added inertia, thesis sign (moment = M1 ω̇), kg m²."""
    added_M2: Matrix3 = THESIS_M2
    """Moment-from-linear-acceleration coupling, thesis sign, kg m."""
    main_prop_arm_frd_m: Vector3 = _vec(flu_to_frd(THESIS_L_FP_FLU))
    """Where the main propeller's force (forward Fx and vertical Fz) acts, body FRD, m. Thesis ``L_fp``."""
    tail_prop_arm_frd_m: Vector3 = _vec(flu_to_frd(THESIS_L_BP_FLU))
    """Where the tail propeller's side force Fy acts, body FRD, m. Thesis ``L_bp``."""
    hull_length_m: float = 3.0
    """Hull length (prolate ellipsoid major axis), m. Thesis ``L``."""
    cd_axial_volumetric: float = 0.045
    """Axial drag coefficient on the volumetric area V^(2/3). Hoerner, *Fluid-Dynamic Drag* (1965),
    ch. 6: streamlined bodies of fineness 2 have C_D,V ≈ 0.025-0.035 at Re 10⁵-10⁶; +0.01 for the
    gondola, motors and fins. Gives 5 N of thrust at 8.8 m/s head-on air speed."""
    cd_crossflow: float = 0.5
    """Cross-flow drag coefficient on the plan area π a b (Allen & Perkins, NACA TR-1048, 1951:
    η·c_dc with η ≈ 0.6 for fineness 2 and a sub/near-critical cylinder c_dc ≈ 0.8-1.2).
    Gives 5 N of side force at 2.15 m/s side-on air speed."""
    damping_linear_n_s_m: float = 0.064
    """Linear (laminar skin-friction) translational damping, N s/m: ½ ρ C_f S_wet with the Blasius
    C_f = 1.33/√Re at Re = 2·10⁴ (0.1 m/s) and the ellipsoid's wetted area 11.1 m²."""
    damping_linear_roll_n_m_s: float = 0.05
    """Linear roll damping, N m s/rad (skin friction and gondola; estimate, to be fitted to the real hull)."""
    damping_linear_pitch_yaw_n_m_s: float = 1.0
    """Linear pitch and yaw damping, N m s/rad (gondola, fins and low-Re cross-flow; estimate,
    gives the pendulum mode a damping ratio of about 0.03; fit to a free-decay test of the real hull)."""
    munk_efficiency: float = 0.3
    """Fraction of the potential-flow (Munk) moment that acts. Potential flow over-predicts the
    destabilising couple because the flow separates over the aft hull (Jones & DeLaurier, J. Aircraft
    20(2), 1983, use a hull efficiency factor for this); the thesis's added masses are also twice
    Lamb's values for a fineness-2 ellipsoid ((k2-k1) ρV = 2.1 kg vs 4.45 kg). 0.3 lets the thesis's
    1 m/s forward flight trim; 1.0 gives the ideal (energy-conserving) fluid."""
    kirchhoff_couplings: bool = True
    """True (the thesis): the Kirchhoff (Coriolis and Munk) terms use the momenta of the whole mass matrix,
    including the added-mass translation-rotation coupling blocks from ``added_A2``/``added_M2`` (~11 kg m),
    which add about 11·u N m s of pitch/yaw-rate anti-damping in forward flight. False: momenta without
    those two blocks, so A2/M2 act on accelerations only, as in the thesis's own eq. (3)/(5); the
    Kirchhoff terms still do no work (energy is conserved for any momenta). docs/model.md."""
    fin_area_m2: float = 0.0
    """Tail fin area per plane (one horizontal, one vertical), m². 0: no fins (the thesis's hull). The
    finned variant (``FINNED_BLIMP``) uses 0.7 m²."""
    fin_lift_slope_per_rad: float = 2.6
    """Fin lift-curve slope, 1/rad (Helmbold's low-aspect-ratio formula for aspect ratio ≈ 1.5)."""
    fin_arm_m: float = 1.3
    """Distance of the fins' centre of pressure behind the centre of volume, m."""
    force_limit_n: Vector3 = (5.0, 5.0, 5.0)
    """Per-axis propulsive force limit (±), N. Thesis: ±5 N on every axis."""
    motor_time_constant_s: float = 0.1
    """First-order motor lag time constant, s (small brushless propellers: 50-150 ms spin-up)."""
    force_rate_limit_n_s: float = math.inf
    """Optional slew limit on each force axis, N/s (inf: none)."""

    # ----------------------------------------------------------------------------------------
    # Derived quantities (pure functions of the fields above)

    @property
    def gas_mass_kg(self) -> float:
        """Mass of the lifting gas, kg."""
        return self.rho_gas_kg_m3 * self.volume_m3

    @property
    def total_mass_kg(self) -> float:
        """Mass that moves with the hull: structure plus gas, kg."""
        return self.mass_kg + self.gas_mass_kg

    @property
    def displaced_air_kg(self) -> float:
        """Mass of the air the hull displaces, kg."""
        return self.rho_air_kg_m3 * self.volume_m3

    @property
    def net_weight_n(self) -> float:
        """Weight minus buoyancy, N (positive: heavier than air). About 1.85 N for the thesis blimp."""
        return (self.total_mass_kg - self.displaced_air_kg) * self.gravity_m_s2

    @property
    def semi_axes_m(self) -> tuple[float, float]:
        """Semi-axes (a, b) of the prolate ellipsoid hull with the given length and volume, m."""
        a = self.hull_length_m / 2
        b = math.sqrt(self.volume_m3 / (4.0 / 3.0 * math.pi * a))
        return a, b

    def kirchhoff_matrix(self) -> FloatArray:
        """The matrix whose momenta enter the Kirchhoff terms: :meth:`mass_matrix`, less the added-mass
        coupling blocks when ``kirchhoff_couplings`` is False (the rigid body's ρ_cm coupling stays)."""
        mm = self.mass_matrix()
        if not self.kirchhoff_couplings:
            coupling = 0.5 * (np.asarray(self.added_A2) + np.asarray(self.added_M2).T)
            mm[:3, 3:] += coupling
            mm[3:, :3] += coupling.T
        return mm

    def mass_matrix(self) -> FloatArray:
        """Generalised 6×6 mass matrix (rigid body + added mass) about the centre of volume.

        Order ``[u v w p q r]``. Rigid part ``[[m I, -M [ρ×]], [M [ρ×], It]]``; added part from the
        thesis's ``A1, M1`` and the mean of ``A2`` and ``M2ᵀ`` (see module docstring).
        """
        rho = np.asarray(self.rho_cm_frd_m)
        rx = np.array([[0.0, -rho[2], rho[1]], [rho[2], 0.0, -rho[0]], [-rho[1], rho[0], 0.0]])
        m_rb = np.zeros((6, 6))
        m_rb[:3, :3] = self.total_mass_kg * np.eye(3)
        m_rb[:3, 3:] = -self.mass_kg * rx
        m_rb[3:, :3] = self.mass_kg * rx
        m_rb[3:, 3:] = np.asarray(self.inertia_kg_m2)
        coupling = 0.5 * (np.asarray(self.added_A2) + np.asarray(self.added_M2).T)
        m_a = np.zeros((6, 6))
        m_a[:3, :3] = -np.asarray(self.added_A1)
        m_a[:3, 3:] = -coupling
        m_a[3:, :3] = -coupling.T
        m_a[3:, 3:] = -np.asarray(self.added_M1)
        return m_rb + m_a

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is not physical."""
        for name in ("mass_kg", "volume_m3", "rho_air_kg_m3", "gravity_m_s2", "hull_length_m",
                     "motor_time_constant_s", "force_rate_limit_n_s"):
            value = getattr(self, name)
            if not (value > 0):
                raise ValueError(f"airship parameter {name} must be > 0, got {value!r}")
        for name in ("fin_area_m2", "fin_lift_slope_per_rad", "fin_arm_m"):
            value = getattr(self, name)
            if not (value >= 0) or not math.isfinite(value):
                raise ValueError(f"airship parameter {name} must be finite and >= 0, got {value!r}")
        for name in ("rho_gas_kg_m3", "munk_efficiency", "cd_axial_volumetric", "cd_crossflow", "damping_linear_n_s_m",
                     "damping_linear_roll_n_m_s", "damping_linear_pitch_yaw_n_m_s"):
            value = getattr(self, name)
            if not (value >= 0) or not math.isfinite(value):
                raise ValueError(f"airship parameter {name} must be finite and >= 0, got {value!r}")
        if any(not (f > 0) or not math.isfinite(f) for f in self.force_limit_n):
            raise ValueError(f"airship parameter force_limit_n must be finite and > 0, got {self.force_limit_n}")
        eig = np.linalg.eigvalsh(0.5 * (self.mass_matrix() + self.mass_matrix().T))
        if eig.min() <= 0:
            raise ValueError(f"airship mass matrix is not positive definite (smallest eigenvalue {eig.min():.3g})")

    def perturbed(self, **scale: float) -> AirshipParams:
        """Copy with named scalar fields multiplied by factors, e.g. ``perturbed(mass_kg=1.1)``.

        ``added_mass`` scales A1, A2, M1 and M2 together (model-mismatch studies).
        """
        changes: dict[str, Any] = {}
        for name, factor in scale.items():
            if name == "added_mass":
                for key in ("added_A1", "added_A2", "added_M1", "added_M2"):
                    changes[key] = tuple(tuple(c * factor for c in row) for row in getattr(self, key))
            elif name in {f.name for f in fields(self)}:
                changes[name] = getattr(self, name) * factor
            else:
                raise ValueError(f"unknown airship parameter {name!r}")
        return replace(self, **changes)


THESIS_BLIMP = AirshipParams()
"""The thesis's blimp with this project's hull aerodynamics."""

FINNED_BLIMP = AirshipParams(kirchhoff_couplings=False, fin_area_m2=0.7)
"""The same hull with tail fins and without the added-mass couplings in the Kirchhoff momenta: the
physically better model (head-wind trims exist up to the thrust limit); the controllers are tuned on
``THESIS_BLIMP`` and not yet on this one (docs/model.md "Known limitations")."""


@dataclass(frozen=True)
class ModelConstants:
    """Flat float64 array of everything the compiled right-hand side needs (see ``blimp.model``)."""

    values: FloatArray = field(repr=False)

    @staticmethod
    def from_params(params: AirshipParams) -> ModelConstants:
        params.validate()
        a, b = params.semi_axes_m
        q = 0.5 * params.rho_air_kg_m3
        # ∫ 2 b √(1-x²/a²) |x|³ dx over the hull: cross-flow drag moment arm for pitch/yaw rates.
        i5 = 8.0 / 15.0 * b * a**4
        mm = params.mass_matrix()
        c = np.zeros(N_CONSTANTS)
        c[K_MINV : K_MINV + 36] = np.linalg.inv(mm).reshape(36)
        c[K_MGEN : K_MGEN + 36] = params.kirchhoff_matrix().reshape(36)
        c[K_NET_MASS] = params.total_mass_kg - params.displaced_air_kg
        c[K_MASS] = params.mass_kg
        c[K_G] = params.gravity_m_s2
        c[K_RHO : K_RHO + 3] = params.rho_cm_frd_m
        c[K_LFP : K_LFP + 3] = params.main_prop_arm_frd_m
        c[K_LBP : K_LBP + 3] = params.tail_prop_arm_frd_m
        c[K_KAX] = q * params.cd_axial_volumetric * params.volume_m3 ** (2.0 / 3.0)
        c[K_KCR] = q * params.cd_crossflow * math.pi * a * b
        c[K_KROT] = q * params.cd_crossflow * i5
        c[K_DLIN] = params.damping_linear_n_s_m
        c[K_DROLL] = params.damping_linear_roll_n_m_s
        c[K_DPY] = params.damping_linear_pitch_yaw_n_m_s
        c[K_MUNK_CORR] = 1.0 - params.munk_efficiency
        c[K_ADDED_T : K_ADDED_T + 3] = -np.diag(np.asarray(params.added_A1))
        c[K_FIN] = q * params.fin_area_m2 * params.fin_lift_slope_per_rad
        c[K_FIN + 1] = -params.fin_arm_m
        return ModelConstants(c)


# Offsets into ModelConstants.values (used by the compiled code in blimp.model).
K_MINV = 0
K_MGEN = 36
K_NET_MASS = 72
K_MASS = 73
K_G = 74
K_RHO = 75
K_LFP = 78
K_LBP = 81
K_KAX = 84
K_KCR = 85
K_KROT = 86
K_DLIN = 87
K_DROLL = 88
K_DPY = 89
K_MUNK_CORR = 90
K_ADDED_T = 91
K_FIN = 94  # [½ρ S a, fin x (body FRD, negative: behind the CV)]
N_CONSTANTS = 96
