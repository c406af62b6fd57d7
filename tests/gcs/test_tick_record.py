"""The tick record (gcs.tick_record): its run-log line, byte for byte as written by hand from
docs/INTERFACES.md section 4 (the keys and values experiments.logs reads), its MQTT payloads as
docs/MQTT.md documents them, and that the documented schema and the code's field lists agree."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from gcs.detections import DetectionView
from gcs.mqtt import STATUS_FIELDS, status_payload
from gcs.recorder import RunLog, jsonable
from gcs.safety import Authority
from gcs.tick_record import (
    AIRCRAFT_FIELDS,
    DETECTION_FIELDS,
    TICK_TOPIC_FIELDS,
    TICK_TOPICS,
    TickRecord,
    tick_payloads,
)

MQTT_DOC = Path(__file__).resolve().parents[2] / "docs" / "MQTT.md"

ROW0 = [1.0, 2.0, 0.5, -0.25, 10.0, 20.0, 1.5, -0.5]
ROW1 = [2.0, 3.0, 0.5, -0.25, 11.5, 19.5, 1.5, -0.5]
RECORD = TickRecord(
    k=3,
    t_s=3.0,
    phase="engaged",
    sysids=(1,),
    commanded_sysids=(1,),
    uav_states=((1.0, 2.0, 0.5, -0.25),),
    detections=(DetectionView(1, 10.0, 20.0, np.eye(2) * 4.0, 0.5, "mavlink"),),
    fused_target_en_m=np.array([10.0, 20.0]),
    target_measured=True,
    fused_cov_en_m2=np.eye(2) * 4.0,
    state_estimate=np.array(ROW0),
    wind_estimate_en_mps=np.array([0.5, math.nan]),
    worst_case_accel_en_mps2=np.array([1.0, -0.5]),
    predicted_states=np.array([ROW0, ROW1]),
    roll_cmd_mav_rad=(0.25,),
    status="converged",
    iterations=12,
    attempts=1,
    solve_time_s=0.125,
    first_attempt_converged=True,
    first_order_stationary=False,
    verified_minmax=True,
    evasive_accel_source="converged",
    latency_s=0.0625,
    tick_trigger="telemetry",
    clock_offsets_ms=((1, 0), (2, -37_200)),
)
COV = "[[4.0,0.0],[0.0,4.0]]"
LINE = (
    '{"kind":"tick","k":3,"t_s":3.0,"engaged":true,"phase":"engaged","sysids":[1],"commanded_sysids":[1],'
    '"uav_states":[[1.0,2.0,0.5,-0.25]],'
    f'"detections":[{{"sysid":1,"east_m":10.0,"north_m":20.0,"cov_en_m2":{COV},"age_s":0.5,"source":"mavlink"}}],'
    f'"fused_target_en_m":[10.0,20.0],"target_measured":true,"fused_cov_en_m2":{COV},'
    '"state_estimate":[1.0,2.0,0.5,-0.25,10.0,20.0,1.5,-0.5],"target_estimate_en_m":[10.0,20.0],'
    '"wind_estimate_en_mps":[0.5,null],"worst_case_accel_en_mps2":[1.0,-0.5],'
    '"predicted_states":[[1.0,2.0,0.5,-0.25,10.0,20.0,1.5,-0.5],[2.0,3.0,0.5,-0.25,11.5,19.5,1.5,-0.5]],'
    '"roll_cmd_paper_rad":[-0.25],"roll_cmd_mav_rad":[0.25],"status":"converged","iterations":12,'
    '"attempts":1,"solve_time_s":0.125,"first_attempt_converged":true,"first_order_stationary":false,'
    '"verified_minmax":true,"evasive_accel_source":"converged","latency_s":0.0625,"tick_trigger":"telemetry",'
    '"clock_offsets_ms":{"1":0,"2":-37200}}\n'
)


def test_the_run_log_line_of_a_record(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "run.jsonl")
    log.write(RECORD.log_fields())
    log.close()
    assert (tmp_path / "run.jsonl").read_text() == LINE


def test_a_record_without_a_plan() -> None:
    bare = dataclasses.replace(
        RECORD, commanded_sysids=(), state_estimate=None, predicted_states=None, roll_cmd_mav_rad=None,
        evasive_accel_source=None, latency_s=None, clock_offsets_ms=(),
    )
    fields = bare.log_fields()
    assert fields["engaged"] is False
    assert fields["target_estimate_en_m"] is None
    assert fields["roll_cmd_paper_rad"] is None
    assert fields["roll_cmd_mav_rad"] is None
    assert fields["clock_offsets_ms"] == {}
    # a state estimate too short for the team has no target in it
    short = dataclasses.replace(RECORD, sysids=(1, 2), state_estimate=np.array(ROW0))
    assert short.target_estimate_en_m is None


def test_the_mqtt_payloads_of_a_record() -> None:
    cov = [[4.0, 0.0], [0.0, 4.0]]
    base = {"k": 3, "t_s": 3.0}
    expected = {
        "state": {
            **base,
            "phase": "engaged",
            "aircraft": [
                {"sysid": 1, "east_m": 1.0, "north_m": 2.0, "psi_rad": 0.5, "phi_rad": -0.25,
                 "commanded": True}
            ],
            "target_estimate_en_m": [10.0, 20.0],
            "target_velocity_en_mps": [1.5, -0.5],
            "fused_target_en_m": [10.0, 20.0],
            "fused_cov_en_m2": cov,
            "detections": [
                {"sysid": 1, "east_m": 10.0, "north_m": 20.0, "cov_en_m2": cov, "age_s": 0.5,
                 "source": "mavlink"}
            ],
        },
        "plan": {
            **base,
            "status": "converged",
            "sysids": [1],
            "roll_cmd_mav_rad": [0.25],
            "worst_case_accel_en_mps2": [1.0, -0.5],
            "planned_paths_en_m": [[[1.0, 2.0], [2.0, 3.0]]],
            "worst_case_target_path_en_m": [[10.0, 20.0], [11.5, 19.5]],
        },
        "wind": {**base, "wind_estimate_en_mps": [0.5, None]},
        "metrics": {**base, "solve_time_s": 0.125, "latency_s": 0.0625, "iterations": 12, "attempts": 1},
    }
    payloads = RECORD.payloads()
    assert payloads == expected
    assert tuple(payloads) == TICK_TOPICS
    assert {t: tuple(p) for t, p in payloads.items()} == dict(TICK_TOPIC_FIELDS)
    assert tuple(payloads["state"]["aircraft"][0]) == AIRCRAFT_FIELDS
    assert tuple(payloads["state"]["detections"][0]) == DETECTION_FIELDS
    # the same payloads from the line read back from a run log (the replay)
    assert tick_payloads(json.loads(LINE)) == expected
    json.dumps(payloads, allow_nan=False)  # JSON-ready as they are


def test_the_status_payload() -> None:
    authority = {1: Authority.CONTROLLED, 2: Authority.OVERRIDDEN}
    payload = status_payload("engaged", authority, {1: True, 2: False})
    assert payload == {
        "status": "online",
        "phase": "engaged",
        "authority": {"1": "controlled", "2": "overridden"},
        "connected": {"1": True, "2": False},
    }
    assert tuple(payload) == STATUS_FIELDS


def documented_fields(row_key: str) -> list[str]:
    """The quoted names in the first {...} of the docs/MQTT.md table row whose first cell is ``row_key``."""
    for line in MQTT_DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == f"`{row_key}`":
            payload = cells[-1]
            first = payload[payload.index("{") : payload.index("}") + 1]
            return re.findall(r'"([a-z0-9_]+)"', first)
    raise AssertionError(f"docs/MQTT.md documents no {row_key}")


@pytest.mark.parametrize("topic", TICK_TOPICS)
def test_docs_document_the_tick_topics_as_built(topic: str) -> None:
    assert documented_fields(f"<prefix>/{topic}") == ["v", *TICK_TOPIC_FIELDS[topic]]


def test_docs_document_the_status_and_the_list_entries_as_built() -> None:
    assert documented_fields("<prefix>/status") == ["v", *STATUS_FIELDS]
    assert documented_fields("state.aircraft") == list(AIRCRAFT_FIELDS)
    assert documented_fields("state.detections") == list(DETECTION_FIELDS)


def test_the_record_is_immutable_and_its_forms_are_fresh() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        RECORD.latency_s = 1.0  # type: ignore[misc]
    fields = RECORD.log_fields()
    fields["sysids"].append(9)
    assert RECORD.log_fields()["sysids"] == [1]
    assert jsonable(RECORD.log_fields()) == json.loads(LINE)
