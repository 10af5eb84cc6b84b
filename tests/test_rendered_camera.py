"""The rendered camera (console/camera/rendered.py): the URDF meshes, the floor and the light drawn
by OpenGL (moderngl, EGL, headless), found by the console's own camera pipeline.

The projection is checked against the pinhole model at known pixels (a tag's cells and its quiet
zone, the floor, the background) and through the detector's subpixel corners, with a principal
point off the centre, fx != fy and a lens's distortion; the simulated change's frames are
detected as they are (nothing of the pipeline skipped) and the poses compared with the scene
that was rendered, within the README's bounds (its camera section): a 0.15 m tag's position
within 2 mm (the bound for one tag at 2.5 m through a real camera's faults), its rotation within
0.3 degrees to 3 m and 1.3 beyond, and {T} in {W} within 6 mm from 1 to 3 m.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import threading

import cv2
import numpy as np
import pytest

from console.camera.detect import TagDetector, detect_tags, rotation_between_rad, tag_corners_m
from console.camera.estimator import CameraJob
from console.camera.intrinsics import CameraIntrinsics
from console.camera.rendered import (
    FLOOR_ALBEDO,
    Light,
    SceneRenderer,
    change_poses,
    plate_texture,
)
from console.camera.sightlines import Sightlines
from console.camera.synthetic import docking_scene
from console.camera.tag_drawing import QUIET_ZONE
from console.config import load_attachment, load_robot, load_tracking
from console.core.compensation import frame_in_link
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.placement import tee_at_rest_in_world
from console.core.tracking import tag_registry
from console.core.transforms import inverse_transform
from console.description.build import ROBOT_URDF, attachment_urdf_path, repo_root
from console.description.urdf import CAMERA_OPTICAL_LINK
from console.pipeline import CameraPipeline
from console.recording.simulate import CAMERA, in_sight

HAMMER = "breaker_hammer"
# README, camera: the bounds of one 0.15 m tag's pose and of {T} in {W}
TAG_POSITION_MM = 2.0
TAG_ROTATION_DEG = {3.0: 0.3, 4.0: 1.3}  # up to that distance (m)
TEE_IN_HITCH_MM = 6.0
# moments of the simulated change (s): driving up (the quick-hitch's tags 1.2 m away, the
# hammer's 3.2-3.5 m), preparation, range and angle alignment
MOMENTS_S = (28.0, 38.0, 46.0, 52.0, 56.0, 84.0, 86.0)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def hammer():
    return load_attachment(HAMMER)


@pytest.fixture(scope="module")
def urdfs():
    root = repo_root()
    return root / ROBOT_URDF, {HAMMER: root / attachment_urdf_path(HAMMER)}


@pytest.fixture(scope="module")
def renderer(urdfs):
    with SceneRenderer(CAMERA, *urdfs) as r:
        yield r


@pytest.fixture(scope="module")
def poses():
    return change_poses(MOMENTS_S)


def _facing(hammer, distance_m: float, camera_offset=(0.0, 0.0)) -> dict:
    """The hammer at rest on the floor, the robot 30 m away, and a camera in front of the
    hammer's tag, face on, ``distance_m`` off: T_world_* of a scene with the tag's pose known."""
    T_world_tee = tee_at_rest_in_world(hammer)
    T_world_tag = T_world_tee @ frame_in_link(hammer.tag.frame)
    T_tag_camera = np.eye(4)
    T_tag_camera[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down the tag's -Z, its Y up
    T_tag_camera[:3, 3] = (*camera_offset, distance_m)
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = (-30.0, 0.0, 0.0)
    return dict(
        joints_rad=np.radians([0.0, 130.0, -105.0, -95.0, 50.0]),
        T_world_base=T_world_base,
        T_world_tees={HAMMER: T_world_tee},
        T_world_camera=T_world_tag @ T_tag_camera,
        T_world_tag=T_world_tag,
    )


def _project(camera: CameraIntrinsics, T_camera_world: np.ndarray, points_m: np.ndarray):
    """Pixels (n, 2) of world points (n, 3) through the camera, its lens's distortion included."""
    in_camera = (T_camera_world[:3, :3] @ np.asarray(points_m).T).T + T_camera_world[:3, 3]
    pixels, _ = cv2.projectPoints(
        in_camera.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.matrix, camera.distortion
    )
    return pixels.reshape(-1, 2)


