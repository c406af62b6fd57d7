"""The payload beside ArduPlane SITL autopilots: the ground target, each aircraft's camera, the truth log.

With SITL the autopilots are external programs; what the emulator's world did around them is done here,
as a companion computer and the outside world would:

* **True pose.** Each aircraft's SERIAL1 sends to one of our sockets (:class:`SitlLink`); we ask it
  for SIM_STATE (the simulator's own state: attitude, position, velocity; not the EKF's estimate) and
  GLOBAL_POSITION_INT (for its boot time) at ``pose_rate_hz`` with SET_MESSAGE_INTERVAL, again after a
  restart.
* **Clock.** The world runs on the *reference clock*, the boot clock of the first aircraft (the
  daemon's reference timeline too, so truth-log and run-log times compare directly). Two SITL instances
  are separate simulations, each paced against the wall at ``--speedup``; they are coupled only through
  the wall clock. So the reference time of anything we see is read at its arrival: the reference clock
  runs free at ``speedup`` vehicle seconds per wall second between the first aircraft's samples and is
  slewed to them (a lagging SITL on a loaded host is followed), and each other aircraft's boot clock
  has an offset to it, learnt at its first sample (and again after its reboot) and followed slowly.
  The error is the loopback delay times the speed-up (a few ms), far below the camera's noise.
* **Ground target.** Any behaviour of the emulator
  (:func:`autopilot_sim.target_factory.make_target_behaviour`:
  constant velocity, evasive, CSV/GPX replay, casual driver), stepped on the reference clock, with its
  own MAVLink system (HEARTBEAT only; the evasive one takes the daemon's worst-case acceleration d* as
  SET_POSITION_TARGET_LOCAL_NED, :class:`autopilot_sim.mavlink.target.TargetEndpoint`).
* **Cameras.** At ``camera_rate_hz`` of each aircraft's own clock, :class:`GimbalCamera` geolocates the
  target from the aircraft's TRUE pose with the paper's eq. (6) noise drawn per frame (Table 1 sigmas)
  and the result goes to the daemon as CAMERA_TRACKING_GEO_STATUS from component 100 of the aircraft's
  sysid, from the payload's own UDP socket (also a camera HEARTBEAT at 1 Hz); or, with
  ``detections_via="mqtt"``, as JSON on the broker's ``<prefix>/detections`` stamped with the
  aircraft's boot clock (:mod:`autopilot_sim.sitl.mqtt_cameras`).
* **Truth log.** The emulator's format (:mod:`autopilot_sim.truthlog`): aircraft and target at 10 Hz of
  reference time, every detection; the wind is the SIM_WIND_SPD / SIM_WIND_DIR the launcher set.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import pymap3d

from autopilot_sim._validate import require
from autopilot_sim.camera import CameraConfig, GimbalCamera
from autopilot_sim.config import TargetConfig
from autopilot_sim.mavlink.geo import LocalGeodetic, Origin
from autopilot_sim.mavlink.target import TargetEndpoint
from autopilot_sim.messages import AircraftState, Detection, TargetState
from autopilot_sim.navigation import SIGMA_ALTITUDE_M, SIGMA_EULER_RAD, SIGMA_POSITION_M
from autopilot_sim.sitl.link import SitlLink
from autopilot_sim.sitl.mqtt_cameras import MqttBroker, MqttCameras
from autopilot_sim.target import TargetBehaviour
from autopilot_sim.target_factory import make_target_behaviour
from autopilot_sim.truthlog import TruthLog
from mavlink_io import Address, MavlinkCodec, MavlinkMessage, TransportClosedError, UdpTransport, dialect

__all__ = ["ARDUPLANE_MODE_NAMES", "DETECTION_TRANSPORTS", "Payload", "PayloadConfig", "ReferenceClock"]

_log = logging.getLogger("autopilot_sim.sitl.payload")

#: ArduPlane custom_mode -> name (truth-log ``mode`` field).
ARDUPLANE_MODE_NAMES = {
    0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 5: "FBWA", 6: "FBWB", 7: "CRUISE", 10: "AUTO", 11: "RTL",
    12: "LOITER", 13: "TAKEOFF", 15: "GUIDED", 16: "INITIALISING",
}  # fmt: skip
_TRUTH_PERIOD_MS = 100
_REBOOT_JUMP_MS = 2000
_CAMERA_COMPONENT = 100
_PAYLOAD_SYSID = 251
#: How the cameras deliver detections to the daemon.
DETECTION_TRANSPORTS = ("mavlink", "mqtt")


def _check_transport(transport: str, have_broker: bool) -> None:
    require(transport in DETECTION_TRANSPORTS, f"detections go by {DETECTION_TRANSPORTS}, not {transport!r}")
    require(transport != "mqtt" or have_broker, "detections via MQTT need a broker")


@dataclass(frozen=True, slots=True)
class PayloadConfig:
    """The world around a SITL team.

    Attributes:
        sysids: the aircraft (the first one's boot clock is the reference clock).
        origin: the run's origin (the first aircraft's home), NED truth about it.
        gcs: the daemon's listening address (camera and target messages go there).
        target: the ground vehicle; its ``start_time_s`` is on the reference clock [s].
        speedup: SITL's ``--speedup`` (the reference clock's rate between samples).
        camera_rate_hz: detections per second of each aircraft's clock [Hz].
        pose_rate_hz: SIM_STATE / GLOBAL_POSITION_INT rate asked of SERIAL1 [Hz].
        seed: camera noise seed (and the casual driver's).
        truth_log: JSON Lines truth log path, or None.
        wind_ned_mps: the simulated wind (blowing towards, NED) [m/s], for the truth log.
        roll_time_constant_s: the aircraft's identified roll time constant, for the truth log's meta.
        send_detections: send the detections (False: cameras silent, truth still logged).
        detections_via: ``mavlink`` (CAMERA_TRACKING_GEO_STATUS from compid 100) or ``mqtt``.
        mqtt: the broker for ``detections_via="mqtt"`` (also allows switching to it at run time).
        host: local address of every socket.
    """

    sysids: tuple[int, ...]
    origin: Origin
    gcs: Address
    target: TargetConfig = field(default_factory=TargetConfig)
    speedup: float = 1.0
    camera_rate_hz: float = 5.0
    pose_rate_hz: float = 10.0
    seed: int = 0
    truth_log: Path | None = None
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_time_constant_s: float | None = None
    send_detections: bool = True
    detections_via: str = "mavlink"
    mqtt: MqttBroker | None = None
    host: str = "127.0.0.1"

    def __post_init__(self) -> None:
        require(len(self.sysids) >= 1 and len(set(self.sysids)) == len(self.sysids), "bad payload sysids")
        require(self.target.sysid not in self.sysids, "the target sysid collides with an aircraft")
        require(0.1 <= self.speedup <= 100.0, "payload speedup must be in [0.1, 100]")
        require(0.1 <= self.camera_rate_hz <= 50.0, "camera rate must be in [0.1, 50] Hz")
        require(self.camera_rate_hz <= self.pose_rate_hz <= 100.0, "pose rate must be in [camera rate, 100]")
        _check_transport(self.detections_via, self.mqtt is not None)


class ReferenceClock:
    """The reference clock read at arrival times (see the module docstring). Pure: wall times passed in.

    Between two samples of the anchor it runs at ``rate`` for at most ``lead_ms`` (then waits for the
    anchor: a SITL that lags its speed-up is followed); an anchor silent for ``silence_s`` of wall time
    (killed, rebooting) no longer holds it back. It never runs backwards. Each aircraft's offset
    (its boot time minus the reference time) is learnt at its first sample and after its reboot (the
    anchor's is 0 until it reboots), and followed slowly for the others.

    Args:
        anchor: sysid whose boot clock defines the reference.
        rate: vehicle seconds per wall second between samples (SITL's speed-up).
    """

    def __init__(self, anchor: int, rate: float, lead_ms: float = 100.0, silence_s: float = 1.0) -> None:
        self.anchor = anchor
        self.rate = rate
        self.lead_ms = lead_ms
        self.silence_s = silence_s
        self._anchor_ms: float | None = None
        self._anchor_wall = 0.0
        self._last_out = -math.inf
        self.offsets_ms: dict[int, float] = {}
        self._last_boot_ms: dict[int, int] = {}

    def now_ms(self, wall_s: float) -> float | None:
        """Reference time at ``wall_s`` [ms], None before the anchor's first sample."""
        if self._anchor_ms is None:
            return None
        since = wall_s - self._anchor_wall
        ahead = self.rate * max(0.0, since) * 1e3
        if since < self.silence_s:
            ahead = min(ahead, self.lead_ms)
        self._last_out = max(self._last_out, self._anchor_ms + ahead)
        return self._last_out

    def observe(self, sysid: int, time_boot_ms: int, wall_s: float) -> float | None:
        """Take one boot-clock sample of ``sysid`` arriving at ``wall_s``; returns the reference time
        then (None while the anchor has not been heard)."""
        last = self._last_boot_ms.get(sysid)
        rebooted = last is not None and time_boot_ms < last - _REBOOT_JUMP_MS
        self._last_boot_ms[sysid] = time_boot_ms
        now = self.now_ms(wall_s)
        if sysid == self.anchor:
            if sysid not in self.offsets_ms or rebooted:
                self.offsets_ms[sysid] = 0.0 if now is None else time_boot_ms - now
            self._anchor_ms = time_boot_ms - self.offsets_ms[sysid]
            self._anchor_wall = wall_s
            return self.now_ms(wall_s)
        if now is None:
            return None
        if sysid not in self.offsets_ms or rebooted:
            self.offsets_ms[sysid] = time_boot_ms - now
        else:
            self.offsets_ms[sysid] += 0.05 * ((time_boot_ms - self.offsets_ms[sysid]) - now)
        return now


class _Aircraft:
    """What the payload knows of one aircraft (private)."""

    def __init__(self, sysid: int, index: int, link: SitlLink, camera: GimbalCamera) -> None:
        self.sysid = sysid
        self.index = index
        self.link = link
        self.camera = camera
        self.state: AircraftState | None = None
        self.state_wall_s = -math.inf
        self.next_camera_ms: float | None = None
        self.next_truth_ms: float | None = None
        self.last_boot_ms: int | None = None
        self.requested_peer: Address | None = None
        self.mode = "UNKNOWN"


class Payload:
    """Target, cameras and truth log beside a SITL team (see module docstring).

    ``await payload.start()`` binds the sockets; :attr:`serial1_addresses` then gives each aircraft's
    SERIAL1 destination for the launcher. ``await payload.stop()`` closes everything.
    """

    def __init__(self, config: PayloadConfig) -> None:
        self.config = config
        self.geodetic = LocalGeodetic(config.origin)
        self.clock = ReferenceClock(config.sysids[0], config.speedup)
        behaviour, apply = make_target_behaviour(config.target, config.origin, config.seed)
        self.target: TargetBehaviour = behaviour
        self.target_state: TargetState = behaviour.state
        self._target_time_ms = 0.0
        self.target_endpoint = TargetEndpoint(config.target.sysid, apply)
        self._aircraft: dict[int, _Aircraft] = {}
        self._companion: UdpTransport | None = None
        self._codecs: dict[int, MavlinkCodec] = {}
        self._target_codec = MavlinkCodec(config.target.sysid, 1)
        self._tasks: list[asyncio.Task[None]] = []
        self.truth: TruthLog | None = None
        self._next_target_truth_ms: float | None = None
        self.detections_sent = 0
        self.send_detections = config.send_detections
        self._detections_via = config.detections_via
        self.mqtt_cameras = None if config.mqtt is None else MqttCameras(config.mqtt)
        self._daemon_address: Address = config.gcs

    # -- lifecycle ---------------------------------------------------------------------------------
    @property
    def serial1_addresses(self) -> dict[int, Address]:
        return {s: a.link.local_address for s, a in self._aircraft.items()}

    @property
    def companion_address(self) -> Address:
        assert self._companion is not None, "start() first"
        return self._companion.local_address

    def restart_target(self, target: TargetConfig) -> None:
        """Replace the ground vehicle (e.g. to start it after the hand-over: ``start_time_s`` is on the
        reference clock); it is brought to the current reference time at once."""
        behaviour, apply = make_target_behaviour(target, self.config.origin, self.config.seed)
        self.target = behaviour
        self.target_state = behaviour.state
        self._target_time_ms = 0.0
        self.target_endpoint = TargetEndpoint(target.sysid, apply)
        now = self.clock.now_ms(time.monotonic())
        if now is not None:
            self._advance_target(now)

    @property
    def detections_via(self) -> str:
        """``mavlink`` or ``mqtt``: how the cameras deliver (may be switched while running)."""
        return self._detections_via

    @detections_via.setter
    def detections_via(self, transport: str) -> None:
        _check_transport(transport, self.mqtt_cameras is not None)
        self._detections_via = transport

    def reference_time_s(self) -> float | None:
        """The reference clock now [s] (None before the first aircraft has been heard)."""
        now = self.clock.now_ms(time.monotonic())
        return None if now is None else now * 1e-3

    def aircraft_state(self, sysid: int) -> AircraftState | None:
        """The latest true state of one aircraft (NED about the origin; time on the reference clock)."""
        return self._aircraft[sysid].state

    async def start(self) -> None:
        cfg = self.config
        cam_cfg = CameraConfig(seed=cfg.seed)
        loop = asyncio.get_running_loop()
        self._companion = await UdpTransport.open((cfg.host, 0))
        for i, sysid in enumerate(cfg.sysids):
            transport = await UdpTransport.open((cfg.host, 0))

            def on_message(msg: MavlinkMessage, wall: float, sysid: int = sysid) -> None:
                self._on_aircraft_message(sysid, msg, wall)

            link = SitlLink(transport, sysid, own_sysid=_PAYLOAD_SYSID, own_compid=191, on_message=on_message)
            self._aircraft[sysid] = _Aircraft(sysid, i, link, GimbalCamera(cam_cfg, i))
            self._codecs[sysid] = MavlinkCodec(sysid, _CAMERA_COMPONENT)
            self._tasks.append(loop.create_task(link.receive_forever(), name=f"payload-rx-{sysid}"))
        if cfg.truth_log is not None:
            self.truth = TruthLog(cfg.truth_log, self._meta())
        self._tasks.append(loop.create_task(self._companion_loop(), name="payload-companion-rx"))
        self._tasks.append(loop.create_task(self._housekeeping(), name="payload-housekeeping"))
        if self.mqtt_cameras is not None:
            self._tasks.append(loop.create_task(self.mqtt_cameras.run(), name="payload-mqtt-cameras"))

    def _meta(self) -> dict[str, object]:
        c = self.config
        return {
            "origin": {"lat_deg": c.origin.lat_deg, "lon_deg": c.origin.lon_deg, "alt_m": c.origin.alt_m},
            "n_aircraft": len(c.sysids),
            "sysids": list(c.sysids),
            "wind_ned_mps": list(c.wind_ned_mps),
            "gusts": False,
            "target_behaviour": c.target.behaviour,
            "seed": c.seed,
            "airframe": "arduplane-sitl",
            "lockstep": False,
            "roll_time_constant_s": c.roll_time_constant_s,
            "profile": "ardupilot",
            "target_sysid": c.target.sysid,
            "control_period_s": 1.0,
            "nav_noise": "none",
            "nav_noise_tau_s": 0.0,
            "boot_offsets_s": [0.0] * len(c.sysids),
            "nav_sigmas": None,
            "camera_sigmas": {
                "position_m": SIGMA_POSITION_M,
                "altitude_m": SIGMA_ALTITUDE_M,
                "euler_deg": math.degrees(SIGMA_EULER_RAD),
            },
            "speedup": c.speedup,
        }

    async def stop(self) -> None:
        if self.mqtt_cameras is not None:
            self.mqtt_cameras.close()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks.clear()
        for a in self._aircraft.values():
            a.link.close()
        if self._companion is not None:
            self._companion.close()
        if self.truth is not None:
            self.truth.close()

    async def __aenter__(self) -> Payload:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # -- periodic ----------------------------------------------------------------------------------
    async def _housekeeping(self) -> None:
        """(Re)ask each SERIAL1 for the pose streams (a restarted SITL forgets them), flush the log."""
        period = 0.5
        next_hb = 0.0
        while True:
            now = time.monotonic()
            for a in self._aircraft.values():
                fresh = now - a.state_wall_s < 2.0
                if a.link.peer is not None and (a.requested_peer != a.link.peer or not fresh):
                    a.requested_peer = a.link.peer
                    for mid in (dialect.MAVLINK_MSG_ID_SIM_STATE, dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
                        await a.link.request_interval(mid, self.config.pose_rate_hz)
            if now >= next_hb:  # the target's and the cameras' HEARTBEAT, 1 Hz of vehicle time
                next_hb = now + 1.0 / self.config.speedup
                self._send_heartbeats()
            if self.truth is not None:
                self.truth.flush()
            await asyncio.sleep(min(period, 1.0 / self.config.speedup))

    def _send_heartbeats(self) -> None:
        if self._companion is None:
            return
        hb = self.target_endpoint.heartbeat()
        self._companion.send_to(self._target_codec.pack(hb), self._daemon_address)
        if not self.send_detections or self._detections_via != "mavlink":
            return
        for sysid, a in self._aircraft.items():
            if a.state is None:
                continue
            cam = dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_CAMERA, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
            )
            self._companion.send_to(self._codecs[sysid].pack(cam), self._daemon_address)

    async def _companion_loop(self) -> None:
        """Messages for the target (the daemon's evasive input) arriving at the companion socket."""
        assert self._companion is not None
        while True:
            try:
                dgram = await self._companion.receive()
            except TransportClosedError:
                return
            for msg in self._target_codec.parse(dgram.data, dgram.source):
                if getattr(msg, "target_system", None) != self.config.target.sysid:
                    continue
                now_ms = self.clock.now_ms(time.monotonic())
                if now_ms is not None:
                    self._advance_target(now_ms)
                for comp, reply in self.target_endpoint.handle(msg, round((now_ms or 0.0) * 1e3)):
                    data = self._target_codec.pack(reply, source_component=comp)
                    self._companion.send_to(data, dgram.source)

    # -- world -------------------------------------------------------------------------------------
    def _advance_target(self, ref_ms: float) -> None:
        if ref_ms > self._target_time_ms:
            self.target_state = self.target.step((ref_ms - self._target_time_ms) * 1e-3)
            self._target_time_ms = ref_ms

    def _on_aircraft_message(self, sysid: int, msg: MavlinkMessage, wall: float) -> None:
        if msg.get_srcComponent() != 1:
            return
        a = self._aircraft[sysid]
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type not in (dialect.MAV_TYPE_GCS, dialect.MAV_TYPE_CAMERA):
                a.mode = ARDUPLANE_MODE_NAMES.get(int(msg.custom_mode), str(int(msg.custom_mode)))
        elif kind == "SIM_STATE":
            self._on_sim_state(a, msg, wall)
        elif kind == "GLOBAL_POSITION_INT":
            self._on_boot_time(a, int(msg.time_boot_ms), wall)

    def _on_sim_state(self, a: _Aircraft, msg: MavlinkMessage, wall: float) -> None:
        ref_ms = self.clock.now_ms(wall)
        if ref_ms is None:
            return
        lat = msg.lat_int * 1e-7 if getattr(msg, "lat_int", 0) else float(msg.lat)
        lon = msg.lon_int * 1e-7 if getattr(msg, "lon_int", 0) else float(msg.lon)
        o = self.config.origin
        n, e, d = pymap3d.geodetic2ned(lat, lon, float(msg.alt), o.lat_deg, o.lon_deg, o.alt_m)
        vn, ve, vd = float(msg.vn), float(msg.ve), float(msg.vd)
        wn, we, wd = self.config.wind_ned_mps
        a.state = AircraftState(
            time_s=ref_ms * 1e-3, north_m=float(n), east_m=float(e), down_m=float(d),
            v_north_mps=vn, v_east_mps=ve, v_down_mps=vd, u_mps=0.0, v_mps=0.0, w_mps=0.0,
            roll_rad=float(msg.roll), pitch_rad=float(msg.pitch), yaw_rad=float(msg.yaw),
            p_radps=float(msg.xgyro), q_radps=float(msg.ygyro), r_radps=float(msg.zgyro),
            airspeed_mps=math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + (vd - wd) ** 2),
            alpha_rad=0.0, beta_rad=0.0, throttle=0.0,
        )  # fmt: skip
        a.state_wall_s = wall
        self._advance_target(ref_ms)
        if self.truth is not None:
            if a.next_truth_ms is None or ref_ms >= a.next_truth_ms:
                a.next_truth_ms = (math.floor(ref_ms / _TRUTH_PERIOD_MS) + 1) * _TRUTH_PERIOD_MS
                self.truth.aircraft(ref_ms * 1e-3, a.sysid, a.state, a.mode)
            if self._next_target_truth_ms is None or ref_ms >= self._next_target_truth_ms:
                self._next_target_truth_ms = (math.floor(ref_ms / _TRUTH_PERIOD_MS) + 1) * _TRUTH_PERIOD_MS
                self.truth.target(ref_ms * 1e-3, self.target_state)

    def _on_boot_time(self, a: _Aircraft, time_boot_ms: int, wall: float) -> None:
        rebooted = a.last_boot_ms is not None and time_boot_ms < a.last_boot_ms - _REBOOT_JUMP_MS
        a.last_boot_ms = time_boot_ms
        ref_ms = self.clock.observe(a.sysid, time_boot_ms, wall)
        if ref_ms is None:
            return
        self._advance_target(ref_ms)
        period_ms = 1e3 / self.config.camera_rate_hz
        if a.next_camera_ms is None or rebooted:
            a.next_camera_ms = (math.floor(time_boot_ms / period_ms) + 1) * period_ms
            return
        if time_boot_ms < a.next_camera_ms:
            return
        a.next_camera_ms = (math.floor(time_boot_ms / period_ms) + 1) * period_ms
        if a.state is None or wall - a.state_wall_s > 0.5:
            return  # no fresh true pose: no picture
        det = a.camera.measure(a.state, self.target_state, ref_ms * 1e-3)
        if det is None:
            return
        if self.truth is not None:
            self.truth.detection(ref_ms * 1e-3, a.sysid, det)
        if self.send_detections:
            self._send_detection(a.sysid, det, time_boot_ms)

    def _send_detection(self, sysid: int, det: Detection, time_boot_ms: int) -> None:
        lat, lon, alt = self.geodetic.to_geodetic(det.north_m, det.east_m, det.down_m)
        if self._detections_via == "mqtt":
            assert self.mqtt_cameras is not None
            self.mqtt_cameras.publish(sysid, time_boot_ms, lat, lon, alt)
            self.detections_sent += 1
            return
        if self._companion is None:
            return
        nan = math.nan
        msg = dialect.MAVLink_camera_tracking_geo_status_message(
            dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, round(lat * 1e7), round(lon * 1e7), alt,
            nan, nan, nan, nan, nan, nan, det.range_m, nan, nan, 0,
        )  # fmt: skip
        self._companion.send_to(self._codecs[sysid].pack(msg), self._daemon_address)
        self.detections_sent += 1
