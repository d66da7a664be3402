"""Every message on the bus (docs/bus.md "Messages") as a typed, validated msgspec struct, and its codec.

Every message carries `schema` (name and version, e.g. "dyret.EvaluationRequest/v1"), the sender's
id and a timestamp. The control plane is JSON (readable with any Zenoh tool); high-rate telemetry
may use MessagePack. `decode` validates types, ranges and parameters, and turns every failure into
a MessageError with a readable reason: nothing else escapes it.
"""

from __future__ import annotations

import time
from typing import Annotated, Literal, TypeVar

import msgspec
from msgspec import Meta, Struct, field

from . import bounds as b
from . import hardware as hw
from . import run_defaults
from .parameters import ParameterError, validate_parameters
from .status import AgentStateName, EvalStatus, RecordStatus, RunStateName
from .text import TEXT_MAX_CHARS

SCHEMA_VERSION = 1
ENCODING_JSON = "application/json"
ENCODING_MSGPACK = "application/msgpack"
MAX_CONTROL_BYTES = 64 * 1024  # requests, commands, operator actions
MAX_MESSAGE_BYTES = 16 * 1024 * 1024  # results with traces
MAX_QUEUE_DEPTH = 8  # evaluations an agent may accept behind the running one (AgentInfo.queue_depth)

# (?!\n): Python's `$` also matches before a final newline, which must not pass as a slug.
Slug = Annotated[str, Meta(pattern=r"^[a-z0-9][a-z0-9_-]{0,62}(?!\n)$", max_length=63)]
SlugOrEmpty = Annotated[str, Meta(pattern=r"^([a-z0-9][a-z0-9_-]{0,62})?(?!\n)$", max_length=63)]
Text = Annotated[str, Meta(max_length=TEXT_MAX_CHARS)]
# Every float below has a physical range (common.bounds): NaN, inf and absurd values are refused.
_F = TypeVar("_F")
Vec3 = Annotated[list[_F], Meta(min_length=3, max_length=3)]
Per12 = Annotated[list[_F], Meta(min_length=12, max_length=12)]
Per8 = Annotated[list[_F], Meta(min_length=8, max_length=8)]
Quat = Annotated[list[b.QuatComponent], Meta(min_length=4, max_length=4)]  # w, x, y, z
ParameterDict = Annotated[dict[str, b.Number], Meta(max_length=64, extra_json_schema=b.PARAMETER_SCHEMA)]
Scalar = str | b.Number | bool

AgentKind = Literal["robot", "sim"]
OperatorAction = Literal["pause", "resume", "retry", "discard", "abort", "ready", "status"]
# What a run keeps of each evaluation's raw traces, and so what the agent sends it (common.traces)
TracesMode = Literal["full", "reduced", "none"]


class MessageError(ValueError):
    """A payload that is not a valid message of the expected type; the text says why."""


def _validate_parameters_if_any(parameters: dict[str, float]) -> dict[str, float]:
    """A parameter set that is there is a whole and valid one (errors name the parameter)."""
    return validate_parameters(parameters) if parameters else parameters


def _tag(class_name: str) -> str:
    return f"dyret.{class_name}/v{SCHEMA_VERSION}"


class Message(Struct, kw_only=True, forbid_unknown_fields=True, tag_field="schema", tag=_tag):
    sender: Annotated[str, Meta(max_length=63)] = ""
    stamp: b.UnixSeconds = field(default_factory=time.time)

    def validate(self) -> None:
        """Checks beyond types (ranges that depend on other fields); raise ValueError."""


# --- agents --------------------------------------------------------------------------------
class EvaluationLimits(Struct, kw_only=True, forbid_unknown_fields=True):
    distance_m: b.EvalDistanceM = run_defaults.DISTANCE_M
    duration_s: b.EvalDurationS = run_defaults.DURATION_S


class AgentInfo(Message, kw_only=True):
    agent_id: Slug
    kind: AgentKind
    surface: str | None = None
    parameter_space: str
    parameters: list[dict[str, Scalar]] = []
    limits: EvaluationLimits = field(default_factory=EvaluationLimits)
    can_self_reset: bool = False
    software_version: str = ""
    surface_parameters: dict[str, Scalar] = {}
    # accepted evaluations that may wait behind the running one (0: submit the next when one ends)
    queue_depth: Annotated[int, Meta(ge=0, le=MAX_QUEUE_DEPTH)] = 0
    # its results carry energy_j and cost_of_transport (a run minimising cot takes only such agents);
    # False for an agent that does not say (one from before the energy)
    measures_energy: bool = False


