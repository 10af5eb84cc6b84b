"""``export --foxglove``: the shipped demo with what the console showed, as Foxglove's messages.
The transform tree is complete at the sensor's rate and every frame id resolves in it; the
guidance is there, where the console put it; the raw topics are copied and still play."""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict

import numpy as np
import pytest
import trimesh
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from console.cli import main
from console.config import load_console_configs
from console.core.cylinders import link_frames
from console.core.directions import Closeness
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import JOINT_NAMES, LINK_NAMES
from console.core.stages import STAGES
from console.description.urdf import (
    CAMERA_LINK,
    CAMERA_OPTICAL_LINK,
    HITCH_LINK,
    REFERENCE_TAG_LINK,
)
from console.recording import encoding, foxglove_view, schemas
from console.recording.index import open_index
from console.recording.session import read_session, recording_problem
from console.recording.simulate import demo_path
from console.view.guidance_geometry import TARGET_RGB

DECODERS = {
    foxglove_view.TF: FrameTransforms,
    foxglove_view.JOINT_STATES: JointStates,
    foxglove_view.MODELS: SceneUpdate,
    foxglove_view.GUIDANCE: SceneUpdate,
    foxglove_view.GUIDANCE_LOG: Log,
}


@pytest.fixture(scope="module")
def estimator(robot):
    from console.config import load_calibration
    from console.core.sensing import JointEstimator

    return JointEstimator(robot, load_calibration(robot))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "demo_foxglove.mcap"
    counts = foxglove_view.export_foxglove(demo_path(), out, load_console_configs())
    by_topic = defaultdict(list)
    with out.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            decoder = DECODERS.get(channel.topic)
            if decoder is not None:
                decoded = decoder.FromString(message.data)
            elif channel.message_encoding == encoding.JSON:
                decoded = json.loads(message.data)
            else:
                decoded = message.data
            by_topic[channel.topic].append((message.log_time, schema.name, decoded))
    return out, counts, by_topic


def _matrix(transform) -> np.ndarray:
    T = np.eye(4)
    r = transform.rotation
    T[:3, :3] = Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix()
    T[:3, 3] = (transform.translation.x, transform.translation.y, transform.translation.z)
    return T


def _in_world(transforms, frame: str) -> np.ndarray:
    """The frame's pose in ``world`` through the tree of one FrameTransforms message."""
    parent = {t.child_frame_id: t for t in transforms.transforms}
    T = np.eye(4)
    while frame != foxglove_view.WORLD:
        step = parent[frame]  # KeyError: the frame does not resolve
        T = _matrix(step) @ T
        frame = step.parent_frame_id
    return T


