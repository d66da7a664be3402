"""Seeded generators of bad payloads for every message an agent or the optimizer receives.

Each generator starts from a valid message of the expected type (so the bad payloads sit close to
the valid ones, where validation bugs live) and yields (category, bytes). Categories: random bytes
and text, bare JSON values, truncations, byte mutations, wrong schema version or message type,
missing fields, wrong types, out-of-range values, unknown fields, the wrong encoding (msgpack),
oversized and deeply nested payloads. `invalid_payloads` keeps only payloads the reference decoder
rejects (a random mutation can land on another valid message, e.g. by changing a digit); the
categories that are invalid by construction are checked to be rejected too.
"""

from __future__ import annotations

import json
from typing import Iterator

import msgspec
import numpy as np

from common import messages as m
from common.parameters import PARAMETERS, mid_parameters

# Categories every payload of which must be invalid whatever the values (no filtering needed).
ALWAYS_INVALID = {"truncated", "wrong_version", "wrong_message", "oversized", "deep", "json_value",
                  "random_bytes", "encoding"}

BAD_SLUGS = ["", "UPPER", "a" * 64, "../etc", "a b", "a\n", "-a", "a/b", "a*", "é", "a\x00"]
WRONG_VALUES = [None, True, False, 0, -1, 1.5, -1e300, 2**64, "x", "", [], {}, [1, 2], {"a": 1}, "1.0"]


def templates() -> dict[str, m.Message]:
    """One valid message per receiving endpoint kind."""
    return {
        "submit": m.EvaluationRequest(eval_id="e-fuzz", run_id="r-fuzz", individual_id="i-fuzz",
                                      parameters=mid_parameters(), seed=1),
        "gait": m.GaitCommand(parameters=mid_parameters(), watchdog_s=1.0),
        "morphology": m.MorphologyCommand(femur_length=10.0, tibia_length=20.0),
        "torque": m.TorqueCommand(enabled=False),
        "simple": m.SimpleCommand(reason="fuzz"),
        "result": m.ResultQuery(ack=True),
        "operator": m.OperatorRequest(action="pause", reason="fuzz"),
        "state": m.AgentState(agent_id="sim-fuzz", state="walking", eval_id="e-fuzz"),
        "progress": m.EvaluationProgress(eval_id="e-fuzz", phase="walking", elapsed_s=1.0, distance_m=0.1),
    }


def result_template() -> m.EvaluationResult:
    """A valid result of the kind the dispatcher receives on agents/<id>/eval/<eval_id>."""
    return m.EvaluationResult(eval_id="e-fuzz", run_id="r-fuzz", individual_id="i-fuzz", agent_id="sim-fuzz",
                              agent_kind="sim", surface="A", status="ok", speed_m_per_min=4.0, stability=-0.3,
                              duration_s=10.0, distance_m=0.7, started_at=1.0, compute_s=0.5,
                              parameters=mid_parameters(),
                              traces=m.Traces(imu_t=[0.0, 0.01], imu_acc=[[0.0, 0.0, 9.8]] * 2,
                                              imu_quat=[[1.0, 0.0, 0.0, 0.0]] * 2, pose_t=[0.0, 0.01],
                                              pose_pos=[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]))


def _json(obj) -> bytes:
    return json.dumps(obj).encode()


def _random_value(rng: np.random.Generator, depth: int = 0):
    k = rng.integers(0, 8 if depth < 3 else 5)
    if k == 0:
        return None
    if k == 1:
        return bool(rng.integers(0, 2))
    if k == 2:
        return int(rng.integers(-2**62, 2**62))
    if k == 3:
        return float(rng.normal() * 10.0 ** int(rng.integers(-5, 300)))
    if k == 4:
        return "".join(chr(c) for c in rng.integers(32, 0x2FF, size=rng.integers(0, 20)))
    if k in (5, 6):
        return [_random_value(rng, depth + 1) for _ in range(rng.integers(0, 5))]
    return {f"k{rng.integers(0, 99)}": _random_value(rng, depth + 1) for _ in range(rng.integers(0, 5))}


