"""What the arm hides from the robot's camera: the sight lines through the URDF meshes, and the
shipped tags placed where the camera sees them (scripts/tag_views.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from console.camera.sightlines import Sightlines, plate_outline
from console.core.compensation import frame_in_link
from console.core.cylinders import link_frames
from console.core.docking import docking_geometry
from console.core.transforms import inverse_transform
from console.description.build import ROBOT_URDF, attachment_urdf_path, repo_root
from console.description.urdf import CAMERA_OPTICAL_LINK
from console.recording.simulate import Timeline, base_pose, change_motion, lifted_tee

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
import tag_views  # noqa: E402


def test_the_stowed_quick_hitch_hides_the_hammer_tag_early_in_the_drive(robot, hammer):
    """Far out, with the arm stowed, the quick-hitch is between the camera and the hammer's side
    tag; in preparation nothing is; and a point behind the hammer's housing is hidden by it."""
    root = repo_root()
    sightlines = Sightlines(
        root / ROBOT_URDF,
        {hammer.name: root / attachment_urdf_path(hammer.name)},
        CAMERA_OPTICAL_LINK,
    )
    motion = change_motion(robot, hammer, Timeline(), 100.0, np.random.default_rng(1))
    geometry = docking_geometry(robot, hammer, hammer.rest_rz_rad)

    def hidden_share(t_s, frame=hammer.tag.frame):
        i = int(round(t_s * 100))
        frames = link_frames(robot.arm, motion.joints_rad[i])
        camera = (frames[1] @ frame_in_link(robot.camera_mount))[:3, 3]
        T_base_tee = inverse_transform(base_pose(*motion.base_xyyaw[i])) @ lifted_tee(
            motion.T_world_tee, geometry, float(motion.lift_rad[i])
        )
        outline = (T_base_tee @ frame_in_link(frame) @ plate_outline(hammer.tag.size_m))[:3].T
        hidden = sightlines.hidden(motion.joints_rad[i], {hammer.name: T_base_tee}, camera, outline)
        return hidden.mean(), camera, T_base_tee, i

    early, *_ = hidden_share(5.0)
    assert early > 0.2  # the stowed quick-hitch covers part of the plate
    prepared, camera, T_base_tee, i = hidden_share(motion.stage_starts_s[2] - 1.0)
    assert prepared == 0.0
    # the middle of the hammer's housing, seen through its own side: hidden
    housing = (T_base_tee @ np.array([-0.1, -0.45, 0.0, 1.0]))[:3]
    assert sightlines.hidden(motion.joints_rad[i], {hammer.name: T_base_tee}, camera, housing)[0]


def test_the_shipped_tags_are_seen_through_the_change():
    """For each attachment's simulated change, from the robot's own camera: the quick-hitch's
    bundle gives {R} in every stage, and the attachment's tags are usable (in the image, not
    grazing, not hidden) in all of preparation and range alignment and in most of angle
    alignment. The drive's first seconds, with the arm stowed in front of the camera, are not
    asked for."""
    result = tag_views.run(step_s=2.0)
    assert set(result["attachments"]) == {"breaker_hammer", "grabber"}
    for name, tags in result["attachments"].items():
        for stages in tags.values():
            assert set(stages) == set(tag_views.STAGES)
            for s in stages.values():
                lo, mid, hi = s["view_deg_min_median_max"]
                assert 0 <= lo <= mid <= hi <= 180
                assert 0 <= s["usable_share"] <= 1 and 0 <= s["hidden_share"] <= 1
        for stage in tag_views.STAGES:
            reference = max(v[stage]["usable_share"] for k, v in tags.items() if "reference" in k)
            own = max(v[stage]["usable_share"] for k, v in tags.items() if "reference" not in k)
            assert reference == 1.0, (name, stage, tags)
            if stage in ("preparation", "range alignment"):
                assert own == 1.0, (name, stage, tags)
            if stage == "angle alignment":
                assert own >= 0.3, (name, stage, tags)
