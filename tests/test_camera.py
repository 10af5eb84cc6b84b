"""The camera (SPEC 2.7, 5): tags found and posed in synthetic images of known scenes, eq. (3),
tracking.

Accuracy is measured, not assumed: each case renders the robot's reference
tag and the attachment's tag from a camera placed 1 to 4 m away at several
angles, then compares {T} in {W} with the truth. The figures are printed
(run with -s) and bounded here.
"""

import dataclasses
import math

import numpy as np
import pytest

from console.camera.detect import detect_tags, tag_corners_m
from console.camera.intrinsics import load_intrinsics
from console.camera.locator import AttachmentLocator
from console.camera.synthetic import Lighting, SceneTag, docking_scene, look_at, render
from console.config import load_attachment, load_robot, load_tracking
from console.core.compensation import frame_in_link, tee_in_base
from console.core.cylinders import link_frames
from console.core.kinematics import forward_kinematics
from console.core.placement import tee_at_rest_in_world
from console.core.tracking import TeeCandidates, TeeTracker, TrackState, rotation_angle_rad
from console.core.transforms import inverse_transform, rpy_matrix

PREPARATION = np.radians([0.0, 87.3, -99.6, -58.6, 103.5])
CLEAN = Lighting()


@pytest.fixture(scope="module")
def setup(robot, hammer):
    camera, tracking = load_intrinsics(), load_tracking()
    grabber = load_attachment("grabber")
    locator = AttachmentLocator(robot, [hammer, grabber], camera, tracking, stream=False)
    return camera, tracking, locator, grabber


def tee_pose(attachment, x=2.8, y=0.0, z=None):
    """T_base_tee: the attachment lying at rest at (x, y) ahead of the base."""
    T_base_tee = tee_at_rest_in_world(attachment)
    T_base_tee[:3, 3] = (x, y, attachment.support_drop_m if z is None else z)
    return T_base_tee


def camera_at(distance_m, azimuth_deg):
    """A camera ``distance_m`` from the docking area, looking at it from the robot's own camera
    ([camera_mount] on the turret, which the tags face) turned ``azimuth_deg`` about the
    vertical."""
    robot, hammer = load_robot(), load_attachment("breaker_hammer")
    frames = link_frames(robot.arm, PREPARATION)  # the URDF's links: the turret is [1]
    mount = frames[1] @ frame_in_link(robot.camera_mount)
    # halfway between the quick-hitch's wedge tag and the hammer's tag
    reference = frames[5] @ frame_in_link(robot.reference_tags[-1].frame)
    target = (reference[:3, 3] + (tee_pose(hammer) @ frame_in_link(hammer.tag.frame))[:3, 3]) / 2
    toward = mount[:3, 3] - target
    a = math.radians(azimuth_deg)
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
    toward = turn @ toward / np.linalg.norm(toward)
    return look_at(target + distance_m * toward, target)


def truth(robot, T_base_tee):
    """T_hitch_tee at the preparation pose."""
    return inverse_transform(forward_kinematics(robot.arm, PREPARATION)[5]) @ T_base_tee


def error_m(robot, setup, hammer, distance, azimuth, lighting=CLEAN):
    camera, _, locator, _ = setup
    T_base_tee = tee_pose(hammer)
    image = render(
        camera,
        docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], camera_at(distance, azimuth)),
        lighting,
    )
    sighting = locator.look(image).sighting
    if sighting.T_hitch_tee is None:
        return math.inf, sighting
    return float(
        np.linalg.norm(sighting.T_hitch_tee[:3, 3] - truth(robot, T_base_tee)[:3, 3])
    ), sighting


@pytest.mark.parametrize(
    ("lighting", "bounds_mm"),
    [
        (Lighting(), {2.0: 10, 2.5: 10, 3.0: 25}),
        (Lighting(noise=3.0, blur_px=0.8, gain=0.8), {2.0: 15, 2.5: 25, 3.0: 50}),
    ],
    ids=["clean", "blur-noise-dim"],
)
def test_tee_in_hitch_accuracy(robot, hammer, setup, lighting, bounds_mm):
    """{T} in {W} after compensation, over distances and angles around the robot's own camera (the
    turret camera is 2.6 m from the docking area; from 1.5 m its field does not hold the
    quick-hitch's and the hammer's tags at once): the figures, and their bounds."""
    rows = []
    for distance, bound in bounds_mm.items():
        errors = [
            error_m(robot, setup, hammer, distance, az, dataclasses.replace(lighting, seed=i))[0]
            for i, az in enumerate((-30, -20, -10))
        ]
        rows.append(f"{distance} m: " + ", ".join(f"{e * 1000:.1f}" for e in errors) + " mm")
        assert max(errors) * 1000 <= bound, rows[-1]
    print("\n{T} position error at azimuth -30/-20/-10 deg:", "; ".join(rows))


