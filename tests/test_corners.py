"""Tag corners to hundredths of a pixel, and poses from them (issue 17): edges found wherever they
fall within a pixel, face-on tags posed and not refused, no distance bias under blur, and the
search around the last frame's tags.

The scenes are rendered here, not by the console's synthetic camera: an edge
by the exact area of a half-plane over each pixel, a tag by ray casting
(tests/exact_scenes.py).
"""

import dataclasses
import math

import cv2
import numpy as np
import pytest
from exact_scenes import Faults, Tag, facing, render

from console.camera.detect import (
    TagDetector,
    detect_tags,
    edge_lines,
    refine_corners,
    rotation_between_rad,
    tag_corners_m,
)
from console.camera.intrinsics import load_intrinsics
from console.camera.locator import AttachmentLocator
from console.config import load_tracking
from console.core.tracking import TagPose, locate, tag_registry

SIDE_PX = 100.0  # the test square's edge: 12.5 px a cell, as a 0.15 m tag at 1.2 m


def _covered(t: np.ndarray, normal: np.ndarray, n: int = 100) -> np.ndarray:
    """The share of each pixel's square {|x|, |y| <= 1/2} where normal . (x, y) < t: exact to
    ~1e-5 by integrating the straight cut across x."""
    c, s = normal
    x = (np.arange(n) + 0.5) / n - 0.5
    if abs(s) < 1e-9:
        return np.clip(t / abs(c) + 0.5, 0, 1)
    cut = (t[..., None] - c * x) / s
    return (np.clip(cut + 0.5, 0, 1) if s > 0 else np.clip(0.5 - cut, 0, 1)).mean(-1)


def dark_square(centre, angle_rad, blur_px):
    """A dark square on a light ground, each pixel the mean of its square's light, then blurred
    (grey levels, not yet quantised); and its corners."""
    h, w = 240, 320
    v, u = np.mgrid[0:h, 0:w].astype(float)
    inside = np.ones((h, w))
    for k in range(4):
        a = angle_rad + k * math.pi / 2
        normal = np.array([math.cos(a), math.sin(a)])
        t = SIDE_PX / 2 - (normal[0] * (u - centre[0]) + normal[1] * (v - centre[1]))
        # exact away from the corners, where only one edge cuts a pixel (the edges are sampled
        # from 15 % to 85 % of their length)
        inside *= _covered(t, normal)
    image = 210.0 - 170.0 * inside
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    rotation = np.array(
        [[math.cos(angle_rad), -math.sin(angle_rad)], [math.sin(angle_rad), math.cos(angle_rad)]]
    )
    half = SIDE_PX / 2
    square = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    return image, np.asarray(centre) + square @ rotation.T


def sensor(image, noise, seed):
    """What a sensor reads: the light with its noise, in 8 bits."""
    noisy = image + np.random.default_rng(seed).normal(0.0, noise, image.shape)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def edge_errors_px(image, corners, start):
    """Each fitted edge's signed distance (outwards) from the true edge at 15 % and 85 % of its
    length, the ends of its sampled span: (4, 2)."""
    errors = []
    for i, fit in enumerate(edge_lines(image, start)):
        assert fit is not None, f"edge {i} not found"
        point, direction = fit
        a, b = corners[i], corners[(i + 1) % 4]
        outward = np.array([(b - a)[1], -(b - a)[0]]) / np.linalg.norm(b - a)
        if outward @ (a - corners.mean(axis=0)) < 0:
            outward = -outward
        row = []
        for f in (0.15, 0.85):
            on_true = a + f * (b - a)
            # where the fitted line crosses the true edge's normal there
            along = ((on_true - point) @ outward) / (direction @ outward + 1e-300)
            across = np.array([-direction[1], direction[0]])
            distance = (point - on_true) @ across / (outward @ across)
            row.append(distance if np.isfinite(along) else np.nan)
        errors.append(row)
    return np.array(errors)


# the bound per blur (sigma, px): 0.01 px for sharp and lightly blurred edges. From a blur of
# 1 px, three of the twelve cases come out a little over 0.01 px and are held to 0.015 (issue
# 17's target is 0.01: not met there, a finding): an exactly level edge, whose 8-bit steps are
# the same in every row so nothing averages them (measured 0.0115 px at 1 px, 0.0103 at 1.5),
# and the 45 degree edge at 1.5 px, whose blur along a pixel row is 1.4 times wider and is cut
# by the profile's window (0.0128 px); the light before the 8 bits is within 0.01 px in every
# case (the next test). Every other angle is within 0.006 px. A small tag, where a blur matters
# most, is fitted whole (test_no_distance_bias_under_blur).
EDGE_BOUND_PX = {0.0: 0.01, 0.5: 0.01, 1.0: 0.015, 1.5: 0.015}