class AgentState(Message, kw_only=True):
    agent_id: Slug
    state: AgentStateName
    detail: Text = ""
    eval_id: str | None = None


# --- evaluations ---------------------------------------------------------------------------
class EvaluationRequest(Message, kw_only=True):
    eval_id: Slug
    run_id: Slug
    individual_id: Slug
    parameters: ParameterDict
    surface: str | None = None
    limits: EvaluationLimits = field(default_factory=EvaluationLimits)
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)] | None = None
    # the raw traces the run keeps: the agent sends no more (full: every sample; reduced: the
    # first of each 1/common.traces.REDUCED_RATE_HZ slot; none: no traces; foot paths are kept whole)
    traces: TracesMode = "full"

    def validate(self) -> None:
        self.parameters = validate_parameters(self.parameters)


class FootPaths(Struct, kw_only=True, forbid_unknown_fields=True):
    """The feet during the walk at a reduced rate (common.foot_paths, 25 Hz), each in its leg's hip
    frame (common.kinematics; mm, 0.1 mm resolution): commanded = the servo goals through the forward
    kinematics, measured = the joint angles (the robot's servo positions, the simulation's link
    angles) through the same kinematics. One row per sample: FL x, y, z, FR x, y, z, BR ..., BL ..."""

    t: Annotated[list[b.TraceSeconds], Meta(max_length=b.FOOT_PATH_MAX_SAMPLES)] = []  # walk time, s
    commanded: Annotated[list[Per12[b.FootMm]], Meta(max_length=b.FOOT_PATH_MAX_SAMPLES)] = []
    measured: Annotated[list[Per12[b.FootMm]], Meta(max_length=b.FOOT_PATH_MAX_SAMPLES)] = []


class Traces(Struct, kw_only=True, forbid_unknown_fields=True):
    """Raw signals of the walk window: AHRS at 100 Hz, motion capture at 100 Hz (SI units)."""

    imu_t: list[b.TraceSeconds] = []
    imu_quat: list[Quat] = []  # w, x, y, z
    imu_acc: list[Vec3[b.MPerS2]] = []  # with gravity
    imu_gyro: list[Vec3[b.RadPerS]] = []
    pose_t: list[b.TraceSeconds] = []
    pose_pos: list[Vec3[b.PositionM]] = []
    pose_quat: list[Quat] = []  # w, x, y, z


class EvaluationProgress(Message, kw_only=True):
    eval_id: Slug
    phase: AgentStateName
    elapsed_s: b.Seconds = 0.0
    distance_m: b.Metres = 0.0
    parameters: ParameterDict = {}  # the individual being evaluated (viewers draw its foot path)

    def validate(self) -> None:
        self.parameters = _validate_parameters_if_any(self.parameters)


_BANDS = len(b.TERRAIN_BANDS_HZ)


class TerrainDescriptor(Struct, kw_only=True, forbid_unknown_fields=True):
    """The surface as the walk sensed it (common.terrain); bands as common.bounds.TERRAIN_BANDS_HZ."""

    sinkage_mm: b.SinkageMm
    bounce_mm: b.SpreadMm
    speed_ratio: b.SpeedRatio
    tilt_deg: b.TiltDeg
    acc_bands: Annotated[list[b.AccelerationRms], Meta(min_length=_BANDS, max_length=_BANDS)]
    gyro_bands: Annotated[list[b.AngularRateRms], Meta(min_length=_BANDS, max_length=_BANDS)]


