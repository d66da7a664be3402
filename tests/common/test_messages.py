"""Bus messages: every type round-trips; every malformed payload raises MessageError and nothing else."""

from __future__ import annotations

import json
import subprocess
import sys

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from .helpers import FAST, MEDIUM
from common import messages as M
from common.parameters import mid_parameters

P = mid_parameters()


def _result():
    return M.EvaluationResult(
        sender="sim-1", eval_id="e-1", run_id="run-1", individual_id="ind-3", agent_id="sim-1",
        agent_kind="sim", surface="A", status="ok", speed_m_per_min=4.2, stability=-0.3,
        duration_s=10.0, distance_m=0.7, reason="", started_at=1.5, compute_s=2.0, parameters=P,
        surface_parameters={"friction": 0.9, "name": "concrete", "soft": False},
        traces=M.Traces(imu_t=[0.0, 0.01], imu_quat=[[1, 0, 0, 0], [1, 0, 0, 0]],
                        imu_acc=[[0, 0, 9.8], [0, 0.1, 9.8]], imu_gyro=[[0, 0, 0], [0, 0, 0]],
                        pose_t=[0.0, 0.01], pose_pos=[[0, 0, 0], [0.001, 0, 0]],
                        pose_quat=[[1, 0, 0, 0], [1, 0, 0, 0]]),
    )


def _status():
    return M.RunStatus(sender="opt", run_id="run-1", state="running", generation=3, generations=32,
                       evaluations_done=24, evaluations_planned=256, hypervolume=1.5, agents=["sim-1"])


# one valid, non-default instance of every message type
EXAMPLES: dict[type, M.Message] = {
    M.AgentInfo: M.AgentInfo(sender="sim-1", agent_id="sim-1", kind="sim", surface="B",
                             parameter_space="dyret-spline-18/v1",
                             parameters=[{"name": "frequency", "low": 0.25, "high": 1.0, "unit": "Hz"}],
                             limits=M.EvaluationLimits(distance_m=2.0, duration_s=20.0),
                             can_self_reset=True, software_version="0.1.0",
                             surface_parameters={"hard": True}),
    M.AgentState: M.AgentState(sender="robot", agent_id="robot", state="walking", detail="gen 3", eval_id="e-1"),
    M.EvaluationRequest: M.EvaluationRequest(sender="opt", eval_id="e-1", run_id="run-1", individual_id="ind-3",
                                             parameters=P, surface="A", seed=7),
    M.EvaluationProgress: M.EvaluationProgress(sender="sim-1", eval_id="e-1", phase="walking", elapsed_s=3.0,
                                               distance_m=0.2),
    M.EvaluationResult: _result(),
    M.SubmitReply: M.SubmitReply(sender="sim-1", eval_id="e-1", accepted=True, state="done", result=_result()),
    M.ResultQuery: M.ResultQuery(sender="opt", ack=True),
    M.ResultReply: M.ResultReply(sender="sim-1", eval_id="e-1", state="done", result=_result()),
    M.JointTelemetry: M.JointTelemetry(sender="robot", t=1.0, position=[0.1] * 12, velocity=[0.0] * 12,
                                       current=[0.2] * 12, temperature=[40.0] * 12, voltage=[12.0] * 12,
                                       goal=[0.1] * 12),
    M.ImuTelemetry: M.ImuTelemetry(sender="robot", t=1.0, sample_time=0.99, quaternion=[1.0, 0.0, 0.0, 0.0],
                                   rate_of_turn=[0.0, 0.1, 0.0], acceleration=[0.0, 0.0, 9.81]),
    M.PoseTelemetry: M.PoseTelemetry(sender="robot", t=1.0, position=[0.1, 0.2, 0.3],
                                     quaternion=[1.0, 0.0, 0.0, 0.0], valid=False),
    M.LegTelemetry: M.LegTelemetry(sender="robot", t=1.0, lengths=[10.0] * 8, status=[0, 1, 2, 0, 0, 0, 1, 0]),
    M.HealthTelemetry: M.HealthTelemetry(sender="robot", state="cooldown", max_temperature_c=61.0, voltage_v=11.9,
                                         faults=["servo 3 hot"], counters={"rejected": 2}),
    M.GaitCommand: M.GaitCommand(sender="op", parameters=P, watchdog_s=0.5),
    M.MorphologyCommand: M.MorphologyCommand(sender="op", femur_length=20.0, tibia_length=80.0),
    M.TorqueCommand: M.TorqueCommand(sender="op", enabled=False),
    M.SimpleCommand: M.SimpleCommand(sender="op", reason="carried back"),
    M.CommandReply: M.CommandReply(sender="robot", command="stop", ok=False, error="not walking", state="idle"),
    M.RunStatus: _status(),
    M.RunEvaluation: M.RunEvaluation(sender="opt", run_id="run-1", eval_index=5, generation=0,
                                     individual_id="ind-3", eval_id="e-1", agent_id="sim-1", agent_kind="sim",
                                     surface="A", status="discarded", speed_m_per_min=4.2, stability=-0.3,
                                     duration_s=10.0, parameters=P, hypervolume=0.5),
    M.RunFront: M.RunFront(sender="opt", run_id="run-1", generation=3, hypervolume=1.5,
                           members=[M.FrontMember(individual_id="ind-3", speed_m_per_min=4.2, stability=-0.3,
                                                  parameters=P)]),
    M.OperatorRequest: M.OperatorRequest(sender="op", action="retry", reason="tripped on cable"),
    M.OperatorReply: M.OperatorReply(sender="opt", action="pause", ok=True, status=_status()),
    M.ErrorReply: M.ErrorReply(sender="robot", error="busy evaluating e-1", code="busy"),
}