def test_known_pixels_match_the_pinhole_geometry(urdfs, hammer):
    """Every code cell of the hammer's tag, the quiet zone, a floor point and the sky, where the
    intrinsics put them: a principal point off the centre and fx != fy, so that a swapped or
    half-pixel-shifted projection would miss."""
    camera = CameraIntrinsics(800, 600, 820.0, 790.0, 411.3, 287.6, (0.0,) * 5)
    scene = _facing(hammer, 1.4, camera_offset=(0.05, -0.03))
    T_world_tag = scene.pop("T_world_tag")
    with SceneRenderer(camera, *urdfs) as r:
        image = r.render(**scene)
    assert image.shape == (600, 800, 3) and image.dtype == np.uint8
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(float)
    T_camera_world = inverse_transform(scene["T_world_camera"])

    size = hammer.tag.size_m
    texels = 5  # a cell (the quiet zone is then 8 texels)
    cells = plate_texture(hammer.tag.tag_id, texels)  # 0 black, 255 white
    m = int(round(QUIET_ZONE * 8 * texels))
    cell_m = size / 8
    points, white = [], []
    for row in range(8):
        for col in range(8):
            # the cell's centre in the tag's frame: X right, Y up as printed
            x = (col + 0.5) * cell_m - size / 2
            y = size / 2 - (row + 0.5) * cell_m
            points.append((x, y))
            white.append(cells[m + texels * row + 2, m + texels * col + 2] > 127)
    quiet = size / 2 + 0.5 * QUIET_ZONE * size  # halfway across the quiet zone
    for x, y in [(quiet, 0), (-quiet, 0), (0, quiet), (0, -quiet), (quiet, quiet)]:
        points.append((x, y))
        white.append(True)
    in_tag = np.c_[points, np.zeros(len(points)), np.ones(len(points))]
    pixels = _project(camera, T_camera_world, (T_world_tag @ in_tag.T).T[:, :3])
    values = np.array([gray[int(round(v)), int(round(u))] for u, v in pixels])
    white = np.array(white)
    assert values[white].min() > 150, values[white]
    assert values[~white].max() < 25, values[~white]
    assert 32 < sum(~white) < 64  # the black border's 28 cells and the code's

    # the floor far to the side (lit concrete) and above the horizon (the hall's background)
    floor_px = _project(camera, T_camera_world, [[0.0, 8.0, 0.0]])[0]
    if 0 <= floor_px[0] < 800 and 0 <= floor_px[1] < 600:
        level = gray[int(round(floor_px[1])), int(round(floor_px[0]))]
        assert 0.6 * FLOOR_ALBEDO * 255 < level < 1.2 * FLOOR_ALBEDO * 255

    # exactly the pinhole model: the detector's subpixel corners on the projected ones
    # the tag faced (the hammer's second tag, beside it on the same plate, may be seen too)
    found = [
        o
        for o in detect_tags(image, camera, {hammer.tag.tag_id: size})
        if o.tag_id == hammer.tag.tag_id
    ]
    assert len(found) == 1
    corners = np.c_[tag_corners_m(size), np.ones(4)]
    expected = _project(camera, T_camera_world, (T_world_tag @ corners.T).T[:, :3])
    off_px = np.abs(found[0].corners_px - expected).max()
    print(f"corners off the pinhole's by {off_px:.4f} px at most")
    assert off_px < 0.05


def test_lens_distortion_bends_the_pinhole_picture(urdfs, hammer):
    """Through a wide lens (barrel distortion) the tag's corners land where cv2.projectPoints
    puts them with the intrinsics' distortion, near the frame's corner as well as at its
    centre."""
    camera = CameraIntrinsics(960, 540, 700.0, 700.0, 478.5, 271.5, (-0.28, 0.09, 0.0, 0.0, 0.0))
    size = hammer.tag.size_m
    with SceneRenderer(camera, *urdfs) as r:
        for offset in [(0.0, 0.0), (-0.75, -0.35)]:  # centred, then up in the image's left corner
            scene = _facing(hammer, 1.6, camera_offset=offset)
            T_world_tag = scene.pop("T_world_tag")
            image = r.render(**scene)
            assert image.shape == (540, 960, 3)
            found = [
                o
                for o in detect_tags(image, camera, {hammer.tag.tag_id: size})
                if o.tag_id == hammer.tag.tag_id
            ]
            assert len(found) == 1
            corners = np.c_[tag_corners_m(size), np.ones(4)]
            expected = _project(
                camera,
                inverse_transform(scene["T_world_camera"]),
                (T_world_tag @ corners.T).T[:, :3],
            )
            off_px = np.abs(found[0].corners_px - expected).max()
            print(f"through the lens, the camera moved {offset} m: corners off by {off_px:.4f} px")
            assert off_px < 0.08, offset