@pytest.mark.parametrize("angle_deg", [0.0, 1.0, -1.0, 5.0, -5.0, 45.0])
@pytest.mark.parametrize("blur_px", list(EDGE_BOUND_PX))
def test_edges_are_found_without_bias_wherever_they_fall_within_a_pixel(angle_deg, blur_px):
    """An edge swept through eighths of a pixel, from starting corners half a pixel off (the
    detector's), in 8 bits without noise: its line within EDGE_BOUND_PX of the truth at every
    position. With a sensor's noise of 1 grey level one frame scatters about that (printed)."""
    rng = np.random.default_rng(int(angle_deg * 10 + blur_px * 100) % 2**31)
    worst, scatter = 0.0, []
    for k in range(8):
        centre = np.array([160.0, 120.0]) + k / 8 + np.array([0.0, 0.37 * k % 1])
        light, corners = dark_square(centre, math.radians(angle_deg), blur_px)
        start = corners + rng.uniform(-0.5, 0.5, corners.shape)
        worst = max(worst, np.abs(edge_errors_px(sensor(light, 0.0, 0), corners, start)).max())
        noisy = [edge_errors_px(sensor(light, 1.0, s), corners, start) for s in range(3)]
        scatter.append(np.abs(noisy).max())
    print(
        f"\n{angle_deg:+.0f} deg, blur {blur_px} px: worst {worst:.4f} px,"
        f" with noise {max(scatter):.4f} px"
    )
    assert worst <= EDGE_BOUND_PX[blur_px]


@pytest.mark.parametrize("angle_deg", [0.0, 1.0, -1.0, 5.0, -5.0, 45.0])
@pytest.mark.parametrize("blur_px", list(EDGE_BOUND_PX))
def test_the_edge_method_itself_is_within_a_hundredth_of_a_pixel(angle_deg, blur_px):
    """The same sweep on the light as it falls on the pixels, before the sensor's 8 bits: what
    the method adds of its own is within 0.01 px at every blur and angle of the sweep above
    (measured: at most 0.0035 px, at 1.5 px); the rest of the 8-bit sweep's error is the
    quantisation's. (Beyond the sweep, at a blur of 2 px, a level edge is 0.013 px off: the
    profile's window, 40 % of a cell, then cuts the blur's tails; such a small tag is fitted
    whole.)"""
    rng = np.random.default_rng(int(angle_deg * 10 + blur_px * 100) % 2**31)
    worst = 0.0
    for k in range(8):
        centre = np.array([160.0, 120.0]) + k / 8 + np.array([0.0, 0.37 * k % 1])
        light, corners = dark_square(centre, math.radians(angle_deg), blur_px)
        start = corners + rng.uniform(-0.5, 0.5, corners.shape)
        worst = max(worst, np.abs(edge_errors_px(light, corners, start)).max())
    assert worst <= 0.01


@pytest.fixture(scope="module")
def camera():
    return load_intrinsics()


def _face_on_views(distance_m, count, rng):
    """Tags nearly square to the camera: turned by up to 2 degrees, off the axis by up to 5 cm."""
    for _ in range(count):
        T_camera_tag = facing(distance_m, rng.uniform(-2, 2), rng.uniform(-2, 2))
        T_camera_tag[:3, 3] += (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.0)
        yield T_camera_tag


def test_face_on_rotation_within_a_degree_at_2_m(camera):
    rng = np.random.default_rng(2)
    errors = []
    for k, T_camera_tag in enumerate(_face_on_views(2.0, 8, rng)):
        image = render(camera, [Tag(1, 0.15, T_camera_tag)], Faults(seed=k))
        (seen,) = detect_tags(image, camera, {1: 0.15})
        errors.append(math.degrees(rotation_between_rad(seen.T_camera_tag, T_camera_tag)))
    print(f"\nface on at 2 m, rotation error: {np.round(errors, 2)} deg")
    assert max(errors) <= 1.0


@pytest.mark.parametrize("distance_m", [1.0, 2.0, 3.0])
def test_face_on_views_give_a_pose(camera, robot, hammer, distance_m):
    """The reference tag and the hammer's tag side by side, both face on: both used, {T} found
    (IPPE's two solutions coincide face on: their error ratio is no reason to refuse)."""
    tracking = load_tracking()
    locator = AttachmentLocator(robot, [hammer], camera, tracking, stream=False)
    rng = np.random.default_rng(int(distance_m))
    for k in range(3):
        reference, attachment = _face_on_views(distance_m, 2, rng)
        reference[0, 3] -= 0.12
        attachment[0, 3] += 0.12
        image = render(camera, [Tag(0, 0.15, reference), Tag(1, 0.15, attachment)], Faults(seed=k))
        sighting = locator.look(image).sighting
        assert sighting.T_hitch_tee is not None, (sighting.problem, sighting.rejected)
        assert not sighting.rejected


