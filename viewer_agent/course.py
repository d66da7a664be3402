"""The rerun recording of a course walk (`dyret course`): every walk's timeline (speed, stability,
the sensed surface and its distance per window) on the walk's time and on the distance along the
course (mm, a sequence), the adaptive walk's switches and the segments as text. Written from the
timeline rows after the walk (a simulated course has no bus to bridge)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

from common.course import Segment
from common.output_file import write_output


def record_course(path: str | Path, segments: Sequence[Segment], walks: Mapping[str, Sequence[Mapping]],
                  switches: Sequence[Mapping], recording_id: str) -> Path:
    """walks: name -> timeline rows (t1_s, y1_m, speed_m_per_min, stability[, sensed, distance,
    individual]); switches: the first walk's ({t_s, y_m, individual})."""
    import rerun as rr

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream("dyret", recording_id=recording_id)
        rec.set_sinks(rr.FileSink(str(tmp)))
        rec.log("course/segments", rr.TextDocument("\n".join(
            f"{s.surface}: {s.start_m:g} .. {s.end_m:g} m" for s in segments)), static=True)
        for name, rows in walks.items():
            base = f"course/{_entity(name)}"
            for r in rows:
                rec.set_time("walk_time", duration=float(r["t1_s"]))
                rec.set_time("course_mm", sequence=int(round(float(r["y1_m"]) * 1000)))
                rec.log(f"{base}/speed", rr.Scalars(float(r["speed_m_per_min"])))
                rec.log(f"{base}/stability", rr.Scalars(float(r["stability"])))
                if r.get("distance") is not None:
                    rec.log(f"{base}/sensed_distance", rr.Scalars(float(r["distance"])))
                if r.get("sensed"):
                    rec.log(f"{base}/sensed", rr.TextLog(f"sensed {r['sensed']}, believed {r.get('believed', '')}, "
                                                         f"{r['individual']} walking: {r.get('why', '')}"))
        for sw in switches:
            rec.set_time("walk_time", duration=float(sw["t_s"]))
            rec.set_time("course_mm", sequence=int(round(float(sw["y_m"]) * 1000)))
            rec.log("course/switches", rr.TextLog(f"switch to {sw['individual']} at {sw['y_m']:.2f} m"))
        rec.flush()
        rec.disconnect()

    return write_output(path, write)


def _entity(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)[:63] or "_"