def generate(message: m.Message, rng: np.random.Generator, n_random: int = 60) -> Iterator[tuple[str, bytes]]:
    """Bad payloads derived from a valid message (see the module docstring)."""
    mtype = type(message)
    valid = m.encode(message)
    base = msgspec.json.decode(valid)  # dict with "schema"
    tag = base["schema"]

    for _ in range(n_random):
        yield "random_bytes", rng.bytes(int(rng.integers(1, 400)))
        yield "random_text", "".join(chr(c) for c in rng.integers(32, 127, size=rng.integers(1, 200))).encode()
        yield "random_json", _json({**{"schema": tag}, **{k: _random_value(rng) for k in base if k != "schema"}})
    for v in [b"null", b"true", b"0", b"-1", b"1e400", b'"x"', b"[]", b"{}", b"NaN", b"Infinity", b"[1,2,3]",
              b'"', b"{", b"}", b"[", b"\x00", b"\xff\xfe", b" ", b"\n"]:
        yield "json_value", v
    for k in sorted(set(int(x) for x in rng.integers(1, len(valid), size=min(80, len(valid) - 1)))):
        yield "truncated", valid[:k]
    for _ in range(n_random):
        b = bytearray(valid)
        for _ in range(int(rng.integers(1, 6))):
            op, i = rng.integers(0, 3), int(rng.integers(0, len(b)))
            if op == 0:
                b[i] = int(rng.integers(0, 256))
            elif op == 1:
                del b[i]
            else:
                b.insert(i, int(rng.integers(0, 256)))
        yield "mutated", bytes(b)
    name = mtype.__name__
    for schema in [f"dyret.{name}/v0", f"dyret.{name}/v2", f"dyret.{name}/v999", f"dyret.{name}",
                   f"{name}/v1", f"dyret.{name.lower()}/v1", f"dyret.{name}/v1 ", 1, None, [tag], {"v": 1}]:
        yield "wrong_version", _json({**base, "schema": schema})
    yield "wrong_version", _json({k: v for k, v in base.items() if k != "schema"})
    for other in templates().values():
        if type(other) is not mtype:
            yield "wrong_message", m.encode(other)
    for k in base:
        if k != "schema":
            yield "missing_field", _json({kk: v for kk, v in base.items() if kk != k})
    for k in base:
        if k == "schema":
            continue
        for v in WRONG_VALUES:
            yield "wrong_type", _json({**base, k: v})
    yield from _out_of_range(base)
    for extra in ({"zzz": 1}, {"__proto__": {}}, {"Schema": tag}, {"": None}):
        yield "unknown_field", _json({**base, **extra})
    yield "encoding", msgspec.msgpack.encode(message)
    for size in (m.MAX_CONTROL_BYTES + 1, 256 * 1024, 1024 * 1024):
        filler = size - len(valid) + 20
        yield "oversized", _json({**base, "sender": "x" * filler})[:max(size, m.MAX_CONTROL_BYTES + 1)]
    yield "oversized", b" " * (m.MAX_CONTROL_BYTES + 1) + valid  # padding is bytes, counted before parsing
    depth = 20000  # 40 KB: under the size limit, so the parser itself meets the nesting
    yield "deep", b"[" * depth + b"]" * depth
    yield "deep", b'{"a":' * 6000 + b"1" + b"}" * 6000
    yield "deep", b"[" * (m.MAX_CONTROL_BYTES - 10)  # unterminated
    first = next(k for k in base if k != "schema")
    yield "deep", (valid[:-1] + b', "' + first.encode() + b'": ' + b"[" * depth + b"]" * depth + b"}")


def _out_of_range(base: dict) -> Iterator[tuple[str, bytes]]:
    for k, v in base.items():
        if k == "schema":
            continue
        if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "stamp":
            for bad in (-1e13, 1e13, -1, v + 1e9, v - 1e9, 1e308, -1e308):
                yield "out_of_range", _json({**base, k: bad})
        if isinstance(v, float):  # JSON has no NaN or inf: the literals, and numbers that overflow
            field = b'"%s": ' % k.encode()
            for bad in (b"NaN", b"Infinity", b"-Infinity", b"1e400", b"-1e400"):
                yield "out_of_range", _json({**base, k: 0.0}).replace(field + b"0.0", field + bad)
        if k in ("eval_id", "run_id", "individual_id", "agent_id"):
            for bad in BAD_SLUGS:
                yield "out_of_range", _json({**base, k: bad})
        if k in ("action", "state", "phase"):
            for bad in ("PAUSE", "shutdown", "", "pause ", "walking\n"):
                yield "out_of_range", _json({**base, k: bad})
        if k in ("reason", "detail", "sender"):
            yield "out_of_range", _json({**base, k: "x" * 3000})
        if k == "limits":
            for lim in ({"distance_m": 0}, {"distance_m": -1}, {"distance_m": 101}, {"duration_s": 0},
                        {"duration_s": 601}, {"duration_s": 1e308}):
                yield "out_of_range", _json({**base, k: lim})
        if k == "parameters":
            for p in PARAMETERS:
                span = p.high - p.low
                for bad in (p.low - span, p.high + span, p.low - 1e-3 * span - 1e-9, 1e308, -1e308):
                    yield "out_of_range", _json({**base, k: {**v, p.name: bad}})
                yield "out_of_range", _json({**base, k: {kk: vv for kk, vv in v.items() if kk != p.name}})
            yield "out_of_range", _json({**base, k: {**v, "not_a_parameter": 1.0}})
            yield "out_of_range", _json({**base, k: {f"p{i}": 0.0 for i in range(65)}})


def is_valid(mtype: type[m.Message], payload: bytes, max_bytes: int = m.MAX_CONTROL_BYTES) -> bool:
    try:
        m.decode(mtype, payload, max_bytes=max_bytes)
        return True
    except m.MessageError:
        return False


def invalid_payloads(message: m.Message, seed: int, n_random: int = 60,
                     max_bytes: int = m.MAX_CONTROL_BYTES) -> list[tuple[str, bytes]]:
    """The generated payloads the reference decoder rejects; asserts every always-invalid one is
    (max_bytes: the receiver's size limit; "oversized" is only always-invalid under the control one)."""
    rng = np.random.default_rng(seed)
    out = []
    for category, payload in generate(message, rng, n_random):
        if is_valid(type(message), payload, max_bytes):
            assert category not in ALWAYS_INVALID or (category == "oversized" and max_bytes > m.MAX_CONTROL_BYTES), \
                (category, payload[:200])
            continue
        out.append((category, payload))
    return out