def test_from_1_to_3_m_one_image_is_never_far_off(robot, hammer, setup):
    """Up to 3 m, seven angles, clean and degraded: either {T} within bounds, or no pose and a
    reason.

    At 1 m the camera's field holds both tags only from some angles. Farther
    out a 0.15 m tag's mirror pose can win in one image: at 4 m see the
    tracker test below.
    """
    table = {}
    for distance, bound_mm in ((1.0, 5), (2.0, 10), (3.0, 12)):
        for az in (-30, -20, -10, 0, 10, 20, 30):
            for name, light in (
                ("clean", Lighting()),
                ("degraded", Lighting(noise=3.0, blur_px=0.8, gain=0.8)),
            ):
                error, sighting = error_m(robot, setup, hammer, distance, az, light)
                if math.isinf(error):
                    assert sighting.problem  # said why
                    table.setdefault((distance, name), []).append("n/a")
                else:
                    assert error * 1000 <= bound_mm, (distance, az, name, error)
                    table.setdefault((distance, name), []).append(f"{error * 1000:.0f}")
    print("\n{T} error mm, azimuth -20..20 deg:", {f"{d} m {n}": v for (d, n), v in table.items()})


def test_single_tag_pose_over_1_to_4_m(setup):
    """The building block: one 0.15 m tag's position, median and worst over random attitudes."""
    camera = setup[0]
    rng = np.random.default_rng(0)
    figures = {}
    for distance, bound_median_mm, bound_worst_mm in (
        (1.0, 1, 2),
        (2.0, 2, 6),
        (3.0, 2, 8),
        (4.0, 4, 15),
    ):
        errors = []
        for k in range(12):
            T_camera_tag = np.eye(4)
            T_camera_tag[:3, :3] = rpy_matrix(
                math.pi + rng.uniform(-0.9, 0.9), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)
            )
            T_camera_tag[:3, 3] = (rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), distance)
            (seen,) = detect_tags(
                render(camera, [SceneTag(1, 0.15, T_camera_tag)], Lighting(seed=k)),
                camera,
                {1: 0.15},
            )
            errors.append(np.linalg.norm(seen.T_camera_tag[:3, 3] - T_camera_tag[:3, 3]) * 1000)
        figures[distance] = (float(np.median(errors)), float(np.max(errors)))
        assert figures[distance][0] <= bound_median_mm and figures[distance][1] <= bound_worst_mm
    print("\nsingle tag median/worst mm:", {d: f"{m:.1f}/{w:.1f}" for d, (m, w) in figures.items()})


def test_compensation_cancels_a_wrong_camera_mounting(robot, hammer, setup):
    """Knocked 3 deg and 5 cm off where it is thought to be, the camera still gives {T} to the
    centimetre."""
    camera, _, locator, _ = setup
    T_base_tee = tee_pose(hammer)
    T_base_mount = camera_at(2.5, -10)  # where the camera is believed to be
    T_mount_camera = np.eye(4)  # the knock
    T_mount_camera[:3, :3] = rpy_matrix(math.radians(3.0), math.radians(-2.0), math.radians(2.0))
    T_mount_camera[:3, 3] = (0.05, -0.03, 0.02)
    T_base_camera = T_base_mount @ T_mount_camera
    image = render(camera, docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], T_base_camera))
    report = locator.look(image)
    T_base_compensated = tee_in_base(robot, PREPARATION, report.sighting.T_hitch_tee)
    (tag,) = [o for o in report.observations if o.tag_id == hammer.tag.tag_id]
    # trusting the mount
    T_base_naive = (
        T_base_mount @ tag.T_camera_tag @ inverse_transform(frame_in_link(hammer.tag.frame))
    )
    error_compensated = np.linalg.norm(T_base_compensated[:3, 3] - T_base_tee[:3, 3])
    error_naive = np.linalg.norm(T_base_naive[:3, 3] - T_base_tee[:3, 3])
    assert error_compensated < 0.01 and error_naive > 0.08
    assert rotation_angle_rad(T_base_compensated[:3, :3].T @ T_base_tee[:3, :3]) < math.radians(1.0)


