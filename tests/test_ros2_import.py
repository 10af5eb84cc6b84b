"""A ROS 2 bag as a console recording (``demo --recording BAG``): the demo session exported with
``export --ros2`` and imported back gives the joint angles the console read of the original at
the same times and the same images; bags written here with rosbags (MCAP and sqlite3 storage)
check the mapping of topics and joint names, the raw images, the default intrinsics and the
errors."""

from __future__ import annotations

import logging
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from waiting import wait_for

from console.cli import _open_recording
from console.config import ConfigError, load_console_configs
from console.core.model import JOINT_NAMES
from console.recording.replay import Replay
from console.recording.ros2_export import export_ros2
from console.recording.ros2_import import (
    Ros2Mapping,
    import_ros2_bag,
    is_ros2_bag,
    load_ros2_mapping,
)
from console.recording.session import SessionWriter, read_session
from console.recording.simulate import STOWED, demo_path
from console.sensors.reader import SerialReader
from console.sensors.wire import FrameParser

TYPES = get_typestore(Stores.ROS2_HUMBLE)
_msg = TYPES.types
Header, Time = _msg["std_msgs/msg/Header"], _msg["builtin_interfaces/msg/Time"]
JointState, String = _msg["sensor_msgs/msg/JointState"], _msg["std_msgs/msg/String"]
CompressedImage, Image = _msg["sensor_msgs/msg/CompressedImage"], _msg["sensor_msgs/msg/Image"]
CameraInfo, RegionOfInterest = (
    _msg["sensor_msgs/msg/CameraInfo"],
    _msg["sensor_msgs/msg/RegionOfInterest"],
)

# 20 s of the demo, the second half of preparation and range alignment: the export costs about
# 0.2 s per second of session here, the whole 88 s would be 18 s of the test's time
SLICE_S = (60.0, 80.0)
# the paper's preparation pose (README), and the demo's stowed arm
PREPARED = np.radians([0.0, 87.3, -99.6, -58.6, 103.5])
START_NS = 1_800_000_000_000_000_000
WIRE_RAD = 2e-5  # what a micrometre of cylinder displacement is of a joint angle, and more


@pytest.fixture(scope="module")
def configs():
    return load_console_configs()


def _decoded(path: Path, estimator) -> dict[int, tuple[float, ...]]:
    """The joint angles the console reads of a recording's serial stream, by log time."""
    parser, angles = FrameParser(), {}
    for time_ns, data in read_session(path).serial:
        for frame in parser.feed(data):
            angles[time_ns] = estimator.estimate(frame).joints_rad
    return angles


def _demo_slice(out: Path) -> Path:
    """SLICE_S of the shipped demo as a recording of its own (its serial bytes, images and
    calibration)."""
    session = read_session(demo_path())
    low, high = (session.start_ns + round(s * 1e9) for s in SLICE_S)
    events = [(t, 0, d) for t, d in session.serial if low <= t < high]
    events += [(t, 1, jpeg) for t, jpeg in session.images if low <= t < high]
    with SessionWriter(out, robot="demo", attachment="breaker_hammer") as writer:
        writer.add_calibration(low, session.intrinsics)
        for time_ns, kind, payload in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == 0:
                writer.add_serial(time_ns, payload)
            else:
                writer.add_image(time_ns, payload)
    return out


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory, configs):
    folder = tmp_path_factory.mktemp("round_trip")
    original = _demo_slice(folder / "slice.mcap")
    bag = folder / "bag"
    export_ros2(original, bag, configs)
    imported = folder / "imported.mcap"
    counts = import_ros2_bag(bag, imported, load_ros2_mapping(), estimator=configs.estimator)
    return original, bag, imported, counts


