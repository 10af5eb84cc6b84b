"""Tag sightings as text and JSON (metres and degrees): for ``locate``."""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from console.camera.locator import ImageReport
from console.core.tracking import TagRegistry


def pose_record(T_a_b: np.ndarray) -> dict:
    """A pose as position (m) and URDF roll, pitch, yaw (deg, about fixed X, Y, Z; pitch within
    +-90)."""
    with warnings.catch_warnings():  # at gimbal lock scipy puts the turn in yaw, and says so
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T_a_b[:3, :3]).as_euler("xyz", degrees=True)
    return {
        "xyz_m": [round(float(v), 5) for v in T_a_b[:3, 3]],
        "rpy_deg": [round(float(a), 3) for a in rpy],
    }


def image_record(
    path: str, report: ImageReport | None, registry: TagRegistry, error: str | None = None
) -> dict:
    if report is None:
        return {"image": path, "tags": [], "tee_in_hitch": None, "problem": error}
    tags = []
    for o in report.observations:
        part = registry.plates.get(o.tag_id, ("unknown",))[0]
        entry = {"id": o.tag_id, "part": part}
        if o.T_camera_tag is not None:
            entry.update(
                pose_record(o.T_camera_tag),
                view_angle_deg=round(math.degrees(o.view_angle_rad), 2),
                ambiguity=round(o.ambiguity, 3),
                reprojection_px=round(o.reprojection_px, 3),
            )
        tags.append(entry)
    s = report.sighting
    tee = (
        None
        if s.T_hitch_tee is None
        else {"attachment": s.attachment, **pose_record(s.T_hitch_tee)}
    )
    return {
        "image": path,
        "tags": tags,
        "tee_in_hitch": tee,
        "problem": s.problem,
        "unknown_ids": list(s.unknown_ids),
        "rejected": list(s.rejected),
    }


def image_lines(record: dict) -> list[str]:
    lines = [f"{record['image']}:"]
    for tag in record["tags"]:
        if "xyz_m" in tag:
            x, y, z = tag["xyz_m"]
            r, p, w = tag["rpy_deg"]
            lines.append(
                f"  tag {tag['id']:3d} {tag['part']:<16} "
                f"in camera x {x:7.3f} y {y:7.3f} z {z:7.3f} m  "
                f"roll {r:7.2f} pitch {p:7.2f} yaw {w:7.2f} deg  "
                f"(seen at {tag['view_angle_deg']:.0f} deg)"
            )
        else:
            lines.append(f"  tag {tag['id']:3d} {tag['part']:<16} (not in the registry: ignored)")
    tee = record["tee_in_hitch"]
    if tee is not None:
        x, y, z = tee["xyz_m"]
        r, p, w = tee["rpy_deg"]
        lines.append(
            f"  {{T}} of {tee['attachment']} in {{W}}: x {x:.3f} y {y:.3f} z {z:.3f} m, "
            f"roll {r:.2f} pitch {p:.2f} yaw {w:.2f} deg"
        )
    if record["problem"]:
        lines.append(f"  note: {record['problem']}")
    for reason in record.get("rejected", []):
        lines.append(f"  not used: {reason}")
    return lines
