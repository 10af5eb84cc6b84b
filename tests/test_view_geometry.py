"""The view's own geometry: quaternions, the fast joint poser, the camera presets, the timing
table."""

import math

import numpy as np
import pytest
import viser
import viser.transforms as vtf
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from console.config import load_paper_times, load_robot
from console.core.cylinders import cylinder_poses
from console.core.stages import STAGES
from console.description.shapes import load_robot_shape
from console.reports import timing_table, write_timing_report
from console.view.camera_presets import (
    ARM,
    FOLLOW,
    OVERVIEW,
    PRESETS,
    SIDE,
    STAGE_PRESET,
    TOP,
    viewpoint,
)
from console.view.robot_drawing import RobotDrawing, quaternion_wxyz


def _same_rotation(q1, q2) -> bool:
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < 1e-9  # q and -q are the same rotation


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 1e-3
    )
)
def test_quaternion_matches_viser_for_any_rotation(v):
    q = np.asarray(v) / np.linalg.norm(v)
    matrix = vtf.SO3(q).as_matrix()
    ours = quaternion_wxyz(matrix)
    assert ours[0] >= 0.0 and math.isclose(np.linalg.norm(ours), 1.0, abs_tol=1e-12)
    assert _same_rotation(ours, vtf.SO3.from_matrix(matrix).wxyz)
    x, y, z, w = Rotation.from_matrix(matrix).as_quat()  # scipy's, as the recordings write it
    assert _same_rotation(ours, (w, x, y, z))