class EvaluationResult(Message, kw_only=True):
    eval_id: Slug
    run_id: Slug
    individual_id: Slug
    agent_id: Slug
    agent_kind: AgentKind
    surface: str | None = None
    status: EvalStatus
    speed_m_per_min: b.SpeedMPerMin
    stability: b.Stability
    duration_s: b.Seconds
    distance_m: b.Metres
    reason: Text = ""
    started_at: b.UnixSeconds = 0.0
    compute_s: b.Seconds = 0.0  # wall time the agent spent on it
    parameters: ParameterDict = {}
    surface_parameters: dict[str, Scalar] = {}
    traces: Traces | None = None
    foot_paths: FootPaths | None = None  # None from agents that do not record them
    terrain: TerrainDescriptor | None = None  # common.terrain, from the agent's own sensors
    # common.energy, over the fitness window; None = not measured (older agents, a servo's current missing)
    energy_j: b.Joules | None = None
    cost_of_transport: b.CostOfTransport | None = None

    def validate(self) -> None:
        self.parameters = _validate_parameters_if_any(self.parameters)
        paths = self.foot_paths
        if paths is not None and not len(paths.t) == len(paths.commanded) == len(paths.measured):
            raise ValueError(f"foot_paths: t, commanded and measured must have one row per sample, got "
                             f"{len(paths.t)}, {len(paths.commanded)} and {len(paths.measured)}")


class SubmitReply(Message, kw_only=True):
    eval_id: str
    accepted: bool
    state: Literal["accepted", "running", "done", "rejected"]
    reason: Text = ""
    permanent: bool = False  # rejected for good (this individual can never run here): score it invalid
    result: EvaluationResult | None = None


class ResultQuery(Message, kw_only=True):
    """Payload of a query on eval/<id>/result: ask for the result, optionally acknowledge it.
    reply_result False: the reply carries the state only (an acknowledgement that needs no copy
    of the result back)."""

    ack: bool = False
    reply_result: bool = True


class ResultReply(Message, kw_only=True):
    eval_id: str
    state: Literal["unknown", "accepted", "running", "done", "acknowledged"]
    result: EvaluationResult | None = None


# --- telemetry -----------------------------------------------------------------------------
class JointTelemetry(Message, kw_only=True):
    t: b.UnixSeconds
    position: Per12[b.Radians]
    velocity: Per12[b.RadPerS]
    current: Per12[b.Amperes]
    temperature: Per12[b.Celsius]
    voltage: Per12[b.Volts]
    goal: Per12[b.Radians]
    pwm: Per12[b.Duty] | None = None  # the motors' duty (common.energy's power needs it); None: not sent


class ImuTelemetry(Message, kw_only=True):
    t: b.UnixSeconds
    sample_time: b.UnixSeconds
    quaternion: Quat  # w, x, y, z
    rate_of_turn: Vec3[b.RadPerS]
    acceleration: Vec3[b.MPerS2]  # with gravity


class PoseTelemetry(Message, kw_only=True):
    t: b.UnixSeconds
    position: Vec3[b.PositionM]  # world
    quaternion: Quat  # w, x, y, z
    valid: bool = True


class LegTelemetry(Message, kw_only=True):
    t: b.UnixSeconds
    lengths: Per8[b.LegLengthMm]  # actuator order FL_femur, FL_tibia, FR_femur, ...
    status: Annotated[list[Annotated[int, Meta(ge=0, le=2)]], Meta(min_length=8, max_length=8)]


class HealthTelemetry(Message, kw_only=True):
    state: AgentStateName
    max_temperature_c: b.Celsius = 0.0
    voltage_v: b.Volts = 0.0
    faults: list[Text] = []
    counters: dict[str, int] = {}


# --- commands ------------------------------------------------------------------------------
class GaitCommand(Message, kw_only=True):
    """Walk with these parameters until stopped or the watchdog expires (renew within it)."""

    parameters: ParameterDict
    watchdog_s: b.WatchdogS = hw.GAIT_WATCHDOG_S

    def validate(self) -> None:
        self.parameters = validate_parameters(self.parameters)


class MorphologyCommand(Message, kw_only=True):
    femur_length: b.FemurLengthMm
    tibia_length: b.TibiaLengthMm


class TorqueCommand(Message, kw_only=True):
    enabled: bool


class SimpleCommand(Message, kw_only=True):
    """stop, estop, reset, reboot, ready: a reason for the log. `eval_id` (stop only) stops just
    that evaluation: a queued one is dropped, one not running here is left alone."""

    reason: Text = ""
    eval_id: SlugOrEmpty = ""


