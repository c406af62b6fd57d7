"""What was measured on this project's ArduPlane SITL airframe (docs/SITL.md), as named constants.

Measured with ArduPilot master 90700977 (2025-05-02), the built-in ``plane`` model and its
``plane.parm``, by :func:`autopilot_sim.sitl.identify.identify_sitl_roll` (GUIDED, roll-only
SET_ATTITUDE_TARGET, TECS holding altitude and airspeed), speed-up 4, load average 4-8 on 2 cores.
"""

from __future__ import annotations

__all__ = [
    "SITL_AIRSPEED_CRUISE_MPS",
    "SITL_AIRSPEED_MIN_MPS",
    "SITL_GROUNDSPEED_MPS",
    "SITL_HEADING_RATE_GAIN_MPS2",
    "SITL_ROLL_TIME_CONSTANT_S",
]

#: AIRSPEED_CRUISE the launcher sets [m/s]: in still air, wings level, the aircraft then flies
#: 14.98-15.10 m/s over the ground (VFR_HUD airspeed 14.1-14.2 m/s; the ground speed runs about
#: 6 % above it): the paper's 15 m/s. (AIRSPEED_CRUISE 15 gives 15.8-16.2 m/s, 14.0 gives 14.7.)
SITL_AIRSPEED_CRUISE_MPS = 14.2
#: AIRSPEED_MIN the launcher sets [m/s] (plane.parm's 10 would let TECS slow far below cruise).
SITL_AIRSPEED_MIN_MPS = 12.0
#: the still-air ground speed at SITL_AIRSPEED_CRUISE_MPS: the planner's s_j [m/s].
SITL_GROUNDSPEED_MPS = 15.0
#: first-order roll time constant for 20 deg GUIDED steps from wings level [s] (0.31 / 0.33 s in two
#: runs; 10 deg steps 0.35 / 0.38 s). The response is really second order: 0.2-0.26 s until 10 % of
#: the step, 22 % overshoot at ~0.75 s, within 2 % after 1.5 s. alpha_phi = 1 / 0.32 = 3.1 /s.
SITL_ROLL_TIME_CONSTANT_S = 0.32
#: alpha_g of eq. (2) for ArduPlane SITL [m/s^2]: the least-squares fit of the course rate to
#: (alpha_g / s) phi over the engaged flight (docs/SITL.md, "Heading rate"). SITL's aircraft turns at
#: 0.76 of the coordinated-turn rate g tan(phi) / V; gravity (the paper's value) would plan turns about
#: 15 % tighter than it flies.
SITL_HEADING_RATE_GAIN_MPS2 = 8.5
