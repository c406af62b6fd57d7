"""Camera detections of the ground target: from CAMERA_TRACKING_GEO_STATUS (MAVLink, camera component
100) and from MQTT JSON (schema: docs/MQTT.md). Pure parsing and validation; bad input yields a reason,
never an exception.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mavlink_io import MavlinkMessage, dialect

__all__ = [
    "DETECTION_SCHEMA_VERSION",
    "DUE_FRACTION",
    "Detection",
    "DetectionView",
    "detection_due",
    "detection_from_geo_status",
    "detection_from_mqtt",
]

#: a camera's next detection is "due" at a tick when it is expected no later than this fraction of
#: its interval after the tick's instant (detection_due).
DUE_FRACTION = 0.2

#: version of the MQTT detections schema accepted (the ``"v"`` key; absent means 1).
DETECTION_SCHEMA_VERSION = 1

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Detection:
    """One camera geolocation of the target.

    Attributes:
        sysid: the aircraft whose camera saw the target.
        lat_deg, lon_deg: geolocated target position, WGS-84 [deg].
        alt_m: altitude of the ground plane at the target, AMSL [m] (NaN: unknown, use the origin's).
        time_boot_ms: vehicle time of the detection [ms], on its aircraft's own boot clock (for
            MAVLink, whose message carries no time: its arrival on that clock, see
            :func:`gcs.vehicle.reduce`; MQTT senders use that aircraft's clock too);
            :meth:`gcs.tracker.TrackerCore.prepare_tick` maps it onto the reference timeline.
        slant_range_m: camera-to-target distance [m] (NaN: unknown).
        cov_en_m2: the sender's own East-North covariance [m^2] (MQTT only), else None.
        source: ``mavlink`` or ``mqtt``.
    """

    sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    time_boot_ms: int
    slant_range_m: float = math.nan
    cov_en_m2: FloatArray | None = None
    source: str = "mavlink"


@dataclass(frozen=True, slots=True)
class DetectionView:
    """A detection in the planner frame (East-North about the origin [m]) with its eq. (6) covariance
    [m^2], ``age_s`` old at its tick (on the reference timeline)."""

    sysid: int
    east_m: float
    north_m: float
    cov_en_m2: FloatArray
    age_s: float
    source: str


def _valid_latlon(lat: float, lon: float) -> bool:
    return math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0


def detection_due(last_ms: int | None, interval_ms: int | None, tick_ms: int) -> bool:
    """Whether a camera whose latest detection is stamped ``last_ms`` and which reports every
    ``interval_ms`` has its next detection due by the tick at ``tick_ms`` (all on one timeline, ms):
    expected no later than DUE_FRACTION of an interval after the tick, and the latest one not older
    than an interval plus that margin (a silent camera is not waited for).

    A camera that samples at the telemetry instants (the bundled emulator) is due at every tick
    whose instant it samples; a free-running one (a companion computer, the SITL payload) only when
    its next detection happens to fall at the tick, so the tick does not wait for nothing."""
    if last_ms is None or interval_ms is None or interval_ms <= 0:
        return False
    margin = DUE_FRACTION * interval_ms
    return last_ms + interval_ms <= tick_ms + margin and tick_ms - last_ms <= interval_ms + margin


def detection_from_geo_status(msg: MavlinkMessage, sysid: int, stamp_ms: int | None) -> Detection | str:
    """A Detection from CAMERA_TRACKING_GEO_STATUS, stamped ``stamp_ms`` (its arrival on the
    aircraft's clock, see gcs.vehicle.reduce).

    Returns a reason string when the message is not an active, finite geolocation.
    """
    if stamp_ms is None:
        return "detection before any telemetry of its aircraft"
    if not int(msg.tracking_status) & dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE:
        return "camera not tracking"
    lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
    if not _valid_latlon(lat, lon):
        return "detection latitude/longitude invalid"
    alt = float(msg.alt)
    if not math.isfinite(alt) or abs(alt) > 20000.0:
        alt = math.nan
    dist = float(msg.dist)
    return Detection(sysid, lat, lon, alt, int(stamp_ms), dist if math.isfinite(dist) else math.nan)


def detection_from_mqtt(payload: bytes | bytearray | str) -> Detection | str:
    """A Detection from the MQTT JSON ``{"aircraft", "time_boot_ms", "lat", "lon", "alt"[, "cov_en_m2"]}``.

    Returns a reason string for malformed payloads (bad JSON, missing or non-finite fields, wrong
    schema version, a covariance that is not symmetric positive definite).
    """
    try:
        data: Any = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        return "detection payload is not JSON"
    if not isinstance(data, dict):
        return "detection payload is not an object"
    if data.get("v", DETECTION_SCHEMA_VERSION) != DETECTION_SCHEMA_VERSION:
        return f"unsupported detection schema version {data.get('v')!r}"
    try:
        sysid = data["aircraft"]
        t_ms = data["time_boot_ms"]
        lat, lon = float(data["lat"]), float(data["lon"])
        alt = float(data.get("alt", math.nan))
    except (KeyError, TypeError, ValueError):
        return "detection payload lacks aircraft/time_boot_ms/lat/lon or has non-numeric values"
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 254:
        return "detection aircraft must be an integer sysid in 1..254"
    if isinstance(t_ms, bool) or not isinstance(t_ms, int) or t_ms < 0:
        return "detection time_boot_ms must be a non-negative integer"
    if not _valid_latlon(lat, lon):
        return "detection latitude/longitude invalid"
    cov: FloatArray | None = None
    if "cov_en_m2" in data:
        try:
            cov = np.asarray(data["cov_en_m2"], dtype=np.float64)
        except (TypeError, ValueError):
            return "detection cov_en_m2 is not numeric"
        if (
            cov.shape != (2, 2)
            or not np.all(np.isfinite(cov))
            or abs(cov[0, 1] - cov[1, 0]) > 1e-9 * (1.0 + abs(cov).max())
        ):
            return "detection cov_en_m2 must be a finite symmetric 2x2 matrix"
        if np.linalg.eigvalsh(cov)[0] <= 0.0:
            return "detection cov_en_m2 must be positive definite"
    return Detection(
        sysid, lat, lon, alt if math.isfinite(alt) else math.nan, t_ms, cov_en_m2=cov, source="mqtt"
    )
