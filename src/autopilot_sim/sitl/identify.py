"""Identify a SITL aircraft's roll response (the planner's alpha_phi, paper eq. 2), its speeds and its
heading rate per unit roll (the planner's alpha_g, eq. 2; :func:`fit_heading_rate`).

The same routine as the emulator's (:func:`autopilot_sim.aircraft.fit_first_order`, a least-squares
first-order lag), applied to the real autopilot: in GUIDED (15), roll-only SET_ATTITUDE_TARGET
(type_mask 198, TECS keeps pitch and throttle) at 20 Hz of vehicle time holds the wings level for
``hold_s``, then steps to ``step``, as the emulator's identification does; the autopilot's own
ATTITUDE (20 Hz on the launcher's port: ArduPilot refuses 50 Hz) is fitted from the first
setpoint of the step as ``roll - roll_0 ~ K (step_to - roll_0) (1 - exp(-t / tau))``. Also
reported: the dead time (first sample 10 % of the way), the overshoot, the 2 % settling time, and the
ground and air speeds while wings level (GLOBAL_POSITION_INT and VFR_HUD means over the second half
of the hold): in still air the ground speed is what the planner's ``s_j`` must be.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot_sim.aircraft import RollIdentification, fit_first_order
from autopilot_sim.errors import SitlError
from autopilot_sim.sitl.launcher import MODE_GUIDED, MODE_LOITER, SitlAircraft
from autopilot_sim.sitl.link import SitlLink
from mavlink_io import MavlinkMessage, dialect

__all__ = ["HeadingRateFit", "SitlRollResponse", "fit_heading_rate", "identify_sitl_roll", "roll_setpoint"]

_ROLL_ONLY = 0b11000110


@dataclass(frozen=True, slots=True)
class SitlRollResponse:
    """A GUIDED roll step on SITL and its fit.

    Attributes:
        fit: first-order fit (time constant [s], gain, RMS residual [rad], step [rad]).
        dead_time_s: time from the first step setpoint to 10 % of the step [s].
        overshoot: peak beyond the final value, as a fraction of the step.
        settling_time_s: last time outside +-2 % of the step about the final value [s].
        groundspeed_mps, airspeed_mps: means over the wings-level hold (SIM_STATE; VFR_HUD) [m/s].
        samples: (t from the step [s], roll [rad]) of the response.
    """

    fit: RollIdentification
    dead_time_s: float
    overshoot: float
    settling_time_s: float
    groundspeed_mps: float
    airspeed_mps: float
    samples: tuple[tuple[float, float], ...]


def roll_setpoint(target_system: int, roll_mav_rad: float, time_boot_ms: int) -> MavlinkMessage:
    """Roll-only SET_ATTITUDE_TARGET (type_mask 198) for component 1 of ``target_system``."""
    half = 0.5 * roll_mav_rad
    q = [math.cos(half), math.sin(half), 0.0, 0.0]
    return dialect.MAVLink_set_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF, target_system, 1, _ROLL_ONLY, q, 0.0, 0.0, 0.0, 0.0
    )


async def _stream(
    link: SitlLink, roll: list[float], first_sent_ms: dict[float, int], period_s: float
) -> None:
    """Send ``roll[0]`` every ``period_s`` (wall); note the vehicle time each value was first sent."""
    while True:
        t = link.time_boot_ms or 0
        if link.send(roll_setpoint(link.target_sysid, roll[0], t)):
            first_sent_ms.setdefault(roll[0], t)
        await asyncio.sleep(period_s)


async def identify_sitl_roll(
    craft: SitlAircraft,
    speedup: float,
    step_rad: float = math.radians(20.0),
    hold_s: float = 20.0,
    step_s: float = 4.0,
) -> SitlRollResponse:
    """Step the roll of one handed-over SITL aircraft in GUIDED (see module docstring); it is left in
    LOITER."""
    link = craft.link
    await link.request_interval(dialect.MAVLINK_MSG_ID_ATTITUDE, 20.0)  # ArduPilot refuses 50 Hz on a port
    await link.request_interval(dialect.MAVLINK_MSG_ID_VFR_HUD, 10.0)
    roll = [0.0]
    flag = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    first_sent: dict[float, int] = {}
    streamer = asyncio.get_running_loop().create_task(
        _stream(link, roll, first_sent, 0.05 / speedup), name="roll-id"
    )
    try:
        for _ in range(20):
            await link.command(dialect.MAV_CMD_DO_SET_MODE, (flag, MODE_GUIDED), timeout_s=1.0, retries=0)
            if await link.wait_until(lambda: _in_mode(link, MODE_GUIDED), 2.0):
                break
        else:
            raise SitlError(f"SITL aircraft {craft.sysid}: GUIDED not confirmed for the roll step")
        t_hold = link.time_boot_ms or 0
        airspeeds: list[float] = []
        speeds: list[float] = []
        hold_ms = round(hold_s * 1e3)
        roll[0] = 0.0
        while (link.time_boot_ms or 0) - t_hold < hold_ms:
            await link.wait_until(lambda: True, 0.05)
            await asyncio.sleep(0.1 / speedup)
            if (link.time_boot_ms or 0) - t_hold > hold_ms / 2:
                hud = link.latest.get("VFR_HUD")
                pos = link.position
                if hud is not None:
                    airspeeds.append(float(hud.airspeed))
                if pos is not None:
                    speeds.append(math.hypot(pos.v_north_mps, pos.v_east_mps))
        roll[0] = step_rad
        await _wait_vehicle_ms(link, (link.time_boot_ms or 0) + round(step_s * 1e3))
        t_step = first_sent.get(step_rad, 0)  # the step starts with its first setpoint sent
    finally:
        streamer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await streamer
        await link.command(dialect.MAV_CMD_DO_SET_MODE, (flag, MODE_LOITER), timeout_s=1.0)
    samples = [(a.time_boot_ms, a.roll_rad) for a in link.attitudes if t_step <= a.time_boot_ms]
    if len(samples) < 20:
        raise SitlError(f"SITL aircraft {craft.sysid}: only {len(samples)} ATTITUDE samples in the step")
    roll0 = statistics.fmean(r for t, r in link_attitudes_before(link, t_step, 300))
    times = [(t - t_step) * 1e-3 for t, _ in samples]
    values = [r - roll0 for _, r in samples]
    amplitude = step_rad - roll0
    fit = fit_first_order(times, values, amplitude)
    dead = next((t for t, v in zip(times, values, strict=True) if v >= 0.1 * amplitude), math.nan)
    final = statistics.fmean(v for t, v in zip(times, values, strict=True) if t >= times[-1] - 1.0)
    overshoot = (max(values) - final) / amplitude
    outside = [t for t, v in zip(times, values, strict=True) if abs(v - final) > 0.02 * abs(amplitude)]
    gs = statistics.fmean(speeds) if speeds else math.nan
    return SitlRollResponse(
        fit, dead, overshoot, outside[-1] if outside else 0.0, gs,
        statistics.fmean(airspeeds) if airspeeds else math.nan,
        tuple(zip(times, (v + roll0 for v in values), strict=True)),
    )  # fmt: skip


def _in_mode(link: SitlLink, mode: int) -> bool:
    hb = link.heartbeat
    return hb is not None and hb.custom_mode == mode


async def _wait_vehicle_ms(link: SitlLink, until_ms: int) -> None:
    if not await link.wait_until(lambda: (link.time_boot_ms or 0) >= until_ms, 120.0):
        raise SitlError(f"SITL aircraft {link.target_sysid}: its clock stopped")


def link_attitudes_before(link: SitlLink, t_ms: int, window_ms: int) -> list[tuple[int, float]]:
    """ATTITUDE samples (boot ms, roll) of the ``window_ms`` before ``t_ms``."""
    out = [(a.time_boot_ms, a.roll_rad) for a in link.attitudes if t_ms - window_ms <= a.time_boot_ms < t_ms]
    if not out:
        raise SitlError("no ATTITUDE before the roll step")
    return out


@dataclass(frozen=True, slots=True)
class HeadingRateFit:
    """How fast an aircraft turns at a given roll, fitted from flight.

    Attributes:
        gain_mps2: alpha_g of eq. (2), the least-squares fit of the course rate to (alpha_g / V) phi
            (the planner's small-angle model) [m/s^2]; gravity for a coordinated turn at small roll.
        coordination: the least-squares ratio of the course rate to the coordinated-turn rate
            g tan(phi) / V (1 for a coordinated turn; less when the aircraft slips).
        rms_residual_radps: RMS of course rate - (alpha_g / V) phi [rad/s].
        samples: course-rate samples used.
    """

    gain_mps2: float
    coordination: float
    rms_residual_radps: float
    samples: int


def fit_heading_rate(
    times_s: Sequence[float],
    v_north_mps: Sequence[float],
    v_east_mps: Sequence[float],
    roll_rad: Sequence[float],
    gravity_mps2: float = 9.81,
    max_gap_s: float = 1.0,
) -> HeadingRateFit:
    """alpha_g of eq. (2) from flight in still air: the course rate between consecutive velocity
    samples against the mean roll and speed over each interval (roll sampled at the velocity times).

    MAVLink or NED conventions throughout: the course is atan2(v_east, v_north) and a positive roll
    (right wing down) turns it clockwise, so both signs agree. Intervals longer than ``max_gap_s`` (a
    telemetry gap) or at less than 3 m/s are skipped.

    Raises:
        ValueError: fewer than 10 usable intervals, or no roll to fit against.
    """
    t = np.asarray(times_s, dtype=float)
    vn, ve, phi = (np.asarray(x, dtype=float) for x in (v_north_mps, v_east_mps, roll_rad))
    if not t.shape == vn.shape == ve.shape == phi.shape:
        raise ValueError("times, velocities and roll must have the same length")
    course = np.arctan2(ve, vn)
    speed = np.hypot(vn, ve)
    dt = np.diff(t)
    rate = np.angle(np.exp(1j * np.diff(course))) / np.where(dt > 0.0, dt, np.nan)
    roll_mid = 0.5 * (phi[1:] + phi[:-1])
    speed_mid = 0.5 * (speed[1:] + speed[:-1])
    ok = (dt > 0.0) & (dt <= max_gap_s) & (speed_mid >= 3.0) & np.isfinite(rate)
    if int(ok.sum()) < 10:
        raise ValueError(f"only {int(ok.sum())} usable intervals to fit the heading rate")
    rate, roll_mid, speed_mid = rate[ok], roll_mid[ok], speed_mid[ok]
    small_angle = roll_mid / speed_mid
    coordinated = gravity_mps2 * np.tan(roll_mid) / speed_mid
    if float(small_angle @ small_angle) <= 0.0:
        raise ValueError("no roll in the data: the heading rate cannot be fitted")
    gain = float(rate @ small_angle / (small_angle @ small_angle))
    coordination = float(rate @ coordinated / (coordinated @ coordinated))
    rms = float(np.sqrt(np.mean((rate - gain * small_angle) ** 2)))
    return HeadingRateFit(gain, coordination, rms, int(ok.sum()))