@pytest.mark.parametrize("angle", [0.0, math.pi, -math.pi / 2, math.pi - 1e-9])
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)])
def test_quaternion_at_half_turns_and_identity(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    matrix = vtf.SO3.exp(axis * angle).as_matrix()
    assert _same_rotation(quaternion_wxyz(matrix), vtf.SO3.exp(axis * angle).wxyz)


def test_each_cylinder_is_stretched_from_its_barrel_pin_to_its_rod_pin():
    """One batched mesh: barrel i at its barrel pin with X to the rod pin, rod i (after the barrels)
    the other way."""
    robot = load_robot()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        drawing = RobotDrawing(server, robot, load_robot_shape())
        n = len(robot.cylinders)
        for q in (np.zeros(5), np.array([0.3, 0.9, -1.2, -0.6, 0.8])):
            drawing.update(q)
            wxyzs, positions = (
                drawing._cylinders.batched_wxyzs,
                drawing._cylinders.batched_positions,
            )
            assert wxyzs.shape == (2 * n, 4) and positions.shape == (2 * n, 3)
            for i, pose in enumerate(cylinder_poses(robot, q)):
                along = (pose.rod_pin_m - pose.barrel_pin_m) / np.linalg.norm(
                    pose.rod_pin_m - pose.barrel_pin_m
                )
                np.testing.assert_allclose(positions[i], pose.barrel_pin_m, atol=1e-5)
                np.testing.assert_allclose(positions[n + i], pose.rod_pin_m, atol=1e-5)
                np.testing.assert_allclose(vtf.SO3(wxyzs[i]).as_matrix()[:, 0], along, atol=1e-5)
                np.testing.assert_allclose(
                    vtf.SO3(wxyzs[n + i]).as_matrix()[:, 0], -along, atol=1e-5
                )
    finally:
        server.stop()


def test_fast_joint_poses_equal_viser_urdf_update_cfg():
    """The poser sets the movable joints only; ViserUrdf.update_cfg sets all: the scene must be the
    same."""
    robot = load_robot()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        drawing = RobotDrawing(server, robot, load_robot_shape())
        frames = drawing.urdf._joint_frames
        assert drawing._poser._movable is not None and len(drawing._poser._movable) == 5
        rng = np.random.default_rng(3)
        for _ in range(5):
            q = rng.uniform(-1.5, 1.5, size=5)
            drawing.update(q)
            ours = [(np.array(f.wxyz), np.array(f.position)) for f in frames]
            drawing.urdf.update_cfg(q)
            for (wxyz, position), frame in zip(ours, frames):
                assert _same_rotation(wxyz, frame.wxyz)
                np.testing.assert_allclose(position, frame.position, atol=1e-12)
    finally:
        server.stop()


def _base(x, y, yaw):
    t = np.eye(4)
    t[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    t[:2, 3] = (x, y)
    return t


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_presets_look_at_the_change_from_the_robots_right(yaw):
    base = _base(-2.8, 0.4, yaw)
    tee = base[:3, 3] + 2.8 * base[:3, 0] + (0.0, 0.0, 0.485)
    right = -base[:3, 1]
    for preset in (OVERVIEW, ARM, SIDE, TOP):
        view = viewpoint(preset, "initialization", base, tee)
        looking = view.look_at - view.position
        assert np.linalg.norm(looking) > 2.0  # far enough to see a robot
        # the subject is between the base and {T}, at most 1.5 m off that segment
        along = np.clip(
            (view.look_at - base[:3, 3]) @ (tee - base[:3, 3]) / np.sum((tee - base[:3, 3]) ** 2),
            0,
            1,
        )
        assert np.linalg.norm(view.look_at - (base[:3, 3] + along * (tee - base[:3, 3]))) < 1.5
        if preset != TOP:
            assert (view.position - view.look_at) @ right > 2.0  # from the right side
    side = viewpoint(SIDE, "range alignment", base, tee)
    direction = (side.look_at - side.position) / np.linalg.norm(side.look_at - side.position)
    assert abs(direction @ base[:3, 0]) < 1e-9  # square to the arm plane: no component along it
    assert direction @ -right > 0.98
    followed = viewpoint(FOLLOW, "range alignment", base, tee)
    assert np.array_equal(followed.position, side.position) and np.array_equal(
        followed.look_at, side.look_at
    )
    first = viewpoint(FOLLOW, "initialization", base, tee)
    assert np.array_equal(
        first.position, viewpoint(STAGE_PRESET["initialization"], "done", base, tee).position
    )


def test_every_stage_has_a_preset_and_an_unknown_one_is_refused():
    assert set(STAGE_PRESET) == set(STAGES) and set(STAGE_PRESET.values()) <= set(PRESETS)
    with pytest.raises(ValueError, match="unknown camera preset"):
        viewpoint("Fish eye", "initialization", np.eye(4), None)
    # without {T}: ahead of the robot
    assert viewpoint(ARM, "preparation", np.eye(4), None).look_at[0] > 0.0


def test_timing_table_adds_up_to_the_papers_totals():
    paper = load_paper_times()
    ours = {
        "initialization": 61.2,
        "preparation": 64.6,
        "range alignment": 5.4,
        "angle alignment": 4.9,
    }
    rows = timing_table(ours, paper)
    assert rows[0] == ["stage", "this change", "paper, without planning", "paper, with planning"]
    assert [row[0] for row in rows[1:]] == list(STAGES[:-1]) + ["total"]
    assert rows[-1] == [
        "total",
        "136 s",
        "250 s",
        "135 s",
    ]  # 250 s and 135 s: the paper's Table 3 totals
    saving = 1 - sum(paper["with_planning_s"].values()) / sum(paper["without_planning_s"].values())
    assert round(100 * saving) == 46  # "reduced by 46%" (paper, section 5)


def test_timing_report_files(tmp_path):
    ours = {s: 10.0 for s in STAGES[:-1]}
    path = write_timing_report(
        tmp_path / "new", ours, load_paper_times(), "breaker_hammer", finished_at=0.0
    )
    assert path.name == "attachment_change_19700101T000000Z.md"
    assert "| total | 40 s | 250 s | 135 s |" in path.read_text()
    assert '"angle alignment": 10.0' in path.with_suffix(".json").read_text()


def test_a_stale_robot_is_the_grey_copy_at_the_last_pose():
    robot = load_robot()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        drawing = RobotDrawing(server, robot, load_robot_shape())
        q = np.array([0.2, 0.8, -1.0, -0.5, 0.6])
        drawing.update(q)
        assert not drawing.stale and not drawing._stale_root.visible
        drawing.stale = True
        assert drawing._stale_root.visible and not any(
            mesh.visible for mesh in drawing.urdf._meshes
        )
        for ours, stale in zip(drawing.urdf._joint_frames, drawing._stale_urdf._joint_frames):
            assert _same_rotation(ours.wxyz, stale.wxyz)  # the grey copy at the last pose measured
            np.testing.assert_allclose(ours.position, stale.position, atol=1e-12)
        assert (
            drawing._cylinders.batched_colors == drawing._cylinders.batched_colors[0]
        ).all()  # all grey
        drawing.stale = False
        assert not drawing._stale_root.visible and all(
            mesh.visible for mesh in drawing.urdf._meshes
        )
        assert (drawing._cylinders.batched_colors == drawing._cylinder_colours).all()
    finally:
        server.stop()


def test_an_untested_viser_is_refused_clearly():
    """viser's private API (console/view/viser_private.py) is used only with the versions tested."""
    from console.view.viser_private import TESTED_VISER, ViserVersionError, check_viser_version

    check_viser_version()  # the installed one: scripts/install.sh pins it
    low, high = TESTED_VISER
    check_viser_version(".".join(map(str, low)))
    for version in (".".join(map(str, high)), "1.0.9", "2.0.0", "not-a-version"):
        with pytest.raises(ViserVersionError, match=f"viser {version} is installed; .*tested"):
            check_viser_version(version)


def test_views_are_framed_for_the_pages_shape():
    """On the design page a view is as its preset made it; on a portrait tablet it moves back
    and aside: its subject in the middle of the part the panel leaves, as wide as on the design
    page."""
    import math

    from console.view.camera_presets import (
        DESIGN_ASPECT,
        DESIGN_SHARE,
        FOV_RAD,
        UP,
        Viewpoint,
        fit_to_page,
        panel_share,
    )

    view = Viewpoint(np.array([0.0, -6.0, 2.0]), np.array([0.5, 0.0, 1.0]))
    same = fit_to_page(view, DESIGN_ASPECT)
    np.testing.assert_allclose(same.position, view.position, atol=1e-12)
    np.testing.assert_allclose(same.look_at, view.look_at, atol=1e-12)

    def subject_ndc_x(v: Viewpoint, aspect: float) -> float:
        """Where the original subject falls across the canvas, -1 (left edge) to 1."""
        forward = (v.look_at - v.position) / np.linalg.norm(v.look_at - v.position)
        right = np.cross(forward, UP)
        right /= np.linalg.norm(right)
        p = view.look_at - v.position
        return float((p @ right) / (p @ forward) / (math.tan(FOV_RAD / 2) * aspect))

    def visible_width_m(v: Viewpoint, aspect: float) -> float:
        distance = float(np.linalg.norm(view.look_at - v.position))
        return 2 * distance * math.tan(FOV_RAD / 2) * aspect * (1 - panel_share(aspect))

    for aspect in (768 / 1024, 1024 / 768, 1280 / 720, 980 / 850):
        fitted = fit_to_page(view, aspect)
        # the subject sits left of the middle by as much more as the panel covers
        expected = -(panel_share(aspect) - DESIGN_SHARE)
        assert subject_ndc_x(fitted, aspect) == pytest.approx(expected, abs=0.02), aspect
        assert visible_width_m(fitted, aspect) >= 0.99 * visible_width_m(view, DESIGN_ASPECT)


def test_the_tee_marker_moves_as_a_frame_and_sends_its_ring_once():
    """The ring and the post where tee_marker puts them in the world (as recordings draw them),
    through the marker's frame; {T} moving by the camera's noise moves the frame, and no line's
    points go out again (the ring's 48 segments were most of a tick's bytes)."""
    from console.view.guidance_drawing import TeeMarker
    from console.view.guidance_geometry import tee_marker

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        marker = TeeMarker(server.scene, "/world/guidance/tee_marker")
        sent: list[str] = []
        for handle in (marker.ring._live, marker.ring._grey, marker.post._live):
            original = type(handle)._queue_update

            def spy(self, name, value, original=original):
                sent.append(name)
                return original(self, name, value)

            handle._queue_update = spy.__get__(handle)
        first, moved = np.array([2.1, -0.4, 0.12]), np.array([2.1004, -0.3997, 0.1201])
        for tee in (first, moved):
            marker.draw(tee, live=True)
            ring, post = tee_marker(tee)
            offset = np.asarray(marker.frame.position)
            np.testing.assert_allclose(marker.ring._live.points + offset, ring, atol=1e-6)
            np.testing.assert_allclose(marker.post._live.points + offset, post, atol=1e-3)
            if tee is first:
                assert "points" in sent
                sent.clear()
        assert "points" not in sent, sent  # moved: the frame only
        marker.draw(None, live=True)
        assert not marker.ring._live.visible and not marker.post._live.visible
    finally:
        server.stop()


def test_the_fast_pose_setters_store_and_send_what_vipers_setters_do():
    """viser_private.set_orientation / set_position: the node's stored pose and the message
    queued are the public setters' own (and a removed node is refused as the setter refuses)."""
    from console.view import viser_private

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        api = server.scene
        fast, public = api.add_frame("/fast"), api.add_frame("/public")
        queued: list = []
        original = api._queue_scene_message
        api._queue_scene_message = lambda message: (queued.append(message), original(message))[1]
        wxyz = quaternion_wxyz(vtf.SO3.from_rpy_radians(0.3, -0.2, 1.1).as_matrix())
        position = (1.25, -0.5, 0.75)
        viser_private.set_orientation(fast, wxyz)
        viser_private.set_position(fast, position)
        fast_messages = queued[:]
        queued.clear()
        public.wxyz, public.position = wxyz, position
        assert len(fast_messages) == len(queued) == 2  # the fast path did queue them itself
        for a, b in zip(fast_messages, queued, strict=True):
            assert type(a) is type(b)
            assert a.name == "/fast" and b.name == "/public"

            # everything but the node's name (and the buffer's key made from it)
            def fields(m):
                return {
                    k: v for k, v in vars(m).items() if k not in ("name", "_cached_redundancy_key")
                }

            assert fields(a) == fields(b)
        np.testing.assert_array_equal(fast.wxyz, public.wxyz)
        np.testing.assert_array_equal(fast.position, public.position)
        fast.remove()
        with pytest.raises(RuntimeError):
            viser_private.set_position(fast, position)
    finally:
        server.stop()


def test_the_turn_label_sits_beyond_the_middle_of_its_arc_clear_of_the_frames():
    """Issue 16 item 5: the joint-4 turn's label went at the arc's end, which in range alignment
    lies at {T}, on {T}'s label. Now: a fifth beyond the arc's middle, seen from its centre; and
    the distance that decides whether it would lie on a frame's label is the one the side views
    see (across the arm plane it does not count)."""
    from console.view.console_view import _apart_on_page_m, _turn_label_position

    centre = np.array([1.0, 2.0, 0.5])
    for span_deg in (60.0, -20.0, 150.0):
        angles = np.linspace(0.0, math.radians(span_deg), 33)
        points = centre + 0.35 * np.c_[np.cos(angles), np.sin(angles), np.zeros_like(angles)]
        segments = np.stack([points[:-1], points[1:]], axis=1)
        at = _turn_label_position(segments)
        assert np.linalg.norm(at - centre) == pytest.approx(1.2 * 0.35, abs=1e-9)
        bearing = math.degrees(math.atan2(at[1] - centre[1], at[0] - centre[0]))
        assert bearing == pytest.approx(span_deg / 2, abs=0.01)
        if abs(span_deg) >= 60:  # clear of the arc's end ({T}'s place in range alignment)
            assert np.linalg.norm(at - points[-1]) > 0.2
    across = np.array([0.0, 1.0, 0.0])
    assert _apart_on_page_m([0, 0.3, 0], [0, 0, 0], across) == pytest.approx(0.0)
    assert _apart_on_page_m([0.1, 0.3, 0], [0, 0, 0], across) == pytest.approx(0.1)
    assert _apart_on_page_m([0.1, 0.3, 0], [0, 0, 0], None) == pytest.approx(math.hypot(0.1, 0.3))
