"""A recording as a ROS 2 bag (profile ros2, CDR, MCAP storage), written with ``rosbags``: no ROS
install needed, and ``ros2 bag play`` and RViz take it.

The raw camera frames and the console's reading of the serial stream (console.recording.derive),
in ROS's standard messages:

- ``/joint_states`` (sensor_msgs/JointState) at the sensor's rate, by the URDF's joint names;
- ``/tf`` (tf2_msgs/TFMessage) at the sensor's rate: ``world`` -> ``base_link`` (the base
  driving up), the arm's links from the joints, the camera as measured and the attachment's
  {T} once it is seen (derive.moving_frames); ``/tf_static`` (latched) the frames fixed on the
  robot: ``hitch_docking_spot`` {W}, ``reference_tag`` {R}, ``camera`` (the body, as mounted)
  and ``camera_optical`` {C} (REP-103; derive.fixed_frames);
- ``/robot_description`` (std_msgs/String, latched): the robot's URDF;
- ``/camera/image/compressed`` (sensor_msgs/CompressedImage) and ``/camera/camera_info``
  (sensor_msgs/CameraInfo), frame ``camera_optical``;
- ``/attachment/pose`` (geometry_msgs/PoseStamped): {T} in {W} as the camera gave it;
- ``/guidance/markers`` (visualization_msgs/MarkerArray) at the panel's 10 Hz: the guidance's
  shapes in the console's colours (console/view/guidance_geometry.py);
- ``/guidance/stage`` (std_msgs/String): the stage and its instruction, on each change.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from console.camera.intrinsics import CameraIntrinsics
from console.config import ConsoleConfigs
from console.core.directions import Closeness
from console.core.model import JOINT_NAMES, Attachment, RobotModel
from console.description.build import ROBOT_URDF, repo_root
from console.description.urdf import (
    CAMERA_OPTICAL_LINK,
    HITCH_LINK,
)
from console.recording import encoding, schemas
from console.recording.derive import (
    WORLD,
    ConsoleReading,
    DerivedTick,
    camera_of,
    fixed_frames,
    moving_frames,
)
from console.recording.index import messages, open_index
from console.view.guidance_geometry import (
    GREY_RGB,
    PATH_RGB,
    SPHERE_RADIUS_M,
    TARGET_RGB,
    TEE_MARKER_RGB,
    TURN_RGB,
    WIREFRAME_RGB,
    GuidanceGeometry,
    tee_marker,
)

TYPES = get_typestore(Stores.ROS2_HUMBLE)
LINE_WIDTH_M = 0.03
# the topics a late subscriber must still get (ROS's latched topics)
_LATCHED = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)

_msg = TYPES.types
Header, Time = _msg["std_msgs/msg/Header"], _msg["builtin_interfaces/msg/Time"]
Duration = _msg["builtin_interfaces/msg/Duration"]
String = _msg["std_msgs/msg/String"]
ColorRGBA = _msg["std_msgs/msg/ColorRGBA"]
Vector3, Point, Quaternion = (
    _msg["geometry_msgs/msg/Vector3"],
    _msg["geometry_msgs/msg/Point"],
    _msg["geometry_msgs/msg/Quaternion"],
)
Pose, PoseStamped = _msg["geometry_msgs/msg/Pose"], _msg["geometry_msgs/msg/PoseStamped"]
Transform, TransformStamped = (
    _msg["geometry_msgs/msg/Transform"],
    _msg["geometry_msgs/msg/TransformStamped"],
)
TFMessage = _msg["tf2_msgs/msg/TFMessage"]
JointState = _msg["sensor_msgs/msg/JointState"]
CompressedImage = _msg["sensor_msgs/msg/CompressedImage"]
CameraInfo, RegionOfInterest = (
    _msg["sensor_msgs/msg/CameraInfo"],
    _msg["sensor_msgs/msg/RegionOfInterest"],
)
Marker, MarkerArray = (
    _msg["visualization_msgs/msg/Marker"],
    _msg["visualization_msgs/msg/MarkerArray"],
)
MeshFile = _msg["visualization_msgs/msg/MeshFile"]


def _header(time_ns: int, frame_id: str = "") -> Header:
    return Header(
        stamp=Time(sec=time_ns // 1_000_000_000, nanosec=time_ns % 1_000_000_000), frame_id=frame_id
    )


def _quaternion(rotation: np.ndarray) -> Quaternion:
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _transform(time_ns: int, parent: str, child: str, T: np.ndarray) -> TransformStamped:
    x, y, z = map(float, T[:3, 3])
    return TransformStamped(
        header=_header(time_ns, parent),
        child_frame_id=child,
        transform=Transform(translation=Vector3(x=x, y=y, z=z), rotation=_quaternion(T[:3, :3])),
    )


def _pose(T: np.ndarray) -> Pose:
    x, y, z = map(float, T[:3, 3])
    return Pose(position=Point(x=x, y=y, z=z), orientation=_quaternion(T[:3, :3]))


def static_transforms(time_ns: int, robot: RobotModel) -> TFMessage:
    """The frames fixed on the robot: {W}, {R} and {C} (as mounted) on their links."""
    return TFMessage(transforms=[_transform(time_ns, *frame) for frame in fixed_frames(robot)])


def moving_transforms(
    tick: DerivedTick, attachments: dict[str, Attachment], shown: str | None
) -> TFMessage:
    """The frames that move at this tick (console.recording.derive.moving_frames)."""
    frames = moving_frames(tick, attachments, shown)
    return TFMessage(transforms=[_transform(tick.time_ns, *frame) for frame in frames])


def joint_state(tick: DerivedTick) -> JointState:
    valid = [(n, a) for n, a in zip(JOINT_NAMES, tick.joints.joints_rad) if math.isfinite(a)]
    return JointState(
        header=_header(tick.time_ns),
        name=[n for n, _ in valid],
        position=np.array([a for _, a in valid], dtype=np.float64),
        velocity=np.array([], dtype=np.float64),
        effort=np.array([], dtype=np.float64),
    )


def distortion(camera: CameraIntrinsics) -> tuple[str, np.ndarray]:
    """ROS's name for OpenCV's lens model and its coefficients: 5 (k1, k2, p1, p2, k3) are
    plumb_bob, 8 rational_polynomial; 4 are plumb_bob with k3 = 0."""
    d = np.array(camera.distortion_coefficients, dtype=np.float64)
    if len(d) > 5:
        return "rational_polynomial", np.pad(d, (0, max(0, 8 - len(d))))[:8]
    return "plumb_bob", np.pad(d, (0, 5 - len(d)))


def camera_info(time_ns: int, camera: CameraIntrinsics) -> CameraInfo:
    k = camera.matrix
    model, d = distortion(camera)
    return CameraInfo(
        header=_header(time_ns, CAMERA_OPTICAL_LINK),
        height=camera.height_px,
        width=camera.width_px,
        distortion_model=model,
        d=d,
        k=k.ravel().astype(np.float64),
        r=np.eye(3).ravel(),
        p=np.c_[k, np.zeros(3)].ravel().astype(np.float64),
        binning_x=0,
        binning_y=0,
        roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def _colour(rgb: tuple[int, int, int]) -> ColorRGBA:
    r, g, b = (c / 255.0 for c in rgb)
    return ColorRGBA(r=r, g=g, b=b, a=1.0)


def _marker(time_ns: int, ns: str, kind: int, action: int, **fields) -> Marker:
    defaults = dict(
        header=_header(time_ns, WORLD),
        ns=ns,
        id=0,
        type=kind,
        action=action,
        pose=_pose(np.eye(4)),
        scale=Vector3(x=LINE_WIDTH_M, y=LINE_WIDTH_M, z=LINE_WIDTH_M),
        color=ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0),
        lifetime=Duration(sec=0, nanosec=0),
        frame_locked=False,
        points=[],
        colors=[],
        texture_resource="",
        texture=CompressedImage(header=_header(time_ns), format="", data=np.array([], np.uint8)),
        uv_coordinates=[],
        text="",
        mesh_resource="",
        mesh_file=MeshFile(filename="", data=np.array([], np.uint8)),
        mesh_use_embedded_materials=False,
    )
    defaults.update(fields)
    return Marker(**defaults)


def guidance_markers(g: GuidanceGeometry, time_ns: int) -> MarkerArray:
    """The guidance as markers, a full set each time: a shape not drawn now is deleted."""
    live = g.live

    def shown(rgb):  # greyed while held, as the console draws it
        return rgb if live else GREY_RGB

    wireframe_rgb = TARGET_RGB[Closeness.ON_TARGET] if g.parked and live else WIREFRAME_RGB
    post = None if g.tee_m is None else np.concatenate(tee_marker(g.tee_m))
    lines = {
        "wireframe": (g.wireframe, shown(wireframe_rgb)),
        "turn": (g.turn, shown(TURN_RGB)),
        **{f"path/{name}": (g.paths[name], shown(rgb)) for name, rgb in PATH_RGB.items()},
        "ring3": (g.rings[0], g.sphere_rgb(0)),
        "ring4": (g.rings[1], g.sphere_rgb(1)),
        "tee_marker": (post, shown(TEE_MARKER_RGB)),
    }
    markers = []
    for ns, (segments, rgb) in lines.items():
        if segments is None:
            markers.append(_marker(time_ns, f"guidance/{ns}", Marker.LINE_LIST, Marker.DELETE))
            continue
        points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in segments.reshape(-1, 3)]
        markers.append(
            _marker(
                time_ns,
                f"guidance/{ns}",
                Marker.LINE_LIST,
                Marker.ADD,
                points=points,
                color=_colour(rgb),
            )
        )
    for k in range(2):
        ns = f"guidance/joint{k + 3}_target"
        if g.spheres_m is None:
            markers.append(_marker(time_ns, ns, Marker.SPHERE, Marker.DELETE))
            continue
        T = np.eye(4)
        T[:3, 3] = g.spheres_m[k]
        d = 2 * SPHERE_RADIUS_M
        markers.append(
            _marker(
                time_ns,
                ns,
                Marker.SPHERE,
                Marker.ADD,
                pose=_pose(T),
                scale=Vector3(x=d, y=d, z=d),
                color=_colour(g.sphere_rgb(k)),
            )
        )
    return MarkerArray(markers=markers)


def _connections(writer: Writer) -> dict:
    topics = {
        "/joint_states": ("sensor_msgs/msg/JointState", ()),
        "/tf": ("tf2_msgs/msg/TFMessage", ()),
        "/tf_static": ("tf2_msgs/msg/TFMessage", (_LATCHED,)),
        "/robot_description": ("std_msgs/msg/String", (_LATCHED,)),
        "/camera/image/compressed": ("sensor_msgs/msg/CompressedImage", ()),
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", ()),
        "/attachment/pose": ("geometry_msgs/msg/PoseStamped", ()),
        "/guidance/markers": ("visualization_msgs/msg/MarkerArray", ()),
        "/guidance/stage": ("std_msgs/msg/String", ()),
    }
    return {
        topic: (
            writer.add_connection(topic, msgtype, typestore=TYPES, offered_qos_profiles=qos),
            msgtype,
        )
        for topic, (msgtype, qos) in topics.items()
    }


def export_ros2(source: Path, out: Path, configs: ConsoleConfigs) -> dict[str, int]:
    """Write the ROS 2 bag folder ``out`` (which must not exist) from ``source``; counts per
    topic. A failure removes the folder again."""
    index = open_index(source)
    camera = camera_of(index)
    reading = ConsoleReading(index, configs)  # ValueError here: nothing written
    try:
        return _write_ros2(index, camera, reading, out, configs)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise


def _write_ros2(
    index, camera: CameraIntrinsics, reading: ConsoleReading, out: Path, configs: ConsoleConfigs
) -> dict[str, int]:
    robot = configs.robot
    counts: dict[str, int] = {}
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    with writer, index.path.open("rb") as f:
        connections = _connections(writer)

        def write(topic: str, time_ns: int, message) -> None:
            connection, msgtype = connections[topic]
            writer.write(connection, time_ns, TYPES.serialize_cdr(message, msgtype))
            counts[topic] = counts.get(topic, 0) + 1

        start = index.start_ns
        write("/robot_description", start, String(data=(repo_root() / ROBOT_URDF).read_text()))
        write("/tf_static", start, static_transforms(start, robot))
        write("/camera/camera_info", start, camera_info(start, camera))
        topics = [schemas.SERIAL, schemas.IMAGE, schemas.ATTACHMENT_POSE]
        for item in messages(f, index, topics):
            t = item.log_time_ns
            if item.topic == schemas.IMAGE:
                try:
                    jpeg = encoding.image_jpeg(item.encoding, item.data)
                except ValueError:
                    jpeg = None  # the console's reading skips it too, with a log line
                if jpeg is not None:
                    image = CompressedImage(
                        header=_header(t, CAMERA_OPTICAL_LINK),
                        format="jpeg",
                        data=np.frombuffer(jpeg, dtype=np.uint8),
                    )
                    write("/camera/image/compressed", t, image)
                    write("/camera/camera_info", t, camera_info(t, camera))
            elif item.topic == schemas.ATTACHMENT_POSE:
                pose = encoding.json_message(item.data)["pose"]
                p, q = pose["position"], pose["orientation"]
                write(
                    "/attachment/pose",
                    t,
                    PoseStamped(
                        header=_header(t, HITCH_LINK),
                        pose=Pose(
                            position=Point(x=p["x"], y=p["y"], z=p["z"]),
                            orientation=Quaternion(x=q["x"], y=q["y"], z=q["z"], w=q["w"]),
                        ),
                    ),
                )
            for shown in reading.feed(item):
                tick = shown.tick
                if tick.fresh:
                    write("/joint_states", tick.time_ns, joint_state(tick))
                    tf = moving_transforms(tick, configs.attachments, shown.attachment)
                    write("/tf", tick.time_ns, tf)
                if shown.said_changed:
                    guidance = tick.state.guidance
                    said = f"{guidance.stage.value}: {guidance.instruction}"
                    if not guidance.live and guidance.why_not_live:
                        said += f" (guidance paused: {guidance.why_not_live})"
                    write("/guidance/stage", tick.time_ns, String(data=said))
                if shown.guidance is not None:
                    markers = guidance_markers(shown.guidance, tick.time_ns)
                    write("/guidance/markers", tick.time_ns, markers)
    return counts