TYPES = list(M.MESSAGE_TYPES)
ids = [t.__name__ for t in TYPES]


def test_every_message_type_has_an_example():
    assert set(EXAMPLES) == set(M.MESSAGE_TYPES)


@pytest.mark.parametrize("mtype", TYPES, ids=ids)
def test_round_trip(mtype):
    msg = EXAMPLES[mtype]
    payload = M.encode(msg)
    assert isinstance(payload, bytes)
    back = M.decode(mtype, payload)
    assert back == msg and type(back) is mtype
    # with the encoding given explicitly (as it arrives from zenoh), and as a str / bytearray
    assert M.decode(mtype, payload, M.encoding_for(mtype)) == msg
    assert M.decode(mtype, bytearray(payload)) == msg
    if M.encoding_for(mtype) == M.ENCODING_JSON:
        doc = json.loads(payload)
        assert doc["schema"] == f"dyret.{mtype.__name__}/v1" == M.schema_id(mtype)
        assert doc["sender"] == msg.sender and "stamp" in doc
        assert M.decode(mtype, payload.decode()) == msg
    else:
        assert M.encoding_for(mtype) == M.ENCODING_MSGPACK
        assert msgspec.msgpack.decode(payload)["schema"] == M.schema_id(mtype)


def test_every_message_carries_schema_sender_stamp():
    for mtype in TYPES:
        fields = set(mtype.__struct_fields__)
        assert {"sender", "stamp"} <= fields, mtype
        assert mtype.__struct_config__.tag == M.schema_id(mtype)


def test_decode_one_of():
    for mtype in (M.GaitCommand, M.SimpleCommand, M.OperatorRequest):
        msg = EXAMPLES[mtype]
        got = M.decode_one_of((M.GaitCommand, M.SimpleCommand, M.OperatorRequest), M.encode(msg))
        assert got == msg
    with pytest.raises(M.MessageError):
        M.decode_one_of((M.GaitCommand, M.SimpleCommand), M.encode(EXAMPLES[M.TorqueCommand]))
    with pytest.raises(M.MessageError):
        M.decode_one_of((M.GaitCommand, M.SimpleCommand), b"{not json")
    bad = json.loads(M.encode(EXAMPLES[M.GaitCommand]))
    bad["parameters"]["frequency"] = 9.0
    with pytest.raises(M.MessageError, match="frequency"):
        M.decode_one_of((M.GaitCommand, M.SimpleCommand), json.dumps(bad).encode())


# --- malformed input -----------------------------------------------------------------------------
def as_doc(mtype):
    payload = M.encode(EXAMPLES[mtype])
    if M.encoding_for(mtype) == M.ENCODING_JSON:
        return json.loads(payload)
    return msgspec.msgpack.decode(payload)


def as_payload(mtype, doc):
    if M.encoding_for(mtype) == M.ENCODING_JSON:
        return json.dumps(doc).encode()
    return msgspec.msgpack.encode(doc)


