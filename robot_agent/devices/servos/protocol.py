"""Dynamixel Protocol 2.0 framing: CRC-16, byte stuffing, instruction and status packets.

Packet: FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS... | CRC_L CRC_H, LEN = bytes after LEN.
The CRC (poly 0x8005, init 0, no reflection) covers everything from the first FF through the last
parameter *after* stuffing. Used by the servo emulator (the driver itself uses dynamixel-sdk).
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

# Status error numbers (bits 0-6 of the ERR byte); bit 7 is the Alert flag.
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ALERT_BIT = 0x80


class PacketError(ValueError):
    """A byte string that is not a valid Protocol 2.0 packet; the text says why."""


def _make_crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/BUYPASS as used by Protocol 2.0 (check value of b"123456789" is 0xFEE8)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert an extra 0xFD after every FF FF FD in the instruction/params region."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Drop the 0xFD that follows each FF FF FD (inverse of `stuff`).

    Also accepts the unstuffed packets dynamixel-sdk 4.1 sends (its txPacket drops the stuffing),
    except for a literal FF FF FD FD payload, which is ambiguous.
    """
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        i += 1
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF and i < len(body) and body[i] == 0xFD:
            i += 1  # the stuffed byte
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet, stuffed, with LEN and CRC."""
    if not (0 <= dxl_id <= MAX_ID or dxl_id == BROADCAST_ID):
        raise PacketError(f"id {dxl_id} out of range 0..252 or 254 (broadcast)")
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


def build_status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) with error byte `error` (Alert bit included by caller)."""
    return build_packet(dxl_id, INST_STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """One decoded packet: id, instruction (0x55 for status) and unstuffed parameters."""

    dxl_id: int
    instruction: int
    params: bytes

    @property
    def error(self) -> int:
        """The ERR byte of a status packet."""
        if self.instruction != INST_STATUS or not self.params:
            raise PacketError("not a status packet")
        return self.params[0]


def parse_packet(raw: bytes) -> Packet:
    """Decode one complete packet (header through CRC); raises PacketError with the reason."""
    if len(raw) < 10:
        raise PacketError(f"packet of {len(raw)} bytes is shorter than the 10-byte minimum")
    if raw[:4] != HEADER:
        raise PacketError(f"bad header {raw[:4].hex(' ')}, expected ff ff fd 00")
    length = raw[5] | (raw[6] << 8)
    if len(raw) != 7 + length:
        raise PacketError(f"LEN says {length} bytes after it, packet has {len(raw) - 7}")
    crc_rx = raw[-2] | (raw[-1] << 8)
    crc = crc16(raw[:-2])
    if crc != crc_rx:
        raise PacketError(f"CRC mismatch: received 0x{crc_rx:04X}, computed 0x{crc:04X}")
    body = unstuff(raw[7:-2])
    return Packet(raw[4], body[0], bytes(body[1:]))


class PacketReader:
    """Incremental framer: feed bytes, take complete raw packets; skips garbage before a header.

    Counts bytes skipped while resynchronising (`skipped_bytes`).
    """

    MAX_LENGTH = 1024

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> None:
        self._buf += data

    def packets(self):
        """Yield each complete raw packet in the buffer (CRC not checked here)."""
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                keep = 3 if len(self._buf) >= 3 else len(self._buf)
                self.skipped_bytes += len(self._buf) - keep
                del self._buf[: len(self._buf) - keep]
                return
            if start:
                self.skipped_bytes += start
                del self._buf[:start]
            if len(self._buf) < 7:
                return
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > self.MAX_LENGTH:
                self.skipped_bytes += 1
                del self._buf[:1]
                continue
            if len(self._buf) < 7 + length:
                return
            raw = bytes(self._buf[: 7 + length])
            del self._buf[: 7 + length]
            yield raw
