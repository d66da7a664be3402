"""OptiTrack NatNet (3.x) messages: connect / server info, and the rigid bodies of a frame of data.

Only what DyRET needs: the client's NAT_CONNECT, the server's NAT_SERVERINFO, keep-alives and the
FRAMEOFDATA fields up to the rigid bodies (then the timestamp when nothing else is present).
Little-endian; positions in metres; quaternions sent x, y, z, w.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_KEEPALIVE = 10
NAT_FRAMEOFDATA = 7
COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.100"
NATNET_VERSION = (3, 1, 0, 0)
TRACKING_VALID = 0x01


class NatNetError(ValueError):
    """A datagram that is not a NatNet message we can decode; the text says why."""


@dataclass(frozen=True)
class RigidBody:
    body_id: int
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error_m: float = 0.0
    tracking_valid: bool = True


@dataclass(frozen=True)
class FrameOfData:
    frame_number: int
    rigid_bodies: tuple[RigidBody, ...]
    timestamp_s: float | None = None


def message(message_id: int, payload: bytes = b"") -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def split_message(datagram: bytes) -> tuple[int, bytes]:
    if len(datagram) < 4:
        raise NatNetError(f"datagram of {len(datagram)} bytes is shorter than the 4-byte header")
    message_id, size = struct.unpack_from("<HH", datagram)
    if size != len(datagram) - 4:
        raise NatNetError(f"header says {size} payload bytes, datagram has {len(datagram) - 4}")
    return message_id, datagram[4:]


def connect_request() -> bytes:
    name = b"dyret".ljust(256, b"\0")
    return message(NAT_CONNECT, name + bytes([4, 1, 0, 0, 3, 1, 0, 0]))


def server_info(app_name: str = "Motive", app_version=(3, 0, 1, 0), natnet_version=NATNET_VERSION) -> bytes:
    payload = app_name.encode()[:255].ljust(256, b"\0") + bytes(app_version) + bytes(natnet_version)
    return message(NAT_SERVERINFO, payload)


def decode_server_info(payload: bytes) -> tuple[str, tuple[int, ...]]:
    if len(payload) < 264:
        raise NatNetError(f"server info of {len(payload)} bytes, expected at least 264")
    return payload[:256].split(b"\0", 1)[0].decode(errors="replace"), tuple(payload[260:264])


def encode_frame(frame: FrameOfData) -> bytes:
    out = bytearray(struct.pack("<ii", frame.frame_number, 0))  # no marker sets
    out += struct.pack("<i", 0)  # no unlabeled markers
    out += struct.pack("<i", len(frame.rigid_bodies))
    for rb in frame.rigid_bodies:
        out += struct.pack("<i3f4ffh", rb.body_id, *rb.position_m, *rb.quaternion_xyzw, rb.mean_error_m,
                           TRACKING_VALID if rb.tracking_valid else 0)
    out += struct.pack("<iiii", 0, 0, 0, 0)  # skeletons, labeled markers, force plates, devices
    out += struct.pack("<IId", 0, 0, frame.timestamp_s or 0.0)  # timecode, subframe, timestamp
    out += struct.pack("<QQQhi", 0, 0, 0, 0, 0)  # mid-exposure, received, transmit, params, end
    return message(NAT_FRAMEOFDATA, bytes(out))


def decode_frame(payload: bytes) -> FrameOfData:
    """Rigid bodies of a NatNet 3.x frame of data (marker sets and legacy markers are skipped)."""
    o = 0

    def take(fmt: str):
        nonlocal o
        size = struct.calcsize(fmt)
        if o + size > len(payload):
            raise NatNetError(f"frame truncated at offset {o} (need {size} bytes, have {len(payload) - o})")
        out = struct.unpack_from(fmt, payload, o)
        o += size
        return out

    (frame_number,) = take("<i")
    (n_sets,) = take("<i")
    if not 0 <= n_sets <= 1000:
        raise NatNetError(f"{n_sets} marker sets is not plausible")
    for _ in range(n_sets):
        end = payload.find(b"\0", o)
        if end < 0:
            raise NatNetError("marker set name is not terminated")
        o = end + 1
        (n,) = take("<i")
        if not 0 <= n <= 10000:
            raise NatNetError(f"{n} markers in a set is not plausible")
        take(f"<{3 * n}f")
    (n_other,) = take("<i")
    if not 0 <= n_other <= 10000:
        raise NatNetError(f"{n_other} unlabeled markers is not plausible")
    take(f"<{3 * n_other}f")
    (n_rb,) = take("<i")
    if not 0 <= n_rb <= 1000:
        raise NatNetError(f"{n_rb} rigid bodies is not plausible")
    bodies = []
    for _ in range(n_rb):
        body_id, x, y, z, qx, qy, qz, qw, err, params = take("<i3f4ffh")
        bodies.append(RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), err, bool(params & TRACKING_VALID)))
    timestamp = None
    if len(payload) - o >= 32:
        skeletons, labeled, plates, devices = struct.unpack_from("<iiii", payload, o)
        if skeletons == labeled == plates == devices == 0:
            timestamp = struct.unpack_from("<d", payload, o + 24)[0]
    return FrameOfData(frame_number, tuple(bodies), timestamp)
