"""A ROS 2 bag as a console recording, so that a session recorded with ROS tools plays in ``demo``.

The console replays the robot's wire format, not ROS messages: a recording's serial bytes go
through a pseudo-terminal to the same reader the live robot's port feeds
(console.recording.replay). So the import writes what the robot's board would have sent for the
bag's joint states, and the camera's images and calibration as the recorder writes them:

- each sensor_msgs/JointState becomes one sensor frame (console.sensors.wire), made by the sensor
  simulator from its joint angles (console.sensors.simulator.frames_for: the cylinder sensors'
  readings through the triangles and the calibration the console reads them back with; the
  inclinometer level, the switches open, no fault), with the joint state the console decodes of
  it beside, as ``record`` writes it;
- each sensor_msgs/CompressedImage (JPEG; other formats encoded to JPEG) or sensor_msgs/Image
  (rgb8, bgr8, mono8) becomes a camera image;
- the first sensor_msgs/CameraInfo gives the camera's calibration, or, in a bag without one,
  ``assets/camera.toml`` does.

Which topics and joint names are the console's is ``assets/ros2_mapping.toml``
(:func:`load_ros2_mapping`). Messages are placed by their header stamps (when they were measured)
and written in that order: the bag holds them in log time order, which a camera's latency puts
behind its stamps, so they are held back up to ``REORDER_NS`` and sorted.
"""

from __future__ import annotations

import heapq
import logging
import math
import os
import secrets
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_typestore

from console.camera.intrinsics import CameraIntrinsics, load_intrinsics
from console.config import (
    TomlTable,
    assets_dir,
    load_calibration,
    load_robot,
    read_config_file,
)
from console.core.model import JOINT_NAMES
from console.core.sensing import CYLINDER_ORDER, JointEstimator, SensorFrame
from console.description.build import ROBOT_URDF, repo_root
from console.recording.bag_kind import is_ros2_bag  # noqa: F401  (the module's API)
from console.recording.session import SessionWriter
from console.sensors.simulator import Trajectory, frames_for
from console.sensors.wire import DISPLACEMENT_RANGE_M, encode_frame

log = logging.getLogger(__name__)

MAPPING_FILE = "ros2_mapping.toml"
JOINT_STATE = "sensor_msgs/msg/JointState"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TIME_SOURCES = ("header", "log")
# How far (in the messages' time) a message may come after a later-stamped one in the bag and
# still be written in its place: a camera's latency, a recorder's queues. One later than that is
# skipped (and counted); memory is what the bag holds over this time.
REORDER_NS = 2_000_000_000
# A decoded frame further than this from the bag's angle shows another angle than the bag's: the
# joint is where its cylinder's triangle folds over, which the robot's sensors cannot show. The wire
# format's micrometre of cylinder displacement is some 1e-5 rad.
SHOWN_AS_GIVEN_RAD = 1e-4
# the quality images the bag holds raw are encoded to JPEG at (the console's camera path takes
# JPEG; the shipped demo's are 60, kept small for the repository)
JPEG_QUALITY = 90
# sensor_msgs/Image encodings read: their channels
RAW_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "8UC3": 3, "8UC1": 1}
_JPEG_START = b"\xff\xd8\xff"
# where a bag carries no type definitions (an old sqlite3 bag): the types of ROS 2 Humble
_TYPES = get_typestore(Stores.ROS2_HUMBLE)


@dataclass(frozen=True)
class Ros2Mapping:
    """Which of a bag's topics and joints are the console's (``assets/ros2_mapping.toml``); the
    defaults are what ``export --ros2`` writes."""

    joint_topic: str = "/joint_states"  # sensor_msgs/msg/JointState
    # the bag's JointState name of each of JOINT_NAMES, in their order
    joint_names: tuple[str, ...] = JOINT_NAMES
    image_topic: str = "/camera/image/compressed"  # sensor_msgs/msg/(Compressed)Image
    camera_info_topic: str | None = "/camera/camera_info"  # None: assets/camera.toml
    time_source: str = "header"  # TIME_SOURCES: header stamps, or the bag's log times
    source: str = field(default=MAPPING_FILE, compare=False)  # the file it came from, for errors

    def __post_init__(self) -> None:
        if len(self.joint_names) != len(JOINT_NAMES):
            raise ValueError(f"a bag's name for each of {JOINT_NAMES}, not {self.joint_names}")
        if self.time_source not in TIME_SOURCES:
            raise ValueError(f"time_source is one of {TIME_SOURCES}, not {self.time_source!r}")


