"""Where the tags are seen from the robot's own camera through a change: each tag's view angle
per stage along the simulated approach (console.recording.simulate), and whether the robot's
body or the attachment hides it, for choosing where tags go (issue 17).

For each attachment, its change is simulated; for the reference tags on the quick-hitch and
each of the attachment's tags it gives the view angle (0 face on, 90 grazing) as min / median /
max per stage, its pixels per cell, the share of the stage's frames in which the tag is usable
(its plate in the image, within [tracking] max_view_angle_deg, at least MIN_CELL_PX pixels per
cell in the simulated camera, no mesh between its plate and the camera,
console.camera.sightlines, and no corner under the floor) and the share in which a mesh or
the floor hides it, from the camera that
assets/robot.toml [camera_mount] puts on the robot. Try a pose by editing the config, running
``python -m console.description`` (the meshes the sight lines go through) and this again. One
JSON line, or a table with --table.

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

from console.camera.sightlines import Sightlines, plate_outline  # noqa: E402
from console.config import attachment_names, load_attachment, load_robot, load_tracking  # noqa: E402
from console.core.compensation import frame_in_link  # noqa: E402
from console.core.cylinders import link_frames  # noqa: E402
from console.core.docking import docking_geometry  # noqa: E402
from console.core.model import LINK_NAMES  # noqa: E402
from console.core.transforms import inverse_transform  # noqa: E402
from console.description.build import ROBOT_URDF, attachment_urdf_path, repo_root  # noqa: E402
from console.description.urdf import CAMERA_LINK  # noqa: E402
from console.recording.simulate import (  # noqa: E402
    CAMERA,
    Timeline,
    base_pose,
    change_motion,
    lifted_tee,
)

STAGES = ("initialization", "preparation", "range alignment", "angle alignment")


def view_angle(T_camera_tag: np.ndarray) -> float:
    """The angle (rad) between the tag's face normal and the line to the camera."""
    position = T_camera_tag[:3, 3]
    to_tag = position / np.linalg.norm(position)
    return math.acos(float(np.clip(-(T_camera_tag[:3, 2] @ to_tag), -1.0, 1.0)))


def in_image(points_camera: np.ndarray) -> bool:
    """Whether every point (3, n, in {C}) is in front of the camera and inside its image."""
    if (points_camera[2] <= 0.05).any():
        return False
    u, v, w = CAMERA.matrix @ points_camera
    return bool(((u / w >= 0) & (u / w < CAMERA.width_px)).all()) and bool(
        ((v / w >= 0) & (v / w < CAMERA.height_px)).all()
    )


# AprilTag 36h11 across its black square: 6 data cells and the border's 2
CELLS_ACROSS = 8
# below this many pixels per cell along the square's shortest edge the detector does not decode
# the tag through the simulated camera's blur, noise and JPEG: seen in the demo, a tag at 2.2 px
# per cell was missed, one at 2.6 found
MIN_CELL_PX = 2.5


def cell_px(T_camera_tag: np.ndarray, size_m: float) -> float:
    """Pixels per cell along the black square's shortest projected edge in the simulated
    camera."""
    h = size_m / 2
    square = np.array([[-h, -h, 0, 1], [h, -h, 0, 1], [h, h, 0, 1], [-h, h, 0, 1]]).T
    in_camera = (T_camera_tag @ square)[:3]
    if (in_camera[2] <= 0.05).any():
        return 0.0
    projected = CAMERA.matrix @ in_camera
    corners = (projected[:2] / projected[2]).T
    edges = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    return float(edges.min()) / CELLS_ACROSS