def assert_rejected(mtype, payload, match=None, **kw):
    with pytest.raises(M.MessageError) as e:
        M.decode(mtype, payload, **kw)
    assert type(e.value) is M.MessageError
    if match:
        assert match in str(e.value), str(e.value)
    return str(e.value)


@pytest.mark.parametrize("mtype", TYPES, ids=ids)
def test_malformed_and_truncated(mtype):
    payload = M.encode(EXAMPLES[mtype])
    for bad in (b"", b"{", b"[1, 2", b"null", b"\xff\xfe\x00", b"{}", b"[]", b"42", b'"text"'):
        assert_rejected(mtype, bad)
    step = max(1, len(payload) // 40)
    for n in range(0, len(payload) - 1, step):
        assert_rejected(mtype, payload[:n])
    assert_rejected(mtype, payload[:-1])


@pytest.mark.parametrize("mtype", TYPES, ids=ids)
def test_wrong_or_missing_schema(mtype):
    doc = as_doc(mtype)
    for schema in (f"dyret.{mtype.__name__}/v2", f"dyret.{mtype.__name__}/v0", "dyret.Nonsense/v1", 1, None):
        assert_rejected(mtype, as_payload(mtype, {**doc, "schema": schema}))
    other = M.ErrorReply if mtype is not M.ErrorReply else M.AgentState
    assert_rejected(mtype, as_payload(mtype, {**doc, "schema": M.schema_id(other)}))
    del doc["schema"]
    text = assert_rejected(mtype, as_payload(mtype, doc))
    assert "schema" in text


@pytest.mark.parametrize("mtype", TYPES, ids=ids)
def test_wrong_types_missing_and_unknown_fields(mtype):
    doc = as_doc(mtype)
    for name in mtype.__struct_fields__:
        if name in doc:
            # a value of a type no field accepts
            assert_rejected(mtype, as_payload(mtype, {**doc, name: {"x": [1]}}))
    assert_rejected(mtype, as_payload(mtype, {**doc, "unexpected": 1}), match="unexpected")
    # every field without a default is required
    required = [f.encode_name for f in msgspec.structs.fields(mtype) if f.required]
    for name in required:
        reduced = {k: v for k, v in doc.items() if k != name}
        assert_rejected(mtype, as_payload(mtype, reduced), match=name)


def test_slugs_and_literals_validated():
    doc = as_doc(M.EvaluationRequest)
    for bad in ("Has Space", "UPPER", "", "a/b", "*", "-lead", "x" * 64, "e-1\n"):
        assert_rejected(M.EvaluationRequest, as_payload(M.EvaluationRequest, {**doc, "eval_id": bad}))
    doc = as_doc(M.AgentState)
    assert_rejected(M.AgentState, as_payload(M.AgentState, {**doc, "state": "dancing"}), match="state")
    doc = as_doc(M.ImuTelemetry)
    assert_rejected(M.ImuTelemetry, as_payload(M.ImuTelemetry, {**doc, "quaternion": [1.0, 0.0, 0.0]}))
    assert_rejected(M.ImuTelemetry, as_payload(M.ImuTelemetry, {**doc, "acceleration": [float("nan"), 0.0, 0.0]}))


@pytest.mark.parametrize("mtype", [M.EvaluationRequest, M.GaitCommand])
@pytest.mark.parametrize("change,name", [
    ({"frequency": 1.5}, "frequency"),
    ({"tibia_length": -1.0}, "tibia_length"),
    ({"wag_phase": 0.5}, "wag_phase"),
    ({"warp_factor": 1.0}, "warp_factor"),
])
def test_out_of_range_parameters(mtype, change, name):
    doc = as_doc(mtype)
    doc["parameters"] = {**doc["parameters"], **change}
    assert_rejected(mtype, as_payload(mtype, doc), match=name)
    doc["parameters"] = {k: v for k, v in P.items() if k != "lift_duration"}
    assert_rejected(mtype, as_payload(mtype, doc), match="lift_duration")


def test_out_of_range_fields():
    doc = as_doc(M.MorphologyCommand)
    assert_rejected(M.MorphologyCommand, as_payload(M.MorphologyCommand, {**doc, "femur_length": 51.0}))
    assert_rejected(M.MorphologyCommand, as_payload(M.MorphologyCommand, {**doc, "tibia_length": -0.1}))
    doc = as_doc(M.GaitCommand)
    assert_rejected(M.GaitCommand, as_payload(M.GaitCommand, {**doc, "watchdog_s": 0.0}))
    doc = as_doc(M.EvaluationRequest)
    assert_rejected(M.EvaluationRequest,
                    as_payload(M.EvaluationRequest, {**doc, "limits": {"distance_m": -1.0, "duration_s": 10.0}}))
    assert_rejected(M.EvaluationRequest, as_payload(M.EvaluationRequest, {**doc, "seed": -1}))
    assert_rejected(M.EvaluationRequest, b'{"schema": "dyret.EvaluationRequest/v1", "stamp": 1e999}')


def test_oversized_payload():
    payload = M.encode(EXAMPLES[M.SimpleCommand])
    assert_rejected(M.SimpleCommand, payload, match="limit", max_bytes=len(payload) - 1)
    assert M.decode(M.SimpleCommand, payload, max_bytes=len(payload)) == EXAMPLES[M.SimpleCommand]
    huge = b" " * (M.MAX_MESSAGE_BYTES + 1)
    assert_rejected(M.EvaluationResult, huge, match="limit")


@pytest.mark.parametrize("payload", [None, 42, 1.5, ["a"], {"schema": "x"}, object()])
def test_non_bytes_payload(payload):
    assert_rejected(M.AgentState, payload)


@MEDIUM
@given(st.sampled_from(TYPES), st.binary(max_size=300))
def test_random_bytes_only_raise_message_error(mtype, data):
    try:
        msg = M.decode(mtype, data)
    except M.MessageError:
        return
    assert type(msg) is mtype  # astronomically unlikely, but then it must be a valid message


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=5),
    max_leaves=20,
)


