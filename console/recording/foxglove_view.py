"""A recording as Foxglove shows it: the console's own reading of it (console.recording.derive)
written as Foxglove's messages beside the raw data, so the file opened in Foxglove shows what the
console showed.

The topics, all in protobuf with Foxglove's schemas (foxglove-schemas-protobuf) unless said:

- ``/tf`` (foxglove.FrameTransforms) at the sensor's rate: ``world`` (the floor under the
  attachment at rest, the console's own world) -> ``base_link`` (the base driving up), every
  link of the URDF from the joints, ``hitch_docking_spot`` {W}, ``reference_tag`` {R},
  ``camera`` {C} and the attachment's {T} (``<name>_tee``), so every message's ``frame_id``
  resolves;
- ``/joint_states`` (foxglove.JointStates) at the sensor's rate, by the URDF's joint names;
- ``/scene/models`` (foxglove.SceneUpdate), once: the robot's and the attachment's meshes (the
  URDF's, as glTF), each locked to its link's frame: the robot moves with ``/tf``, no URDF needed;
- ``/guidance/scene`` (foxglove.SceneUpdate) at the panel's 10 Hz: the assistance wireframe, the
  joint 3/4 targets, the paths, the joint-4 turn and {T}'s marker in the console's colours, grey
  while held (console/view/guidance_geometry.py: the shapes the console's view draws);
- ``/guidance/log`` (foxglove.Log): the stage, its instruction and whether the guidance is live,
  each time one changes;
- ``/guidance/numbers`` (JSON, console.GuidanceNumbers) at 10 Hz: the stage's numbers, for plots.

The raw topics are copied as they are; the recording's own ``/tf`` (the arm's links at the
camera's rate) gives way to the complete one. Replaying the file in the console reads only the
raw topics.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointState_pb2 import JointState as FoxgloveJoint
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.ModelPrimitive_pb2 import ModelPrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message
from mcap.writer import Writer
from scipy.spatial.transform import Rotation

from console import __version__
from console.config import ConsoleConfigs
from console.core.directions import Closeness
from console.core.model import JOINT_NAMES, Attachment, RobotModel
from console.core.stages import Stage
from console.description.build import (
    ROBOT_URDF,
    attachment_urdf_path,
    package_path,
    repo_root,
)
from console.description.urdf import (
    CAMERA_OPTICAL_LINK,
    attachment_frames,
)
from console.recording import encoding, schemas
from console.recording.derive import (
    WORLD,
    ConsoleReading,
    DerivedTick,
    ShownTick,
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

TF = "/tf"
JOINT_STATES = "/joint_states"
MODELS = "/scene/models"
GUIDANCE = "/guidance/scene"
GUIDANCE_LOG = "/guidance/log"
GUIDANCE_NUMBERS = "/guidance/numbers"
LINE_THICKNESS_PX = 3.0

NUMBERS_SCHEMA = {
    "type": "object",
    "title": "console.GuidanceNumbers",
    "description": "The stage's numbers as the console's panel shows them (SI units)",
    "properties": {
        "timestamp": {"type": "object"},
        "stage": {"type": "string"},
        "live": {"type": "boolean"},
        "why_not_live": {"type": ["string", "null"]},
        "instruction": {"type": "string"},
        "moves": {"type": "array", "items": {"type": "string"}},
        "base_offsets_m_m_rad": {"type": ["array", "null"], "items": {"type": "number"}},
        "sphere_errors_m": {"type": ["array", "null"], "items": {"type": "number"}},
        "hitch_tee_distance_m": {"type": ["number", "null"]},
        "angle_left_rad": {"type": ["number", "null"]},
        "collision_margin_m": {"type": ["number", "null"]},
        "error": {
            "type": ["object", "null"],
            "description": "the stage's main error, the light bar's: amount and tolerance in "
            "unit (m or rad), way +1/-1 (the control's increasing or decreasing word)",
            "properties": {
                "name": {"type": "string"},
                "amount": {"type": "number"},
                "unit": {"type": "string"},
                "tolerance": {"type": "number"},
                "way": {"type": "number"},
                "closeness": {"type": "string"},
            },
        },
    },
}


def _quaternion(rotation: np.ndarray) -> Quaternion:
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _pose(T: np.ndarray) -> Pose:
    return Pose(
        position=Vector3(**dict(zip("xyz", map(float, T[:3, 3])))),
        orientation=_quaternion(T[:3, :3]),
    )


def _at(point: np.ndarray) -> Pose:
    """A pose with no rotation (the guidance's shapes are in the world's axes): scipy's
    conversion skipped, ten times a second on the live bridge."""
    return Pose(
        position=Vector3(**dict(zip("xyz", map(float, point)))),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )


def _colour(rgb: tuple[int, int, int] | tuple[float, ...], alpha: float = 1.0) -> Color:
    if all(isinstance(c, int) for c in rgb):
        r, g, b = (c / 255.0 for c in rgb)
    else:
        r, g, b = rgb[:3]
        alpha = rgb[3] if len(rgb) > 3 else alpha
    return Color(r=r, g=g, b=b, a=alpha)


def _transform(
    time_ns: int, parent: str, child: str, T_parent_child: np.ndarray, xyzw: np.ndarray
) -> FrameTransform:
    frame = FrameTransform(
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(**dict(zip("xyz", map(float, T_parent_child[:3, 3])))),
        rotation=Quaternion(**dict(zip("xyzw", map(float, xyzw)))),
    )
    frame.timestamp.FromNanoseconds(time_ns)
    return frame


def frame_transforms(
    tick: DerivedTick, robot: RobotModel, attachments: dict[str, Attachment], shown: str | None
) -> FrameTransforms:
    """The whole tree at this tick (console.recording.derive: the frames fixed on the robot and
    the ones that move), so that every message's frame id resolves at every moment."""
    frames = fixed_frames(robot) + moving_frames(tick, attachments, shown)
    # all the rotations in one call: scipy's per-call checks are most of the cost one by one
    # (the live bridge builds this at every sensor frame)
    quaternions = Rotation.from_matrix(np.stack([T[:3, :3] for _, _, T in frames])).as_quat()
    return FrameTransforms(
        transforms=[
            _transform(tick.time_ns, *frame, xyzw)
            for frame, xyzw in zip(frames, quaternions, strict=True)
        ]
    )