def test_what_the_camera_sees_decides_what_it_says(robot, hammer, setup):
    camera, _, locator, grabber = setup
    T_base_tee = tee_pose(hammer)
    T_base_camera = camera_at(2.0, -20)
    scene = docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], T_base_camera)
    on_hammer = {plate.tag_id for plate in hammer.tags}
    references = [tag for tag in scene if tag.tag_id not in on_hammer]  # the quick-hitch's
    hammer_tags = [tag for tag in scene if tag.tag_id in on_hammer]
    hammer_tag = next(tag for tag in hammer_tags if tag.tag_id == hammer.tag.tag_id)

    def look(tags):
        return locator.look(render(camera, tags)).sighting

    nothing = look([])
    assert nothing.T_hitch_tee is None and nothing.problem == "no tag in view"
    only_reference = look(references)
    assert (
        only_reference.T_hitch_tee is None and only_reference.problem == "no attachment tag in view"
    )
    only_hammer = look(hammer_tags)
    assert only_hammer.attachment == "breaker_hammer" and only_hammer.T_hitch_tee is None
    assert only_hammer.problem == "the reference tag on the quick-hitch is not in view"
    stranger = SceneTag(17, 0.15, hammer_tag.T_camera_tag @ _shift(0.0, 0.35))
    with_stranger = look([*references, *hammer_tags, stranger])
    assert with_stranger.unknown_ids == (17,) and with_stranger.attachment == "breaker_hammer"
    assert with_stranger.T_hitch_tee is not None
    # two attachments: the one nearer the quick-hitch is the one to dock
    far_grabber = tee_pose(grabber, x=3.5, y=-0.6)
    both = docking_scene(
        robot, PREPARATION, [(hammer, T_base_tee), (grabber, far_grabber)], T_base_camera
    )
    two = look(both)
    assert two.attachment == "breaker_hammer" and [name for name, _ in two.others] == ["grabber"]
    assert two.problem == "2 attachments in view: guiding to the nearest, breaker_hammer"
    assert np.linalg.norm(two.T_hitch_tee[:3, 3] - truth(robot, T_base_tee)[:3, 3]) < 0.01


def _shift(x, y):
    t = np.eye(4)
    t[:3, 3] = (x, y, 0.0)
    return t


def _turn_z(angle_rad):
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(0.0, 0.0, angle_rad)
    return t


def test_grazing_tags_are_not_used(robot, hammer, setup):
    """The reference tag and the hammer's found, but seen too obliquely for a pose: refused,
    each with its reason; from a less oblique side the same scene gives {T}."""
    camera, tracking, locator, _ = setup
    T_base_tee = tee_pose(hammer)

    def look(azimuth_deg):
        T_base_camera = camera_at(3.0, azimuth_deg)
        return locator.look(
            render(camera, docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], T_base_camera))
        )

    grazing = look(55.0)
    angles = {o.tag_id: o.view_angle_rad for o in grazing.observations}
    # the reference tag and every tag of the hammer's found ...
    assert set(angles) == {robot.reference_tag.tag_id, *(p.tag_id for p in hammer.tags)}
    assert min(angles.values()) > tracking.max_view_angle_rad  # ... beyond the limit
    assert grazing.sighting.T_hitch_tee is None
    assert grazing.sighting.problem == "the attachment tag is not usable"
    assert sorted(grazing.sighting.rejected) == sorted(
        f"tag {tag_id} is seen at {math.degrees(angle):.0f} deg, too obliquely"
        for tag_id, angle in angles.items()
    )
    assert look(-20.0).sighting.T_hitch_tee is not None


def _tracker(tracking):
    """The tracker the console runs, speed allowances included."""
    return TeeTracker.from_settings(tracking)


def _seen(*T_base_tee, name="breaker_hammer"):
    return TeeCandidates(name, T_base_tee)


def _in_base(robot, sighting):
    """A sighting's candidates put in {B} through the preparation pose, as the console does."""
    if sighting.T_hitch_tee is None:
        return None
    T_hitch_tee = (sighting.T_hitch_tee, *sighting.alternatives)
    return TeeCandidates(
        sighting.attachment, tuple(tee_in_base(robot, PREPARATION, T) for T in T_hitch_tee)
    )