class CommandReply(Message, kw_only=True):
    command: str
    ok: bool
    error: Text = ""
    state: str = ""


# --- runs ----------------------------------------------------------------------------------
class RunStatus(Message, kw_only=True):
    run_id: Slug
    state: RunStateName
    generation: int = 0
    generations: int = 0
    evaluations_done: int = 0
    evaluations_planned: int = 0
    hypervolume: b.Hypervolume = 0.0
    paused: bool = False
    waiting_for: Text = ""
    agents: list[str] = []
    # results refused in this session (not from the job's agent, not matching its job or its own
    # traces: common.result_check); never stored. A default: statuses from older optimizers decode.
    refused_results: Annotated[int, Meta(ge=0)] = 0


class RunEvaluation(Message, kw_only=True):
    run_id: Slug
    eval_index: int
    generation: int
    individual_id: str
    eval_id: str
    agent_id: str
    agent_kind: str
    surface: str | None
    status: RecordStatus
    speed_m_per_min: b.SpeedMPerMin
    stability: b.Stability
    duration_s: b.Seconds
    parameters: ParameterDict
    hypervolume: b.Hypervolume = 0.0
    cost_of_transport: b.CostOfTransport | None = None  # common.energy; None = not measured

    def validate(self) -> None:
        self.parameters = _validate_parameters_if_any(self.parameters)


class FrontMember(Struct, kw_only=True, forbid_unknown_fields=True):
    individual_id: str
    speed_m_per_min: b.SpeedMPerMin
    stability: b.Stability
    parameters: ParameterDict


class RunFront(Message, kw_only=True):
    run_id: Slug
    generation: int
    hypervolume: b.Hypervolume
    members: list[FrontMember]

    def validate(self) -> None:
        for member in self.members:
            member.parameters = _validate_parameters_if_any(member.parameters)


class OperatorRequest(Message, kw_only=True):
    action: OperatorAction
    reason: Text = ""


class OperatorReply(Message, kw_only=True):
    action: str
    ok: bool
    error: Text = ""
    status: RunStatus | None = None


class ErrorReply(Message, kw_only=True):
    error: Text
    code: Literal["malformed", "out_of_range", "busy", "cooldown", "fault", "unknown", "denied", "internal"] = "malformed"


MESSAGE_TYPES: tuple[type[Message], ...] = (
    AgentInfo, AgentState, EvaluationRequest, EvaluationProgress, EvaluationResult, SubmitReply,
    ResultQuery, ResultReply, JointTelemetry, ImuTelemetry, PoseTelemetry, LegTelemetry,
    HealthTelemetry, GaitCommand, MorphologyCommand, TorqueCommand, SimpleCommand, CommandReply,
    RunStatus, RunEvaluation, RunFront, OperatorRequest, OperatorReply, ErrorReply,
)
BINARY_TYPES = frozenset({JointTelemetry, ImuTelemetry, PoseTelemetry, LegTelemetry})

class _Placeholder(Message, kw_only=True):
    """Never sent: decoding into (T | _Placeholder) makes msgspec require the `schema` tag."""


M = TypeVar("M", bound=Message)
_json_encoder = msgspec.json.Encoder()
_msgpack_encoder = msgspec.msgpack.Encoder()
_json_decoders = {t: msgspec.json.Decoder(t | _Placeholder) for t in MESSAGE_TYPES}
_msgpack_decoders = {t: msgspec.msgpack.Decoder(t | _Placeholder) for t in MESSAGE_TYPES}


def schema_id(message_type: type[Message]) -> str:
    return _tag(message_type.__name__)


def encoding_for(message_type: type[Message]) -> str:
    return ENCODING_MSGPACK if message_type in BINARY_TYPES else ENCODING_JSON


def encode(message: Message) -> bytes:
    """Bytes of a message in its type's encoding (see encoding_for)."""
    if type(message) in BINARY_TYPES:
        return _msgpack_encoder.encode(message)
    return _json_encoder.encode(message)


