"""rosserial (protocol version 2, ROS Groovy and later) framing and the ROS 1 messages DyRET uses.

Frame: FF | FE | LEN_L LEN_H | LEN_CHK | TOPIC_L TOPIC_H | DATA[LEN] | MSG_CHK, where
LEN_CHK = 255 - (LEN_L + LEN_H) % 256 and MSG_CHK = 255 - (TOPIC_L + TOPIC_H + sum(DATA)) % 256.
ROS 1 serialisation is little-endian; strings and variable arrays carry a u32 length; fixed arrays
(`float32[8]`) do not. Message definitions are those of the original `dyret_hardware` package.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

SYNC = 0xFF
PROTOCOL_VER2 = 0xFE
PROTOCOL_VER1 = 0xFF  # ROS Fuerte and older: reported, not spoken

# Reserved topic ids (rosserial_msgs/TopicInfo).
ID_PUBLISHER = 0
ID_SUBSCRIBER = 1
ID_SERVICE_SERVER = 2
ID_SERVICE_CLIENT = 4
ID_PARAMETER_REQUEST = 6
ID_LOG = 7
ID_TIME = 10
ID_TX_STOP = 11

MAX_PAYLOAD = 1024


class RosserialError(ValueError):
    """Bytes or fields that are not valid rosserial / ROS 1 data; the text says why."""


def frame(topic_id: int, payload: bytes = b"") -> bytes:
    """One rosserial frame carrying `payload` on `topic_id`."""
    if not 0 <= topic_id <= 0xFFFF:
        raise RosserialError(f"topic id {topic_id} out of range 0..65535")
    if len(payload) > 0xFFFF:
        raise RosserialError(f"payload of {len(payload)} bytes is too long")
    n = len(payload)
    len_l, len_h = n & 0xFF, n >> 8
    t_l, t_h = topic_id & 0xFF, topic_id >> 8
    len_chk = 255 - ((len_l + len_h) % 256)
    msg_chk = 255 - ((t_l + t_h + sum(payload)) % 256)
    return bytes([SYNC, PROTOCOL_VER2, len_l, len_h, len_chk, t_l, t_h]) + payload + bytes([msg_chk])


class FrameReader:
    """Incremental rosserial deframer; counts checksum errors and bytes skipped to resynchronise."""

    def __init__(self, max_payload: int = MAX_PAYLOAD) -> None:
        self._buf = bytearray()
        self.max_payload = max_payload
        self.checksum_errors = 0
        self.skipped_bytes = 0
        self.version_mismatches = 0

    def feed(self, data: bytes) -> None:
        self._buf += data

    def _skip(self, n: int) -> None:
        self.skipped_bytes += n
        del self._buf[:n]

    def frames(self):
        """Yield (topic_id, payload) for every complete, valid frame."""
        buf = self._buf
        while True:
            start = buf.find(bytes([SYNC]))
            if start < 0:
                self._skip(len(buf))
                return
            if start:
                self._skip(start)
            if len(buf) < 2:
                return
            if buf[1] != PROTOCOL_VER2:
                if buf[1] == PROTOCOL_VER1:
                    self.version_mismatches += 1
                self._skip(1)
                continue
            if len(buf) < 5:
                return
            n = buf[2] | (buf[3] << 8)
            if (buf[2] + buf[3] + buf[4]) % 256 != 255 or n > self.max_payload:
                self.checksum_errors += 1
                self._skip(1)
                continue
            if len(buf) < 8 + n:
                return
            topic = buf[5] | (buf[6] << 8)
            payload = bytes(buf[7:7 + n])
            if (buf[5] + buf[6] + sum(payload) + buf[7 + n]) % 256 != 255:
                self.checksum_errors += 1
                self._skip(1)
                continue
            del buf[:8 + n]
            yield topic, payload


# --- ROS 1 serialisation -----------------------------------------------------------------------
class Reader:
    """Cursor over a ROS 1 serialised message; RosserialError on truncation."""

    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def take(self, fmt: str):
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise RosserialError(f"message truncated: need {size} bytes at offset {self.pos}, have {len(self.data) - self.pos}")
        out = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return out

    def string(self) -> str:
        (n,) = self.take("<I")
        (raw,) = self.take(f"<{n}s")
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise RosserialError(f"string is not UTF-8: {e}") from None

    def end(self) -> None:
        if self.pos != len(self.data):
            raise RosserialError(f"{len(self.data) - self.pos} unexpected bytes after the message")


def ros_string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def md5_of_definition(definition: str) -> str:
    """ROS 1 md5sum of a message made only of primitive fields (comments and blanks dropped)."""
    lines = []
    for line in definition.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(" ".join(line.split()))
    return hashlib.md5("\n".join(lines).encode()).hexdigest()


@dataclass(frozen=True)
class TopicInfo:
    """rosserial_msgs/TopicInfo: what a device publishes or subscribes to."""

    topic_id: int
    topic_name: str
    message_type: str
    md5sum: str
    buffer_size: int

    def encode(self) -> bytes:
        return (struct.pack("<H", self.topic_id) + ros_string(self.topic_name) + ros_string(self.message_type)
                + ros_string(self.md5sum) + struct.pack("<i", self.buffer_size))

    @classmethod
    def decode(cls, data: bytes) -> "TopicInfo":
        r = Reader(data)
        (topic_id,) = r.take("<H")
        name, mtype, md5 = r.string(), r.string(), r.string()
        (size,) = r.take("<i")
        r.end()
        return cls(topic_id, name, mtype, md5, size)


def encode_time(secs: int, nsecs: int) -> bytes:
    """std_msgs/Time (the answer to a device's time request)."""
    return struct.pack("<II", secs & 0xFFFFFFFF, nsecs)


def decode_time(data: bytes) -> tuple[int, int]:
    r = Reader(data)
    out = r.take("<II")
    r.end()
    return out


def decode_log(data: bytes) -> tuple[int, str]:
    """rosserial_msgs/Log: (level, text); levels 0 debug .. 4 fatal."""
    r = Reader(data)
    (level,) = r.take("<B")
    text = r.string()
    r.end()
    return level, text


def encode_log(level: int, text: str) -> bytes:
    return struct.pack("<B", level) + ros_string(text)


# --- dyret_hardware messages -------------------------------------------------------------------
N_ACTUATORS = 8
COMMAND_TYPE = "dyret_hardware/ActuatorBoardCommand"
STATE_TYPE = "dyret_hardware/ActuatorBoardState"
COMMAND_DEFINITION = "float32[] length\n"
STATE_DEFINITION = "float32[8] position\nuint8[8] pwm\nuint16[8] raw\nuint8[8] status\n"
COMMAND_MD5 = md5_of_definition(COMMAND_DEFINITION)
STATE_MD5 = md5_of_definition(STATE_DEFINITION)
COMMAND_TOPIC = "dyret/actuator_board/command"
STATE_TOPIC = "dyret/actuator_board/state"

STATUS_RESTING, STATUS_MOVING, STATUS_ERROR = 0, 1, 2


def encode_command(lengths_mm) -> bytes:
    """ActuatorBoardCommand: float32[] length (mm; 1, 2 or 8 values; negative = home)."""
    values = list(lengths_mm)
    return struct.pack(f"<I{len(values)}f", len(values), *values)


def decode_command(data: bytes) -> list[float]:
    r = Reader(data)
    (n,) = r.take("<I")
    if n > 64:
        raise RosserialError(f"command with {n} lengths; at most 8 are meaningful")
    values = list(r.take(f"<{n}f"))
    r.end()
    return values


@dataclass(frozen=True)
class ActuatorBoardState:
    """ActuatorBoardState: per actuator position (mm), PWM (0..255), raw encoder, status."""

    position_mm: tuple[float, ...]
    pwm: tuple[int, ...]
    raw: tuple[int, ...]
    status: tuple[int, ...]

    def encode(self) -> bytes:
        return (struct.pack("<8f", *self.position_mm) + struct.pack("<8B", *self.pwm)
                + struct.pack("<8H", *self.raw) + struct.pack("<8B", *self.status))

    @classmethod
    def decode(cls, data: bytes) -> "ActuatorBoardState":
        r = Reader(data)
        out = cls(r.take("<8f"), r.take("<8B"), r.take("<8H"), r.take("<8B"))
        r.end()
        return out