def joint_states(tick: DerivedTick) -> JointStates:
    """The joints by the URDF's names; an invalid joint is left out (NaN is not a position)."""
    message = JointStates(
        joints=[
            FoxgloveJoint(name=name, position=float(angle))
            for name, angle in zip(JOINT_NAMES, tick.joints.joints_rad)
            if math.isfinite(angle)
        ]
    )
    message.timestamp.FromNanoseconds(tick.time_ns)
    return message


@functools.lru_cache(maxsize=64)
def _glb(mesh_path: Path) -> bytes:
    """A mesh as glTF, converted once per process: the live bridge sends the models to every new
    viewer, and converting takes tens of milliseconds a mesh."""
    return trimesh.load_mesh(mesh_path).export(file_type="glb")


def model_entities(
    urdf_path: Path, time_ns: int, root_frame: str | None = None
) -> list[SceneEntity]:
    """The meshes of a URDF as glTF, one entity per link with visuals, frame-locked: in the link's
    own frame (each in ``/tf``), or, given ``root_frame``, all in that frame (the root link's
    name in ``/tf``), each posed by its link's fixed transform."""
    urdf = yourdfpy.URDF.load(str(urdf_path), load_meshes=False)
    colours = {m.name: tuple(m.color.rgba) for m in urdf.robot.materials if m.color is not None}
    entities = []
    for link in urdf.robot.links:
        T_frame_link = np.eye(4) if root_frame is None else urdf.get_transform(link.name)
        models = []
        for visual in link.visuals:
            mesh = visual.geometry.mesh
            if mesh is None:
                continue
            glb = _glb(package_path(mesh.filename))
            T_link_visual = visual.origin if visual.origin is not None else np.eye(4)
            material = visual.material.name if visual.material else ""
            models.append(
                ModelPrimitive(
                    pose=_pose(T_frame_link @ T_link_visual),
                    scale=Vector3(x=1.0, y=1.0, z=1.0),
                    color=_colour(colours.get(material, (0.7, 0.7, 0.7, 1.0))),
                    override_color=True,
                    media_type="model/gltf-binary",
                    data=glb,
                )
            )
        if not models:
            continue
        entity = SceneEntity(
            frame_id=root_frame or link.name,
            id=f"model/{link.name}",
            frame_locked=True,
            models=models,
        )
        entity.timestamp.FromNanoseconds(time_ns)
        entities.append(entity)
    return entities


