"""Vehicle state as a pure reducer: ``state = reduce(state, message, now_s)``.

Each field keeps the vehicle time (``time_boot_ms``) and the wall time (``time.monotonic()``, passed in
as ``now_s``) at which it was last updated, so freshness is judged per field. Messages with non-finite
fields are rejected (counted in ``rejected``) and leave the state unchanged; so are telemetry messages
older than the field's current vehicle time (reordered datagrams), unless the clock went back by more
than :data:`REBOOT_JUMP_MS` (a vehicle reboot).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from gcs.detections import Detection, detection_from_geo_status
from mavlink_io import MavlinkMessage, dialect

__all__ = [
    "CAMERA_COMPONENT",
    "REBOOT_JUMP_MS",
    "RECENT_DETECTIONS",
    "Attitude",
    "GlobalPosition",
    "Heartbeat",
    "Home",
    "VehicleState",
    "VfrHud",
    "reduce",
]

CAMERA_COMPONENT = dialect.MAV_COMP_ID_CAMERA
#: a time_boot_ms decrease larger than this is a reboot, not a reordered packet [ms].
REBOOT_JUMP_MS = 10_000
#: a detection's arrival is placed at most this long after its aircraft's latest telemetry [ms].
MAX_ARRIVAL_EXTRAPOLATION_MS = 1_000
#: detections kept per aircraft, the latest included, for ticks planned late (1.6 s of a 5 Hz camera).
RECENT_DETECTIONS = 8
#: a detection arriving within this wall time of its aircraft's latest telemetry is taken as sampled
#: at that telemetry's instant [ms] (arrival_time_ms).
SAME_INSTANT_MS = 25


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """The autopilot's latest HEARTBEAT (received at wall time ``received_s``)."""

    custom_mode: int
    base_mode: int
    system_status: int
    autopilot: int
    mav_type: int
    received_s: float

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE in the MAVLink convention (NED/FRD): roll, pitch, yaw [rad]."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    time_boot_ms: int
    received_s: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: WGS-84 position, altitude AMSL and above home [m], NED velocity [m/s]."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    v_north_mps: float
    v_east_mps: float
    v_down_mps: float
    time_boot_ms: int
    received_s: float


@dataclass(frozen=True, slots=True)
class VfrHud:
    """VFR_HUD: airspeed (ArduPilot: equivalent airspeed) and ground speed [m/s], altitude AMSL [m],
    received at wall time ``received_s`` (the message carries no vehicle time)."""

    airspeed_mps: float
    groundspeed_mps: float
    alt_m: float
    received_s: float


@dataclass(frozen=True, slots=True)
class Home:
    """HOME_POSITION: WGS-84 [deg], altitude AMSL [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Everything the daemon knows about one aircraft (system id ``sysid``)."""

    sysid: int
    last_heard_s: float = -math.inf
    heartbeat: Heartbeat | None = None
    attitude: Attitude | None = None
    position: GlobalPosition | None = None
    home: Home | None = None
    camera_heard_s: float = -math.inf
    detection: Detection | None = None
    #: the latest RECENT_DETECTIONS detections, oldest first (the last is ``detection``): a tick
    #: planned after more arrived takes the one of its own instant (TrackerCore.states_at_tick)
    recent_detections: tuple[Detection, ...] = ()
    #: vehicle time between its last two detections [ms] (the camera's period), None until known
    detection_interval_ms: int | None = None
    vfr_hud: VfrHud | None = None
    rejected: int = 0
    last_rejection: str = ""

    @property
    def time_boot_ms(self) -> int | None:
        """Latest vehicle time of its telemetry (ATTITUDE or GLOBAL_POSITION_INT) [ms]."""
        times = [f.time_boot_ms for f in (self.attitude, self.position) if f is not None]
        return max(times) if times else None

    def connected(self, now_s: float, timeout_s: float) -> bool:
        """Heard from within ``timeout_s`` of wall time."""
        return now_s - self.last_heard_s <= timeout_s

    def flying(self, require_armed: bool) -> bool:
        """Its HEARTBEAT says active (and armed when required) and telemetry exists."""
        hb = self.heartbeat
        if hb is None or self.attitude is None or self.position is None:
            return False
        return hb.system_status == dialect.MAV_STATE_ACTIVE and (hb.armed or not require_armed)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _reject(state: VehicleState, reason: str) -> VehicleState:
    return dataclasses.replace(state, rejected=state.rejected + 1, last_rejection=reason)