def test_tracker_refuses_a_jump_until_it_is_confirmed(setup):
    tracking = setup[1]
    tracker = _tracker(tracking)
    assert tracker.update(0.0, None).state is TrackState.WAITING
    base = _shift(0.3, -0.2)
    for i in range(10):
        state = tracker.update(0.05 * i, _seen(base @ _shift(0.001 * (-1) ** i, 0.0)))
    assert (
        state.state is TrackState.TRACKING
        and np.linalg.norm(state.T_base_tee[:3, 3] - base[:3, 3]) < 0.001
    )
    flipped = base.copy()
    # the mirror IPPE solution, one frame
    flipped[:3, :3] = rpy_matrix(0.0, math.radians(40.0), 0.0)
    state = tracker.update(0.55, _seen(flipped))
    assert rotation_angle_rad(state.T_base_tee[:3, :3]) < math.radians(0.5) and state.outliers == 1
    # the attachment really moved, twice as far as the robot drives in the 0.15 s (with the jump
    # allowed on top): outliers until confirm_frames sightings agree, then the track is there
    moved = base @ _shift(2 * (tracking.jump_m + tracking.max_speed_m_s * 0.15), 0.0)
    for i in range(tracking.confirm_frames):
        state = tracker.update(0.6 + 0.01 * i, _seen(moved))
        if i < tracking.confirm_frames - 1:
            assert np.linalg.norm(state.T_base_tee[:3, 3] - base[:3, 3]) < 0.001
    assert np.linalg.norm(state.T_base_tee[:3, 3] - moved[:3, 3]) < 1e-9
    assert state.outliers == 1 + tracking.confirm_frames  # the flip, and each of these


def test_tracker_follows_the_robot_driving(setup):
    """{T} moving in {B} as fast as the robot may drive is followed frame by frame, no outlier."""
    tracking = setup[1]
    tracker = _tracker(tracking)
    step_s = 0.25  # the demo camera's 4 frames a second
    # The smoothed track lags a steady motion by step (1 - a) / a, so each new sighting lies
    # step / a from it: inside the jump plus the driving allowance up to this speed (0.17 m/s
    # here; faster, the track re-confirms every confirm_frames sightings instead).
    a = tracking.smoothing
    step_m = 0.8 * a * (tracking.jump_m + tracking.max_speed_m_s * step_s)
    assert step_m / a > tracking.jump_m  # the allowance, not the jump alone, is what follows it
    average_lag_m = step_m * (1 - a) / a  # a running average's, in a steady motion
    plain = TeeTracker.from_settings(dataclasses.replace(tracking, velocity_smoothing=0.0))
    for i in range(tracking.confirm_frames + 20):
        seen = _seen(_shift(0.3 + step_m * i, 0.0))
        state, plain_state = tracker.update(i * step_s, seen), plain.update(i * step_s, seen)
    assert state.state is TrackState.TRACKING and state.outliers == 0
    assert plain_state.outliers == 0
    plain_lag_m = (0.3 + step_m * i) - plain_state.T_base_tee[0, 3]
    assert 0.95 * average_lag_m < plain_lag_m < 1.05 * average_lag_m
    # the console's track has the motion's velocity: it follows without that lag
    lag_m = (0.3 + step_m * i) - state.T_base_tee[0, 3]
    assert abs(lag_m) < 0.1 * average_lag_m


def test_tracker_follows_a_turning_attachment_without_lag(setup):
    """In angle alignment the hooked attachment turns as joint 4 does: the track turns with it
    (an alpha-beta filter on the rotation too), where a running average trails by
    (1 - a) / a frames; and an attachment at rest stays as steady as under the average."""
    tracking = setup[1]
    rate_rad_s, step_s = math.radians(7.0), 0.1  # the lifted hammer, the training camera's
    a = tracking.smoothing
    tracker = _tracker(tracking)
    for i in range(40):
        turned = _shift(0.3, 0.0) @ _turn_z(rate_rad_s * i * step_s)
        state = tracker.update(i * step_s, _seen(turned))
    assert state.outliers == 0
    behind_rad = rotation_angle_rad(state.T_base_tee[:3, :3].T @ turned[:3, :3])
    assert behind_rad < 0.1 * rate_rad_s * step_s * (1 - a) / a
    # at rest, with the camera's noise: as steady as the running average, within a fifth more
    rng = np.random.default_rng(3)
    plain = TeeTracker.from_settings(dataclasses.replace(tracking, velocity_smoothing=0.0))
    spread = {}
    for name, each in (("console", _tracker(tracking)), ("plain", plain)):
        xs = []
        for i in range(300):
            noisy = _shift(0.3 + rng.normal(0.0, 0.003), 0.0)
            xs.append(each.update(i * step_s, _seen(noisy)).T_base_tee)
        spread[name] = float(np.std([x[0, 3] for x in xs[20:]]))
        rng = np.random.default_rng(3)
    assert spread["console"] < 1.2 * spread["plain"], spread


