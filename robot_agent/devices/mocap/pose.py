"""What every motion-capture source shares: the pose, the source interface, the newest-pose holder
with its counters and the staleness rule (common.hardware.MOCAP_STALE_S), and the Recording mixin the robot agent opens
sources with (every pose kept, not only the latest, so an evaluation's trace has the full 100 Hz).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass
from typing import Protocol

from common import hardware as hw

STALE_AFTER_S = hw.MOCAP_STALE_S
POSE_BUFFER = 4096  # poses a Recording source keeps between two drains (40 s at 100 Hz)


@dataclass(frozen=True)
class PoseSample:
    """The robot body's pose: position in m, orientation (w, x, y, z), at monotonic time `t`."""

    t: float
    position_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    valid: bool = True
    frame: int = 0


class PoseSource(Protocol):
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def latest(self) -> PoseSample | None: ...
    def age_s(self, now: float | None = None) -> float: ...


class LatestPose:
    """Thread-safe holder of the newest valid pose, with counters shared by every source."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sample: PoseSample | None = None
        self.frames = 0
        self.invalid_frames = 0
        self.decode_errors = 0

    def put(self, sample: PoseSample) -> None:
        with self._lock:
            self.frames += 1
            if not sample.valid:
                self.invalid_frames += 1
                return  # an occluded body is no pose: staleness grows
            self._sample = sample

    def latest(self) -> PoseSample | None:
        with self._lock:
            return self._sample

    def age_s(self, now: float | None = None) -> float:
        s = self.latest()
        now = time.monotonic() if now is None else now
        return math.inf if s is None else now - s.t

    def is_stale(self, now: float | None = None, max_age_s: float = STALE_AFTER_S) -> bool:
        return self.age_s(now) > max_age_s

    def counters(self) -> dict[str, int]:
        """What health telemetry and the probe report about this source."""
        return {"frames": self.frames, "invalid_frames": self.invalid_frames, "decode_errors": self.decode_errors}


class Recording:
    """Mixin before a source class: every valid pose also goes into a bounded buffer.

        class RecordingNatNet(Recording, NatNetSource): ...
    """

    def __init__(self, *args, **kwargs) -> None:
        self._buffer: collections.deque[PoseSample] = collections.deque(maxlen=POSE_BUFFER)
        self._buffer_lock = threading.Lock()
        super().__init__(*args, **kwargs)

    def put(self, sample: PoseSample) -> None:
        super().put(sample)  # type: ignore[misc]
        if sample.valid:
            with self._buffer_lock:
                self._buffer.append(sample)

    def drain(self) -> list[PoseSample]:
        """The poses received since the last drain, oldest first."""
        with self._buffer_lock:
            out = list(self._buffer)
            self._buffer.clear()
        return out


class NoPose(Recording):
    """mocap.source = "none": never a pose (evaluations are then invalid: stale motion capture)."""

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def latest(self):
        return None

    def age_s(self, now=None) -> float:
        return float("inf")

    def counters(self) -> dict[str, int]:
        return {}