def test_ambiguity_is_refused_only_when_the_two_poses_differ(robot, hammer):
    """Refused: the mirror solution nearly as good and 25 degrees away. Used: the two a degree
    apart (a tag face on), or the mirror clearly worse."""
    tag = hammer.tag.tag_id
    face_on = TagPose(tag, np.eye(4), 0.1, ambiguity=0.97, mirror_apart_rad=math.radians(1.0))
    mirrored = TagPose(tag, np.eye(4), 0.6, ambiguity=0.97, mirror_apart_rad=math.radians(25.0))
    clear = TagPose(tag, np.eye(4), 0.6, ambiguity=0.2, mirror_apart_rad=math.radians(25.0))
    registry = tag_registry(robot, [hammer])
    settings = load_tracking()

    def refusals(pose):
        return locate(
            robot,
            registry,
            [pose],
            max_view_angle_rad=settings.max_view_angle_rad,
            max_ambiguity=settings.max_ambiguity,
            mirror_apart_rad=settings.mirror_apart_rad,
        ).rejected

    assert refusals(face_on) == ()
    assert refusals(clear) == ()
    assert "ambiguous" in refusals(mirrored)[0]


@pytest.mark.parametrize("distance_m", [1.0, 2.0, 3.0, 4.0])
def test_no_distance_bias_under_blur(camera, distance_m):
    """A blur of 1.5 px (a lens slightly out of focus) moves no tag's distance by 0.3 %: the
    print's fit models the blur that mixes the black border with the white cells inside it."""
    rng = np.random.default_rng(10 + int(distance_m))
    biases = []
    for k, T_camera_tag in enumerate(_face_on_views(distance_m, 4, rng)):
        image = render(camera, [Tag(1, 0.15, T_camera_tag)], Faults(blur_px=1.5, seed=k))
        (seen,) = detect_tags(image, camera, {1: 0.15})
        truth = np.linalg.norm(T_camera_tag[:3, 3])
        biases.append((np.linalg.norm(seen.T_camera_tag[:3, 3]) - truth) / truth * 100)
    print(f"\n{distance_m} m, blur 1.5 px: distance off by {np.round(biases, 3)} %")
    assert np.abs(biases).max() <= 0.3


def _corners_px(camera, T_camera_tag, size_m=0.15):
    projected, _ = cv2.projectPoints(
        tag_corners_m(size_m),
        cv2.Rodrigues(T_camera_tag[:3, :3])[0],
        T_camera_tag[:3, 3],
        camera.matrix,
        camera.distortion,
    )
    return projected.reshape(4, 2)


def test_the_search_follows_the_tags_and_finds_new_ones(camera):
    """Frames are searched around the last tags; a tag lost there, or a new one, is found by the
    whole-frame search (at once, or within ``full_every`` frames)."""
    detector = TagDetector(full_every=5)
    sizes = {0: 0.15, 1: 0.15}
    reference = facing(2.0, 10.0, 20.0)
    reference[0, 3] = -0.3
    searches = []
    for k in range(8):  # the tag moves 6 px a frame: always found in its region
        pose = reference.copy()
        pose[0, 3] += 0.012 * k
        (seen,) = detect_tags(render(camera, [Tag(0, 0.15, pose)]), camera, sizes, detector)
        assert np.abs(seen.corners_px - _corners_px(camera, pose)).max() < 0.05
        searches.append(detector.full_searches)
    assert searches == [1, 1, 1, 1, 1, 1, 2, 2]  # the first, then every 5 frames past it
    other = facing(2.5, -5.0, -30.0)
    other[0, 3] = 0.5
    found_at = None
    for k in range(6):  # a second tag comes into view: found by the next whole-frame search
        image = render(camera, [Tag(0, 0.15, reference), Tag(1, 0.15, other)], Faults(seed=k))
        ids = [o.tag_id for o in detect_tags(image, camera, sizes, detector)]
        if 1 in ids:
            found_at = k
            break
    assert found_at is not None and found_at < 5
    # the tag jumps out of its region (the camera knocked): the region misses it, the whole
    # frame is searched at once
    jumped = reference.copy()
    jumped[:2, 3] = (0.45, 0.2)
    before = detector.full_searches
    image = render(camera, [Tag(0, 0.15, jumped), Tag(1, 0.15, other)])
    assert sorted(o.tag_id for o in detect_tags(image, camera, sizes, detector)) == [0, 1]
    assert detector.full_searches == before + 1


WIDE_LENS = dict(k1=-0.28, k2=0.09)  # a wide industrial lens: 30 px of barrel at the corners


@pytest.fixture(scope="module")
def wide_camera(camera):
    return dataclasses.replace(
        camera, distortion_coefficients=(WIDE_LENS["k1"], WIDE_LENS["k2"], 0.0, 0.0, 0.0)
    )


def test_lens_distortion_is_taken_out_of_the_edges(wide_camera):
    """Through a barrel-distorting lens a tag near the image's corner has curved edges: its points
    are undistorted before the lines are fitted, so the corners land where the lens put them
    (against 0.08-0.17 px when the curve is fitted as a straight line)."""
    rng = np.random.default_rng(7)
    ours, straight = [], []
    for k in range(4):
        T_camera_tag = facing(1.6 + 0.4 * k, rng.uniform(-15, 15), rng.uniform(-25, 25))
        T_camera_tag[:2, 3] = (0.55 + 0.15 * k, 0.3 + 0.08 * k)  # towards the bottom right
        image = render(wide_camera, [Tag(1, 0.15, T_camera_tag)], Faults(seed=k))
        (seen,) = detect_tags(image, wide_camera, {1: 0.15})
        truth = _corners_px(wide_camera, T_camera_tag)
        ours.append(np.abs(seen.corners_px - truth).max())
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        straight.append(np.abs(refine_corners(gray, seen.corners_px) - truth).max())
        position_mm = np.linalg.norm(seen.T_camera_tag[:3, 3] - T_camera_tag[:3, 3]) * 1e3
        assert position_mm < 2.0 + 1.5 * k, position_mm
    print(f"\nwide lens: corners off by {np.round(ours, 3)} px, straight {np.round(straight, 3)}")
    assert max(ours) < 0.05
    assert max(straight) > 3 * max(ours)


