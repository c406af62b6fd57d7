"""Issue 10 over real loopback sockets: replayed and relayed signed packets, route hijacks with and
without signing, forged and replayed mode heartbeats, pinned addresses, and a camera at its own
address. The attacker is a separate socket."""

from __future__ import annotations

import pytest
from gcs_testkit import GUIDED, LOITER, geodetic
from test_daemon_memory import TARGET
from trust_kit import Attacker, UdpHarness, free_udp_port

from gcs.mqtt import MqttStats
from mavlink_io import SigningConfig, dialect, signing_key_from_passphrase

pytestmark = pytest.mark.timeout(120)

PASSPHRASE = "trust me"
KEY = signing_key_from_passphrase(PASSPHRASE)
SIGNED = {"link": {"signing_passphrase": PASSPHRASE, "signing_required": True}}


def heartbeat(mode: int) -> dialect.MAVLink_heartbeat_message:
    return dialect.MAVLink_heartbeat_message(
        dialect.MAV_TYPE_FIXED_WING,
        dialect.MAV_AUTOPILOT_ARDUPILOTMEGA,
        dialect.MAV_MODE_FLAG_SAFETY_ARMED | dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        mode,
        dialect.MAV_STATE_ACTIVE,
        3,
    )


def setpoints_to(datagrams: list[bytes]) -> int:
    return sum(1 for d in datagrams if len(d) > 9 and d[0] == 0xFD and d[7] == 82)


def events_named(h: UdpHarness, prefix: str) -> list[dict[str, object]]:
    return [e for e in h.daemon.events if str(e["what"]).startswith(prefix)]


async def test_signed_replays_and_relays_from_another_address_take_nothing() -> None:
    """Before: a fresh parser per address accepted replays up to 60 s old; a relay took the route and a
    24 s old signed LOITER heartbeat stopped commanding aircraft 1."""
    attacker = Attacker()
    async with UdpHarness(SIGNED, signing=SigningConfig(KEY)) as h:
        a1 = h.aircraft[1]
        # a genuine signed LOITER heartbeat of aircraft 1, captured and held back (never delivered)
        old_loiter = a1.codec.pack(heartbeat(LOITER))
        await h.engage()
        route = h.daemon.link.routes[1]  # type: ignore[union-attr]
        before = len(a1.setpoints)
        attacker.send(old_loiter, h.gcs)  # the attacker's first packet: a new address
        for _ in range(6):
            # then it replays every genuine packet of aircraft 1 from its own address
            n = len(a1.sent)
            rec = await h.tick()
            for _component, data in a1.sent[n:]:
                attacker.send(data, h.gcs)
            attacker.send(old_loiter, h.gcs)
        for _ in range(3):
            rec = await h.tick()
        assert h.daemon.link.routes[1] == route  # type: ignore[union-attr]
        assert h.daemon.core.authority[1].value == "controlled"
        assert not events_named(h, "mode changed")
        assert rec["commanded_sysids"] == [1, 2]
        assert len(a1.setpoints) > before
        assert setpoints_to(attacker.received()) == 0
        stats = h.daemon.stats()
        assert stats["codec"]["replayed"] >= 6 * 4
        assert stats["codec"]["signature_rejected"] >= stats["codec"]["replayed"]
    attacker.close()


async def test_relay_of_fresh_signed_packets_does_not_move_the_route() -> None:
    """A relay that forwards aircraft 1's packets before they arrive directly: authentic data, so it is
    used, but setpoints keep going to the aircraft's own address while that address is alive."""
    attacker = Attacker()
    async with UdpHarness(SIGNED, signing=SigningConfig(KEY)) as h:
        a1 = h.aircraft[1]
        await h.engage()
        route = h.daemon.link.routes[1]  # type: ignore[union-attr]
        real_send = a1.transport.send_to

        def relayed_first(data: bytes, to: object) -> None:
            attacker.send(data, h.gcs)  # the relay's copy arrives first
            real_send(data, h.gcs)

        a1.transport.send_to = relayed_first  # type: ignore[method-assign]
        for _ in range(6):
            rec = await h.tick()
        a1.transport.send_to = real_send  # type: ignore[method-assign]
        assert h.daemon.link.routes[1] == route  # type: ignore[union-attr]
        assert rec["commanded_sysids"] == [1, 2]
        assert h.daemon.stats()["link"]["routes"]["signed_other_source"] > 0
        assert setpoints_to(attacker.received()) == 0
    attacker.close()


async def test_unsigned_and_wrong_key_hijack_refused_under_signing() -> None:
    attacker = Attacker()
    async with UdpHarness(SIGNED, signing=SigningConfig(KEY)) as h:
        await h.engage()
        route = h.daemon.link.routes[1]  # type: ignore[union-attr]
        wrong = SigningConfig(signing_key_from_passphrase("guess"))
        for _ in range(4):
            attacker.send_as(1, heartbeat(LOITER), h.gcs)
            attacker.send_as(1, heartbeat(LOITER), h.gcs, signing=wrong)
            rec = await h.tick()
        stats = h.daemon.stats()["codec"]
        assert stats["unsigned_rejected"] >= 4
        assert stats["bad_signature"] >= 4
        assert h.daemon.link.routes[1] == route  # type: ignore[union-attr]
        assert rec["commanded_sysids"] == [1, 2]
        assert setpoints_to(attacker.received()) == 0
    attacker.close()


class MqttRecorder:
    """Stands in for the MQTT bridge: records what the daemon publishes."""

    def __init__(self) -> None:
        self.stats = MqttStats()
        self.published: list[tuple[str, dict[str, object]]] = []

    def publish(self, topic: str, payload: dict[str, object], retain: bool = False) -> None:
        self.published.append((topic, payload))