def test_tracker_ages_and_loses_the_attachment(setup):
    tracking = setup[1]
    tracker = _tracker(tracking)
    for i in range(tracking.confirm_frames):
        state = tracker.update(0.8 + 0.05 * i, _seen(_shift(0.3, 0.0)))
    assert state.state is TrackState.TRACKING
    aged = tracker.update(state_time := 0.8 + 0.05 * (tracking.confirm_frames - 1) + 0.5, None)
    assert aged.state is TrackState.TRACKING and aged.age_s == pytest.approx(0.5)
    lost = tracker.update(state_time + tracking.lost_after_s, None)
    assert (
        lost.state is TrackState.LOST
        and lost.T_base_tee is None
        and lost.attachment == "breaker_hammer"
    )
    # seen again: a fresh track, not a blend with the stale pose
    later = _shift(0.34, 0.0)
    for i in range(tracking.confirm_frames):
        state = tracker.update(10.0 + 0.05 * i, _seen(later))
    assert np.linalg.norm(state.T_base_tee[:3, 3] - later[:3, 3]) < 1e-9


def _true_and_mirror() -> tuple[np.ndarray, np.ndarray]:
    """A pose of {T} in {B}, and a mirror IPPE solution of a far tag: turned 50 deg, 0.22 m off."""
    true = _shift(0.3, -0.2)
    mirror = true.copy()
    mirror[:3, :3] = rpy_matrix(0.0, math.radians(50.0), 0.0)
    mirror[:3, 3] += (0.2, 0.1, 0.0)
    return true, mirror


def test_a_track_started_on_a_mirror_pose_moves_to_the_best_solutions(setup):
    """Every first sighting gave the mirror pose as its best: the track starts there. When the
    images' best solutions then agree on the other pose for confirm_frames in a row (the mirror
    still among the candidates, near the track), the track moves to it; one such image alone
    does not move it."""
    tracking = setup[1]
    tracker = _tracker(tracking)
    true, mirror = _true_and_mirror()
    for i in range(tracking.confirm_frames):
        state = tracker.update(0.05 * i, _seen(mirror, true))
    assert np.linalg.norm(state.T_base_tee[:3, 3] - mirror[:3, 3]) < 1e-9
    t0 = 0.05 * tracking.confirm_frames
    state = tracker.update(t0, _seen(true, mirror))
    assert np.linalg.norm(state.T_base_tee[:3, 3] - mirror[:3, 3]) < 1e-9  # one image: held
    state = tracker.update(t0 + 0.05, _seen(mirror, true))  # the best flips back: nothing moves
    for i in range(tracking.confirm_frames):
        state = tracker.update(t0 + 0.1 + 0.05 * i, _seen(true, mirror))
        if i < tracking.confirm_frames - 1:
            assert np.linalg.norm(state.T_base_tee[:3, 3] - mirror[:3, 3]) < 1e-9
    assert state.state is TrackState.TRACKING
    assert np.linalg.norm(state.T_base_tee[:3, 3] - true[:3, 3]) < 1e-9
    # and it stays there, the mirror among the candidates again
    state = tracker.update(t0 + 0.5, _seen(mirror, true))
    assert np.linalg.norm(state.T_base_tee[:3, 3] - true[:3, 3]) < 1e-9


def test_tracker_never_shows_a_pose_one_frame_vouches_for(setup):
    tracking = setup[1]
    tracker = _tracker(tracking)
    true, mirror = _true_and_mirror()
    # a far tag: IPPE's best solution flips from frame to frame, the true pose always among the
    # candidates and the best in most of them, though not in the first (as the demo's hammer tag
    # coming into view at 3 m gave its mirror pose first)
    n = tracking.confirm_frames
    true_best = [i % 2 == 1 or i == n - 1 for i in range(n)]
    assert not true_best[0] and sum(true_best) > n / 2
    for i in range(n - 1):
        best, other = (true, mirror) if true_best[i] else (mirror, true)
        state = tracker.update(0.05 * i, _seen(best, other))
        assert state.state is TrackState.WAITING  # not yet: no single frame is believed
    state = tracker.update(1.0, _seen(true, mirror))
    assert (
        state.state is TrackState.TRACKING
        and np.linalg.norm(state.T_base_tee[:3, 3] - true[:3, 3]) < 1e-9
    )
    state = tracker.update(1.05, _seen(mirror, true))
    # the mirror is never taken
    assert np.linalg.norm(state.T_base_tee[:3, 3] - true[:3, 3]) < 1e-9
    # another attachment, one frame: the track stays
    state = tracker.update(1.1, _seen(_shift(1.0, 1.0), name="grabber"))
    assert state.attachment == "breaker_hammer"


