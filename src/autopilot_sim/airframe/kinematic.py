"""Kinematic airframe: the paper's UAV model, eq. (2), with tan(phi) and first-order roll.

State (local NED about the run's origin, aerospace angles): north, east [m], altitude [m above the
origin], yaw psi [rad, from North clockwise], roll phi [rad, + = right wing down], airspeed Va [m/s].

    north' = Va cos(psi) + w_n          east' = Va sin(psi) + w_e
    psi'   = (g / Va) tan(phi)          (eq. 2 without the small-angle approximation)
    phi'   = -(phi - phi_c) / tau_phi   (eq. 2's first-order roll loop, alpha_phi = 1/tau_phi)
    h'     = sat((h_c - h) / tau_h, +-climb_max) - w_d, or Va sin(theta_c) when pitch is forced
    Va'    = (Va_c - Va) / tau_V

In the paper's own frame (ENU, psi from East counter-clockwise, phi + = left) this is exactly eq. (2)
with tan(phi): the conversion is psi_paper = pi/2 - psi, phi_paper = -phi. Integrated by RK4 with the
inputs held over a step; deterministic. There is no throttle: a forced throttle is reported but does
not change the airspeed, which follows its command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot_sim._validate import require, require_finite_fields

__all__ = ["KinematicAirframe", "KinematicParams"]


@dataclass(frozen=True, slots=True)
class KinematicParams:
    """Time constants and limits of the kinematic airframe.

    Attributes:
        roll_time_constant_s: 1/alpha_phi of eq. (2) [s].
        altitude_time_constant_s: first-order altitude response [s].
        max_climb_rate_mps: climb/descent rate limit [m/s].
        airspeed_time_constant_s: first-order airspeed response [s].
        gravity_mps2: alpha_g [m/s^2].
    """

    roll_time_constant_s: float = 0.5
    altitude_time_constant_s: float = 3.0
    max_climb_rate_mps: float = 3.0
    airspeed_time_constant_s: float = 2.0
    gravity_mps2: float = 9.81

    def __post_init__(self) -> None:
        require_finite_fields(self)
        require(self.roll_time_constant_s > 0.0, "roll_time_constant_s must be positive")
        require(self.altitude_time_constant_s > 0.0, "altitude_time_constant_s must be positive")
        require(self.max_climb_rate_mps > 0.0, "max_climb_rate_mps must be positive")
        require(self.airspeed_time_constant_s > 0.0, "airspeed_time_constant_s must be positive")
        require(self.gravity_mps2 > 0.0, "gravity_mps2 must be positive")


class KinematicAirframe:
    """Eq. (2) with tan(phi), first-order roll, altitude and airspeed; RK4 per ``step``.

    Attributes (the state, read freely): north_m, east_m, altitude_m, yaw_rad, roll_rad,
    airspeed_mps; the derived climb rate relative to the air ``climb_mps`` and the roll rate
    ``roll_rate_radps`` of the last step; the wind ``wind_n``, ``wind_e``, ``wind_d`` [m/s, NED].
    """

    __slots__ = (
        "_g",
        "_inv_tau_h",
        "_inv_tau_phi",
        "_inv_tau_v",
        "_max_climb",
        "airspeed_mps",
        "altitude_m",
        "climb_mps",
        "east_m",
        "north_m",
        "params",
        "roll_rad",
        "roll_rate_radps",
        "wind_d",
        "wind_e",
        "wind_n",
        "yaw_rad",
    )

    def __init__(
        self,
        params: KinematicParams,
        north_m: float,
        east_m: float,
        altitude_m: float,
        yaw_rad: float,
        airspeed_mps: float,
        roll_rad: float = 0.0,
    ) -> None:
        self.params = params
        self._g = params.gravity_mps2
        self._inv_tau_phi = 1.0 / params.roll_time_constant_s
        self._inv_tau_h = 1.0 / params.altitude_time_constant_s
        self._inv_tau_v = 1.0 / params.airspeed_time_constant_s
        self._max_climb = params.max_climb_rate_mps
        self.north_m = north_m
        self.east_m = east_m
        self.altitude_m = altitude_m
        self.yaw_rad = yaw_rad
        self.roll_rad = roll_rad
        self.airspeed_mps = airspeed_mps
        self.climb_mps = 0.0
        self.roll_rate_radps = 0.0
        self.wind_n = 0.0
        self.wind_e = 0.0
        self.wind_d = 0.0

    def _climb(self, h: float, va: float, altitude_cmd: float, pitch_cmd: float | None) -> float:
        if pitch_cmd is not None:
            return va * math.sin(pitch_cmd)
        c = (altitude_cmd - h) * self._inv_tau_h
        mc = self._max_climb
        return mc if c > mc else (-mc if c < -mc else c)

    def step(
        self,
        dt_s: float,
        roll_cmd_rad: float,
        altitude_cmd_m: float,
        airspeed_cmd_mps: float,
        pitch_cmd_rad: float | None = None,
    ) -> None:
        """Advance the state by ``dt_s`` with the commands held (RK4)."""
        g = self._g
        ktp = self._inv_tau_phi
        ktv = self._inv_tau_v
        wn, we, wd = self.wind_n, self.wind_e, self.wind_d
        h0, psi0, phi0, va0 = self.altitude_m, self.yaw_rad, self.roll_rad, self.airspeed_mps

        def f(h: float, psi: float, phi: float, va: float) -> tuple[float, float, float, float, float, float]:
            return (
                va * math.cos(psi) + wn,
                va * math.sin(psi) + we,
                self._climb(h, va, altitude_cmd_m, pitch_cmd_rad) - wd,
                g / va * math.tan(phi),
                (roll_cmd_rad - phi) * ktp,
                (airspeed_cmd_mps - va) * ktv,
            )

        hh = 0.5 * dt_s
        k1 = f(h0, psi0, phi0, va0)
        k2 = f(h0 + hh * k1[2], psi0 + hh * k1[3], phi0 + hh * k1[4], va0 + hh * k1[5])
        k3 = f(h0 + hh * k2[2], psi0 + hh * k2[3], phi0 + hh * k2[4], va0 + hh * k2[5])
        k4 = f(h0 + dt_s * k3[2], psi0 + dt_s * k3[3], phi0 + dt_s * k3[4], va0 + dt_s * k3[5])
        s = dt_s / 6.0
        self.north_m += s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        self.east_m += s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        self.altitude_m = h0 + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        yaw = psi0 + s * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        self.yaw_rad = (yaw + math.pi) % (2.0 * math.pi) - math.pi
        self.roll_rad = phi0 + s * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        self.airspeed_mps = va0 + s * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        self.roll_rate_radps = (self.roll_rad - phi0) / dt_s
        self.climb_mps = self._climb(self.altitude_m, self.airspeed_mps, altitude_cmd_m, pitch_cmd_rad)

    @property
    def yaw_rate_radps(self) -> float:
        """psi' = (g / Va) tan(phi) [rad/s]."""
        return self._g / self.airspeed_mps * math.tan(self.roll_rad)
