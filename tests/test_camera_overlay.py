"""The guidance on the camera image (console.camera.overlay): points of the base frame projected
through the camera's pose as the reference tag gives it land where the synthetic renderer put
the same points (within 2 px), and each stage draws its own guidance."""

import math

import numpy as np
import pytest
from test_camera import PREPARATION, camera_at, tee_pose

from console.camera.estimator import CameraEstimator, CameraJob
from console.camera.intrinsics import load_intrinsics
from console.camera.overlay import draw_guidance, project
from console.camera.synthetic import docking_scene, render
from console.config import load_tracking
from console.core.compensation import frame_in_link
from console.core.planner import solve_for_tee
from console.core.stages import Stage


def _truth_px(camera, T_base_camera_true, points_base):
    """Where the renderer puts points of {B}: its pinhole through the true camera pose."""
    T_camera_base = np.linalg.inv(T_base_camera_true)
    in_camera = points_base @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
    projected = (camera.matrix @ in_camera.T).T
    return projected[:, :2] / projected[:, 2:]


@pytest.mark.parametrize("distance_m, azimuth_deg", [(2.5, -10.0), (3.0, 20.0), (2.0, -35.0)])
def test_projected_points_land_where_the_renderer_put_them(robot, hammer, distance_m, azimuth_deg):
    camera, tracking = load_intrinsics(), load_tracking()
    T_base_tee = tee_pose(hammer)
    T_base_camera = camera_at(distance_m, azimuth_deg)
    image = render(camera, docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], T_base_camera))
    estimator = CameraEstimator(robot, {hammer.name: hammer}, camera, tracking)
    estimate = estimator.estimate(CameraJob(0, 0.0, image, None, PREPARATION, change=1))
    assert estimate.T_base_camera is not None  # {C} from the reference tag and the joints
    # the attachment's tag corners, {T}'s origin and a spread of floor points around it
    tag = T_base_tee @ frame_in_link(hammer.tag.frame)
    half = hammer.tag.size_m / 2
    corners = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
    floor = np.array([[x, y, 0.0] for x in (2.0, 2.8, 3.6) for y in (-0.6, 0.0, 0.6)])
    points = np.vstack([corners @ tag[:3, :3].T + tag[:3, 3], T_base_tee[:3, 3], floor])
    expected = _truth_px(camera, T_base_camera, points)
    got = project(points, estimate.T_base_camera, camera)
    inside = (
        (expected[:, 0] >= 0)
        & (expected[:, 0] < camera.width_px)
        & (expected[:, 1] >= 0)
        & (expected[:, 1] < camera.height_px)
    )
    assert inside[:5].all() and inside.sum() >= 8  # the tag and {T} are in view
    error = np.linalg.norm(got[inside] - expected[inside], axis=1)
    assert error.max() < 2.0, error


def test_points_behind_the_camera_are_not_drawn(robot):
    camera = load_intrinsics()
    T_base_camera = camera_at(2.5, 0.0)
    behind = T_base_camera[:3, 3] - 1.0 * T_base_camera[:3, 2]  # a metre behind its view
    assert np.isnan(project(behind[None, :], T_base_camera, camera)).all()


def test_each_stage_draws_its_guidance(robot, hammer):
    camera = load_intrinsics()
    T_base_tee = tee_pose(hammer, x=3.4, y=0.3)
    T_base_camera = camera_at(3.0, -10.0)
    solution = solve_for_tee(robot, hammer, T_base_tee)
    assert solution.usable
    blank = np.zeros((camera.height_px, camera.width_px, 3), np.uint8)
    drawn = {}
    for stage in (Stage.INITIALIZATION, Stage.PREPARATION, Stage.RANGE_ALIGNMENT, None):
        out = blank.copy()
        draw_guidance(out, camera, T_base_camera, robot, stage, solution, T_base_tee, 2)
        drawn[stage] = out
    only_tee = drawn[None].any(axis=-1)
    # the docking spot always; each stage adds what it draws in its own colour
    assert only_tee.sum() > 100
    white = (drawn[Stage.INITIALIZATION] > 240).all(axis=-1)
    assert white.sum() > 500  # the wireframe on the floor
    purple = drawn[Stage.PREPARATION]
    assert ((purple[..., 2] > 150) & (purple[..., 0] > 150) & (purple[..., 1] < 100)).sum() > 100
    cyan = drawn[Stage.RANGE_ALIGNMENT]
    assert ((cyan[..., 0] > 200) & (cyan[..., 1] > 150) & (cyan[..., 2] < 100)).sum() > 100
    # nothing of another stage's: no wireframe in range alignment
    assert (drawn[Stage.RANGE_ALIGNMENT] > 240).all(axis=-1).sum() < white.sum() / 10
    assert math.isfinite(float(solution.base_target.forward_m))


