"""Where a tag is seen from the robot's own camera through a change: each tag's view angle per
stage along the simulated approach (console.recording.simulate), for choosing where to mount
tags (issue 17).

For the reference tag {R}, each attachment tag, and a candidate face for
each axis of the part's frame (±X, ±Y, ±Z at the tag's place), it prints
the view angle (0 face on, 90 grazing) as min / median / max per stage, and
the share of the stage's frames in which the tag is in the image and within
[tracking] max_view_angle_deg, from the camera that assets/robot.toml
[camera_mount] puts on the robot. One JSON line, or a table with --table.

    .venv/bin/python scripts/tag_views.py --table
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from console.config import attachment_names, load_attachment, load_robot, load_tracking  # noqa: E402
from console.core.compensation import frame_in_link  # noqa: E402
from console.core.cylinders import link_frames  # noqa: E402
from console.core.docking import docking_geometry  # noqa: E402
from console.core.model import LINK_NAMES, MountedFrame  # noqa: E402
from console.core.transforms import inverse_transform  # noqa: E402
from console.recording.simulate import (  # noqa: E402
    CAMERA,
    Timeline,
    base_pose,
    change_motion,
    lifted_tee,
)

STAGES = ("initialization", "preparation", "range alignment", "angle alignment")
# a face's normal along each axis of the part's frame: its rpy (Z of the tag along that axis)
FACES = {
    "+X": (0.0, math.pi / 2, 0.0),
    "-X": (0.0, -math.pi / 2, 0.0),
    "+Y": (-math.pi / 2, 0.0, 0.0),
    "-Y": (math.pi / 2, 0.0, 0.0),
    "+Z": (0.0, 0.0, 0.0),
    "-Z": (math.pi, 0.0, 0.0),
}


def _view(T_camera_tag: np.ndarray) -> tuple[float, bool]:
    """(view angle rad, whether the tag's centre is in the image in front of the camera)."""
    position = T_camera_tag[:3, 3]
    to_tag = position / np.linalg.norm(position)
    angle = math.acos(float(np.clip(-(T_camera_tag[:3, 2] @ to_tag), -1.0, 1.0)))
    if position[2] <= 0.05:
        return angle, False
    u, v, w = CAMERA.matrix @ position
    return angle, 0 <= u / w < CAMERA.width_px and 0 <= v / w < CAMERA.height_px


def run(step_s: float = 0.5) -> dict:
    robot = load_robot()
    hammer = load_attachment("breaker_hammer")
    max_view = load_tracking().max_view_angle_rad
    timeline = Timeline()
    motion = change_motion(robot, hammer, timeline, 100.0, np.random.default_rng(1))
    geometry = docking_geometry(robot, hammer, hammer.rest_rz_rad)
    mount = robot.camera_mount
    samples = np.arange(0, motion.t.size, int(round(step_s * 100)))
    starts = np.array(motion.stage_starts_s)
    # (name, part, MountedFrame on the part): the tags as configured, then the candidate faces
    subjects = [("reference tag", "reference", robot.reference_tag.frame)]
    for name in attachment_names():
        for plate in load_attachment(name).tags:
            subjects.append((f"{name} tag {plate.tag_id}", "attachment", plate.frame))
    for face, rpy in FACES.items():
        reference = robot.reference_tag.frame
        subjects.append(
            (
                f"reference face {face}",
                "reference",
                MountedFrame(reference.link, reference.position_m, rpy),
            )
        )
        tag = hammer.tag.frame
        subjects.append(
            (
                f"breaker_hammer face {face}",
                "attachment",
                MountedFrame(tag.link, tag.position_m, rpy),
            )
        )
    angles = {name: [[] for _ in STAGES] for name, _, _ in subjects}
    seen = {name: [[] for _ in STAGES] for name, _, _ in subjects}
    for i in samples:
        stage = int(np.searchsorted(starts, motion.t[i], side="right")) - 1
        frames = link_frames(robot.arm, motion.joints_rad[i])
        T_base_camera = frames[LINK_NAMES.index(mount.link)] @ frame_in_link(mount)
        T_camera_base = inverse_transform(T_base_camera)
        T_world_base = base_pose(*motion.base_xyyaw[i])
        T_base_tee = inverse_transform(T_world_base) @ lifted_tee(
            motion.T_world_tee, geometry, float(motion.lift_rad[i])
        )
        T_base_hitch_link = frames[LINK_NAMES.index(robot.reference_tag.frame.link)]
        for name, part, frame in subjects:
            T_base_part = T_base_hitch_link if part == "reference" else T_base_tee
            angle, inside = _view(T_camera_base @ T_base_part @ frame_in_link(frame))
            angles[name][stage].append(angle)
            seen[name][stage].append(inside and angle <= max_view)
    result = {}
    for name, _, _ in subjects:
        result[name] = {
            STAGES[k]: {
                "view_deg_min_median_max": [
                    round(math.degrees(f(a)), 1) for f in (np.min, np.median, np.max)
                ],
                "usable_share": round(float(np.mean(seen[name][k])), 2),
            }
            for k, a in enumerate(angles[name])
            if a
        }
    return {
        "camera_mount": mount.link,
        "max_view_angle_deg": math.degrees(max_view),
        "tags": result,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", action="store_true", help="a table instead of one JSON line")
    result = run()
    if not parser.parse_args().table:
        print(json.dumps(result))
        return
    print(
        f"camera on {result['camera_mount']}; usable: in the image and within "
        f"{result['max_view_angle_deg']:.0f} deg"
    )
    print(f"{'tag':34s}" + "".join(f"{s:>26s}" for s in STAGES))
    for name, stages in result["tags"].items():
        cells = []
        for s in STAGES:
            row = stages.get(s)
            if row is None:
                cells.append(f"{'-':>26s}")
                continue
            lo, mid, hi = row["view_deg_min_median_max"]
            cells.append(f"{lo:5.0f}/{mid:3.0f}/{hi:3.0f} deg {row['usable_share']:4.0%}".rjust(26))
        print(f"{name:34s}" + "".join(cells))


if __name__ == "__main__":
    main()