def arrival_time_ms(state: VehicleState, now_s: float) -> int | None:
    """``now_s`` (wall) on the aircraft's clock: its latest telemetry time plus the wall time since
    that telemetry arrived (the later of ATTITUDE and GLOBAL_POSITION_INT when both have that time;
    at most MAX_ARRIVAL_EXTRAPOLATION_MS), or that telemetry's time itself when less than
    SAME_INSTANT_MS has passed: a camera that samples with the telemetry (the bundled emulator: one
    world step, its messages sent back to back, the detection right after GLOBAL_POSITION_INT) is
    then stamped exactly even when the receiver reads the burst late, and a free-running one (a
    companion computer, the SITL payload) within 25 ms (19 cm of a 7.5 m/s target). Beyond that,
    exact for a vehicle clock running at wall rate; with a faster one (lockstep, SITL speed-up) the
    error stays below one telemetry period, the bound of the latest-telemetry stamp this replaces,
    which made every detection arriving between two telemetry messages look up to a period older
    than it is (and the tick wait for one that was not due)."""
    fields = [f for f in (state.attitude, state.position) if f is not None]
    if not fields:
        return None
    # of an instant's ATTITUDE and GLOBAL_POSITION_INT, the one that arrived last
    latest = max(fields, key=lambda f: (f.time_boot_ms, f.received_s))
    elapsed_ms = min(max(0.0, (now_s - latest.received_s) * 1000.0), MAX_ARRIVAL_EXTRAPOLATION_MS)
    return latest.time_boot_ms + (0 if elapsed_ms < SAME_INSTANT_MS else round(elapsed_ms))


def _newer(old_ms: int | None, new_ms: int) -> bool:
    return old_ms is None or new_ms >= old_ms or old_ms - new_ms > REBOOT_JUMP_MS


def reduce(state: VehicleState, msg: MavlinkMessage, now_s: float) -> VehicleState:
    """The state after ``msg`` (already known to come from ``state.sysid``) arrived at ``now_s``."""
    kind = msg.get_type()
    component = msg.get_srcComponent()
    heard = dataclasses.replace(state, last_heard_s=now_s)
    if component == CAMERA_COMPONENT:
        heard = dataclasses.replace(heard, camera_heard_s=now_s)
        if kind == "CAMERA_TRACKING_GEO_STATUS":
            det = detection_from_geo_status(msg, state.sysid, arrival_time_ms(state, now_s))
            if isinstance(det, str):
                return _reject(heard, det) if det != "camera not tracking" else heard
            interval = state.detection_interval_ms
            if state.detection is not None:
                step = det.time_boot_ms - state.detection.time_boot_ms
                interval = step if 0 < step <= REBOOT_JUMP_MS else interval
            recent = (*state.recent_detections[1 - RECENT_DETECTIONS :], det)
            return dataclasses.replace(
                heard, detection=det, recent_detections=recent, detection_interval_ms=interval
            )
        return heard
    if component != 1:
        return heard
    if kind == "HEARTBEAT":
        if msg.type in (dialect.MAV_TYPE_GCS, dialect.MAV_TYPE_CAMERA):
            return heard
        hb = Heartbeat(
            int(msg.custom_mode),
            int(msg.base_mode),
            int(msg.system_status),
            int(msg.autopilot),
            int(msg.type),
            now_s,
        )
        return dataclasses.replace(heard, heartbeat=hb)
    if kind == "ATTITUDE":
        roll, pitch, yaw = float(msg.roll), float(msg.pitch), float(msg.yaw)
        if not _finite(roll, pitch, yaw) or max(abs(roll), abs(pitch), abs(yaw)) > 2 * math.pi:
            return _reject(heard, "ATTITUDE with non-finite or out-of-range angles")
        t = int(msg.time_boot_ms)
        if not _newer(state.attitude.time_boot_ms if state.attitude else None, t):
            return heard
        return dataclasses.replace(heard, attitude=Attitude(roll, pitch, yaw, t, now_s))
    if kind == "GLOBAL_POSITION_INT":
        lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (msg.lat == 0 and msg.lon == 0):
            return _reject(heard, "GLOBAL_POSITION_INT without a valid fix")
        t = int(msg.time_boot_ms)
        if not _newer(state.position.time_boot_ms if state.position else None, t):
            return heard
        pos = GlobalPosition(
            lat,
            lon,
            msg.alt * 1e-3,
            msg.relative_alt * 1e-3,
            msg.vx * 1e-2,
            msg.vy * 1e-2,
            msg.vz * 1e-2,
            t,
            now_s,
        )
        return dataclasses.replace(heard, position=pos)
    if kind == "VFR_HUD":
        air, ground, alt = float(msg.airspeed), float(msg.groundspeed), float(msg.alt)
        if not _finite(air, ground, alt) or not (0.0 <= air <= 150.0 and 0.0 <= ground <= 150.0):
            return _reject(heard, "VFR_HUD with non-finite or out-of-range speeds")
        return dataclasses.replace(heard, vfr_hud=VfrHud(air, ground, alt, now_s))
    if kind == "HOME_POSITION":
        lat, lon, alt = msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return _reject(heard, "HOME_POSITION out of range")
        return dataclasses.replace(heard, home=Home(lat, lon, alt))
    return heard
