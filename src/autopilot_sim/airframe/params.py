"""Physical and aerodynamic parameters of the emulated airframe.

Source of every default: the "My Twin Dream" (1.8 m span twin-motor foam airframe) set published in
byu-magicc/rosplane, file ``rosplane_sim/params/fixedwing.yaml`` (BSD licence; read at commit
0dcc4c67a2c0f30ac1722be04728271980ce5a61), whose model form is Beard & McLain, *Small Unmanned
Aircraft: Theory and Practice* (Princeton, 2012; "B&M" below), ch. 4 (eqs. 4.6-4.19). Each field's
comment names the yaml key it comes from. Quantities not in the yaml are marked with their source:

- ``gravity_mps2`` = 9.81: B&M's value.
- ``oswald_efficiency`` = 0.9: the value rosplane's force plugin
  (``rosplane_sim/src/aircraft_forces_and_moments.cpp``) hard-codes in the quadratic drag polar; the
  yaml's ``prop_e`` (0.8) is not used by that drag model.

Only coefficients that are non-zero in the source enter the force model; those the source lists as
zero (C_L_beta, C_L_p, C_L_r, C_L_delta_a, C_L_delta_r, C_D_beta, C_D_r, C_D_delta_a, C_D_delta_r,
C_ell_O, C_ell_alpha, C_ell_q, C_ell_delta_e, C_m_beta, C_m_p, C_m_r, C_m_delta_a, C_m_delta_r,
C_n_O, C_n_alpha, C_n_q, C_n_delta_e, C_Y_O, C_Y_alpha, C_Y_q, C_Y_delta_e, k_T_P, k_Omega) are
omitted. The linear-drag entries C_D_O and C_D_alpha of the yaml are not used either: like rosplane
we use the quadratic polar C_D = C_D_p + (C_L_0 + C_L_alpha alpha)^2 / (pi e AR) (B&M eq. 4.11).

With these numbers the aircraft trims in level flight at 15 m/s with alpha ~ 3 deg and throttle
~ 0.5, far from stall (alpha0 = 17.4 deg): a good stand-in for the paper's 15 m/s UAVs.

Frames: body axes x forward, y right wing, z down (B&M ch. 2). Control surfaces in radians with B&M's
sign conventions (positive elevator gives nose-down moment, positive aileron right-wing-down moment);
throttle 0..1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot_sim._validate import require, require_finite_fields

__all__ = ["MY_TWIN_DREAM", "AirframeParams"]


@dataclass(frozen=True, slots=True)
class AirframeParams:
    """Mass, geometry, aerodynamic and propulsion coefficients (B&M ch. 3-4 model form).

    Units: SI (kg, m, m^2, kg m^2, kg/m^3); aerodynamic coefficients are dimensionless and per radian;
    rate derivatives use the non-dimensional rates b p / (2 Va), c q / (2 Va), b r / (2 Va).
    """

    mass_kg: float = 3.92  # yaml: mass
    jx_kgm2: float = 0.213  # yaml: Jx
    jy_kgm2: float = 0.171  # yaml: Jy
    jz_kgm2: float = 0.350  # yaml: Jz
    jxz_kgm2: float = 0.04  # yaml: Jxz
    air_density_kgpm3: float = 1.2682  # yaml: rho
    wing_area_m2: float = 0.468  # yaml: wing_s
    wing_span_m: float = 1.8  # yaml: wing_b
    wing_chord_m: float = 0.26  # yaml: wing_c
    stall_blend_rate: float = 50.0  # yaml: wing_M (B&M eq. 4.10 sigmoid rate)
    stall_alpha_rad: float = 0.3040363557  # yaml: wing_alpha0 (B&M eq. 4.10)
    oswald_efficiency: float = 0.9  # rosplane force plugin's hard-coded e (see module docstring)
    gravity_mps2: float = 9.81  # B&M
    # Propulsion, B&M (2012) eq. 4.18: F = 0.5 rho S_prop C_prop ((k_motor delta_t)^2 - Va^2)
    prop_area_m2: float = 0.0314  # yaml: prop_S
    prop_coefficient: float = 1.0  # yaml: prop_C
    k_motor_mps: float = 40.0  # yaml: k_motor
    # Lift
    c_l_0: float = 0.2869  # yaml: C_L_O
    c_l_alpha: float = 5.1378  # yaml: C_L_alpha
    c_l_q: float = 1.7102  # yaml: C_L_q
    c_l_delta_e: float = 0.5202  # yaml: C_L_delta_e
    # Drag
    c_d_p: float = 0.02815  # yaml: C_D_p (parasitic drag of the quadratic polar)
    c_d_q: float = 0.2514  # yaml: C_D_q
    c_d_delta_e: float = 0.01879  # yaml: C_D_delta_e
    # Side force
    c_y_beta: float = -0.2471  # yaml: C_Y_beta
    c_y_p: float = -0.07278  # yaml: C_Y_p
    c_y_r: float = 0.1849  # yaml: C_Y_r
    c_y_delta_a: float = -0.02344  # yaml: C_Y_delta_a
    c_y_delta_r: float = 0.1591  # yaml: C_Y_delta_r
    # Rolling moment
    c_ell_beta: float = 0.0193  # yaml: C_ell_beta
    c_ell_p: float = -0.5406  # yaml: C_ell_p
    c_ell_r: float = 0.1929  # yaml: C_ell_r
    c_ell_delta_a: float = 0.2818  # yaml: C_ell_delta_a
    c_ell_delta_r: float = 0.00096  # yaml: C_ell_delta_r
    # Pitching moment
    c_m_0: float = 0.0362  # yaml: C_m_O
    c_m_alpha: float = -0.2627  # yaml: C_m_alpha
    c_m_q: float = -9.7213  # yaml: C_m_q
    c_m_delta_e: float = -1.2392  # yaml: C_m_delta_e
    # Yawing moment
    c_n_beta: float = 0.08557  # yaml: C_n_beta
    c_n_p: float = -0.0498  # yaml: C_n_p
    c_n_r: float = -0.0572  # yaml: C_n_r
    c_n_delta_a: float = 0.0095  # yaml: C_n_delta_a
    c_n_delta_r: float = -0.06  # yaml: C_n_delta_r
    # Actuator limits [rad] (not in the yaml: typical hobby servo throws, B&M ch. 6 uses 45 deg)
    aileron_limit_rad: float = math.radians(30.0)
    elevator_limit_rad: float = math.radians(30.0)
    rudder_limit_rad: float = math.radians(30.0)

    def __post_init__(self) -> None:
        require_finite_fields(self)
        for name in (
            "mass_kg",
            "jx_kgm2",
            "jy_kgm2",
            "jz_kgm2",
            "air_density_kgpm3",
            "wing_area_m2",
            "wing_span_m",
            "wing_chord_m",
            "gravity_mps2",
            "prop_area_m2",
            "k_motor_mps",
            "oswald_efficiency",
            "aileron_limit_rad",
            "elevator_limit_rad",
            "rudder_limit_rad",
        ):
            require(getattr(self, name) > 0.0, f"AirframeParams.{name} must be positive")
        require(self.jx_kgm2 * self.jz_kgm2 > self.jxz_kgm2**2, "inertia matrix must be positive definite")

    @property
    def aspect_ratio(self) -> float:
        """Wing aspect ratio b^2 / S."""
        return self.wing_span_m**2 / self.wing_area_m2

    def inertia_gammas(self) -> tuple[float, float, float, float, float, float, float, float]:
        """Gamma_1..Gamma_8 of B&M eq. 3.13 (products of inertia terms of the rotational dynamics)."""
        jx, jy, jz, jxz = self.jx_kgm2, self.jy_kgm2, self.jz_kgm2, self.jxz_kgm2
        g = jx * jz - jxz**2
        return (
            jxz * (jx - jy + jz) / g,
            (jz * (jz - jy) + jxz**2) / g,
            jz / g,
            jxz / g,
            (jz - jx) / jy,
            jxz / jy,
            ((jx - jy) * jx + jxz**2) / g,
            jx / g,
        )


#: The default airframe: rosplane's "My Twin Dream" coefficient set (see module docstring).
MY_TWIN_DREAM = AirframeParams()