def test_the_transform_tree_is_complete_at_the_sensor_rate(exported):
    out, counts, topics = exported
    tf, joints = topics[foxglove_view.TF], topics[foxglove_view.JOINT_STATES]
    # one tree per decoded sensor frame, at its time, as many as the recording's joint states
    assert len(tf) == len(joints) == len(topics[schemas.JOINTS]) > 5000
    assert [t for t, _, _ in tf] == [t for t, _, _ in joints]
    assert all(name == "foxglove.FrameTransforms" for _, name, _ in tf)
    needed = {*LINK_NAMES, HITCH_LINK, REFERENCE_TAG_LINK, CAMERA_LINK, CAMERA_OPTICAL_LINK}
    for _, _, message in tf[:: len(tf) // 50]:
        for frame in needed:
            _in_world(message, frame)
    # the base drives in the world during initialization: it is not at the origin all along
    bases = np.array([_in_world(m, "base_link")[:3, 3] for _, _, m in tf[::100]])
    assert np.ptp(bases[:, 0]) > 1.0
    # every message's frame id resolves: the camera's, the attachment's pose, the entities'
    frames = {
        json.loads(m)["frame_id"] if isinstance(m, bytes) else m["frame_id"]
        for _, _, m in topics[schemas.ATTACHMENT_POSE] + topics[schemas.CALIBRATION]
    }
    for update in (m for _, _, m in topics[foxglove_view.MODELS] + topics[foxglove_view.GUIDANCE]):
        frames |= {entity.frame_id for entity in update.entities}
    last = tf[-1][2]
    for frame in frames:
        _in_world(last, frame)
    # the demo's images and calibration say "camera" (made before REP-103's names): exported
    # in the optical frame they are in
    assert {HITCH_LINK, CAMERA_OPTICAL_LINK, foxglove_view.WORLD} <= frames


def test_the_tree_is_the_arms_kinematics_at_each_joint_state(exported, robot):
    _, _, topics = exported
    tf, joints = topics[foxglove_view.TF], topics[foxglove_view.JOINT_STATES]
    for k in range(0, len(tf), len(tf) // 20):
        state = joints[k][2]
        assert [j.name for j in state.joints] == list(JOINT_NAMES)
        angles = np.array([j.position for j in state.joints])
        T_world_base = _in_world(tf[k][2], "base_link")
        T_base_w = np.linalg.inv(T_world_base) @ _in_world(tf[k][2], HITCH_LINK)
        expected = forward_kinematics(robot.arm, angles)[FRAME_NAMES.index("W")]
        np.testing.assert_allclose(T_base_w, expected, atol=1e-6)
        T_base_hitch = np.linalg.inv(T_world_base) @ _in_world(tf[k][2], LINK_NAMES[5])
        np.testing.assert_allclose(T_base_hitch, link_frames(robot.arm, angles)[5], atol=1e-6)


def test_the_guidance_is_in_the_recording_where_the_console_put_it(exported, robot):
    _, _, topics = exported
    log = [(t, m.message) for t, _, m in topics[foxglove_view.GUIDANCE_LOG]]
    stages = [text.split(":")[0] for _, text in log]
    order = [s.value for s in STAGES]
    # every stage comes, in order, to done
    seen = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
    assert seen == order, log
    numbers = [(t, m) for t, _, m in topics[foxglove_view.GUIDANCE_NUMBERS]]
    scenes = dict((t, m) for t, _, m in topics[foxglove_view.GUIDANCE])
    tf = dict((t, m) for t, _, m in topics[foxglove_view.TF])
    assert len(numbers) == len(scenes) > 500  # the panel's 10 Hz
    first_in, last_in = {}, {}
    for t, n in numbers:
        if n["live"]:
            first_in.setdefault(n["stage"], t)
            last_in[n["stage"]] = t
    # at the end of preparation the joints 3 and 4 sit in their spheres, as the console said
    t = last_in["preparation"]
    entities = {e.id: e for e in scenes[t].entities}
    for k, link in ((3, "middle_arm"), (4, "fore_arm")):
        sphere = entities[f"guidance/joint{k}_target"].spheres[0]
        centre = np.array([sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z])
        joint = _in_world(tf[t], link)[:3, 3]
        assert np.linalg.norm(centre - joint) < 0.05, (k, centre, joint)
        # near or on target (amber or green), as the console draws it: not the far purple
        rgb = tuple(round(255 * c) for c in (sphere.color.r, sphere.color.g, sphere.color.b))
        assert rgb in (TARGET_RGB[Closeness.NEAR], TARGET_RGB[Closeness.ON_TARGET]), rgb
    # from preparation on the base stands in the wireframe, drawn green
    t = first_in["preparation"]
    wireframe = {e.id: e for e in scenes[t].entities}["guidance/wireframe"].lines[0]
    corners = np.array([[p.x, p.y, p.z] for p in wireframe.points])
    base = _in_world(tf[t], "base_link")[:3, 3]
    assert np.linalg.norm(corners[:, :2].mean(axis=0) - base[:2]) < 0.1
    assert wireframe.color.g > 0.7 and wireframe.color.r < 0.3
    # in range alignment the paths are drawn, and gone again once the change is done
    t = last_in["range alignment"]
    ids = {e.id for e in scenes[t].entities}
    assert {f"guidance/path/{name}" for name in ("hitch", "lift", "edge", "ellipse")} <= ids
    done = [t for t, n in numbers if n["stage"] == "done"]
    deleted = {d.id for d in scenes[done[-1]].deletions}
    assert "guidance/path/hitch" in deleted and "guidance/joint3_target" in deleted
    # the numbers are the panel's: a main move in the operator's words while live
    assert all(n["moves"] for _, n in numbers if n["live"] and n["stage"] != "done")


def test_the_meshes_come_once_each_locked_to_its_link(exported):
    """The robot's at the start; the attachment's once the console has seen it (the console
    draws none before), in its {T}."""
    _, _, topics = exported
    (t_robot, _, robot_models), (t_seen, _, seen), *more = topics[foxglove_view.MODELS]
    assert not more  # the demo's one attachment, drawn once
    entities = {e.id: e for e in robot_models.entities}
    assert {f"model/{link}" for link in LINK_NAMES} <= set(entities)
    attachment = {e.id: e for e in seen.entities}
    assert attachment["model/breaker_hammer_tee"].frame_id == "breaker_hammer_tee"
    assert all(e.frame_id == "breaker_hammer_tee" for e in attachment.values())
    first_pose = topics[schemas.ATTACHMENT_POSE][0][0]
    assert t_robot < t_seen and t_seen - first_pose < 2e9  # when the track takes it
    for entity in [*entities.values(), *attachment.values()]:
        assert entity.frame_locked and entity.models
        mesh = trimesh.load(
            trimesh.util.wrap_as_stream(entity.models[0].data), file_type="glb", force="mesh"
        )
        assert len(mesh.faces) > 0


def test_a_silent_link_is_stale_in_the_console_s_reading(tmp_path, robot, estimator):
    """Through a gap in the serial stream the offline console ticks as the live one (every
    50 ms, the reading aged), so the data turns stale as on the page."""
    from console.camera.intrinsics import load_intrinsics
    from console.recording.derive import console_ticks
    from console.recording.session import SessionWriter
    from console.sensors.simulator import Trajectory, frames_for
    from console.sensors.wire import encode_frame

    times = np.r_[np.arange(0.0, 1.0, 0.01), np.arange(2.5, 3.0, 0.01)]  # silent 1.0 to 2.5 s
    joints = np.tile(np.radians([0.0, 100.0, -60.0, -40.0, 100.0]), (len(times), 1))
    frames = frames_for(estimator, Trajectory(times, joints))
    path = tmp_path / "gap.mcap"
    start = 1_767_225_600_000_000_000
    with SessionWriter(path, robot=robot.name, attachment="breaker_hammer") as writer:
        writer.add_calibration(start, load_intrinsics())
        for at_s, frame in zip(times, frames):
            writer.add_serial(start + int(at_s * 1e9), encode_frame(frame))
    ticks = list(console_ticks(open_index(path), load_console_configs()))
    fresh = [t for t in ticks if t.fresh]
    assert len(fresh) == len(times)
    gap = [t for t in ticks if not t.fresh]
    assert 25 <= len(gap) <= 31  # 1.5 s at 50 ms
    assert all(start + 1.0e9 < t.time_ns < start + 2.5e9 for t in gap)
    assert gap[-1].state.guidance.why_not_live == "sensor data is stale"
    assert gap[-1].state.joints_rad is None


def test_the_export_keeps_the_raw_data_and_plays(exported):
    out, counts, topics = exported
    source = open_index(demo_path())
    copied = Counter({source.channels[c].topic: n for c, n in source.message_counts.items()})
    for topic, n in copied.items():
        if topic != schemas.TRANSFORMS:
            assert counts[topic] == n, topic
    assert recording_problem(out) is None
    session = read_session(out)
    assert len(session.images) == copied[schemas.IMAGE]
    assert open_index(out).metadata["export"]["from"] == demo_path().name


def test_export_refuses_what_it_cannot_do(tmp_path, capsys):
    assert main(["export", str(tmp_path / "missing.mcap"), "--foxglove", str(tmp_path / "o")]) == 2
    assert "no recording at" in capsys.readouterr().err
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not a recording")
    assert main(["export", str(not_mcap), "--foxglove", str(tmp_path / "o.mcap")]) == 2
    assert main(["export", str(demo_path()), "--foxglove", str(demo_path())]) == 2
    assert "overwrite" in capsys.readouterr().err
    assert main(["export", str(demo_path()), "--foxglove", str(tmp_path / "no" / "o.mcap")]) == 2


def test_an_image_is_worked_out_with_the_joints_of_the_moment_it_was_taken(
    tmp_path, robot, estimator, monkeypatch
):
    """A camera whose images come late (the training mode's renders) stamps each with when it
    was taken; offline, as live, the image goes with the joints of then, not of its arrival. An
    image stamped at its arrival (older recordings), or on another clock, goes with those of its
    arrival."""
    from console.camera.intrinsics import load_intrinsics
    from console.pipeline import CameraPipeline
    from console.recording.derive import console_ticks
    from console.recording.session import SessionWriter
    from console.sensors.simulator import Trajectory, frames_for
    from console.sensors.wire import encode_frame

    times = np.arange(0.0, 3.0, 0.01)
    # the boom rising 10 degrees a second: 0.4 s of lag is 4 degrees
    joints = np.tile(np.radians([0.0, 100.0, -60.0, -40.0, 100.0]), (len(times), 1))
    joints[:, 1] += np.radians(10.0) * times
    frames = frames_for(estimator, Trajectory(times, joints))
    path = tmp_path / "late_camera.mcap"
    start = 1_767_225_600_000_000_000
    jpeg = b"\xff\xd8"  # never decoded: the pipeline's process is replaced below
    images = {1.5: 1.1, 2.0: 2.0, 2.5: -100.0}  # log s: stamp s (late, on time, another clock)
    with SessionWriter(path, robot=robot.name, attachment="breaker_hammer") as writer:
        writer.add_calibration(start, load_intrinsics())
        for at_s, frame in zip(times, frames):
            writer.add_serial(start + int(at_s * 1e9), encode_frame(frame))
            for log_s, taken_s in images.items():
                if abs(at_s - log_s) < 1e-9:
                    writer.add_image(
                        start + int(log_s * 1e9) + 1, jpeg, taken_ns=start + int(taken_s * 1e9)
                    )
    seen = []

    def process(self, job):
        seen.append((job.at_s, job.joints_rad))
        raise RuntimeError("not an image: only its joints are looked at")

    monkeypatch.setattr(CameraPipeline, "process", process)
    list(console_ticks(open_index(path), load_console_configs()))
    assert [round(at_s, 2) for at_s, _ in seen] == [1.5, 2.0, 2.5]
    boom_deg = [np.degrees(j[1]) - 100.0 for _, j in seen]
    # the frames nearest 1.1 s, 2.0 s and 2.5 s (the last stamp is not a lag: its arrival's)
    assert boom_deg == pytest.approx([11.0, 20.0, 25.0], abs=0.15)


def _move_parts(text: str) -> tuple[str, float]:
    """ "boom down 35.7°" -> ("boom down °", 35.7)."""
    import re

    words, value, unit = re.fullmatch(r"(.*) ([\d.]+) ?(mm|°)", text).groups()
    return f"{words} {unit}", float(value)


def test_the_exported_guidance_is_what_the_console_showed_at_the_same_times(exported):
    """Issue 18: the guidance topics match the console's own snapshot at the same moments. The
    demo is stepped through the console as the screenshot tests step it (the camera's work in
    process, each camera frame in turn); at every second of it the exported numbers of that
    moment (the last at or before it) say the same stage, live or not, the same main move in the
    same words and the same stage error."""
    from test_console_screenshots import LINK_SILENT_S, stepped_console, stepped_frames

    _, _, topics = exported
    start_ns = read_session(demo_path()).start_ns
    numbers = [(t, n) for t, _, n in topics[foxglove_view.GUIDANCE_NUMBERS]]
    times = np.array([t for t, _ in numbers])

    def exported_at(at_s: float):
        """The exported numbers of that moment: the last at or before it, and the next."""
        i = int(np.searchsorted(times, start_ns + at_s * 1e9, side="right")) - 1
        return numbers[i], numbers[min(i + 1, len(numbers) - 1)]

    def between(value: float, a: float, b: float, slack: float) -> bool:
        """``value`` within the two exported values about it (the robot moved between them)."""
        return min(a, b) - slack <= value <= max(a, b) + slack

    compared, agreed, moves_agreed, errors_checked = 0, 0, 0, 0
    offs = []  # each stage error's distance from the exported pair about it, in slacks
    disagreements = []
    with stepped_console() as (app, link, camera):
        next_s = 1.0
        for at_s, state in stepped_frames(app, link, camera):
            if at_s < next_s:
                continue
            next_s = math.floor(at_s) + 1.0
            if LINK_SILENT_S[0] - 1.0 <= at_s <= LINK_SILENT_S[1] + 1.0:
                continue  # the stepped link falls silent there; the recording does not
            g = state.guidance
            (_, n), (_, after) = exported_at(at_s)
            compared += 1
            same = n["stage"] == g.stage.value and n["live"] == g.live
            if not same:
                disagreements.append((at_s, g.stage.value, g.live, n["stage"], n["live"]))
                continue
            agreed += 1
            if g.live and g.moves and after["moves"] and after["stage"] == n["stage"]:
                main = _move_parts(g.moves[0].text())
                theirs, next_theirs = _move_parts(n["moves"][0]), _move_parts(after["moves"][0])
                # the same control and way; the amount between the two exported about it
                if main[0] == theirs[0] and between(main[1], theirs[1], next_theirs[1], 1.0):
                    moves_agreed += 1
                else:
                    disagreements.append((at_s, g.moves[0].text(), n["moves"][0]))
                assert n["error"]["name"] == g.error.name == after["error"]["name"]
                lo = min(n["error"]["amount"], after["error"]["amount"])
                hi = max(n["error"]["amount"], after["error"]["amount"])
                off = max(0.0, lo - g.error.amount, g.error.amount - hi)
                # the stepped console and the export pair an image with sensor frames up to a
                # tick apart (the one steps per camera frame, the other per sensor frame): 10 ms
                # of joint 4 turning moves the hitch's reference tag, so {C} and {T}, by a few
                # mm (measured: at most 5.4 mm, median 0.1 mm; 0.74 degrees)
                slack = 0.006 if g.error.unit.value == "m" else math.radians(1.0)
                assert off <= slack, (at_s, g.error.text(), n["error"], after["error"])
                offs.append(off / slack)
                errors_checked += 1
    live_compared = sum(1 for d in disagreements if len(d) == 3) + moves_agreed
    assert compared >= 80, compared
    # a stage change falls between two ticks of the one or the other: a second or two apart
    assert agreed >= compared - 4, disagreements
    assert moves_agreed >= 0.9 * live_compared, disagreements
    assert errors_checked >= 50, errors_checked
    assert float(np.median(offs)) < 0.1, offs  # mostly the same numbers