def default_mapping_path() -> Path:
    return assets_dir() / MAPPING_FILE


def _topic(table: TomlTable, key: str) -> str:
    topic = table.text(key)
    if not topic.startswith("/") or any(c.isspace() for c in topic):
        # a bag names its topics in full: "joint_states" would match nothing there
        raise table.fail(key, f"must be a topic name in full, as /joint_states, got {topic!r}")
    return topic


def load_ros2_mapping(path: Path | None = None) -> Ros2Mapping:
    """Read ``assets/ros2_mapping.toml`` (or ``path``); ConfigError naming the file and the key
    where it is missing, malformed or names a joint twice."""
    root = read_config_file(path or default_mapping_path())
    bag = root.table("bag")
    time_source = bag.choice("time", TIME_SOURCES)
    bag.done()

    joints = root.table("joint_states")
    joint_topic = _topic(joints, "topic")
    names = joints.table("names")
    for key in names.keys():
        if key not in JOINT_NAMES:
            raise names.fail(key, f"is not one of the console's joints ({', '.join(JOINT_NAMES)})")
    bag_names = tuple(names.text(joint) for joint in JOINT_NAMES)
    for k, name in enumerate(bag_names):
        if name in bag_names[:k]:
            other = JOINT_NAMES[bag_names.index(name)]
            raise names.fail(JOINT_NAMES[k], f"names {name!r}, as {other} does: each joint its own")
    names.done()
    joints.done()

    camera = root.table("camera")
    image_topic = _topic(camera, "image_topic")
    info_topic = _topic(camera, "info_topic") if camera.has("info_topic") else None
    camera.done()
    root.done()
    return Ros2Mapping(
        joint_topic=joint_topic,
        joint_names=bag_names,
        image_topic=image_topic,
        camera_info_topic=info_topic,
        time_source=time_source,
        source=(path or default_mapping_path()).name,
    )


class _Skip(Exception):
    """A message that cannot be written, and why (a count's key)."""


def _stamp_ns(message: Any) -> int:
    stamp = message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class _TimeOrder:
    """Messages back in the order of their times, from a bag that holds them in log time order:
    each held until the newest time seen is REORDER_NS past it, then released, oldest first (at
    equal times in the bag's order)."""

    def __init__(self, window_ns: int = REORDER_NS) -> None:
        self._window_ns = window_ns
        self._held: list[tuple[int, int, Any]] = []
        self._count = 0
        self._newest_ns = -math.inf
        self._released_ns = -math.inf

    def add(self, time_ns: int, item: Any) -> bool:
        """False: an item earlier than one released already (too late to be written in order)."""
        if time_ns < self._released_ns:
            return False
        heapq.heappush(self._held, (time_ns, self._count, item))
        self._count += 1
        self._newest_ns = max(self._newest_ns, time_ns)
        return True

    def due(self) -> Iterator[tuple[int, Any]]:
        while self._held and self._held[0][0] <= self._newest_ns - self._window_ns:
            yield self._release()

    def rest(self) -> Iterator[tuple[int, Any]]:
        while self._held:
            yield self._release()

    def _release(self) -> tuple[int, Any]:
        time_ns, _, item = heapq.heappop(self._held)
        self._released_ns = time_ns
        return time_ns, item


