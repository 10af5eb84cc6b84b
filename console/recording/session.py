"""Write and read session recordings: MCAP through the ``mcap`` package, JSON messages, zstd chunks.

Chunks are small (32 KiB before compression: a few seconds of serial bytes,
or one camera image) and flushed to the file as they complete, so a crash
loses little; the reader reads record by record and stops at a cut-off end,
so such a file still plays up to the cut.
"""

from __future__ import annotations

import base64
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC, Writer
from scipy.spatial.transform import Rotation

from console import __version__
from console.camera.intrinsics import CameraIntrinsics
from console.core.model import JOINT_NAMES
from console.core.sensing import JointState
from console.recording import schemas

CHUNK_BYTES = 32 * 1024  # small chunks: each reaches the file soon (crash safety)
FLUSH_EVERY_NS = 500_000_000  # write what is buffered to the file at least this often (log time)


def _quaternion(rotation: np.ndarray) -> dict:
    """x, y, z, w of a rotation matrix, as Foxglove's schemas hold it."""
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


class SessionWriter:
    """One recording: the ``add_*`` methods in time order, then ``finish()`` (or ``with``)."""

    def __init__(
        self,
        path: Path,
        *,
        robot: str,
        attachment: str,
        urdf: bytes | None = None,
        extra_metadata: dict[str, str] | None = None,
    ) -> None:
        self.path = path
        self._file = path.open("wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library=f"demolition-console {__version__}")
        self._channels = {}
        for topic in schemas.SCHEMAS:
            schema_id = self._writer.register_schema(
                schemas.SCHEMAS[topic][0], "jsonschema", schemas.schema_bytes(topic)
            )
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        self._writer.add_metadata(
            "session",
            {
                "robot": robot,
                "attachment": attachment,
                "software": f"demolition-console {__version__}",
                **(extra_metadata or {}),
            },
        )
        if urdf is not None:
            self._writer.add_attachment(0, 0, "demolition_robot.urdf", "application/xml", urdf)
        self._sequence: dict[str, int] = defaultdict(int)
        self._flushed_ns = 0
        self._finished = False

    def _add(self, topic: str, time_ns: int, message: dict) -> None:
        self._writer.add_message(
            self._channels[topic],
            time_ns,
            json.dumps(message).encode(),
            time_ns,
            self._sequence[topic],
        )
        self._sequence[topic] += 1
        if time_ns - self._flushed_ns >= FLUSH_EVERY_NS:
            self._file.flush()  # the chunks completed so far reach the OS
            self._flushed_ns = time_ns

    def add_serial(self, time_ns: int, data: bytes) -> None:
        self._add(schemas.SERIAL, time_ns, {"data": base64.b64encode(data).decode()})

    def add_image(self, time_ns: int, jpeg: bytes, frame_id: str = "camera") -> None:
        self._add(
            schemas.IMAGE,
            time_ns,
            {
                "timestamp": schemas.stamp(time_ns),
                "frame_id": frame_id,
                "data": base64.b64encode(jpeg).decode(),
                "format": "jpeg",
            },
        )

    def add_calibration(
        self, time_ns: int, camera: CameraIntrinsics, frame_id: str = "camera"
    ) -> None:
        k = camera.matrix
        self._add(
            schemas.CALIBRATION,
            time_ns,
            {
                "timestamp": schemas.stamp(time_ns),
                "frame_id": frame_id,
                "width": camera.width_px,
                "height": camera.height_px,
                "distortion_model": "plumb_bob",
                "D": list(camera.distortion_coefficients),
                "K": k.ravel().tolist(),
                "R": np.eye(3).ravel().tolist(),
                "P": np.c_[k, np.zeros(3)].ravel().tolist(),
            },
        )

    def add_joint_state(self, time_ns: int, state: JointState) -> None:
        self._add(
            schemas.JOINTS,
            time_ns,
            {
                "timestamp": schemas.stamp(time_ns),
                "sequence": state.sequence,
                "name": list(JOINT_NAMES),
                "position_rad": [None if math.isnan(a) else a for a in state.joints_rad],
                "valid": list(state.valid),
                "cylinder_length_m": list(state.cylinder_length_m),
                "contact_closed": state.contact_closed,
                "lock_engaged": state.lock_engaged,
                "problems": list(state.problems),
            },
        )

    def add_transforms(self, time_ns: int, transforms: list[tuple[str, str, np.ndarray]]) -> None:
        """(parent frame, child frame, T_parent_child) each."""
        self._add(
            schemas.TRANSFORMS,
            time_ns,
            {
                "transforms": [
                    {
                        "timestamp": schemas.stamp(time_ns),
                        "parent_frame_id": parent,
                        "child_frame_id": child,
                        "translation": dict(zip("xyz", map(float, T_parent_child[:3, 3]))),
                        "rotation": _quaternion(T_parent_child[:3, :3]),
                    }
                    for parent, child, T_parent_child in transforms
                ]
            },
        )

    def add_attachment_pose(
        self, time_ns: int, T_hitch_tee: np.ndarray, frame_id: str = "hitch_docking_spot"
    ) -> None:
        """{T} in {W} (``frame_id``, the URDF's hitch_docking_spot), as the camera gives it."""
        self._add(
            schemas.ATTACHMENT_POSE,
            time_ns,
            {
                "timestamp": schemas.stamp(time_ns),
                "frame_id": frame_id,
                "pose": {
                    "position": dict(zip("xyz", map(float, T_hitch_tee[:3, 3]))),
                    "orientation": _quaternion(T_hitch_tee[:3, :3]),
                },
            },
        )

    def finish(self) -> None:
        if not self._finished:
            self._finished = True
            self._writer.finish()  # the summary and the index: a finished file seeks
            self._file.close()

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *_exc) -> None:
        self.finish()