# A real camera's faults at 2.5 m, each with its bound on one 0.15 m tag's position (mm, the
# worst of four views turned by up to 40 degrees); the README's camera section lists them.
CONDITIONS = {
    "motion blur 6 px": (Faults(motion_px=6.0, motion_deg=10.0, noise=1.0), 2.0),
    "dim (30 %) and noise 4": (Faults(gain=0.3, noise=4.0), 3.0),
    "JPEG 60": (Faults(noise=1.0, jpeg_quality=60), 2.0),
    "blur 1.5 px, noise 2, JPEG 80": (Faults(blur_px=1.5, noise=2.0, jpeg_quality=80), 3.0),
}


@pytest.mark.parametrize("condition", list(CONDITIONS))
def test_accuracy_under_a_real_cameras_faults(camera, condition):
    faults, bound_mm = CONDITIONS[condition]
    rng = np.random.default_rng(len(condition))
    errors = []
    for k in range(4):
        T_camera_tag = facing(2.5, rng.uniform(-20, 20), rng.uniform(-40, 40))
        T_camera_tag[:2, 3] = rng.uniform(-0.3, 0.3, 2)
        image = render(camera, [Tag(1, 0.15, T_camera_tag)], dataclasses.replace(faults, seed=k))
        (seen,) = detect_tags(image, camera, {1: 0.15})
        errors.append(np.linalg.norm(seen.T_camera_tag[:3, 3] - T_camera_tag[:3, 3]) * 1e3)
    print(f"\n{condition}: position error {np.round(errors, 2)} mm")
    assert max(errors) <= bound_mm


def test_a_tag_partly_hidden_by_the_arm_gives_no_wrong_pose(camera):
    """The arm (a dark bar) across a corner of the tag. Over the white margin up to the black
    square's corner, the tag is found and its pose within a millimetre (measured: 0.15-0.36 mm):
    a dark arm beside an edge does not pull the corner. Across the black square, the square is
    no longer whole: the tag is not found, or found where it is; never a pose off by more than a
    centimetre (a bundle's other tags then give the part's pose,
    test_a_bundle_of_tags_is_one_pose)."""
    T_camera_tag = facing(2.0, 10.0, 25.0)
    corners = _corners_px(camera, T_camera_tag)
    outcomes = {}
    # how far along the diagonal the arm's edge reaches into the tag (negative: short of it)
    for reach in (-0.12, -0.04, 0.0, 0.1, 0.25, 0.4):
        tip = corners[1] + reach * (corners[3] - corners[1])
        side = np.array([-(corners[3] - corners[1])[1], (corners[3] - corners[1])[0]])
        side = 400 * side / np.linalg.norm(side)
        arm = np.array(
            [
                tip + side,
                tip - side,
                tip - side + (tip - corners[3]) * 3,
                tip + side + (tip - corners[3]) * 3,
            ]
        )
        image = render(camera, [Tag(1, 0.15, T_camera_tag)], occluder=arm)
        seen = [o for o in detect_tags(image, camera, {1: 0.15}) if o.T_camera_tag is not None]
        outcomes[reach] = (
            None
            if not seen
            else float(np.linalg.norm(seen[0].T_camera_tag[:3, 3] - T_camera_tag[:3, 3]) * 1e3)
        )
    print("\narm across the tag (reach: error mm):", outcomes)
    for reach, error_mm in outcomes.items():
        if reach <= 0.0:  # the black square whole: found, and where it is
            assert error_mm is not None and error_mm < 1.0, (reach, error_mm)
        else:
            assert error_mm is None or error_mm < 10.0, (reach, error_mm)


# A tag flat on the hammer's left side (the place of its tag before the shipped one moved onto a
# wedge for the turret camera): the bundle tests' own part, whatever the config ships.
FLAT_SIDE_M, FLAT_SIDE_RPY = (-0.188, -0.421, -0.154), (math.pi, 0.0, 0.0)


def _bundle_hammer(hammer):
    """The hammer with its tag flat on its left side and two more: one beside it on the same
    face, one on a face at right angles to it."""
    from console.core.model import MountedFrame, TagPlate

    side = MountedFrame(hammer.tag.frame.link, FLAT_SIDE_M, FLAT_SIDE_RPY)
    flat = dataclasses.replace(hammer.tag, frame=side)
    beside = TagPlate(
        7, 0.15, MountedFrame(side.link, (0.25, -0.35, side.position_m[2]), side.rpy_rad)
    )
    square = TagPlate(
        8, 0.15, MountedFrame(side.link, (-0.30, -0.30, 0.05), (math.pi / 2, 0.0, math.pi / 2))
    )
    return dataclasses.replace(hammer, tag=flat, extra_tags=(beside, square))