class _Frames:
    """JointState messages to the sensor frames the robot's board would have sent: the simulator's
    frames for the angles, numbered in order, the board's time from the first message's."""

    def __init__(self, estimator: JointEstimator, mapping: Ros2Mapping) -> None:
        self.estimator = estimator
        self._names = mapping.joint_names
        self._sequence = 0
        self._first_ns: int | None = None
        self._last_us = -1
        self.names_seen: tuple[str, ...] | None = None  # a skipped message's names, for errors

    def frame(self, time_ns: int, message: Any) -> SensorFrame:
        """_Skip where the message has not every mapped joint, or the board could not send it."""
        names = list(message.name)
        positions = np.asarray(message.position, dtype=np.float64)
        place = {name: i for i, name in enumerate(names)}
        joints = np.empty(len(JOINT_NAMES))
        for k, name in enumerate(self._names):
            i = place.get(name)
            if i is None or i >= len(positions):
                self.names_seen = self.names_seen or tuple(names)
                raise _Skip(f"without joint {name!r}")
            joints[k] = positions[i]
        if not np.isfinite(joints).all():
            raise _Skip("a joint's position not a number")
        first_ns = time_ns if self._first_ns is None else self._first_ns
        board_us = (time_ns - first_ns) // 1000  # the wire's board time counts microseconds
        if board_us <= self._last_us:
            # the reader learns the board's period from its times: two frames at one time are
            # one frame sent twice
            raise _Skip("at the time of the frame before")
        (frame,) = frames_for(
            self.estimator,
            Trajectory(np.array([board_us / 1e6]), joints[None, :]),
            first_sequence=self._sequence,
        )
        low, high = DISPLACEMENT_RANGE_M
        for cylinder, displacement in zip(CYLINDER_ORDER, frame.cylinder_displacement_m):
            if not low <= displacement <= high:  # the wire format takes it as a corrupt frame
                joint = self.estimator.robot.cylinder(cylinder).joint
                raise _Skip(f"{joint} beyond what its cylinder's sensor reads")
        shown = self.estimator.estimate(frame).joints_rad
        for joint, wanted, got in zip(JOINT_NAMES, joints, shown):
            # NaN (the console says the cylinder is beyond its stroke) shows the angle as it is
            if math.isfinite(got) and abs(math.remainder(got - wanted, math.tau)) > (
                SHOWN_AS_GIVEN_RAD
            ):
                raise _Skip(f"{joint} where its cylinder shows another angle")
        self._first_ns, self._last_us = first_ns, board_us
        self._sequence += 1
        return frame


def _jpeg(message: Any, msgtype: str) -> bytes:
    """The image of a camera message as JPEG; _Skip where it is none the console can show."""
    if msgtype == COMPRESSED_IMAGE:
        data = np.asarray(message.data, dtype=np.uint8)
        if data[: len(_JPEG_START)].tobytes() == _JPEG_START:
            return data.tobytes()
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if image is None:
            raise _Skip(f"an image ({message.format!r}) that does not decode")
    else:
        encoding = message.encoding
        channels = RAW_CHANNELS.get(encoding)
        if channels is None:
            raise _Skip(f"an image encoded {encoding!r} (read: {', '.join(RAW_CHANNELS)})")
        height, width, step = int(message.height), int(message.width), int(message.step)
        data = np.asarray(message.data, dtype=np.uint8)
        if width < 1 or height < 1 or step < width * channels or data.size < height * step:
            raise _Skip("an image shorter than its size")
        rows = data[: height * step].reshape(height, step)[:, : width * channels]
        image = rows.reshape(height, width, channels)
        if encoding == "rgb8":
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise _Skip("an image that does not encode as JPEG")
    return jpeg.tobytes()


def _image_size(jpeg: bytes) -> tuple[int, int] | None:
    """Width and height in pixels (None: the JPEG does not decode)."""
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    return None if image is None else (image.shape[1], image.shape[0])


def _camera_info_intrinsics(message: Any) -> CameraIntrinsics | None:
    """The intrinsics a CameraInfo holds (None: it holds none, K zero: an uncalibrated camera);
    ValueError where its lens model is not one OpenCV's coefficients say."""
    k = [float(v) for v in message.k]
    width, height = int(message.width), int(message.height)
    if len(k) != 9 or not (k[0] > 0 and k[4] > 0) or width < 1 or height < 1:
        return None
    model = message.distortion_model
    d = tuple(float(v) for v in message.d)
    if model not in ("plumb_bob", "rational_polynomial", "") or len(d) not in (0, 4, 5, 8):
        raise ValueError(
            f"its lens model {model!r} with {len(d)} coefficients is not OpenCV's "
            "(plumb_bob, rational_polynomial)"
        )
    return CameraIntrinsics(width, height, k[0], k[4], k[2], k[5], d or (0.0,) * 5)


@dataclass(frozen=True)
class _Plan:
    """What of the bag is read, found before anything is written."""

    joint_connections: list
    image_connections: list
    intrinsics: CameraIntrinsics
    intrinsics_from: str  # said in the counts and the log


def _topics_text(topics: dict) -> str:
    return ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(topics.items())) or "no topic"


def _connections(topics: dict, topic: str, types: tuple[str, ...], bag: Path) -> list:
    """The connections of ``topic``, which must carry one of ``types`` ([]: the bag has none)."""
    info = topics.get(topic)
    if info is None:
        return []
    wrong = {c.msgtype for c in info.connections} - set(types)
    if wrong:
        raise ValueError(
            f"{bag}: {topic} carries {', '.join(sorted(wrong))}, not {' or '.join(types)}"
        )
    return list(info.connections)