def decode(message_type: type[M], payload, encoding: str | None = None,
           max_bytes: int = MAX_MESSAGE_BYTES) -> M:
    """Decode and validate a payload (bytes, str or zenoh ZBytes) as message_type.

    The encoding is taken from `encoding` when given (a zenoh Encoding or its string), else from
    the type. Raises MessageError, and nothing else, for any bad input.
    """
    try:
        if hasattr(payload, "to_bytes"):
            payload = payload.to_bytes()
        elif isinstance(payload, str):
            payload = payload.encode()
        elif not isinstance(payload, (bytes, bytearray, memoryview)):
            raise MessageError(f"payload must be bytes, got {type(payload).__name__}")
        if len(payload) > max_bytes:
            raise MessageError(f"payload of {len(payload)} bytes exceeds the limit of {max_bytes} bytes")
        if len(payload) == 0:
            raise MessageError(f"empty payload; expected a {schema_id(message_type)} message")
        enc = str(encoding) if encoding is not None else encoding_for(message_type)
        decoders = _msgpack_decoders if enc.startswith(ENCODING_MSGPACK) else _json_decoders
        message = decoders[message_type].decode(payload)
        if not isinstance(message, message_type):
            raise MessageError(f"expected a {schema_id(message_type)} message, got a placeholder")
        message.validate()
        return message
    except MessageError:
        raise
    except (msgspec.ValidationError, msgspec.DecodeError) as e:
        text = str(e)
        if "schema" in text:
            text += f" (expected schema {schema_id(message_type)!r})"
        raise MessageError(f"invalid {message_type.__name__}: {text}") from None
    except ParameterError as e:
        raise MessageError(f"invalid {message_type.__name__}: {e}") from None
    except Exception as e:  # noqa: BLE001 - the contract is that nothing else escapes
        raise MessageError(f"invalid {message_type.__name__}: {type(e).__name__}: {e}") from None


COMMAND_TYPES: dict[str, type[Message]] = {
    "gait": GaitCommand, "morphology": MorphologyCommand, "torque": TorqueCommand,
    "stop": SimpleCommand, "estop": SimpleCommand, "reset": SimpleCommand, "reboot": SimpleCommand,
    "ready": SimpleCommand,
}


def decode_command(name: str, payload) -> Message:
    """The message of cmd/<name>; simple commands (stop, estop, ...) may come without a body.
    Raises MessageError for an unknown command or a bad payload."""
    message_type = COMMAND_TYPES.get(name)
    if message_type is None:
        raise MessageError(f"unknown command {name!r}; one of {', '.join(COMMAND_TYPES)}")
    if message_type is SimpleCommand and not payload:
        return SimpleCommand()
    return decode(message_type, payload, max_bytes=MAX_CONTROL_BYTES)


def out_of_range(obj: Struct) -> str | None:
    """Why the decoder would refuse `obj` (a message, or a part such as Traces), or None. For
    producers, which must never send what every receiver refuses (NaN survives MessagePack, so
    the check sees it)."""
    try:
        back = msgspec.msgpack.decode(_msgpack_encoder.encode(obj), type=type(obj))
        if isinstance(back, Message):
            back.validate()
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as e:
        return str(e)
    return None


def json_schemas() -> dict[str, dict]:
    """The JSON Schema of every message, keyed by message name."""
    return {t.__name__: msgspec.json.schema(t) for t in MESSAGE_TYPES}


def error_reply(error: str, code: str = "malformed", sender: str = "") -> bytes:
    return encode(ErrorReply(error=error[:2000], code=code, sender=sender))


_union_decoders: dict[tuple, msgspec.json.Decoder] = {}


def decode_one_of(message_types: tuple[type[Message], ...], payload, max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """Decode a JSON payload that may be any of message_types (told apart by `schema`)."""
    try:
        if hasattr(payload, "to_bytes"):
            payload = payload.to_bytes()
        if len(payload) > max_bytes:
            raise MessageError(f"payload of {len(payload)} bytes exceeds the limit of {max_bytes} bytes")
        dec = _union_decoders.get(message_types)
        if dec is None:
            import functools
            import operator

            dec = _union_decoders[message_types] = msgspec.json.Decoder(functools.reduce(operator.or_, message_types))
        message = dec.decode(payload)
        message.validate()
        return message
    except MessageError:
        raise
    except Exception as e:  # noqa: BLE001 - nothing but MessageError escapes
        names = ", ".join(t.__name__ for t in message_types)
        raise MessageError(f"not one of {names}: {e}") from None