def _any_overlap(placed) -> bool:
    from itertools import combinations

    from console.camera.labels import _overlaps

    return any(_overlaps(a.box, b.box) for a, b in combinations(placed, 2))


def test_labels_round_one_point_are_laid_out_apart_and_the_lesser_left_out():
    """Issue 16 item 5: the docking spot's label, a joint target's and two tags' named at nearly
    the same pixel (seen: "T: docking spot" over "1 breaker_hammer") are placed round it with no
    box on another, the most important where it reads first (up and right of its point); with
    more labels than room, the lesser go."""
    from console.camera.labels import PLACES, REACH, Label, place_labels

    labels = [
        Label("3 reference", (402.0, 303.0), (0, 255, 0), 3),
        Label("T: docking spot", (400.0, 300.0), (255, 0, 255), 0),
        Label("1 breaker_hammer", (405.0, 298.0), (0, 255, 0), 2),
        Label("joint 4 target", (398.0, 301.0), (255, 0, 255), 1),
    ]
    placed = place_labels(labels, (1280, 720), 1.4, 4, 8, ((0, 0, 1280, 56),))
    assert [p.label.rank for p in placed] == [0, 1, 2, 3]
    assert not _any_overlap(placed)
    first = placed[0]
    assert first.box[0] >= 400 and first.box[3] <= 300  # up and right of its point
    assert all(p.box[1] >= 56 for p in placed)  # none on the status line
    # crowded: a dozen at one point, six places round it: the first ones kept, none overlapping
    crowd = [Label(f"tag {i}", (640.0, 360.0), (0, 255, 0), i) for i in range(12)]
    kept = place_labels(crowd, (1280, 720), 1.4, 4, 8)
    assert 1 <= len(kept) <= len(PLACES) * len(REACH) and not _any_overlap(kept)
    assert [p.label.rank for p in kept] == sorted(p.label.rank for p in kept)
    assert kept[0].label.rank == 0
    # at the image's right edge the label goes to the left of its point, inside
    (edge,) = place_labels([Label("T: docking spot", (1270.0, 400.0), (0, 0, 0), 0)],
                           (1280, 720), 1.4, 4, 8)  # fmt: skip
    assert edge.box[2] <= 1270 and edge.box[0] >= 0
    # a point the camera does not see has no label
    assert place_labels([Label("x", (float("nan"), 3.0), (0, 0, 0), 0)], (1280, 720), 1, 1, 1) == []


def test_the_guidance_names_what_it_draws_for_the_layout(robot, hammer):
    """draw_guidance gives its labels (the docking spot at {T}'s pixel; the two joint targets in
    preparation) instead of drawing them, so they are laid out with the tags'."""
    camera = load_intrinsics()
    T_base_tee = tee_pose(hammer, x=3.4, y=0.3)
    T_base_camera = camera_at(3.0, -10.0)
    solution = solve_for_tee(robot, hammer, T_base_tee)
    out = np.zeros((camera.height_px, camera.width_px, 3), np.uint8)
    labels = draw_guidance(
        out, camera, T_base_camera, robot, Stage.PREPARATION, solution, T_base_tee, 2
    )
    texts = sorted(label.text for label in labels)
    assert texts == ["T: docking spot", "joint 3 target", "joint 4 target"]
    (tee,) = [label for label in labels if label.text.startswith("T")]
    (expected,) = project(T_base_tee[:3, 3][None, :], T_base_camera, camera)
    assert np.allclose(tee.at, expected, atol=1.0)