def _truth(robot, hammer, pose, sightlines):
    """The tags of the rendered scene with their true T_camera_tag, and which of them the camera
    can see: facing it, inside the frame, above the floor (the simulated change takes the
    quick-hitch below it in preparation, where a real floor hides its tags), no corner of the
    white plate hidden by a mesh (simulate.in_sight) and no more oblique than the console uses."""
    T_base_world = inverse_transform(pose.T_world_base)
    T_base_camera = T_base_world @ pose.T_world_camera
    T_base_tee = T_base_world @ pose.T_world_tees[HAMMER]
    tags = docking_scene(robot, pose.joints_rad, [(hammer, T_base_tee)], T_base_camera)
    clear = in_sight(tags, T_base_camera, sightlines, pose.joints_rad, {HAMMER: T_base_tee})
    max_view = load_tracking().max_view_angle_rad
    seen = []
    for tag in clear:
        T = tag.T_camera_tag
        half = tag.size_m * (0.5 + QUIET_ZONE)
        plate = np.c_[tag_corners_m(2 * half), np.ones(4)].T
        in_world = pose.T_world_camera @ T @ plate
        pixels = (CAMERA.matrix @ (T @ plate)[:3]).T
        pixels = pixels[:, :2] / pixels[:, 2:]
        view = np.arccos(np.clip(-(T[:3, 2] @ T[:3, 3]) / np.linalg.norm(T[:3, 3]), -1, 1))
        if (
            view <= max_view
            and in_world[2].min() > 0.0
            and (pixels >= 0).all()
            and (pixels[:, 0] < CAMERA.width_px).all()
            and (pixels[:, 1] < CAMERA.height_px).all()
        ):
            seen.append(tag)
    return tags, seen


@pytest.fixture(scope="module")
def sightlines(urdfs):
    return Sightlines(urdfs[0], urdfs[1], CAMERA_OPTICAL_LINK)


def test_simulated_change_tags_found_within_the_readme_bounds(
    renderer, poses, robot, hammer, sightlines
):
    _tags_within_the_readme_bounds(renderer, CAMERA, poses, robot, hammer, sightlines)


def test_the_training_camera_sees_at_least_as_finely_as_these_bounds_are_checked():
    """train renders its camera at assets/training.toml [camera] scale of camera.toml's resolution,
    and the console is given the same intrinsics: camera.toml's lens, with at least the pixels
    per radian of the camera the bounds above are checked with (simulate's 960 x 540, f 750 px),
    so its tags' poses are at least as good."""
    from console.camera.intrinsics import load_intrinsics, scaled_intrinsics
    from console.training.live import training_intrinsics
    from console.training.machine import load_camera_scale

    camera = training_intrinsics()
    assert camera == scaled_intrinsics(load_intrinsics(), load_camera_scale())
    assert camera.fx_px >= CAMERA.fx_px and camera.fy_px >= CAMERA.fy_px
    assert camera.width_px / camera.fx_px == pytest.approx(CAMERA.width_px / CAMERA.fx_px)


def _tags_within_the_readme_bounds(renderer, camera, poses, robot, hammer, sightlines):
    registry = tag_registry(robot, [hammer, load_attachment("grabber")])
    checked = 0
    for at_s, pose in zip(MOMENTS_S, poses):
        image = renderer.render_pose(pose)
        assert image.shape[:2] == (camera.height_px, camera.width_px)
        _, seen = _truth(robot, hammer, pose, sightlines)
        assert seen, f"no tag in sight at {at_s} s"
        found = {
            o.tag_id: o
            for o in detect_tags(image, camera, registry.sizes_m, TagDetector(full_every=0))
        }
        in_scene = {p.tag_id for p in (*robot.reference_tags, *hammer.tags)}
        assert set(found) <= in_scene, f"an id that is not in the scene at {at_s} s"
        for tag in seen:
            o = found.get(tag.tag_id)
            assert o is not None and o.T_camera_tag is not None, (at_s, tag.tag_id)
            distance = float(np.linalg.norm(tag.T_camera_tag[:3, 3]))
            error_mm = 1e3 * float(np.linalg.norm(o.T_camera_tag[:3, 3] - tag.T_camera_tag[:3, 3]))
            turn_deg = np.degrees(rotation_between_rad(o.T_camera_tag, tag.T_camera_tag))
            bound_deg = next(b for d, b in sorted(TAG_ROTATION_DEG.items()) if distance <= d)
            print(
                f"{at_s:4.0f} s tag {tag.tag_id} at {distance:.2f} m: {error_mm:.2f} mm, "
                f"{turn_deg:.3f} deg"
            )
            assert error_mm <= TAG_POSITION_MM, (at_s, tag.tag_id, distance, error_mm)
            assert turn_deg <= bound_deg, (at_s, tag.tag_id, distance, turn_deg)
            checked += 1
    assert checked >= 2 * len(MOMENTS_S)


