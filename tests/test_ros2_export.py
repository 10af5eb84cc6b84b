"""``export --ros2``: a short simulated change as a ROS 2 bag, read back with ``rosbags`` (no ROS
install): the types, the counts, the stamps and the frame ids."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from console.cli import main
from console.config import load_console_configs
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import JOINT_NAMES, LINK_NAMES
from console.description.urdf import (
    CAMERA_LINK,
    CAMERA_OPTICAL_LINK,
    HITCH_LINK,
    REFERENCE_TAG_LINK,
)
from console.recording import schemas
from console.recording.index import open_index
from console.recording.ros2_export import export_ros2
from console.recording.simulate import Timeline, simulate

SHORT = Timeline(
    drive_s=4.0, prepare_s=3.0, range_s=1.0, angle_s=1.0, settle_s=1.0, tag_hidden_s=(6.0, 6.5)
)
TYPES = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ros2")
    source = folder / "short.mcap"
    simulate(source, seed=3, timeline=SHORT, camera_fps=4.0)
    out = folder / "bag"
    counts = export_ros2(source, out, load_console_configs())
    read = defaultdict(list)
    with Reader(out) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        profile = (
            "mcap" if "storage_identifier: mcap" in (out / "metadata.yaml").read_text() else "?"
        )
        for connection, timestamp, data in reader.messages():
            message = TYPES.deserialize_cdr(data, connection.msgtype)
            read[connection.topic].append((timestamp, message))
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    return source, out, counts, types, profile, read, qos


def test_the_bag_has_ros_standard_types_and_plays_in_time(bag):
    source, out, counts, types, profile, read, qos = bag
    assert profile == "mcap" and (out / "metadata.yaml").is_file()
    (file,) = out.glob("*.mcap")
    with file.open("rb") as f:
        assert make_reader(f).get_header().profile == "ros2"  # what rosbag2 plays
    assert types == {
        "/joint_states": "sensor_msgs/msg/JointState",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/robot_description": "std_msgs/msg/String",
        "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/attachment/pose": "geometry_msgs/msg/PoseStamped",
        "/guidance/markers": "visualization_msgs/msg/MarkerArray",
        "/guidance/stage": "std_msgs/msg/String",
    }
    assert {topic: len(messages) for topic, messages in read.items()} == counts
    index = open_index(source)
    recorded = {index.channels[c].topic: n for c, n in index.message_counts.items()}
    assert counts["/camera/image/compressed"] == recorded[schemas.IMAGE]
    assert counts["/attachment/pose"] == recorded[schemas.ATTACHMENT_POSE]
    assert counts["/joint_states"] == counts["/tf"] == recorded[schemas.JOINTS]
    # the header stamps are the log times, in order
    for topic in ("/joint_states", "/camera/image/compressed", "/attachment/pose"):
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in read[topic]]
        assert stamps == [t for t, _ in read[topic]] == sorted(stamps), topic
    # latched: a late subscriber (RViz started after the bag) still gets the URDF and the static
    # frames
    assert qos["/robot_description"] and qos["/tf_static"]
    (description,) = read["/robot_description"]
    assert '<robot name="demolition_robot">' in description[1].data


def test_every_frame_id_resolves_in_the_tf_tree(bag, robot):
    *_, read, _ = bag
    parent = {}
    for _, message in read["/tf_static"] + read["/tf"][-1:]:
        for t in message.transforms:
            parent[t.child_frame_id] = t.header.frame_id

    def root(frame):
        while frame in parent:
            frame = parent[frame]
        return frame

    # the attachment's {T} once the console has seen it: by the end of the change
    needed = {
        *LINK_NAMES,
        HITCH_LINK,
        REFERENCE_TAG_LINK,
        CAMERA_LINK,
        CAMERA_OPTICAL_LINK,
        "breaker_hammer_tee",
    }
    assert all(root(frame) == "world" for frame in needed)
    ids = {m.header.frame_id for _, m in read["/camera/image/compressed"]}
    ids |= {m.header.frame_id for _, m in read["/attachment/pose"]}
    ids |= {k.header.frame_id for _, m in read["/guidance/markers"] for k in m.markers}
    assert ids == {CAMERA_OPTICAL_LINK, HITCH_LINK, "world"}
    assert all(root(frame) == "world" for frame in ids)


def test_the_joint_states_and_tf_are_the_arms_kinematics(bag, robot):
    *_, read, _ = bag
    for (_, state), (_, tf) in list(zip(read["/joint_states"], read["/tf"]))[::50]:
        assert list(state.name) == list(JOINT_NAMES)
        T = {t.child_frame_id: t.transform for t in tf.transforms}
        chain = np.eye(4)
        for link in LINK_NAMES[1:]:
            step = T[link]
            M = np.eye(4)
            q = step.rotation
            from scipy.spatial.transform import Rotation

            M[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
            M[:3, 3] = (step.translation.x, step.translation.y, step.translation.z)
            chain = chain @ M
        T_link_w = np.eye(4)
        T_link_w[:3, 3] = (robot.arm.wx_m, -robot.arm.wy_m, 0.0)
        expected = forward_kinematics(robot.arm, np.array(state.position))[FRAME_NAMES.index("W")]
        np.testing.assert_allclose(chain @ T_link_w, expected, atol=1e-9)


def test_the_guidance_markers_and_stage(bag):
    *_, read, _ = bag
    stages = [m.data.split(":")[0] for _, m in read["/guidance/stage"]]
    assert stages[0] == "initialization"
    markers = read["/guidance/markers"]
    assert len(markers) >= 0.9 * (markers[-1][0] - markers[0][0]) / 1e8  # the panel's 10 Hz
    for _, array in markers:
        namespaces = [m.ns for m in array.markers]
        assert len(namespaces) == len(set(namespaces))  # one marker per shape, added or deleted
        for m in array.markers:
            if m.action == m.ADD and m.type == m.LINE_LIST:
                assert len(m.points) % 2 == 0 and len(m.points) > 0
    drawn = {m.ns for _, a in markers for m in a.markers if m.action == m.ADD}
    assert "guidance/wireframe" in drawn


def test_export_ros2_refuses_an_existing_folder(bag, tmp_path, capsys):
    source, out, *_ = bag
    assert main(["export", str(source), "--ros2", str(out)]) == 2
    assert "already there" in capsys.readouterr().err
    assert main(["export", str(source)]) == 2
    assert "--foxglove OUT, --ros2 OUT" in capsys.readouterr().err
