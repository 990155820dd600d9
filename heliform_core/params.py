"""Helicopter parameters (paper Eq. 80), actuator limits and the packed form the kernels take.

The paper's Ikarus ECO numbers are kept; what the paper leaves out is chosen here and documented:

* ``k_m`` (motor-torque coefficient, ``tau_m = K_m T``, Eq. 4) is not given. In unaccelerated flight with
  zero yaw rate, Eq. (6) gives ``T_T l_t + K_m T = 0`` and the body-y force balance of Eq. (3) gives
  ``T_T = m g cos(theta) sin(phi)`` with ``T = m g cos(theta) cos(phi)``, hence ``tan(phi) = -K_m / l_t``.
  The paper reports a steady roll of +1.6 deg (positive roll, i.e. leaning toward +y, is also the lean
  that resists its wind along -y, and the initial z12 = -0.28 m of Fig. 9 confirms the sign), so
  ``K_m = -l_t tan(1.6 deg) = -0.01774 m``. (Eq. 33 prints the K_m term with the opposite sign to Eq. 4;
  heliform follows Eq. 4.)
* Drag: an air-relative bluff-body drag on the fuselage, ``D = -1/2 rho C_D A |v_air| v_air`` in the
  inertial frame with ``C_D A = H L = 0.06 m^2`` (L = 0.3 m, H = 0.2 m, rho = 1.2 kg/m^3, Eq. 81): a
  10 m/s wind then gives the paper's 3.6 N.
* Damping of the zero dynamics: with the control point d above the CoM, roll and pitch are a pendulum of
  length d that the controller cannot see. Rotor flapping lag damps it: the tip-path plane lags the
  shaft by ``tau_flap`` times the body rate, tilting the thrust by ``tau_flap * (omega x e3)``, i.e. a
  body force ``-T tau_flap (omega_y, -omega_x, 0)`` at the CoM. With tau_flap = 0.1 s the pendulum
  (omega_n = sqrt(g/d) = 3.13 rad/s) gets a damping ratio g tau / (2 omega_n d) = 0.16 and settles in
  about 8 s; a light fuselage rate damping (``c_omega``) is kept for the yaw axis.
* Actuator limits: main thrust 0..30 N (paper); roll/pitch moment and tail thrust chosen with head room
  over steady flight in 10 m/s wind (|M_theta| = T l_r ~ 1.4 N m, T_T ~ 0.4 N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

#: Steady roll in unaccelerated flight reported by the paper [rad].
PAPER_STEADY_ROLL_RAD = math.radians(1.6)


def k_m_from_steady_roll(l_t_m: float, steady_roll_rad: float) -> float:
    """Motor-torque coefficient K_m [m] that makes ``steady_roll_rad`` the roll of unaccelerated flight.

    From ``T_T l_t + K_m T = 0`` (yaw moment balance, Eq. 6) and ``T_T / T = tan(phi)`` (body-y force
    balance, Eq. 3): ``K_m = -l_t tan(phi)``.
    """
    return -l_t_m * math.tan(steady_roll_rad)


@dataclass(frozen=True)
class HelicopterParams:
    """Physical parameters of one helicopter (SI units)."""

    mass_kg: float = 1.36
    ixx_kgm2: float = 0.137
    iyy_kgm2: float = 0.221
    izz_kgm2: float = 0.0323
    l_r_m: float = 0.1
    """Offset of the main-rotor hinge from the body z axis: pitch moment T l_r [m]."""
    l_t_m: float = 0.635
    """Tail-rotor arm [m]."""
    d_m: float = 1.0
    """Distance of the control point above the centre of mass [m]."""
    k_m_m: float = k_m_from_steady_roll(0.635, PAPER_STEADY_ROLL_RAD)
    """Motor reaction torque per unit thrust, tau_m = K_m T [m] (derived, see module doc)."""
    g_mps2: float = 9.81
    rho_kgpm3: float = 1.2
    drag_area_m2: float = 0.3 * 0.2
    """C_D A of the fuselage bluff-body drag [m^2] (C_D = 1, A = H L of Eq. 81)."""
    tau_flap_s: float = 0.1
    """Rotor flapping lag: thrust tilts by tau_flap * (omega x e3) [s]."""
    c_omega_nms: tuple[float, float, float] = (0.0, 0.0, 0.02)
    """Fuselage angular rate damping per body axis [N m s/rad]."""

    def scaled(self, mass_scale: float) -> HelicopterParams:
        """The same helicopter with mass and all inertias multiplied by ``mass_scale``."""
        if not (mass_scale > 0.0 and math.isfinite(mass_scale)):
            raise ValueError(f"mass_scale must be a positive finite number, got {mass_scale!r}")
        return replace(
            self,
            mass_kg=self.mass_kg * mass_scale,
            ixx_kgm2=self.ixx_kgm2 * mass_scale,
            iyy_kgm2=self.iyy_kgm2 * mass_scale,
            izz_kgm2=self.izz_kgm2 * mass_scale,
        )

    def packed(self) -> np.ndarray:
        """The parameters as the float64 array the numerical kernels take (layout: ``P_*`` indices)."""
        return np.array(
            [
                self.mass_kg,
                self.ixx_kgm2,
                self.iyy_kgm2,
                self.izz_kgm2,
                self.l_r_m,
                self.l_t_m,
                self.d_m,
                self.k_m_m,
                self.g_mps2,
                self.rho_kgpm3,
                self.drag_area_m2,
                self.tau_flap_s,
                self.c_omega_nms[0],
                self.c_omega_nms[1],
                self.c_omega_nms[2],
            ],
            dtype=np.float64,
        )


# Indices into HelicopterParams.packed().
P_M, P_IXX, P_IYY, P_IZZ, P_LR, P_LT, P_D, P_KM, P_G, P_RHO, P_CDA, P_TAU, P_CWX, P_CWY, P_CWZ = range(15)
N_PARAMS = 15


@dataclass(frozen=True)
class ActuatorLimits:
    """Limits of u = [T, M_phi, M_theta, T_T]; the plant saturates to these."""

    thrust_min_n: float = 0.0
    thrust_max_n: float = 30.0
    m_phi_max_nm: float = 5.0
    m_theta_max_nm: float = 5.0
    tail_thrust_max_n: float = 5.0

    def lower(self) -> np.ndarray:
        return np.array(
            [self.thrust_min_n, -self.m_phi_max_nm, -self.m_theta_max_nm, -self.tail_thrust_max_n]
        )

    def upper(self) -> np.ndarray:
        return np.array([self.thrust_max_n, self.m_phi_max_nm, self.m_theta_max_nm, self.tail_thrust_max_n])

    def full_scale(self) -> np.ndarray:
        """Full-scale values used to normalise u to [-1, 1] on the wire (|u_i| / full_scale_i <= 1)."""
        return np.array([self.thrust_max_n, self.m_phi_max_nm, self.m_theta_max_nm, self.tail_thrust_max_n])


NOMINAL = HelicopterParams()
DEFAULT_LIMITS = ActuatorLimits()
