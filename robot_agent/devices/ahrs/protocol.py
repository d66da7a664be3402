"""Xsens Xbus (MT binary) framing, MTData2 packets and the output configuration (MTi 10-series).

Frame: FA | FF (BID) | MID | LEN | DATA | CS, or LEN = FF followed by a big-endian u16 extended
length. CS makes sum(BID..CS) % 256 == 0. Everything is big-endian.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

PREAMBLE = 0xFA
BID_MASTER = 0xFF

MID_REQ_DID = 0x00
MID_DEVICE_ID = 0x01
MID_GOTO_MEASUREMENT = 0x10
MID_GOTO_MEASUREMENT_ACK = 0x11
MID_REQ_FW_REV = 0x12
MID_FIRMWARE_REV = 0x13
MID_REQ_PRODUCT_CODE = 0x1C
MID_PRODUCT_CODE = 0x1D
MID_GOTO_CONFIG = 0x30
MID_GOTO_CONFIG_ACK = 0x31
MID_MTDATA2 = 0x36
MID_WAKEUP = 0x3E
MID_WAKEUP_ACK = 0x3F
MID_RESET = 0x40
MID_RESET_ACK = 0x41
MID_ERROR = 0x42
MID_CONFIGURATION = 0x0D
MID_SET_OUTPUT_CONFIGURATION = 0xC0
MID_OUTPUT_CONFIGURATION = 0xC1

ERROR_INVALID_MESSAGE = 0x04
ERROR_INVALID_PARAMETER = 0x21

XDI_PACKET_COUNTER = 0x1020
XDI_SAMPLE_TIME_FINE = 0x1060
XDI_QUATERNION = 0x2010
XDI_ACCELERATION = 0x4020
XDI_FREE_ACCELERATION = 0x4030
XDI_RATE_OF_TURN = 0x8020
XDI_STATUS_WORD = 0xE020
EVERY_MESSAGE = 0xFFFF  # frequency "in every message"

SAMPLE_TIME_FINE_HZ = 10_000

# The quadruped's 100 Hz configuration (protocols reference C.4, without free acceleration).
DYRET_OUTPUT_CONFIGURATION: tuple[tuple[int, int], ...] = (
    (XDI_PACKET_COUNTER, EVERY_MESSAGE),
    (XDI_SAMPLE_TIME_FINE, EVERY_MESSAGE),
    (XDI_QUATERNION, 100),
    (XDI_ACCELERATION, 100),
    (XDI_RATE_OF_TURN, 100),
    (XDI_STATUS_WORD, EVERY_MESSAGE),
)


class XbusError(ValueError):
    """Bytes that are not a valid Xbus message or MTData2 payload; the text says why."""


def checksum(body: bytes) -> int:
    """The CS byte for `body` = BID..last data byte."""
    return (-sum(body)) & 0xFF


def frame(mid: int, data: bytes = b"", bid: int = BID_MASTER) -> bytes:
    if len(data) > 0xFFFF:
        raise XbusError(f"payload of {len(data)} bytes exceeds the extended length")
    if len(data) < 0xFF:
        body = bytes([bid, mid, len(data)]) + data
    else:
        body = bytes([bid, mid, 0xFF]) + struct.pack(">H", len(data)) + data
    return bytes([PREAMBLE]) + body + bytes([checksum(body)])


class FrameReader:
    """Incremental Xbus deframer: resynchronises on the preamble, counts checksum errors."""

    def __init__(self, max_length: int = 2048) -> None:
        self._buf = bytearray()
        self.max_length = max_length
        self.checksum_errors = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> None:
        self._buf += data

    def _skip(self, n: int) -> None:
        self.skipped_bytes += n
        del self._buf[:n]

    def messages(self):
        """Yield (mid, data) for each complete message with a good checksum."""
        buf = self._buf
        while True:
            start = buf.find(bytes([PREAMBLE, BID_MASTER]))
            if start < 0:
                keep = 1 if buf[-1:] == bytes([PREAMBLE]) else 0
                self._skip(len(buf) - keep)
                return
            if start:
                self._skip(start)
            if len(buf) < 5:
                return
            if buf[3] == 0xFF:
                if len(buf) < 7:
                    return
                n, head = (buf[4] << 8) | buf[5], 6
            else:
                n, head = buf[3], 4
            if n > self.max_length:
                self._skip(1)
                continue
            if len(buf) < head + n + 1:
                return
            if sum(buf[1:head + n + 1]) % 256 != 0:
                self.checksum_errors += 1
                self._skip(1)
                continue
            mid, data = buf[2], bytes(buf[head:head + n])
            del buf[:head + n + 1]
            yield mid, data


def encode_output_configuration(entries) -> bytes:
    """SetOutputConfiguration payload: N x (XDI u16, frequency u16), at most 32 entries."""
    entries = list(entries)
    if len(entries) > 32:
        raise XbusError(f"{len(entries)} outputs; the MTi accepts at most 32")
    return b"".join(struct.pack(">HH", xdi, freq) for xdi, freq in entries)


def decode_output_configuration(data: bytes) -> list[tuple[int, int]]:
    if len(data) % 4:
        raise XbusError(f"output configuration of {len(data)} bytes is not a multiple of 4")
    return [struct.unpack_from(">HH", data, o) for o in range(0, len(data), 4)]


def encode_mtdata2(packets) -> bytes:
    """MTData2 payload from (xdi, data bytes) pairs."""
    out = bytearray()
    for xdi, data in packets:
        if len(data) > 255:
            raise XbusError(f"packet 0x{xdi:04X} of {len(data)} bytes is too long")
        out += struct.pack(">HB", xdi, len(data)) + data
    return bytes(out)


def decode_mtdata2(data: bytes) -> dict[int, bytes]:
    """xdi -> raw data of every packet in an MTData2 payload (unknown ones included)."""
    out: dict[int, bytes] = {}
    o = 0
    while o < len(data):
        if o + 3 > len(data):
            raise XbusError(f"MTData2 truncated in a packet header at offset {o}")
        xdi, size = struct.unpack_from(">HB", data, o)
        if o + 3 + size > len(data):
            raise XbusError(f"MTData2 packet 0x{xdi:04X} says {size} bytes, {len(data) - o - 3} left")
        out[xdi] = data[o + 3:o + 3 + size]
        o += 3 + size
    return out


@dataclass(frozen=True)
class AhrsSample:
    """One MTData2 message decoded; fields absent from the message are None."""

    packet_counter: int | None
    sample_time_fine: int | None  # ticks of 0.1 ms
    quaternion: tuple[float, float, float, float] | None  # w, x, y, z
    acceleration_m_s2: tuple[float, float, float] | None  # sensor frame, with gravity
    rate_of_turn_rad_s: tuple[float, float, float] | None
    status_word: int | None

    @property
    def sample_time_s(self) -> float | None:
        return None if self.sample_time_fine is None else self.sample_time_fine / SAMPLE_TIME_FINE_HZ


_FIELDS = {
    XDI_PACKET_COUNTER: (">H", 2),
    XDI_SAMPLE_TIME_FINE: (">I", 4),
    XDI_QUATERNION: (">4f", 16),
    XDI_ACCELERATION: (">3f", 12),
    XDI_RATE_OF_TURN: (">3f", 12),
    XDI_STATUS_WORD: (">I", 4),
}


def decode_sample(data: bytes) -> AhrsSample:
    """Decode the packets DyRET uses from an MTData2 payload (float32, ENU); XbusError if malformed."""
    packets = decode_mtdata2(data)
    values: dict[int, tuple] = {}
    for xdi, (fmt, size) in _FIELDS.items():
        if xdi in packets:
            if len(packets[xdi]) != size:
                raise XbusError(f"packet 0x{xdi:04X} has {len(packets[xdi])} bytes, expected {size}")
            values[xdi] = struct.unpack(fmt, packets[xdi])
    one = lambda xdi: values[xdi][0] if xdi in values else None  # noqa: E731
    return AhrsSample(one(XDI_PACKET_COUNTER), one(XDI_SAMPLE_TIME_FINE), values.get(XDI_QUATERNION),
                      values.get(XDI_ACCELERATION), values.get(XDI_RATE_OF_TURN), one(XDI_STATUS_WORD))


def encode_sample(sample: AhrsSample) -> bytes:
    """MTData2 payload of the fields present in `sample` (the emulator's side)."""
    packets = []
    for xdi, (fmt, _) in _FIELDS.items():
        value = {
            XDI_PACKET_COUNTER: sample.packet_counter, XDI_SAMPLE_TIME_FINE: sample.sample_time_fine,
            XDI_QUATERNION: sample.quaternion, XDI_ACCELERATION: sample.acceleration_m_s2,
            XDI_RATE_OF_TURN: sample.rate_of_turn_rad_s, XDI_STATUS_WORD: sample.status_word,
        }[xdi]
        if value is not None:
            packets.append((xdi, struct.pack(fmt, *(value if isinstance(value, tuple) else (value,)))))
    return encode_mtdata2(packets)