def attachment_views(robot, name: str, sightlines: Sightlines, step_s: float) -> dict:
    """Per tag (the reference tags, then the attachment's), per stage: view angles, usable and
    hidden shares, along this attachment's simulated change."""
    attachment = load_attachment(name)
    max_view = load_tracking().max_view_angle_rad
    motion = change_motion(robot, attachment, Timeline(), 100.0, np.random.default_rng(1))
    geometry = docking_geometry(robot, attachment, attachment.rest_rz_rad)
    mount = robot.camera_mount
    starts = np.array(motion.stage_starts_s)
    subjects = [("reference", p) for p in robot.reference_tags] + [
        ("attachment", p) for p in attachment.tags
    ]
    rows = {p.tag_id: [[] for _ in STAGES] for _, p in subjects}
    for i in np.arange(0, motion.t.size, max(1, int(round(step_s * 100)))):
        stage = int(np.searchsorted(starts, motion.t[i], side="right")) - 1
        frames = link_frames(robot.arm, motion.joints_rad[i])
        T_base_camera = frames[LINK_NAMES.index(mount.link)] @ frame_in_link(mount)
        T_camera_base = inverse_transform(T_base_camera)
        T_base_tee = inverse_transform(base_pose(*motion.base_xyyaw[i])) @ lifted_tee(
            motion.T_world_tee, geometry, float(motion.lift_rad[i])
        )
        T_base_tags, points = [], []
        for part, plate in subjects:
            T_base_part = (
                frames[LINK_NAMES.index(plate.frame.link)] if part == "reference" else T_base_tee
            )
            T_base_tag = T_base_part @ frame_in_link(plate.frame)
            T_base_tags.append(T_base_tag)
            points.append((T_base_tag @ plate_outline(plate.size_m))[:3].T)
        hidden = sightlines.hidden(
            motion.joints_rad[i], {name: T_base_tee}, T_base_camera[:3, 3], np.vstack(points)
        ).reshape(len(subjects), -1)
        # the floor ({B}'s z = 0: the base stands on it) hides what is under it: a plate on a
        # quick-hitch lowered to the attachment can dip below it
        hidden |= (np.vstack(points)[:, 2] < 0.0).reshape(len(subjects), -1)
        for k, (_, plate) in enumerate(subjects):
            T_camera_tag = T_camera_base @ T_base_tags[k]
            angle = view_angle(T_camera_tag)
            cells = cell_px(T_camera_tag, plate.size_m)
            seen = (
                in_image((T_camera_tag @ plate_outline(plate.size_m))[:3])
                and angle <= max_view
                and cells >= MIN_CELL_PX
            )
            rows[plate.tag_id][stage].append(
                (angle, seen and not hidden[k].any(), hidden[k].any(), cells)
            )
    result = {}
    for part, plate in subjects:
        label = f"{'reference' if part == 'reference' else name} tag {plate.tag_id}"
        result[label] = {}
        for k, samples in enumerate(rows[plate.tag_id]):
            if not samples:
                continue
            angles, usable, hidden_now, cells = (np.array(column) for column in zip(*samples))
            result[label][STAGES[k]] = {
                "view_deg_min_median_max": [
                    round(math.degrees(f(angles)), 1) for f in (np.min, np.median, np.max)
                ],
                "cell_px_min_median": [round(float(f(cells)), 1) for f in (np.min, np.median)],
                "usable_share": round(float(usable.mean()), 2),
                "hidden_share": round(float(hidden_now.mean()), 2),
            }
    return result


def run(step_s: float = 0.5, names: list[str] | None = None) -> dict:
    robot = load_robot()
    names = names or attachment_names()
    root = repo_root()
    sightlines = Sightlines(
        root / ROBOT_URDF, {n: root / attachment_urdf_path(n) for n in names}, CAMERA_LINK
    )
    return {
        "camera_mount": robot.camera_mount.link,
        "max_view_angle_deg": round(math.degrees(load_tracking().max_view_angle_rad), 1),
        "attachments": {n: attachment_views(robot, n, sightlines, step_s) for n in names},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", action="store_true", help="a table instead of one JSON line")
    parser.add_argument("--step", type=float, default=0.5, help="seconds between samples")
    args = parser.parse_args()
    result = run(args.step)
    if not args.table:
        print(json.dumps(result))
        return
    print(
        f"camera on {result['camera_mount']}; view deg min/median/max, usable share (in the "
        f"image, within {result['max_view_angle_deg']:.0f} deg, not hidden), hidden share"
    )
    for name, tags in result["attachments"].items():
        print(f"\n{name}'s change")
        print(f"{'tag':28s}" + "".join(f"{s:>36s}" for s in STAGES))
        for label, stages in tags.items():
            cells = []
            for s in STAGES:
                row = stages.get(s)
                if row is None:
                    cells.append(f"{'-':>36s}")
                    continue
                lo, mid, hi = row["view_deg_min_median_max"]
                px = row["cell_px_min_median"][0]
                cells.append(
                    f"{lo:3.0f}/{mid:3.0f}/{hi:3.0f} {px:3.1f}px ok {row['usable_share']:4.0%} "
                    f"hid {row['hidden_share']:4.0%}".rjust(36)
                )
            print(f"{label:28s}" + "".join(cells))


if __name__ == "__main__":
    main()