def _lines(
    entity_id: str, segments: np.ndarray | None, rgb, live: bool, time_ns: int
) -> SceneEntity | None:
    if segments is None:
        return None
    points = [Point3(x=x, y=y, z=z) for x, y, z in segments.reshape(-1, 3).tolist()]
    entity = SceneEntity(
        frame_id=WORLD,
        id=entity_id,
        lines=[
            LinePrimitive(
                type=LinePrimitive.LINE_LIST,
                pose=_at(np.zeros(3)),
                thickness=LINE_THICKNESS_PX,
                scale_invariant=True,
                points=points,
                color=_colour(rgb if live else GREY_RGB),
            )
        ],
    )
    entity.timestamp.FromNanoseconds(time_ns)
    return entity


def guidance_update(g: GuidanceGeometry, time_ns: int) -> SceneUpdate:
    """The guidance as scene entities: a full set each time (the ones not drawn now deleted), so
    any message shows the tick's guidance on its own."""
    live = g.live
    # green once the base stands in it within the stage's tolerance, as the console draws it
    wireframe_rgb = TARGET_RGB[Closeness.ON_TARGET] if g.parked and live else WIREFRAME_RGB
    candidates = {
        "guidance/wireframe": (g.wireframe, wireframe_rgb),
        "guidance/turn": (g.turn, TURN_RGB),
        **{f"guidance/path/{name}": (g.paths[name], PATH_RGB[name]) for name in PATH_RGB},
        **{f"guidance/ring{k + 3}": (g.rings[k], g.sphere_rgb(k)) for k in range(2)},
    }
    entities, gone = [], []
    for entity_id, (segments, rgb) in candidates.items():
        entity = _lines(entity_id, segments, rgb, live, time_ns)
        (entities.append(entity) if entity is not None else gone.append(entity_id))
    if g.spheres_m is not None:
        for k, centre in enumerate(g.spheres_m):
            entity = SceneEntity(
                frame_id=WORLD,
                id=f"guidance/joint{k + 3}_target",
                spheres=[
                    SpherePrimitive(
                        pose=_at(centre),
                        size=Vector3(**dict.fromkeys("xyz", 2 * SPHERE_RADIUS_M)),
                        color=_colour(g.sphere_rgb(k)),
                    )
                ],
            )
            entity.timestamp.FromNanoseconds(time_ns)
            entities.append(entity)
    else:
        gone += ["guidance/joint3_target", "guidance/joint4_target"]
    if g.tee_m is not None:
        marker = np.concatenate(tee_marker(g.tee_m))
        entities.append(_lines("guidance/tee_marker", marker, TEE_MARKER_RGB, live, time_ns))
    else:
        gone.append("guidance/tee_marker")
    update = SceneUpdate(entities=entities)
    for entity_id in gone:
        deletion = update.deletions.add(type=SceneEntityDeletion.MATCHING_ID, id=entity_id)
        deletion.timestamp.FromNanoseconds(time_ns)
    return update


def guidance_numbers(tick: DerivedTick) -> dict:
    guidance, m = tick.state.guidance, tick.state.guidance.measures
    return {
        "timestamp": schemas.stamp(tick.time_ns),
        "stage": guidance.stage.value,
        "live": guidance.live,
        "why_not_live": guidance.why_not_live,
        "instruction": guidance.instruction,
        "moves": [move.text() for move in guidance.moves],
        # the stage's main error, the panel's light bar (console.core.directions.StageError)
        "error": None
        if guidance.error is None
        else {
            "name": guidance.error.name,
            "amount": guidance.error.amount,
            "unit": guidance.error.unit.value,
            "tolerance": guidance.error.tolerance,
            "way": guidance.error.sign,
            "closeness": guidance.error.closeness.value,
        },
        "base_offsets_m_m_rad": None if m is None else [float(v) for v in m.base_offsets],
        "sphere_errors_m": None if m is None else [float(v) for v in m.sphere_errors_m],
        "hitch_tee_distance_m": None if m is None else float(m.hitch_tee_distance_m),
        "angle_left_rad": None if m is None else float(m.angle_left_rad),
        "collision_margin_m": tick.state.collision_margin_m,
    }