def _bundle_scene(camera, attachment, T_camera_tee, hidden=()):
    from console.core.compensation import frame_in_link

    return [
        Tag(p.tag_id, p.size_m, T_camera_tee @ frame_in_link(p.frame))
        for p in attachment.tags
        if p.tag_id not in hidden
    ]


def test_a_bundle_of_tags_is_one_pose(camera, hammer):
    """All visible corners of the part in one PnP, each tag weighted by how finely it is seen:
    its naming tag hidden, the others give the pose; with two tags in view, no mirror and
    closer to the truth than the naming tag alone; a tag seen nearly edge-on does not pull it
    off."""
    from console.camera.bundles import part_pose
    from console.core.compensation import frame_in_link

    bundle = _bundle_hammer(hammer)
    plates = {p.tag_id: p for p in bundle.tags}
    settings = load_tracking()
    rng = np.random.default_rng(3)
    together, alone, used = [], [], []
    for k in range(4):
        T_camera_main = facing(4.0, rng.uniform(-25, 25), rng.uniform(-35, 35))
        T_camera_tee = T_camera_main @ np.linalg.inv(frame_in_link(bundle.tag.frame))
        hidden = (bundle.tag.tag_id,) if k == 0 else ()
        scene = _bundle_scene(camera, bundle, T_camera_tee, hidden)
        image = render(camera, scene, Faults(noise=2.0, seed=k))
        seen = detect_tags(image, camera, {p.tag_id: p.size_m for p in bundle.tags})
        posed = part_pose(seen, plates, bundle.tag, camera, settings.max_view_angle_rad)
        assert posed is not None
        pose, _ = posed
        assert pose.tag_id == bundle.tag.tag_id
        usable = [o for o in seen if o.view_angle_rad <= settings.max_view_angle_rad]
        used.append(len(usable))
        if len(usable) > 1:
            assert pose.ambiguity == 0.0 and pose.T_camera_mirror is None
        error = np.linalg.norm(pose.T_camera_tag[:3, 3] - T_camera_main[:3, 3]) * 1e3
        together.append(error)
        assert math.degrees(rotation_between_rad(pose.T_camera_tag, T_camera_main)) < 1.0
        naming = [o for o in seen if o.tag_id == bundle.tag.tag_id]
        if naming and len(usable) > 1:
            own = np.linalg.norm(naming[0].T_camera_tag[:3, 3] - T_camera_main[:3, 3]) * 1e3
            alone.append((error, own))
    print(
        f"\nbundle at 4 m ({used} usable tags): {np.round(together, 2)} mm;"
        f" (bundle, naming tag alone): {np.round(alone, 2)} mm"
    )
    assert used[0] == 1 and min(used[1:]) == 2
    assert max(together) < 3.0
    assert alone and all(bundle_mm <= own_mm for bundle_mm, own_mm in alone)


def test_every_tags_edges_measured_together_are_each_tags_own(camera, hammer):
    """The edges of all the tags in a frame go through one pass (edge_lines_of_tags, for the
    time per frame), each with its own window: each tag's corners come out as refine_corners
    gives them for that tag alone, at different sizes and view angles, and a tag too small to
    measure keeps its corners without disturbing the others."""
    from console.camera.detect import refine_corners_of_tags
    from console.core.compensation import frame_in_link

    bundle = _bundle_hammer(hammer)
    T_camera_main = facing(2.5, 20.0, -30.0)
    T_camera_tee = T_camera_main @ np.linalg.inv(frame_in_link(bundle.tag.frame))
    image = render(camera, _bundle_scene(camera, bundle, T_camera_tee, ()), Faults(noise=2.0))
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    found = TagDetector().find(gray)
    assert len(found) >= 2
    starts = [found[k] for k in sorted(found)]
    sides = [np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).min() for c in starts]
    assert max(sides) / min(sides) > 1.1, "the tags should differ in size"
    tiny = starts[0].mean(axis=0) + 0.05 * (starts[0] - starts[0].mean(axis=0))
    assert np.linalg.norm(tiny - np.roll(tiny, -1, axis=0), axis=1).min() < 8.0  # not measured
    together = refine_corners_of_tags(gray, [*starts, tiny], camera)
    for corners, start in zip(together, starts):
        np.testing.assert_allclose(corners, refine_corners(gray, start, camera), atol=1e-9)
        assert np.abs(corners - start).max() > 0.01  # refined, not the detector's
    np.testing.assert_array_equal(together[-1], tiny)
    # with some tags' edges centred twice (a fitted tag's start) and the others four times
    passes = [2 if k % 2 == 0 else 4 for k in range(len(starts))]
    mixed = refine_corners_of_tags(gray, starts, camera, passes)
    for corners, start, count in zip(mixed, starts, passes):
        alone = refine_corners_of_tags(gray, [start], camera, [count])[0]
        np.testing.assert_allclose(corners, alone, atol=1e-9)
    assert any(np.abs(m - t).max() > 1e-6 for m, t in zip(mixed, together))  # the count tells