def test_an_exported_demo_imports_back_to_the_angles_and_images_it_had(round_trip, configs):
    original, _, imported, counts = round_trip
    before = _decoded(original, configs.estimator)
    after = _decoded(imported, configs.estimator)
    # every frame the console read of the original, at the same time, at the same angles
    assert sorted(after) == sorted(before) and len(after) > 1500
    np.testing.assert_allclose(
        [after[t] for t in sorted(after)], [before[t] for t in sorted(before)], atol=WIRE_RAD
    )
    old, new = read_session(original), read_session(imported)
    assert new.images == old.images  # the same JPEGs at the same times
    assert new.intrinsics == old.intrinsics
    assert counts == {
        "frames": len(before),
        "images": len(old.images),
        "skipped": {},
        "intrinsics": "the bag's /camera/camera_info",
    }
    # the frames are whole: nothing the console's parser throws away or misses
    parser = FrameParser()
    for _, data in new.serial:
        parser.feed(data)
    c = parser.counters
    assert (c.frames, c.corrupt, c.dropped, c.restarts) == (len(before), 0, 0, 0)
    # the joint states beside them, as `record` writes them
    assert len(new.messages["/robot/joint_states"]) == len(before)
    assert new.metadata["session"]["imported_from"] == "ROS 2 bag bag"


def test_the_import_plays_as_demo_plays_a_recording(round_trip, configs, tmp_path):
    """What `demo` does with a recording: its checks (_open_recording), then the replay through a
    pty to a SerialReader and the camera."""
    _, _, imported, _ = round_trip
    index, intrinsics = _open_recording(imported)
    assert intrinsics.width_px == 960 and index.complete
    replay = Replay(imported, tmp_path / "tty", speed=4.0, index=index).start()
    reader = SerialReader(replay.serial_url, configs.estimator, clock=replay.running_s).start()
    try:
        assert wait_for(lambda: reader.latest() is not None, 10.0)
        assert wait_for(lambda: replay.camera.latest() is not None, 10.0)
        joints = reader.latest().joints
        assert joints.all_valid and joints.problems == ()
    finally:
        reader.stop()
        replay.stop()


def test_what_is_a_ros2_bag(round_trip, tmp_path):
    original, bag, imported, _ = round_trip
    (storage,) = bag.glob("*.mcap")
    assert is_ros2_bag(bag) and is_ros2_bag(storage)
    assert not is_ros2_bag(demo_path()) and not is_ros2_bag(original)
    assert not is_ros2_bag(imported)
    readme = tmp_path / "notes.db3"
    readme.write_text("not sqlite")
    assert not is_ros2_bag(readme)
    assert not is_ros2_bag(tmp_path / "none.mcap") and not is_ros2_bag(tmp_path)
    sqlite = _write_bag(tmp_path / "sqlite", StoragePlugin.SQLITE3, _joint_messages(3))
    (db3,) = sqlite.glob("*.db3")
    assert is_ros2_bag(sqlite) and is_ros2_bag(db3)


# Small bags of our own.


