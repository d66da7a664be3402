"""PoseTelemetry messages that any bridge (VRPN, ROS, a GPS, ...) publishes on one Zenoh key, read
on the agent's own session; its recording variant, opener and probe for the registry."""

from __future__ import annotations

import time

from common import messages

from robot_agent.devices.mocap.pose import LatestPose, PoseSample, Recording


class ZenohPoseSource(LatestPose):
    """PoseTelemetry messages published on `key` by any external bridge (VRPN, ROS, a GPS, ...)."""

    def __init__(self, session, key: str) -> None:
        super().__init__()
        self.session = session
        self.key = key
        self._sub = None

    def start(self) -> None:
        self._sub = self.session.declare_subscriber(self.key, self._on_sample)

    def stop(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    def _on_sample(self, sample) -> None:
        try:
            encoding = str(sample.encoding) if sample.encoding is not None else None
            msg = messages.decode(messages.PoseTelemetry, sample.payload.to_bytes(), encoding)
        except messages.MessageError:
            self.decode_errors += 1
            return
        self.put(PoseSample(time.monotonic(), tuple(msg.position), tuple(msg.quaternion), msg.valid))


class RecordingZenohPose(Recording, ZenohPoseSource):
    """A ZenohPoseSource that keeps every pose for the evaluation's trace."""


def open_recording(cfg, session=None) -> RecordingZenohPose:
    """The robot agent's source for a [mocap] table with source = "zenoh" (not started)."""
    if session is None:
        raise RuntimeError("mocap.source = 'zenoh' needs the agent's zenoh session")
    return RecordingZenohPose(session, cfg.zenoh_key)


def probe(cfg) -> dict:
    """The probe opens no zenoh session: it says where to look instead."""
    return {"ok": False, "source": cfg.source,
            "error": f"probe reads natnet and qualisys servers, not {cfg.source} (check that one with `dyret view`)"}