def test_at_4_m_frames_resolve_what_one_image_cannot(robot, hammer, setup):
    """Where one far image may flip, the tracker over a second of frames holds the true pose."""
    camera, tracking, locator, _ = setup
    T_base_tee = tee_pose(hammer)
    tracker = _tracker(tracking)
    worst_single, state = 0.0, None
    for i in range(30):
        jitter = np.radians([0.0, 0.0, 0.05 * math.sin(i)])
        T_base_camera = camera_at(4.0, 10 + 3 * math.sin(i / 3)) @ np.block(
            [[rpy_matrix(*jitter), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]
        )
        image = render(
            camera,
            docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], T_base_camera),
            Lighting(noise=3.0, blur_px=0.8, gain=0.8, seed=i),
        )
        sighting = locator.look(image).sighting
        if sighting.T_hitch_tee is not None:
            worst_single = max(
                worst_single,
                float(
                    np.linalg.norm(sighting.T_hitch_tee[:3, 3] - truth(robot, T_base_tee)[:3, 3])
                ),
            )
        state = tracker.update(i / 30, _in_base(robot, sighting))
    assert state.state is TrackState.TRACKING
    error = np.linalg.norm(state.T_base_tee[:3, 3] - T_base_tee[:3, 3])
    print(
        f"\n4 m, 30 frames: tracked error {error * 1000:.1f} mm, "
        f"worst single image {worst_single * 1000:.1f} mm"
    )
    assert error < 0.03


def test_tag_corner_order_matches_opencv(setup):
    """The corners we give solvePnP are in cv2.aruco's order: a tag rendered face on comes back face
    on."""
    camera = setup[0]
    T_camera_tag = np.eye(4)
    T_camera_tag[:3, :3] = rpy_matrix(math.pi, 0.0, 0.0)
    T_camera_tag[:3, 3] = (0.0, 0.0, 1.5)
    (seen,) = detect_tags(render(camera, [SceneTag(0, 0.15, T_camera_tag)]), camera, {0: 0.15})
    rotation = seen.T_camera_tag[:3, :3].T @ T_camera_tag[:3, :3]
    assert rotation_angle_rad(rotation) < math.radians(1.0)
    assert tag_corners_m(0.15).shape == (4, 3)


def test_calibration_recovers_the_intrinsics(tmp_path):
    """Ten synthetic views of the printed board: the camera that took them, to a fraction of a
    percent."""
    import cv2

    from console.camera.calibration import CalibrationError, calibrate
    from console.camera.intrinsics import CameraIntrinsics, load_intrinsics
    from console.camera.synthetic import render_board
    from console.cli import main

    truth = CameraIntrinsics(1280, 720, 1050.0, 1040.0, 650.0, 355.0, (0.0,) * 5)
    rng = np.random.default_rng(1)
    paths = []
    for k in range(10):
        T_camera_board = np.eye(4)
        T_camera_board[:3, :3] = rpy_matrix(
            rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)
        )
        T_camera_board[:3, 3] = (
            rng.uniform(-0.15, 0.0),
            rng.uniform(-0.1, 0.0),
            rng.uniform(0.35, 0.6),
        )
        path = tmp_path / f"view{k}.png"
        cv2.imwrite(str(path), render_board(truth, T_camera_board, Lighting(noise=1.0, seed=k)))
        paths.append(str(path))
    out = tmp_path / "camera.toml"
    assert main(["calibrate", *paths, "--out", str(out)]) == 0
    found = load_intrinsics(out)
    assert found.fx_px == pytest.approx(1050.0, rel=0.005) and found.fy_px == pytest.approx(
        1040.0, rel=0.005
    )
    assert found.cx_px == pytest.approx(650.0, abs=4.0) and found.cy_px == pytest.approx(
        355.0, abs=4.0
    )
    assert abs(found.distortion_coefficients[0]) < 0.05 and found.rms_reprojection_px < 0.5
    with pytest.raises(CalibrationError, match="only 0 of 2 images show the board"):
        calibrate([np.zeros((720, 1280, 3), np.uint8)] * 2)