def test_a_tag_seen_again_is_fitted_from_its_last_fit(camera, monkeypatch):
    """A stream's detector starts each tag's print fit where the last frame's ended: a tag lying
    still is fitted on the same pixels with fewer renderings of its print than from its edges, a
    moving one (half a pixel a frame) from the last fit moved with its edges, one that jumps
    (5 px) or comes back into view from its edges; every frame's corners agree with a fit from
    scratch within 0.01 px and with the truth within 0.05 px, under a sensor's noise."""
    from console.camera import photometric

    renders = []
    original = photometric.PatternModel.render

    def counted(model, H, box):
        renders.append(box)
        return original(model, H, box)

    monkeypatch.setattr(photometric.PatternModel, "render", counted)
    T_start = facing(3.0, 20.0, -25.0)  # 5.5 px a cell: the print is fitted
    stream = TagDetector()
    starts = []  # what each frame's fit started from: the keys of fit_start's answer
    fit_start = stream.fit_start
    monkeypatch.setattr(
        stream, "fit_start", lambda *a: starts.append(set(fit_start(*a))) or fit_start(*a)
    )
    moves_px = [0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 5.0, 0.0, None, 0.0]  # None: out of view
    shift_m, per_frame = 0.0, []
    for k, move in enumerate(moves_px):
        if move is None:
            detect_tags(render(camera, [], Faults(noise=2.0, seed=k)), camera, {1: 0.15}, stream)
            continue
        shift_m += move * 3.0 / camera.fx_px  # a sideways move of ``move`` px at 3 m
        T_camera_tag = T_start.copy()
        T_camera_tag[0, 3] += shift_m
        image = render(camera, [Tag(1, 0.15, T_camera_tag)], Faults(noise=2.0, seed=k))
        renders.clear()
        (warm,) = detect_tags(image, camera, {1: 0.15}, stream)
        warm_renders = len(renders)
        renders.clear()
        (cold,) = detect_tags(image, camera, {1: 0.15}, TagDetector())
        per_frame.append((warm_renders, len(renders)))
        assert np.isfinite(warm.blur_px), "the print should be fitted"
        assert np.abs(warm.corners_px - cold.corners_px).max() < 0.01
        assert np.abs(warm.corners_px - _corners_px(camera, T_camera_tag)).max() < 0.05
    print(f"\nrenderings per frame (from the last fit, from scratch): {per_frame}")
    assert per_frame[0][0] == per_frame[0][1]  # nothing to start from yet
    still = per_frame[1:4]
    assert all(warm <= cold for warm, cold in still)
    assert sum(warm for warm, _ in still) < sum(cold for _, cold in still)
    edges, moved = {"corners_px"}, {"corners_px", "covariance_px2"}
    same = {"corners_px", "covariance_px2", "window"}
    # still, still, still; moved, moved, moved; jumped: from the edges; still; back in view
    assert starts == [edges, same, same, same, moved, moved, moved, edges, same, edges]


def test_a_tag_creeping_under_the_still_limit_gets_new_pixels_as_it_goes():
    """A tag moving 0.12 px a frame, under the 0.15 px within which a stream's fit starts from
    the last one on the same pixels, on a quiet sensor: 6 px later its corners still agree with
    a fit from scratch within 0.01 px (the pixels compared are made afresh once the tag is
    0.15 px from where they were made: within 0.002 px; kept from the first frame, they were
    0.013 px off at 4.8 px and 0.039 px at 6 px)."""
    camera = load_intrinsics()
    T_start = facing(3.0, 20.0, -25.0)
    stream = TagDetector()
    for k in range(51):
        T_camera_tag = T_start.copy()
        T_camera_tag[0, 3] += k * 0.12 * 3.0 / camera.fx_px
        image = render(camera, [Tag(1, 0.15, T_camera_tag)], Faults(noise=0.3, seed=k))
        (warm,) = detect_tags(image, camera, {1: 0.15}, stream)
    (cold,) = detect_tags(image, camera, {1: 0.15}, TagDetector())
    assert np.abs(warm.corners_px - cold.corners_px).max() < 0.01
    assert np.abs(warm.corners_px - _corners_px(camera, T_camera_tag)).max() < 0.05