def guidance_log(tick: DerivedTick) -> Log:
    guidance = tick.state.guidance
    if guidance.stage is Stage.DONE:
        text, level = f"{guidance.stage.value}: {guidance.instruction}", Log.INFO
    elif guidance.live:
        text, level = f"{guidance.stage.value}: {guidance.instruction}", Log.INFO
    else:
        why = guidance.why_not_live or "not live"
        text, level = f"{guidance.stage.value}: guidance paused: {why}", Log.WARNING
    log = Log(level=level, message=text, name="console")
    log.timestamp.FromNanoseconds(tick.time_ns)
    return log


@dataclass
class _Channels:
    writer: Writer
    ids: dict[str, int]
    counts: dict[str, int]  # messages written per topic
    sequence: int = 0

    def add(self, topic: str, time_ns: int, message: Message | dict) -> None:
        data = serialized(message)
        self.writer.add_message(self.ids[topic], time_ns, data, time_ns, self.sequence)
        self.sequence += 1
        self.counts[topic] = self.counts.get(topic, 0) + 1


@dataclass(frozen=True)
class TopicSchema:
    """A derived topic's schema as MCAP and the Foxglove SDK take it."""

    topic: str
    schema_name: str
    schema_encoding: str  # "protobuf" or "jsonschema"
    schema_data: bytes
    message_encoding: str  # "protobuf" or "json"


def topic_schemas() -> list[TopicSchema]:
    """The derived topics (the module's docstring) with their schemas."""
    topics = [
        TopicSchema(
            topic,
            message.DESCRIPTOR.full_name,
            encoding.PROTOBUF,
            encoding.file_descriptor_set(message.DESCRIPTOR.file),
            encoding.PROTOBUF,
        )
        for topic, message in (
            (TF, FrameTransforms),
            (JOINT_STATES, JointStates),
            (MODELS, SceneUpdate),
            (GUIDANCE, SceneUpdate),
            (GUIDANCE_LOG, Log),
        )
    ]
    numbers = json.dumps(NUMBERS_SCHEMA).encode()
    topics.append(
        TopicSchema(GUIDANCE_NUMBERS, NUMBERS_SCHEMA["title"], "jsonschema", numbers, encoding.JSON)
    )
    return topics


def serialized(message: Message | dict) -> bytes:
    """A derived topic's message as its channel carries it."""
    if isinstance(message, dict):
        return json.dumps(message).encode()
    return message.SerializeToString()


def _register(writer: Writer) -> dict[str, int]:
    ids = {}
    for t in topic_schemas():
        schema = writer.register_schema(t.schema_name, t.schema_encoding, t.schema_data)
        ids[t.topic] = writer.register_channel(t.topic, t.message_encoding, schema)
    return ids


DERIVED = (TF, JOINT_STATES, MODELS, GUIDANCE, GUIDANCE_LOG, GUIDANCE_NUMBERS)


def attachment_models(attachment: str, time_ns: int) -> list[SceneEntity]:
    """The attachment's meshes, all in its {T} (``<name>_tee`` in ``/tf``)."""
    urdf = repo_root() / attachment_urdf_path(attachment)
    return model_entities(urdf, time_ns, attachment_frames(attachment)["tee"])


def _attachment_update(attachment: str, previous: str | None, time_ns: int) -> SceneUpdate:
    """The attachment the console now draws, in its {T}; the one it drew before gone."""
    update = SceneUpdate(entities=attachment_models(attachment, time_ns))
    if previous is not None:
        update.deletions.add(type=SceneEntityDeletion.MATCHING_ID, id=f"model/{previous}_tee")
    for deletion in update.deletions:
        deletion.timestamp.FromNanoseconds(time_ns)
    return update


Outgoing = tuple[str, int, "Message | dict"]  # (topic, time ns, message)