def test_locate_command(robot, hammer, setup, tmp_path, capsys):
    import json

    import cv2

    from console.cli import main

    camera = setup[0]
    path = tmp_path / "scene.png"
    cv2.imwrite(
        str(path),
        render(
            camera,
            docking_scene(robot, PREPARATION, [(hammer, tee_pose(hammer))], camera_at(2.5, -20)),
        ),
    )
    assert main(["locate", str(path), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    parts = {t["id"]: t["part"] for t in record["tags"]}
    assert parts == {0: "reference", 5: "reference", 1: "breaker_hammer", 3: "breaker_hammer"}
    tee = record["tee_in_hitch"]
    assert tee["attachment"] == "breaker_hammer"
    np.testing.assert_allclose(tee["xyz_m"], truth(robot, tee_pose(hammer))[:3, 3], atol=0.01)
    assert len(tee["rpy_deg"]) == 3
    assert main(["locate", str(path), str(tmp_path / "missing.png")]) == 1
    text = capsys.readouterr().out
    assert "{T} of breaker_hammer in {W}: x" in text and "cannot read this file as an image" in text


def test_printed_sheets_are_current_and_true_to_size():
    from PIL import Image

    from console.camera.printables import DPI, pixels, printable_files
    from console.config import assets_dir

    for path, content in printable_files().items():
        assert (assets_dir() / path).read_bytes() == content, (
            f"run python -m console.camera.printables ({path})"
        )
    sheet = Image.open(assets_dir() / "print/tag_00.png")
    assert round(sheet.info["dpi"][0]) == DPI
    plate = np.asarray(sheet.convert("L"))[2:-2]
    black_rows = np.flatnonzero(plate[:, plate.shape[1] // 2] < 128)
    # the black square is 150 mm
    assert abs((black_rows.max() - black_rows.min() + 1) - pixels(0.15)) <= 3


def test_the_estimate_keeps_each_pose_in_its_own_frame(robot, hammer, setup):
    """One camera frame's estimate: {T} in {W} from the image alone, {T} in {B} tracked, {C} in
    {B}. At the preparation pose {W} is metres from {B}, so a pose put in the wrong frame (as
    the tracked {T} once was, {B} under a {W} name) is metres off here."""
    from console.camera.estimator import CameraEstimator, CameraJob
    from console.core.planner import solve_for_tee
    from console.pipeline import CameraPipeline

    camera, tracking, _, grabber = setup
    attachments = {hammer.name: hammer, grabber.name: grabber}
    T_base_tee = tee_pose(hammer)
    T_base_camera = camera_at(2.5, -10)
    image = render(camera, docking_scene(robot, PREPARATION, [(hammer, T_base_tee)], T_base_camera))
    T_base_hitch = forward_kinematics(robot.arm, PREPARATION)[5]
    assert np.linalg.norm(T_base_hitch[:3, 3]) > 2.0
    estimator = CameraEstimator(robot, attachments, camera, tracking)
    for i in range(tracking.confirm_frames):
        estimate = estimator.estimate(CameraJob(i, 0.25 * i, image, None, PREPARATION, change=1))

    def off_m(T_a, T_b):
        return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))

    assert off_m(estimate.sighting.T_hitch_tee, inverse_transform(T_base_hitch) @ T_base_tee) < 0.01
    assert off_m(estimate.tracked.T_base_tee, T_base_tee) < 0.01
    assert off_m(estimate.T_base_camera, T_base_camera) < 0.03
    # the docking solve after it is for {T} in {B}
    update = CameraPipeline(robot, attachments, camera, tracking).process(
        CameraJob(0, 0.0, image, None, PREPARATION, change=1)
    )
    assert update.solution is None  # one frame vouches for nothing
    pipeline = CameraPipeline(robot, attachments, camera, tracking)
    for i in range(tracking.confirm_frames):
        update = pipeline.process(CameraJob(i, 0.25 * i, image, None, PREPARATION, change=1))
    expected = solve_for_tee(robot, hammer, update.estimate.tracked.T_base_tee)
    assert update.solution.base_target.tee_target == expected.base_target.tee_target


def _sighting(located: bool, problem: str | None = None):
    from console.core.tracking import Sighting

    pose = np.eye(4) if located else None
    return Sighting("breaker_hammer" if located else None, pose, (), (), (), problem)


def _tracked(state):
    from console.core.tracking import TrackedPose

    pose = np.eye(4) if state.value == "tracking" else None
    age = None if state.value == "waiting" else 0.1
    return TrackedPose(state, "breaker_hammer", pose, age, 0)


@pytest.mark.parametrize(
    ("located", "state", "fresh", "said", "good"),
    [
        (True, "tracking", True, "breaker_hammer located", True),
        (False, "tracking", True, "breaker_hammer located (held)", True),
        (True, "waiting", True, "breaker_hammer seen, confirming", False),
        (True, "lost", True, "breaker_hammer seen, confirming", False),
        (True, "tracking", False, "breaker_hammer seen; sensor data stale: not placed", False),
        (False, "lost", True, "the attachment is not in view", False),
        (False, "waiting", True, "", False),
    ],
)
def test_the_image_says_what_the_panel_says(located, state, fresh, said, good):
    """One source of truth: the image's banner is the tracked attachment's state (the panel's),
    not "located" from the image alone while the panel says it is not in view."""
    from console.camera.annotate import banner
    from console.core.tracking import TrackState

    assert banner(_sighting(located), _tracked(TrackState(state)), fresh) == (said, good)
    problem = "the reference tag on the quick-hitch is not in view"
    assert banner(_sighting(False, problem), _tracked(TrackState(state)), fresh) == (problem, False)


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
def test_a_camera_knocked_by_2_deg_on_the_robot_moves_tee_by_under_2_mm(robot, hammer, setup, axis):
    """The camera where assets/robot.toml mounts it on the turret, at a moment of the simulated
    change's preparation: knocked 2 deg about each of its axes, {T} in {W} (eq. 3) moves by
    less than 2 mm, as the mounting pose is not in it."""
    from console.recording.simulate import Timeline, base_pose, change_motion

    camera, _, locator, _ = setup
    motion = change_motion(robot, hammer, Timeline(), 100.0, np.random.default_rng(1))
    i = int(round((motion.stage_starts_s[2] - 1.0) * 100))  # late in preparation
    joints = motion.joints_rad[i]
    T_base_tee = inverse_transform(base_pose(*motion.base_xyyaw[i])) @ motion.T_world_tee
    frames = link_frames(robot.arm, joints)
    T_base_mount = frames[1] @ frame_in_link(robot.camera_mount)
    knock = np.eye(4)
    knock[:3, :3] = rpy_matrix(*np.radians(np.eye(3)[axis] * 2.0))

    def tee_in_hitch(T_base_camera):
        scene = docking_scene(robot, joints, [(hammer, T_base_tee)], T_base_camera)
        sighting = locator.look(render(camera, scene)).sighting
        assert sighting.T_hitch_tee is not None, sighting.problem
        return sighting.T_hitch_tee

    as_mounted = tee_in_hitch(T_base_mount)
    knocked = tee_in_hitch(T_base_mount @ knock)
    truth_in_hitch = inverse_transform(forward_kinematics(robot.arm, joints)[5]) @ T_base_tee
    moved_mm = 1000 * np.linalg.norm(knocked[:3, 3] - as_mounted[:3, 3])
    print(f"\n2 deg knock about the camera's {'XYZ'[axis]}: {{T}} in {{W}} moved {moved_mm:.2f} mm")
    assert moved_mm < 2.0
    assert np.linalg.norm(as_mounted[:3, 3] - truth_in_hitch[:3, 3]) < 0.01


def test_a_scaled_camera_sees_the_same_picture_on_fewer_pixels():
    """train's rendered camera is camera.toml's lens at a lower resolution
    (console.camera.intrinsics.scaled_intrinsics): every point lands where the full camera puts
    it, scaled about the pixel grid's corner, distortion and all."""
    import cv2

    from console.camera.intrinsics import CameraIntrinsics, scaled_intrinsics

    full = CameraIntrinsics(1280, 720, 1010.0, 990.0, 641.3, 357.8, (-0.2, 0.05, 0.001, 0.0, 0.0))
    small = scaled_intrinsics(full, 0.75)
    assert (small.width_px, small.height_px) == (960, 540)
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-0.6, 0.6, 50), np.full(50, 3)])
    zero = np.zeros(3)

    def project(camera):
        pixels, _ = cv2.projectPoints(points, zero, zero, camera.matrix, camera.distortion)
        return pixels.reshape(-1, 2)

    np.testing.assert_allclose((project(full) + 0.5) * 0.75 - 0.5, project(small), atol=1e-9)
    for scale in (0.0, 1.5):
        with pytest.raises(ValueError):
            scaled_intrinsics(full, scale)