def test_a_tag_at_the_fits_smallest_cell_is_fitted_as_measured_in_full():
    """Tags to be fitted get their edges with two centring passes (the fit's start); such coarse
    edges of a small blurred tag can put it under the fit's smallest cell (2.5 px) where the
    edges in full do not: the fit is then tried from the full edges, and the tag is fitted and
    within a tenth of a pixel (not the edges' corners, most of a pixel off, as refined)."""
    camera = load_intrinsics()
    T_camera_tag = facing(3.5, 0.0, 45.0)
    T_camera_tag[:2, 3] += (0.4, -0.2)
    others = [Tag(1, 0.15, facing(2.2, 50.0, -10.0)), Tag(4, 0.15, facing(5.0, 10.0, 0.0))]
    others[0].T_camera_tag[:2, 3] += (-0.3, 0.1)
    others[1].T_camera_tag[:2, 3] += (0.0, 0.3)
    scene = [others[0], Tag(5, 0.12, T_camera_tag), others[1]]
    image = render(camera, scene, Faults(noise=3.0, blur_px=1.3, seed=2))
    (seen,) = [o for o in detect_tags(image, camera, {1: 0.15, 4: 0.15, 5: 0.12}) if o.tag_id == 5]
    assert np.isfinite(seen.blur_px), "the print should be fitted"
    assert np.abs(seen.corners_px - _corners_px(camera, T_camera_tag, 0.12)).max() < 0.1


def test_a_corner_left_at_the_detectors_pixel_is_marked_unrefined():
    """corners_of says whether every corner came from fitted edges: a square whose bottom edge
    has no contrast (a dark ground under it) keeps the detector's pixels at two corners."""
    from console.camera.detect import corners_of

    light, true_corners = dark_square((160.3, 120.6), math.radians(3.0), 0.8)
    found = np.round(true_corners + 0.4)
    image = sensor(light, 0.5, 1)
    corners, _, refined = corners_of(image, 0, found, TagDetector())
    assert refined and np.abs(corners - true_corners).max() < 0.1
    below = light.copy()
    below[int(true_corners[:, 1].max()) - 2 :, :] = 40.0  # the ground as dark as the square
    corners, _, refined = corners_of(sensor(below, 0.5, 1), 0, found, TagDetector())
    assert not refined


def _seen_tag(camera, plate, T_camera_plate, corners_px, refined=True):
    """A TagObservation of ``plate`` with these corners, posed as detect_tags poses it."""
    from console.camera.detect import TagObservation, tag_pose

    pose, error, ambiguity, mirror = tag_pose(corners_px, plate.size_m, camera)
    to_tag = pose[:3, 3] / np.linalg.norm(pose[:3, 3])
    view = float(np.arccos(np.clip(-(pose[:3, 2] @ to_tag), -1.0, 1.0)))
    apart = float("nan") if mirror is None else rotation_between_rad(pose, mirror)
    return TagObservation(
        plate.tag_id, corners_px, pose, error, ambiguity, view, mirror, apart, refined=refined
    )


def test_two_tags_that_disagree_leave_the_more_trustworthy_alone(camera, hammer):
    """Two tags of one part whose corners disagree share the misfit by their weights, not by
    which is wrong. Seen in training: the quick-hitch's better-resolved wedge tag had two corners
    its edges could not refine (the detector's whole pixels), said {R} 10 cm deeper than the
    other tag, and the fit, following it, left the right one out. The tag with every corner
    refined stands alone; with both refined, the less ambiguous."""
    from console.camera.bundles import part_pose
    from console.core.compensation import frame_in_link

    bundle = _bundle_hammer(hammer)
    main = bundle.tag
    # the other tag twice the size: twice the pixels, four times the weight in the joint fit
    big = dataclasses.replace(bundle.extra_tags[0], size_m=0.30)
    plates = {main.tag_id: main, big.tag_id: big}
    settings = load_tracking()
    T_camera_main = facing(2.5, 20.0, 35.0)
    T_camera_part = T_camera_main @ np.linalg.inv(frame_in_link(main.frame))

    def corners(plate):
        T = T_camera_part @ frame_in_link(plate.frame)
        projected, _ = cv2.projectPoints(
            tag_corners_m(plate.size_m),
            cv2.Rodrigues(T[:3, :3])[0],
            T[:3, 3],
            camera.matrix,
            camera.distortion,
        )
        return T, projected.reshape(4, 2)

    T_camera_big, big_px = corners(big)
    _, main_px = corners(main)
    # the detector's whole pixels, a few pixels wide of the print (4 %): a tag that agrees with
    # itself (a small misfit of its own) and says the part nearer than it is
    centre = big_px.mean(axis=0)
    coarse = np.round(centre + 1.04 * (big_px - centre))
    good = _seen_tag(camera, main, T_camera_main, main_px)
    bad = _seen_tag(camera, big, T_camera_big, coarse, refined=False)
    bad_as_main_mm = 1e3 * np.linalg.norm(
        (bad.T_camera_tag @ np.linalg.inv(frame_in_link(big.frame)) @ frame_in_link(main.frame))[
            :3, 3
        ]
        - T_camera_main[:3, 3]
    )
    assert bad_as_main_mm > 20.0  # the coarse tag alone is off: the test has something to catch
    for order in ([good, bad], [bad, good]):
        pose, used = part_pose(order, plates, main, camera, settings.max_view_angle_rad)
        assert used == (main.tag_id,), used
        assert np.linalg.norm(pose.T_camera_tag[:3, 3] - T_camera_main[:3, 3]) < 1e-3
    # both refined: the less ambiguous one stands alone when they disagree
    bad_refined = dataclasses.replace(bad, refined=True, ambiguity=max(good.ambiguity, 0.5) + 0.1)
    pose, used = part_pose([bad_refined, good], plates, main, camera, settings.max_view_angle_rad)
    assert used == (main.tag_id,), used