async def test_unsigned_hijack_is_a_conflict_that_stops_commanding_until_it_ends() -> None:
    """Before: one HEARTBEAT from a new address took the route; spoofed telemetry moved the state."""
    attacker = Attacker()
    mqtt = MqttRecorder()
    async with UdpHarness() as h:
        await h.engage()
        h.daemon.mqtt = mqtt  # type: ignore[assignment]
        a1 = h.aircraft[1]
        route = h.daemon.link.routes[1]  # type: ignore[union-attr]
        east_before = h.daemon.vehicles[1].position
        assert east_before is not None
        sent_before = len(a1.setpoints)
        records = []
        for _ in range(4):
            attacker.send_as(1, heartbeat(LOITER), h.gcs)
            attacker.send_as(1, dialect.MAVLink_global_position_int_message(
                (h.k + 5) * 1000, 0, 0, 0, 0, 0, 0, 0, 0), h.gcs)
            lat, lon, _ = geodetic(520.0, 10.0, 0.0)  # a detection 500 m off, "from" aircraft 1's camera
            nan = float("nan")
            attacker.send_as(1, dialect.MAVLink_camera_tracking_geo_status_message(
                dialect.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, int(lat * 1e7), int(lon * 1e7), 250.0,
                nan, nan, nan, nan, nan, nan, 50.0, nan, nan), h.gcs, compid=100)
            records.append(await h.tick())
        ev = events_named(h, "conflicting sources for sysid 1")
        assert len(ev) == 1
        assert ev[0]["what"] == (
            f"conflicting sources for sysid 1: {route.address[0]}:{route.address[1]}, "
            f"{attacker.address[0]}:{attacker.address[1]}"
        )
        assert ev[0]["level"] == "warning"
        assert ev[0]["what"] in [p["what"] for t, p in mqtt.published if t == "events"]
        # not commanded while conflicting; nothing to the attacker; the spoofed state never applied
        assert all(1 not in r["commanded_sysids"] for r in records[1:])
        assert len(a1.setpoints) <= sent_before + 2  # at most what was in flight
        assert h.daemon.link.routes[1] == route  # type: ignore[union-attr]
        assert h.daemon.core.authority[1].value == "controlled"
        assert h.daemon.vehicles[1].heartbeat.custom_mode == GUIDED  # type: ignore[union-attr]
        assert h.daemon.vehicles[1].position.time_boot_ms < h.k * 1000  # type: ignore[union-attr]
        for r in records:
            assert r["fused_target_en_m"] == pytest.approx(TARGET, abs=1.0)
        assert setpoints_to(attacker.received()) == 0
        # the attacker stops: after link_timeout_s of its silence the conflict ends, commanding resumes
        await h.wait_for(lambda: not h.daemon.link.route_conflicted(1))  # type: ignore[union-attr]
        for _ in range(12):
            rec = await h.tick()
            if rec["commanded_sysids"] == [1, 2]:
                break
        assert rec["commanded_sysids"] == [1, 2]
        assert events_named(h, "sources for sysid 1 agree again")
        stats = h.daemon.stats()["link"]["routes"]
        assert stats["conflicts"] == 1
        assert stats["conflicting_packets"] >= 8
    attacker.close()


async def test_a_pinned_aircraft_ignores_every_other_address() -> None:
    attacker = Attacker()
    port = free_udp_port()
    pin = {"link": {"pinned_addresses": (f"1=127.0.0.1:{port}",)}}
    async with UdpHarness(pin, ports={1: port}) as h:
        attacker.send_as(1, heartbeat(LOITER), h.gcs)  # the attacker speaks first
        await h.wait_for(lambda: h.daemon.stats()["link"]["routes"]["pinned_refused"] == 1)
        await h.engage()
        for _ in range(3):
            attacker.send_as(1, heartbeat(LOITER), h.gcs)
            rec = await h.tick()
        assert h.daemon.link.routes[1].address == ("127.0.0.1", port)  # type: ignore[union-attr]
        assert rec["commanded_sysids"] == [1, 2]
        assert h.daemon.stats()["link"]["routes"]["pinned_refused"] == 4
        assert len(events_named(h, "packets for sysid 1 from")) == 1
        assert not events_named(h, "conflicting")
        assert setpoints_to(attacker.received()) == 0
    attacker.close()


async def test_camera_at_its_own_address_heard_first_is_normal() -> None:
    """Before: the camera's packets were refused route moves, and a camera heard first took the
    aircraft's route (setpoints to the camera)."""
    async with UdpHarness(camera_socket=True) as h:
        for a in h.aircraft.values():  # cameras first, alone
            a.autopilot_muted = True  # type: ignore[attr-defined]
            a.emit(0, (20.0, 10.0), heartbeat=False)
            a.autopilot_muted = False  # type: ignore[attr-defined]
        await h.wait_for(lambda: h.daemon.stats()["codec"]["messages_in"] >= 2)
        assert h.daemon.link.routes == {}  # type: ignore[union-attr]  # no command route to a camera
        records = await h.engage()
        assert records[-1]["commanded_sysids"] == [1, 2]
        assert len(records[-1]["detections"]) == 2
        for s, a in h.aircraft.items():
            assert h.daemon.link.routes[s].address == a.address  # type: ignore[union-attr]
            assert a.camera_transport is not None
            assert a.camera_transport.local_address != a.address
        stats = h.daemon.stats()["link"]["routes"]
        assert stats["conflicts"] == 0
        assert stats["route_moves"] == 0
        assert not events_named(h, "conflicting")