def _first(reader: AnyReader, connections: list) -> tuple[Any, Any] | None:
    """The first message (connection, decoded) of the connections that decodes; None: none."""
    for connection, _, raw in reader.messages(connections=connections):
        try:
            return connection, reader.deserialize(raw, connection.msgtype)
        except AnyReaderError:
            continue
    return None


def _plan(reader: AnyReader, bag: Path, mapping: Ros2Mapping) -> _Plan:
    topics = reader.topics
    joints = _connections(topics, mapping.joint_topic, (JOINT_STATE,), bag)
    if not joints:
        raise ValueError(
            f"{bag}: no {mapping.joint_topic} ({JOINT_STATE}) to play (the topic is set in "
            f"{mapping.source}); the bag has {_topics_text(topics)}"
        )
    images = _connections(topics, mapping.image_topic, (COMPRESSED_IMAGE, RAW_IMAGE), bag)
    if not images:
        log.warning(
            "%s: no camera images: no %s in the bag (it has %s); it plays without the camera",
            bag,
            mapping.image_topic,
            _topics_text(topics),
        )
    first_image = None
    if images:
        for connection, _, raw in reader.messages(connections=images):
            try:
                first_image = _jpeg(reader.deserialize(raw, connection.msgtype), connection.msgtype)
                break
            except (AnyReaderError, _Skip):
                continue
    size = None if first_image is None else _image_size(first_image)

    intrinsics, why_not = None, f"{mapping.source} names no camera_info topic"
    info_topic = mapping.camera_info_topic
    if info_topic is not None:
        why_not = f"the bag has no {info_topic}"
        infos = _connections(topics, info_topic, (CAMERA_INFO,), bag)
        first_info = _first(reader, infos) if infos else None
        if first_info is not None:
            try:
                intrinsics = _camera_info_intrinsics(first_info[1])
            except ValueError as exc:
                raise ValueError(
                    f"{bag}: {info_topic}: {exc}; leave info_topic out of {mapping.source} to "
                    "play it with assets/camera.toml"
                ) from None
            why_not = f"{info_topic} holds no calibration (K is zero)"
    if intrinsics is not None:
        source = f"the bag's {info_topic}"
        if size is not None and size != (intrinsics.width_px, intrinsics.height_px):
            log.warning(
                "%s: %s is for %d x %d pixels, the images are %d x %d: the camera's overlays "
                "will be off",
                bag,
                info_topic,
                intrinsics.width_px,
                intrinsics.height_px,
                *size,
            )
    else:
        intrinsics = load_intrinsics()
        source = "assets/camera.toml"
        if size is not None and size != (intrinsics.width_px, intrinsics.height_px):
            # the same camera at another resolution: its focal length and centre scale with it
            sx, sy = size[0] / intrinsics.width_px, size[1] / intrinsics.height_px
            intrinsics = replace(
                intrinsics,
                width_px=size[0],
                height_px=size[1],
                fx_px=intrinsics.fx_px * sx,
                fy_px=intrinsics.fy_px * sy,
                cx_px=intrinsics.cx_px * sx,
                cy_px=intrinsics.cy_px * sy,
            )
            source += f" scaled to the images' {size[0]} x {size[1]}"
        log.warning("%s: %s: the camera's intrinsics are %s", bag, why_not, source)
    return _Plan(joints, images, intrinsics, source)