def test_simulated_change_through_the_console_pipeline(renderer, poses, robot, hammer, sightlines):
    """The frames as the camera sends them (JPEG), through the console's whole camera pipeline
    (CameraPipeline: detection, naming, eq. 3, tracking, the docking solve, the panel's image):
    {T} in {W} from each frame where the reference tag and the hammer's tag are both in sight."""
    attachments = {HAMMER: hammer, "grabber": load_attachment("grabber")}
    pipeline = CameraPipeline(robot, attachments, CAMERA, load_tracking())
    located = 0
    for index, (at_s, pose) in enumerate(zip(MOMENTS_S, poses)):
        image = renderer.render_pose(pose)
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        job = CameraJob(index, at_s, None, jpeg.tobytes(), pose.joints_rad, change=1)
        update = pipeline.process(job)
        assert update.panel_jpeg[:2] == b"\xff\xd8"
        _, seen = _truth(robot, hammer, pose, sightlines)
        ids = {t.tag_id for t in seen}
        if robot.reference_tag.tag_id not in ids or hammer.tag.tag_id not in ids:
            continue
        sighting = update.estimate.sighting
        assert sighting.attachment == HAMMER and sighting.T_hitch_tee is not None, (at_s, sighting)
        T_base_hitch = forward_kinematics(robot.arm, pose.joints_rad)[FRAME_NAMES.index("W")]
        T_base_tee = inverse_transform(pose.T_world_base) @ pose.T_world_tees[HAMMER]
        truth = inverse_transform(T_base_hitch) @ T_base_tee
        error_mm = 1e3 * float(np.linalg.norm(sighting.T_hitch_tee[:3, 3] - truth[:3, 3]))
        print(f"{at_s:4.0f} s {{T}} in {{W}}: {error_mm:.2f} mm off")
        assert error_mm <= TEE_IN_HITCH_MM, (at_s, error_mm)
        located += 1
    assert located >= 3


def test_deterministic_and_from_another_thread(renderer, poses, urdfs):
    first = renderer.render_pose(poses[0])
    assert np.array_equal(first, renderer.render_pose(poses[0]))
    assert not np.array_equal(first, renderer.render_pose(poses[1]))
    out = {}
    worker = threading.Thread(target=lambda: out.update(image=renderer.render_pose(poses[0])))
    worker.start()
    worker.join()
    assert np.array_equal(first, out["image"])
    with SceneRenderer(CAMERA, *urdfs) as again:
        assert np.array_equal(first, again.render_pose(poses[0]))


def test_dimmed_light_and_supersampling(renderer, poses, urdfs, robot, hammer):
    pose = poses[2]
    bright = renderer.render_pose(pose).astype(float)
    dim = renderer.render_pose(pose, Light().dimmed(0.5)).astype(float)
    ratio = dim[bright > 40].mean() / bright[bright > 40].mean()
    print(f"dimmed to 0.5: {ratio:.3f} of the light")
    assert 0.45 < ratio < 0.55
    registry = tag_registry(robot, [hammer])
    found = detect_tags(dim.astype(np.uint8), CAMERA, registry.sizes_m)
    assert hammer.tag.tag_id in {o.tag_id for o in found}
    small = dataclasses.replace(CAMERA, width_px=480, height_px=270, fx_px=375.0, fy_px=375.0)
    small = dataclasses.replace(small, cx_px=239.75, cy_px=134.75)  # the same rays as CAMERA's
    with SceneRenderer(small, *urdfs, supersampling=2) as r:
        image = r.render_pose(pose)
    assert image.shape == (270, 480, 3)
    # averaged down, the larger camera's picture is the smaller's (edges and texture filtering
    # aside)
    half = cv2.resize(bright.astype(np.uint8), (480, 270), interpolation=cv2.INTER_AREA)
    apart = np.abs(half.astype(int) - image.astype(int))
    print(f"supersampled 2x2 against the larger camera averaged down: median {np.median(apart)}")
    assert np.median(apart) <= 2


def _render_in_worker(urdfs, pose) -> np.ndarray:
    with SceneRenderer(CAMERA, *urdfs) as r:
        return r.render_pose(pose)


def test_in_a_spawned_worker_process(renderer, poses, urdfs):
    """As the console's camera worker runs (console.camera.worker: spawned), the renderer made
    there: the same image as in this process."""
    context = multiprocessing.get_context("spawn")
    with context.Pool(1) as pool:
        image = pool.apply(_render_in_worker, (urdfs, poses[0]))
    assert np.array_equal(image, renderer.render_pose(poses[0]))


def test_unknown_attachment(renderer, poses):
    pose = poses[0]
    with pytest.raises(KeyError):
        renderer.render(
            pose.joints_rad, pose.T_world_base, {"crusher": np.eye(4)}, pose.T_world_camera
        )