def test_the_quick_hitch_bundle_stands_in_for_a_hidden_reference_tag(camera, robot, hammer):
    """A second tag on the quick-hitch (robot.toml [[reference_extra_tags]]): with {R}'s own tag
    hidden, the other gives {R}, and {T} in {W} (eq. 3) is as good as with {R}'s. The test's own
    part: {R} flat on the left guide plate, a second tag beside it, the hammer's tag flat on its
    left side, seen from a stand on the left (whatever the config ships)."""
    from console.camera.synthetic import docking_scene, look_at
    from console.core.kinematics import forward_kinematics
    from console.core.model import MountedFrame, TagPlate
    from console.core.placement import tee_at_rest_in_world
    from console.core.transforms import inverse_transform

    reference = MountedFrame(robot.reference_tag.frame.link, (0.08, -0.13, -0.191), FLAT_SIDE_RPY)
    second = TagPlate(
        9, 0.15, MountedFrame(reference.link, (0.30, -0.13, -0.19), reference.rpy_rad)
    )
    bundled = dataclasses.replace(
        robot,
        reference_tag=dataclasses.replace(robot.reference_tag, frame=reference),
        reference_extra_tags=(second,),
    )
    flat = MountedFrame(hammer.tag.frame.link, FLAT_SIDE_M, FLAT_SIDE_RPY)
    hammer = dataclasses.replace(
        hammer, tag=dataclasses.replace(hammer.tag, frame=flat), extra_tags=()
    )
    joints = np.radians([0.0, 87.3, -99.6, -58.6, 103.5])
    T_base_tee = tee_at_rest_in_world(hammer)
    T_base_tee[:3, 3] = (2.8, 0.0, hammer.support_drop_m)
    target = np.array([2.7, 0.15, 0.45])
    T_base_camera = look_at(target + 2.2 * np.array([0.0, 1.0, 0.25]), target)
    truth = inverse_transform(forward_kinematics(robot.arm, joints)[5]) @ T_base_tee
    locator = AttachmentLocator(bundled, [hammer], camera, load_tracking(), stream=False)
    errors = {}
    for hidden in ((), (robot.reference_tag.tag_id,)):
        scene = [
            Tag(t.tag_id, t.size_m, t.T_camera_tag)
            for t in docking_scene(bundled, joints, [(hammer, T_base_tee)], T_base_camera)
            if t.tag_id not in hidden
        ]
        sighting = locator.look(render(camera, scene, Faults(noise=1.0))).sighting
        assert sighting.T_hitch_tee is not None, (hidden, sighting.problem, sighting.rejected)
        errors[hidden] = np.linalg.norm(sighting.T_hitch_tee[:3, 3] - truth[:3, 3]) * 1e3
        # every tag the pose rests on is marked as used (the panel draws them so)
        assert sorted(sighting.used_ids) == sorted({0, 9, 1} - set(hidden))
    print(f"\n{{T}} in {{W}} error, mm: {errors}")
    assert max(errors.values()) < 5.0


def test_the_simulators_camera_has_the_lens_and_the_streak(wide_camera):
    """The console's own synthetic camera (the simulator's) bends its picture by the
    intrinsics' distortion and streaks it along the travel: the tags land where OpenCV's lens
    model puts them, and a streak blurs along its direction only."""
    from console.camera.synthetic import Lighting, SceneTag
    from console.camera.synthetic import render as simulated

    for k in range(3):
        T_camera_tag = facing(1.6 + 0.4 * k, 10.0, 20.0)
        T_camera_tag[:2, 3] = (0.55 + 0.15 * k, 0.3 + 0.08 * k)
        image = simulated(wide_camera, [SceneTag(1, 0.15, T_camera_tag)], Lighting(seed=k))
        (seen,) = detect_tags(image, wide_camera, {1: 0.15})
        assert np.abs(seen.corners_px - _corners_px(wide_camera, T_camera_tag)).max() < 0.06
    level = facing(2.0)
    sharp = cv2.cvtColor(
        simulated(load_intrinsics(), [SceneTag(1, 0.15, level)]), cv2.COLOR_BGR2GRAY
    )
    streaked = cv2.cvtColor(
        simulated(load_intrinsics(), [SceneTag(1, 0.15, level)], Lighting(motion_px=8.0)),
        cv2.COLOR_BGR2GRAY,
    )
    # a horizontal streak softens the tag's upright edges and leaves its level ones sharp
    across = (
        np.abs(np.diff(streaked.astype(float), axis=1)).max()
        / np.abs(np.diff(sharp.astype(float), axis=1)).max()
    )
    along = (
        np.abs(np.diff(streaked.astype(float), axis=0)).max()
        / np.abs(np.diff(sharp.astype(float), axis=0)).max()
    )
    assert across < 0.4 and along > 0.8