@MEDIUM
@given(st.sampled_from(TYPES), json_values, st.sampled_from([None, M.ENCODING_JSON, M.ENCODING_MSGPACK]))
def test_random_documents_only_raise_message_error(mtype, value, encoding):
    payload = msgspec.msgpack.encode(value) if encoding == M.ENCODING_MSGPACK else json.dumps(value).encode()
    try:
        msg = M.decode(mtype, payload, encoding)
    except M.MessageError:
        return
    assert type(msg) is mtype


@pytest.mark.slow
@FAST
@given(st.sampled_from(TYPES), st.data())
def test_mutated_valid_documents_only_raise_message_error(mtype, data):
    doc = as_doc(mtype)
    key = data.draw(st.sampled_from(sorted(doc)))
    doc[key] = data.draw(json_values)
    try:
        msg = M.decode(mtype, as_payload(mtype, doc))
    except M.MessageError:
        return
    assert type(msg) is mtype


# --- dyret schema --------------------------------------------------------------------------------
@pytest.mark.slow
def test_schema_command_prints_every_message():
    out = subprocess.run([sys.executable, "-m", "dyret.cli", "schema"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    schemas = json.loads(out.stdout)
    assert isinstance(schemas, dict)
    assert set(schemas) == {t.__name__ for t in M.MESSAGE_TYPES}
    for name, schema in schemas.items():
        assert "$ref" in schema or "properties" in schema, name
        body = schema["$defs"][name] if "$defs" in schema and name in schema["$defs"] else schema
        assert "schema" in body["properties"] and "schema" in body.get("required", []), name
    one = subprocess.run([sys.executable, "-m", "dyret.cli", "schema", "--message", "EvaluationRequest"],
                         capture_output=True, text=True, timeout=60)
    assert one.returncode == 0 and list(json.loads(one.stdout)) == ["EvaluationRequest"]
    bad = subprocess.run([sys.executable, "-m", "dyret.cli", "schema", "--message", "Nope"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "Nope" in bad.stderr


def test_agent_info_from_before_the_energy_decodes_as_not_measuring_it():
    """An agent that does not say whether it measures energy (an older one) is taken not to."""
    info = M.AgentInfo(sender="sim-1", agent_id="sim-1", kind="sim", parameter_space="p", measures_energy=True)
    doc = json.loads(M.encode(info))
    assert doc["measures_energy"] is True and M.decode(M.AgentInfo, M.encode(info)).measures_energy
    del doc["measures_energy"]
    assert M.decode(M.AgentInfo, json.dumps(doc).encode()).measures_energy is False
