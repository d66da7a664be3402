"""The Qualisys QTM real-time protocol (1.x, little endian, over TCP): framing, the 6D data packet,
the rotation as QTM sends it, the 6D parameters' body names and QTM's address in robot.toml.

Every packet is [size u32][type u32][body], size including the 8-byte header; command, error and
XML packets hold NUL-terminated text. A data packet holds components; the 6D one has per body the
position (3 float32, mm) and the rotation matrix (9 float32, column-major: r11 r21 r31 r12 ...); a
body QTM does not see is all NaN. The robot agent reads QTM through the `qtm-rt` SDK; this codec is
what the QTM emulator (testbed.qtm_emulator) writes and what the tests check the SDK against.
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET

QTM_RT_PORT = 22223  # QTM's little-endian RT protocol port

PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_NO_MORE_DATA = 0, 1, 2, 3, 4
PACKET_EVENT = 6
COMPONENT_6D = 5
EVENT_CONNECTED = 1
HEADER = struct.Struct("<II")
DATA_HEADER = struct.Struct("<qII")  # timestamp (us), frame number, component count
COMPONENT_HEADER = struct.Struct("<II")  # size (with this header), type
SIXD_HEADER = struct.Struct("<iHH")  # body count, 2D drop rate, 2D out-of-sync rate
SIXD_BODY = struct.Struct("<3f9f")
MIN_VERSION, MAX_VERSION = (1, 8), (1, 25)  # qtm-rt supports 1.8 and later
WELCOME = "QTM RT Interface connected"  # the command packet QTM sends on connect


def packet(kind: int, payload: bytes) -> bytes:
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


def text_packet(kind: int, text: str) -> bytes:
    """A command, error or XML packet: NUL-terminated text."""
    return packet(kind, text.encode() + b"\0")


def matrix_from_quaternion(q) -> tuple[float, ...]:
    """The rotation matrix of unit quaternion (w, x, y, z), column-major as QTM sends it."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return tuple(r[row][col] for col in range(3) for row in range(3))


def data_packet(timestamp_us: int, frame: int, bodies, truncate: bool = False) -> bytes:
    """A data packet with one 6D component; `bodies` is [(position_mm, matrix9) or None = not seen]."""
    body_bytes = b"".join(SIXD_BODY.pack(*b[0], *b[1]) if b is not None else SIXD_BODY.pack(*[math.nan] * 12)
                          for b in bodies)
    if truncate:
        body_bytes = body_bytes[: SIXD_BODY.size // 2]
    component = SIXD_HEADER.pack(len(bodies), 0, 0) + body_bytes
    return packet(PACKET_DATA, DATA_HEADER.pack(timestamp_us, frame, 1)
                  + COMPONENT_HEADER.pack(COMPONENT_HEADER.size + len(component), COMPONENT_6D) + component)


def body_names_from_xml(xml: str | bytes) -> list[str]:
    """The 6DOF body names of a `GetParameters 6D` answer, in QTM's order (the data packets' order)."""
    root = ET.fromstring(xml)
    return [(n.text or "").strip() for n in root.findall("./The_6D/Body/Name")]


def parse_qtm_endpoint(endpoint: str) -> tuple[str, int]:
    """(host, port) from "tcp/HOST:PORT", "HOST:PORT" or "HOST" (QTM's RT port 22223)."""
    scheme, sep, rest = endpoint.partition("/")
    if sep and scheme != "tcp":
        raise ValueError(f"QTM endpoint {endpoint!r} is not tcp/HOST:PORT (QTM's RT protocol runs over TCP, port 22223)")
    hostport = rest if sep else endpoint
    host, colon, port = hostport.rpartition(":")
    if not colon:
        host, port = hostport, str(QTM_RT_PORT)
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"QTM endpoint {endpoint!r} is not tcp/HOST:PORT")
    return host, int(port)