def _write(
    reader: AnyReader,
    plan: _Plan,
    bag: Path,
    path: Path,
    mapping: Ros2Mapping,
    estimator: JointEstimator,
) -> dict:
    frames = _Frames(estimator, mapping)
    order = _TimeOrder()
    skipped: Counter[str] = Counter()
    counts = {"frames": 0, "images": 0}
    calibrated = False
    with SessionWriter(
        path,
        exclusive=True,
        robot=estimator.robot.name,
        attachment="",
        urdf=(repo_root() / ROBOT_URDF).read_bytes(),
        extra_metadata={"simulated": "false", "imported_from": f"ROS 2 bag {bag.name}"},
    ) as writer:

        def write(time_ns: int, item: tuple[Any, Any]) -> None:
            nonlocal calibrated
            connection, message = item
            if not calibrated:  # before the first image: the console reads it first
                writer.add_calibration(time_ns, plan.intrinsics)
                calibrated = True
            try:
                if connection.msgtype == JOINT_STATE:
                    frame = frames.frame(time_ns, message)
                    writer.add_serial(time_ns, encode_frame(frame))
                    writer.add_joint_state(time_ns, estimator.estimate(frame))
                    counts["frames"] += 1
                else:
                    writer.add_image(time_ns, _jpeg(message, connection.msgtype))
                    counts["images"] += 1
            except _Skip as why:
                skipped[f"{connection.topic}: {why}"] += 1

        wanted = plan.joint_connections + plan.image_connections
        for connection, log_ns, raw in reader.messages(connections=wanted):
            try:
                message = reader.deserialize(raw, connection.msgtype)
            except AnyReaderError:
                skipped[f"{connection.topic}: a message that does not decode"] += 1
                continue
            time_ns = log_ns
            if mapping.time_source == "header":
                stamp_ns = _stamp_ns(message)
                time_ns = stamp_ns if stamp_ns > 0 else log_ns
            if not order.add(time_ns, (connection, message)):
                late = f"stamped over {REORDER_NS / 1e9:g} s before one written already"
                skipped[f"{connection.topic}: {late}"] += 1
                continue
            for item in order.due():
                write(*item)
        for item in order.rest():
            write(*item)
        if counts["frames"] == 0:
            raise ValueError(_no_frames(bag, mapping, skipped, frames.names_seen))
    if writer.failure is not None:  # the file's last bytes did not reach the disk
        raise writer.failure
    return {**counts, "skipped": dict(skipped), "intrinsics": plan.intrinsics_from}


def _no_frames(
    bag: Path, mapping: Ros2Mapping, skipped: Counter[str], names_seen: tuple[str, ...] | None
) -> str:
    """Why no message of the joint-state topic could be played, for the error."""
    topic = mapping.joint_topic
    prefix = f"{topic}: "
    why = [f"{n} {r.removeprefix(prefix)}" for r, n in skipped.items() if r.startswith(prefix)]
    text = f"{bag}: no usable message on {topic}: " + ("; ".join(why) or "the topic is empty")
    if names_seen is not None:
        ours = ", ".join(f"{j} = {n!r}" for j, n in zip(JOINT_NAMES, mapping.joint_names))
        text += (
            f". Its JointState names are {list(names_seen)}; {mapping.source} "
            f"[joint_states.names] has {ours}"
        )
    return text


def import_ros2_bag(
    bag: Path, out: Path, mapping: Ros2Mapping, *, estimator: JointEstimator | None = None
) -> dict:
    """Write the console recording ``out`` from the ROS 2 bag ``bag`` (a rosbag2 folder, or its
    .mcap or .db3 storage file); the counts: frames, images, skipped (per reason) and where the
    camera's intrinsics came from.

    ``estimator`` must be the one the console decodes the frames with (default: assets/'s robot
    and calibration, as ``demo`` loads them). ValueError where the bag cannot be read, has no
    ``mapping.joint_topic`` or no usable message on it; OSError where ``out`` cannot be written.
    ``out`` appears whole or not at all: it is written under a temporary name beside it and
    renamed when finished.
    """
    if estimator is None:
        robot = load_robot()
        estimator = JointEstimator(robot, load_calibration(robot))
    if bag.is_file() and bag.suffix not in (".mcap", ".db3"):
        # rosbags takes a storage file by its suffix
        raise ValueError(f"{bag}: a ROS 2 bag file is named .mcap or .db3 (or give its folder)")
    # beside ``out`` (a rename within one file system is whole or nothing), hidden, and a name
    # of its own: another import to the same ``out`` writes its own
    part = out.with_name(f".{out.name}.{os.getpid()}.{secrets.token_hex(4)}.part")
    log.info("%s: importing the ROS 2 bag as a recording (%s)", bag, mapping.source)
    try:
        try:
            with AnyReader([bag], default_typestore=_TYPES) as reader:
                counts = _write(reader, _plan(reader, bag, mapping), bag, part, mapping, estimator)
        except (AnyReaderError, ReaderError) as exc:
            raise ValueError(f"{bag}: not a ROS 2 bag rosbags reads: {exc}") from None
        os.replace(part, out)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    log.info(
        "%s: imported as a recording: %d sensor frames, %d images%s",
        bag,
        counts["frames"],
        counts["images"],
        "".join(f"; skipped {n} {reason}" for reason, n in counts["skipped"].items()),
    )
    return counts


__all__ = [
    "Ros2Mapping",
    "import_ros2_bag",
    "is_ros2_bag",
    "load_ros2_mapping",
]