class ShownMessages:
    """Each tick the console's page showed (derive.ShownTick) as the derived topics' messages:
    the attachment's model when the one drawn changes, the transforms and joints at each sensor
    frame, the stage's words when they change, the guidance at the panel's rate. The export and
    the live bridge (console/foxglove_bridge.py) both write these."""

    def __init__(self, configs: ConsoleConfigs) -> None:
        self.robot, self.attachments = configs.robot, configs.attachments
        self.drawn: str | None = None  # the attachment whose model is in the scene

    def of(self, shown: ShownTick) -> list[Outgoing]:
        tick, t = shown.tick, shown.tick.time_ns
        out: list[Outgoing] = []
        if shown.attachment != self.drawn:  # the console draws an attachment once it is seen
            out.append((MODELS, t, _attachment_update(shown.attachment, self.drawn, t)))
            self.drawn = shown.attachment
        if tick.fresh:
            transforms = frame_transforms(tick, self.robot, self.attachments, self.drawn)
            out += [(TF, t, transforms), (JOINT_STATES, t, joint_states(tick))]
        if shown.said_changed:
            out.append((GUIDANCE_LOG, t, guidance_log(tick)))
        if shown.guidance is not None:
            out.append((GUIDANCE, t, guidance_update(shown.guidance, t)))
            out.append((GUIDANCE_NUMBERS, t, guidance_numbers(tick)))
        return out


def robot_models(time_ns: int) -> SceneUpdate:
    """The robot's meshes, each locked to its link: sent first, and to each new viewer live."""
    return SceneUpdate(entities=model_entities(repo_root() / ROBOT_URDF, time_ns))


# Recordings made before the camera's frames took REP-103's names call {C} "camera", which
# is now the camera's body frame (X forward): their images and calibration are in the optical one.
LEGACY_CAMERA_FRAME = "camera"


def _optical(message_encoding: str, data: bytes) -> bytes:
    try:
        return encoding.renamed_frame(
            message_encoding, data, LEGACY_CAMERA_FRAME, CAMERA_OPTICAL_LINK
        )
    except ValueError:  # copied as it was: the console's reading skips it with a log line
        return data


def export_foxglove(source: Path, out: Path, configs: ConsoleConfigs) -> dict:
    """Write ``out``: ``source``'s raw topics and the console's reading of them (the topics
    above). Returns counts per topic. The file is written beside ``out`` and renamed when whole:
    a failure leaves nothing (and an ``out`` already there as it was)."""
    index = open_index(source)
    reading = ConsoleReading(index, configs)  # ValueError here (no calibration): nothing written
    partial = out.with_name(f".{out.name}.partial")
    try:
        counts = _write_foxglove(index, reading, partial, configs)
        partial.replace(out)
    finally:
        partial.unlink(missing_ok=True)
    return counts


def _write_foxglove(index, reading: ConsoleReading, out: Path, configs: ConsoleConfigs) -> dict:
    counts: dict[str, int] = {}
    with out.open("wb") as f_out, index.path.open("rb") as f_in:
        writer = Writer(f_out)
        writer.start(profile="", library=f"demolition-console {__version__} export")
        copied = {}
        schema_ids = {}
        for channel in index.channels.values():
            if channel.topic in DERIVED:
                continue  # written afresh below (the recording's /tf: the complete tree)
            schema = index.schemas.get(channel.schema_id)
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            copied[channel.topic] = writer.register_channel(
                channel.topic,
                channel.message_encoding,
                schema_ids.get(channel.schema_id, 0),
                dict(channel.metadata),
            )
        channels = _Channels(writer, {**copied, **_register(writer)}, counts)
        for name, values in index.metadata.items():
            if name != "export":
                writer.add_metadata(name, values)
        writer.add_metadata(
            "export",
            {"derived_by": f"demolition-console {__version__}", "from": index.path.name},
        )
        for name, data in index.attachments.items():
            writer.add_attachment(0, 0, name, "application/octet-stream", data)
        channels.add(MODELS, index.start_ns, robot_models(index.start_ns))
        scene = ShownMessages(configs)
        for item in messages(f_in, index, [c.topic for c in index.channels.values()]):
            if item.topic in copied:
                data = item.data
                if item.topic in (schemas.IMAGE, schemas.CALIBRATION):
                    data = _optical(item.encoding, data)
                writer.add_message(copied[item.topic], item.log_time_ns, data, item.log_time_ns)
                counts[item.topic] = counts.get(item.topic, 0) + 1
            for shown in reading.feed(item):
                for topic, time_ns, message in scene.of(shown):
                    channels.add(topic, time_ns, message)
        writer.finish()
    return counts