@dataclass
class Session:
    """A recording read back: per topic, (log time ns, message) in time order."""

    messages: dict[str, list[tuple[int, dict]]] = field(default_factory=lambda: defaultdict(list))
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = False  # False: the file was cut off (a crash); what came before is all here

    @property
    def serial(self) -> list[tuple[int, bytes]]:
        return [(t, base64.b64decode(m["data"])) for t, m in self.messages[schemas.SERIAL]]

    @property
    def images(self) -> list[tuple[int, bytes]]:
        return [(t, base64.b64decode(m["data"])) for t, m in self.messages[schemas.IMAGE]]

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        """The camera's intrinsics as the recording's first calibration message holds them (None:
        it has none); KeyError, IndexError or TypeError where that message is malformed."""
        calibrations = self.messages[schemas.CALIBRATION]
        if not calibrations:
            return None
        c = calibrations[0][1]
        k = c["K"]
        return CameraIntrinsics(c["width"], c["height"], k[0], k[4], k[2], k[5], tuple(c["D"]))

    @property
    def start_ns(self) -> int:
        times = [m[0][0] for m in self.messages.values() if m]
        return min(times) if times else 0


def recording_problem(path: Path) -> str | None:
    """Why ``path`` cannot be a recording, from its first bytes (None: it opens as an MCAP file
    does): checked before a console starts serving it."""
    try:
        with path.open("rb") as f:
            head = f.read(len(MCAP0_MAGIC))
    except OSError as exc:
        return f"cannot read {path}: {exc.strerror or exc}"
    if head != MCAP0_MAGIC:
        return f"{path} is not a recording: an MCAP file (from record or simulate) starts otherwise"
    return None


def read_session(path: Path) -> Session:
    """Read every record up to the end of the file, or up to where it was cut off."""
    session = Session()
    channels: dict[int, str] = {}
    with path.open("rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                kind = type(record).__name__
                if kind == "Channel":
                    channels[record.id] = record.topic
                elif kind == "Message" and record.channel_id in channels:
                    session.messages[channels[record.channel_id]].append(
                        (record.log_time, json.loads(record.data))
                    )
                elif kind == "Metadata":
                    session.metadata[record.name] = dict(record.metadata)
                elif kind == "Attachment":
                    session.attachments[record.name] = bytes(record.data)
                elif kind == "Footer":
                    session.complete = True
        except Exception:  # a cut-off record or chunk: keep what was whole
            session.complete = False
    for items in session.messages.values():
        items.sort(key=lambda item: item[0])
    return session