def _stamp(time_ns: int) -> Time:
    return Time(sec=time_ns // 1_000_000_000, nanosec=time_ns % 1_000_000_000)


def _joint_state(time_ns: int, names: list[str], positions) -> JointState:
    return JointState(
        header=Header(stamp=_stamp(time_ns), frame_id=""),
        name=names,
        position=np.asarray(positions, dtype=np.float64),
        velocity=np.array([], dtype=np.float64),
        effort=np.array([], dtype=np.float64),
    )


def _angles(n: int) -> np.ndarray:
    """n poses from stowed to prepared, (n, 5) rad."""
    u = np.linspace(0.0, 1.0, n)[:, None]
    return STOWED + u * (PREPARED - STOWED)


def _joint_messages(n: int, names=JOINT_NAMES, topic="/joint_states", rate_hz=100.0) -> list:
    """(topic, log time, message) of n joint states from stowed to prepared, stamped at their log
    times."""
    messages = []
    for i, q in enumerate(_angles(n)):
        time_ns = START_NS + round(i * 1e9 / rate_hz)
        messages.append((topic, time_ns, _joint_state(time_ns, list(names), q)))
    return messages


def _camera_info(width: int, height: int, f_px: float) -> CameraInfo:
    k = np.array([f_px, 0, width / 2, 0, f_px, height / 2, 0, 0, 1], dtype=np.float64)
    return CameraInfo(
        header=Header(stamp=_stamp(0), frame_id="camera"),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.array([0.1, -0.05, 0.0, 0.0, 0.01]),
        k=k,
        r=np.eye(3).ravel(),
        p=np.c_[k.reshape(3, 3), np.zeros(3)].ravel(),
        binning_x=0,
        binning_y=0,
        roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def _write_bag(out: Path, storage: StoragePlugin, messages: list) -> Path:
    """A rosbag2 folder of (topic, log time ns, message), in log time order as a recorder
    writes them."""
    types = {
        JointState: "sensor_msgs/msg/JointState",
        CompressedImage: "sensor_msgs/msg/CompressedImage",
        Image: "sensor_msgs/msg/Image",
        CameraInfo: "sensor_msgs/msg/CameraInfo",
        String: "std_msgs/msg/String",
    }
    with Writer(out, version=9, storage_plugin=storage) as writer:
        connections = {}
        for topic, log_ns, message in sorted(messages, key=lambda m: m[1]):
            msgtype = types[type(message)]
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=TYPES)
            writer.write(connections[topic], log_ns, TYPES.serialize_cdr(message, msgtype))
    return out


def _image(time_ns: int, encoding: str, width: int, height: int, step: int, data) -> Image:
    return Image(
        header=Header(stamp=_stamp(time_ns), frame_id="camera"),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=np.asarray(data, np.uint8).ravel(),
    )


def _compressed(time_ns: int, jpeg: bytes) -> CompressedImage:
    return CompressedImage(
        header=Header(stamp=_stamp(time_ns), frame_id="camera"),
        format="jpeg",
        data=np.frombuffer(jpeg, np.uint8),
    )


def _jpeg(width: int, height: int) -> bytes:
    image = np.full((height, width, 3), 90, np.uint8)
    cv2.rectangle(image, (10, 10), (width // 2, height // 2), (255, 255, 255), -1)
    return cv2.imencode(".jpg", image)[1].tobytes()


MAPPING_TOML = """
[bag]
time = "header"
[joint_states]
topic = "/robot/joints"
[joint_states.names]
theta1 = "slew"
theta2 = "boom"
theta3 = "arm"
theta4 = "dipper"
theta5 = "hitch"
[camera]
image_topic = "/cam/image_raw/compressed"
info_topic = "/cam/camera_info"
"""


def test_renamed_joints_and_topics_through_a_mapping(tmp_path, configs):
    mapping_file = tmp_path / "ros2_mapping.toml"
    mapping_file.write_text(MAPPING_TOML)
    mapping = load_ros2_mapping(mapping_file)
    assert mapping.joint_names == ("slew", "boom", "arm", "dipper", "hitch")
    assert mapping.joint_topic == "/robot/joints" and mapping.source == "ros2_mapping.toml"
    # in the bag's order, with a joint the console has not
    names = ["track_left", "hitch", "arm", "slew", "dipper", "boom"]
    place = [names.index(n) for n in mapping.joint_names]
    angles = _angles(60)

    def at(i: int) -> int:  # 100 Hz
        return START_NS + i * 10_000_000

    joints = []  # [log time, message]: each logged 1 us after its stamp
    for i, q in enumerate(angles):
        positions = np.full(len(names), 0.3)
        positions[place] = q
        joints.append([at(i) + 1000, _joint_state(at(i), names, positions)])
    # 10 has no hitch joint; 21 was logged before 20 (the stamps say which came first); 30 is
    # stamped zero, so placed at its log time
    joints[10][1].name = [n for n in names if n != "hitch"]
    joints[10][1].position = np.delete(joints[10][1].position, names.index("hitch"))
    joints[20][0], joints[21][0] = joints[21][0], joints[20][0]
    joints[30][0], joints[30][1].header.stamp = at(30), _stamp(0)
    # 40 and 41 have angles the robot's sensors cannot show: theta2 level (its cylinder's sensor
    # would read beyond its 1 m) and theta3 at 115 degrees (its cylinder's triangle folds over,
    # to a length of another angle)
    joints[40][1].position[names.index("boom")] = 0.0
    joints[41][1].position[names.index("arm")] = 2.0
    messages = [("/robot/joints", t, m) for t, m in joints]
    # 4 images, logged 2 ms after their stamps (the camera's latency), and its calibration
    frames = range(0, 60, 15)
    messages += [
        ("/cam/image_raw/compressed", at(k) + 2_000_000, _compressed(at(k) + 5, _jpeg(320, 240)))
        for k in frames
    ]
    messages.append(("/cam/camera_info", at(40), _camera_info(320, 240, 300.0)))
    bag = _write_bag(tmp_path / "bag", StoragePlugin.MCAP, messages)
    out = tmp_path / "out.mcap"
    counts = import_ros2_bag(bag, out, mapping, estimator=configs.estimator)
    assert counts == {
        "frames": 57,
        "images": 4,
        "skipped": {
            "/robot/joints: without joint 'hitch'": 1,
            "/robot/joints: theta2 beyond what its cylinder's sensor reads": 1,
            "/robot/joints: theta3 where its cylinder shows another angle": 1,
        },
        "intrinsics": "the bag's /cam/camera_info",
    }
    decoded = _decoded(out, configs.estimator)
    expected = {at(i): q for i, q in enumerate(angles) if i not in (10, 40, 41)}
    assert list(decoded) == sorted(expected)  # in stamp order, at the stamps
    for t, q in expected.items():
        np.testing.assert_allclose(decoded[t], q, atol=WIRE_RAD)
    session = read_session(out)
    camera = session.intrinsics
    assert (camera.width_px, camera.height_px, camera.fx_px, camera.cx_px) == (320, 240, 300, 160)
    assert camera.distortion_coefficients == (0.1, -0.05, 0.0, 0.0, 0.01)
    # the calibration first, although the bag had it late
    assert session.messages["/camera/calibration"][0][0] == START_NS
    assert [t for t, _ in session.images] == [at(k) + 5 for k in frames]
    # by the bag's log times instead: 21 before 20, each where the recorder took it in
    by_log = tmp_path / "by_log.mcap"
    import_ros2_bag(bag, by_log, replace(mapping, time_source="log"), estimator=configs.estimator)
    decoded = _decoded(by_log, configs.estimator)
    assert list(decoded)[19:21] == [at(20) + 1000, at(21) + 1000]  # (10 skipped)
    np.testing.assert_allclose(decoded[at(20) + 1000], angles[21], atol=WIRE_RAD)


def test_a_sqlite3_bag_with_raw_images_and_no_camera_info(tmp_path, configs, caplog):
    rgb = np.zeros((360, 640, 3), np.uint8)
    rgb[:, :320] = (230, 20, 20)  # red on the left, in rgb8
    # rows padded past their pixels, as some drivers do
    padded = np.zeros((360, 640 * 3 + 64), np.uint8)
    padded[:, : 640 * 3] = rgb.reshape(360, -1)
    t0 = START_NS
    messages = _joint_messages(20)
    messages += [
        (
            "/camera/image_raw",
            t0 + 50_000_000,
            _image(t0 + 50_000_000, "rgb8", 640, 360, 1984, padded),
        ),
        (
            "/camera/image_raw",
            t0 + 150_000_000,
            _image(t0 + 150_000_000, "mono8", 640, 360, 640, np.full(360 * 640, 128)),
        ),
        (
            "/camera/image_raw",
            t0 + 160_000_000,
            _image(t0 + 160_000_000, "bayer_rggb8", 640, 360, 640, np.zeros(360 * 640)),
        ),
    ]
    bag = _write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, messages)
    mapping = replace(Ros2Mapping(), image_topic="/camera/image_raw")
    out = tmp_path / "out.mcap"
    with caplog.at_level(logging.WARNING, logger="console.recording.ros2_import"):
        counts = import_ros2_bag(bag, out, mapping, estimator=configs.estimator)
    read = "rgb8, bgr8, mono8, 8UC3, 8UC1"
    assert counts == {
        "frames": 20,
        "images": 2,
        "skipped": {f"/camera/image_raw: an image encoded 'bayer_rggb8' (read: {read})": 1},
        # assets/camera.toml's 1280 x 720 camera, at the images' half size
        "intrinsics": "assets/camera.toml scaled to the images' 640 x 360",
    }
    assert "the bag has no /camera/camera_info" in caplog.text  # and said so
    session = read_session(out)
    camera = session.intrinsics
    assert (camera.width_px, camera.height_px, camera.fx_px, camera.cy_px) == (640, 360, 500, 180)
    first = cv2.imdecode(np.frombuffer(session.images[0][1], np.uint8), cv2.IMREAD_COLOR)
    assert first.shape == (360, 640, 3)
    np.testing.assert_allclose(first[180, 100], (20, 20, 230), atol=12)  # red, in BGR
    np.testing.assert_allclose(first[180, 500], (0, 0, 0), atol=12)
    decoded = _decoded(out, configs.estimator)
    np.testing.assert_allclose([decoded[t] for t in sorted(decoded)], _angles(20), atol=WIRE_RAD)
    # the .db3 alone, without its folder, reads the same
    (db3,) = bag.glob("*.db3")
    again = import_ros2_bag(db3, tmp_path / "again.mcap", mapping, estimator=configs.estimator)
    assert again == counts


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.suffix == ".part" or p.name.startswith("."))


def test_a_bag_without_the_joint_topic_says_what_it_has(tmp_path):
    image = _compressed(START_NS, _jpeg(64, 48))
    bag = _write_bag(
        tmp_path / "bag",
        StoragePlugin.MCAP,
        [("/camera/image/compressed", START_NS, image), ("/chatter", START_NS, String(data="hi"))],
    )
    out = tmp_path / "out.mcap"
    with pytest.raises(ValueError) as error:
        import_ros2_bag(bag, out, Ros2Mapping())
    text = str(error.value)
    assert "no /joint_states (sensor_msgs/msg/JointState)" in text
    assert "/camera/image/compressed (sensor_msgs/msg/CompressedImage)" in text
    assert "/chatter (std_msgs/msg/String)" in text and "ros2_mapping.toml" in text
    assert not out.exists() and _leftovers(tmp_path) == []
    # the joint topic carrying another type
    with pytest.raises(ValueError, match="/chatter carries std_msgs/msg/String, not sensor_msgs"):
        import_ros2_bag(bag, out, replace(Ros2Mapping(), joint_topic="/chatter"))
    assert not out.exists() and _leftovers(tmp_path) == []


def test_a_bag_with_no_usable_joint_state_says_why(tmp_path):
    bag = _write_bag(
        tmp_path / "bag",
        StoragePlugin.MCAP,
        _joint_messages(5, names=["j1", "j2", "j3", "j4", "j5"]),
    )
    out = tmp_path / "out.mcap"
    with pytest.raises(ValueError) as error:
        import_ros2_bag(bag, out, Ros2Mapping())
    text = str(error.value)
    assert "no usable message on /joint_states: 5 without joint 'theta1'" in text
    assert "['j1', 'j2', 'j3', 'j4', 'j5']" in text and "[joint_states.names]" in text
    assert not out.exists() and _leftovers(tmp_path) == []
    # not a bag at all
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(ValueError, match="not a ROS 2 bag rosbags reads"):
        import_ros2_bag(junk, out, Ros2Mapping())
    assert not out.exists() and _leftovers(tmp_path) == []


def test_the_shipped_mapping_is_the_export_topics_named_as_ours():
    assert load_ros2_mapping() == Ros2Mapping()
    assert Ros2Mapping().joint_names == JOINT_NAMES


@pytest.mark.parametrize(
    ("change", "said"),
    [
        (('image_topic = "/cam/image_raw/compressed"\n', ""), "camera.image_topic: missing"),
        (
            ('topic = "/robot/joints"', "topic = 5"),
            "joint_states.topic: must be a non-empty string",
        ),
        (('theta5 = "hitch"', 'theta5 = "hitch"\ntheta6 = "x"'), "names.theta6: is not one of"),
        (('theta2 = "boom"', 'theta2 = "slew"'), "names.theta2: names 'slew', as theta1 does"),
        (('time = "header"', 'time = "stamp"'), "bag.time: must be one of header, log"),
        (('topic = "/robot/joints"', 'topic = "joints"'), "must be a topic name in full"),
        (("[camera]", "[camera]\nfps = 30"), "camera.fps: unknown key"),
        (('theta3 = "arm"\n', ""), "joint_states.names.theta3: missing"),
    ],
)
def test_a_bad_mapping_names_the_file_and_key(tmp_path, change, said):
    path = tmp_path / "ros2_mapping.toml"
    old, new = change
    assert old in MAPPING_TOML
    path.write_text(MAPPING_TOML.replace(old, new, 1))
    with pytest.raises(ConfigError, match=f"^ros2_mapping.toml: .*{re.escape(said)}"):
        load_ros2_mapping(path)


def test_a_mapping_not_utf8_or_missing(tmp_path):
    path = tmp_path / "ros2_mapping.toml"
    path.write_bytes(MAPPING_TOML.encode().replace(b"slew", b"sl\xffew"))
    with pytest.raises(ConfigError, match="ros2_mapping.toml: not UTF-8"):
        load_ros2_mapping(path)
    with pytest.raises(ConfigError, match="no such config file"):
        load_ros2_mapping(tmp_path / "none.toml")
    # an optional camera_info: without it, the intrinsics are assets/camera.toml's
    path.write_text(MAPPING_TOML.replace('info_topic = "/cam/camera_info"\n', ""))
    assert load_ros2_mapping(path).camera_info_topic is None


@pytest.mark.parametrize("as_file", [False, True], ids=["bag folder", "its .mcap"])
def test_demo_plays_a_ros2_bag(round_trip, as_file):
    """The judging test of issue 18's import: `demo --recording BAG` serves the console on the
    bag's joints and images (imported first, before the page's URL), and ends cleanly."""
    import subprocess
    import sys

    from replaying import free_port

    _, bag, _, _ = round_trip
    path = next(bag.glob("*.mcap")) if as_file else bag
    port = free_port()
    run = subprocess.run(
        [sys.executable, "-m", "console", "demo", "--recording", str(path), "--port", str(port)]
        + ["--seconds", "4", "--speed", "4"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert f"open http://127.0.0.1:{port}/" in run.stdout
    assert "Traceback" not in run.stderr
    imported = re.search(r"ROS 2 bag .*: (\d+) sensor frames, (\d+) images", run.stderr)
    assert imported and int(imported[1]) > 1500 and int(imported[2]) > 50, run.stderr
    assert "sensor link" in run.stderr and "connected" in run.stderr


def test_demo_refuses_a_bag_it_cannot_import_before_serving(tmp_path):
    import subprocess
    import sys

    bag = _write_bag(tmp_path / "no_joints", StoragePlugin.MCAP, [])
    run = subprocess.run(
        [sys.executable, "-m", "console", "demo", "--recording", str(bag), "--seconds", "2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert "/joint_states" in run.stderr and "Traceback" not in run.stderr
    assert "open http" not in run.stdout
