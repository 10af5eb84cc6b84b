"""Write and read session recordings: MCAP through the ``mcap`` package, zstd chunks; camera
images in protobuf, the rest in JSON (console.recording.encoding).

The chunk in progress is written to the file every half second of log time
(and whenever it reaches 4 MiB), so a crash or a full disk loses at most
that much; a file cut off so reads up to its last whole chunk
(console.recording.index). A long recording can be split into files by
duration (:class:`SplitSessionWriter`), each a finished, indexed file that
plays on its own.
"""

from __future__ import annotations

import base64
import datetime
import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.writer import MCAP0_MAGIC, Writer
from scipy.spatial.transform import Rotation

from console import __version__
from console.camera.intrinsics import CameraIntrinsics
from console.core.model import JOINT_NAMES
from console.core.sensing import JointState
from console.description.urdf import CAMERA_OPTICAL_LINK
from console.recording import encoding, schemas
from console.recording.index import RecordingError, RecordingIndex, messages, open_index

# a chunk is written when it reaches this size or FLUSH_EVERY_NS of log time, whichever first:
# ~8 chunks a second with a 30 Hz 1280x720 camera, one every half second without
CHUNK_BYTES = 4 * 1024 * 1024
FLUSH_EVERY_NS = 500_000_000  # what a crash or a full disk may lose at most (log time)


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
        exclusive: bool = False,
        extra_topics: dict[str, dict] | None = None,
    ) -> None:
        """``exclusive``: refuse (FileExistsError) to overwrite ``path``. ``extra_topics``: more
        JSON topics (topic -> its JSON schema, titled), written with ``add_json``."""
        self.path = path
        self._file = path.open("xb" if exclusive else "wb")
        self.failure: OSError | None = None  # the write that failed (a full disk): nothing more
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library=f"demolition-console {__version__}")
        self._channels = {}
        for topic in schemas.SCHEMAS:
            schema_id = self._writer.register_schema(
                schemas.SCHEMAS[topic][0], "jsonschema", schemas.schema_bytes(topic)
            )
            self._channels[topic] = self._writer.register_channel(topic, encoding.JSON, schema_id)
        for topic, schema in (extra_topics or {}).items():
            schema_id = self._writer.register_schema(
                schema["title"], "jsonschema", json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(topic, encoding.JSON, schema_id)
        image_schema = self._writer.register_schema(
            encoding.IMAGE_SCHEMA_NAME, "protobuf", encoding.IMAGE_SCHEMA
        )
        self._channels[schemas.IMAGE] = self._writer.register_channel(
            schemas.IMAGE, encoding.PROTOBUF, image_schema
        )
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
        self._add_bytes(topic, time_ns, json.dumps(message).encode())

    def _add_bytes(self, topic: str, time_ns: int, data: bytes) -> None:
        """OSError where the file cannot take it (a full disk): then, and from then on, the file
        ends where its last whole chunk did, readable as a cut-off file is."""
        if self.failure is not None:
            raise self.failure
        try:
            self._writer.add_message(
                self._channels[topic], time_ns, data, time_ns, self._sequence[topic]
            )
            self._sequence[topic] += 1
            if time_ns - self._flushed_ns >= FLUSH_EVERY_NS:
                self._writer.flush()  # the chunk in progress and all before it reach the OS
                self._flushed_ns = time_ns
        except OSError as exc:
            self.failure = exc
            raise

    def add_json(self, topic: str, time_ns: int, message: dict) -> None:
        """A message on one of ``extra_topics``."""
        self._add(topic, time_ns, message)

    def add_serial(self, time_ns: int, data: bytes) -> None:
        self._add(schemas.SERIAL, time_ns, {"data": base64.b64encode(data).decode()})

    def add_image(
        self,
        time_ns: int,
        jpeg: bytes,
        frame_id: str = CAMERA_OPTICAL_LINK,
        taken_ns: int | None = None,
    ) -> None:
        """An image logged at ``time_ns`` (when it came), stamped ``taken_ns`` (when it was
        taken; the log time where not known): a replay matches it with the joints of then."""
        stamp_ns = time_ns if taken_ns is None else taken_ns
        self._add_bytes(schemas.IMAGE, time_ns, encoding.encode_image(stamp_ns, jpeg, frame_id))

    def add_calibration(
        self, time_ns: int, camera: CameraIntrinsics, frame_id: str = CAMERA_OPTICAL_LINK
    ) -> None:
        k, k_dist = camera.matrix, camera.distortion_coefficients
        self._add(
            schemas.CALIBRATION,
            time_ns,
            {
                "timestamp": schemas.stamp(time_ns),
                "frame_id": frame_id,
                "width": camera.width_px,
                "height": camera.height_px,
                # OpenCV's 5 coefficients are ROS's plumb_bob, its 8 rational_polynomial
                "distortion_model": "rational_polynomial" if len(k_dist) > 5 else "plumb_bob",
                "D": list(k_dist),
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
        """The summary and the index written (a finished file seeks), the file closed. After a
        failed write, only closed: the file stays as it was, cut off."""
        if self._finished:
            return
        self._finished = True
        try:
            if self.failure is None:
                self._writer.finish()
        except OSError as exc:
            self.failure = exc
            raise
        finally:
            try:
                self._file.close()
            except OSError as exc:  # the last buffered bytes could not be written either
                self.failure = self.failure or exc

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *_exc) -> None:
        self.finish()


class SplitSessionWriter:
    """A recording in files of ``split_s`` of log time each, as :class:`SessionWriter` takes it:
    each file finished (summary, index) as the next begins, each with the session's metadata and
    the camera's calibration, so it plays on its own. ``out`` names them: ``shift.mcap`` gives
    ``shift_20261216T080000Z.mcap``, ``shift_20261216T083000Z.mcap``, ... (UTC, the log time of
    the file's start), which sort in time."""

    def __init__(self, out: Path, split_s: float, start_ns: int, **writer_kwargs) -> None:
        if not split_s > 0:
            raise ValueError(f"a split is longer than 0 s, not {split_s}")
        self._out, self._split_ns, self._kwargs = out, int(split_s * 1e9), writer_kwargs
        self._calibration: tuple[CameraIntrinsics, str] | None = None
        self.paths: list[Path] = []
        self._open(start_ns)

    def _open(self, start_ns: int) -> None:
        stamp = datetime.datetime.fromtimestamp(start_ns / 1e9, datetime.UTC)
        name = f"{self._out.stem}_{stamp:%Y%m%dT%H%M%S}Z"
        path = self._out.with_name(f"{name}{self._out.suffix}")
        number = 1
        while path.exists() or path in self.paths:  # never over an earlier file
            path, number = self._out.with_name(f"{name}_{number}{self._out.suffix}"), number + 1
        self._writer = SessionWriter(path, exclusive=True, **self._kwargs)
        self._file_start_ns = start_ns
        self.paths.append(path)
        if self._calibration is not None:
            self._writer.add_calibration(start_ns, *self._calibration)

    @property
    def path(self) -> Path:
        """The file being written."""
        return self._writer.path

    def _at(self, time_ns: int) -> SessionWriter:
        if time_ns - self._file_start_ns >= self._split_ns:
            self._writer.finish()
            self._open(
                self._file_start_ns
                + (time_ns - self._file_start_ns) // self._split_ns * self._split_ns
            )
        return self._writer

    def add_serial(self, time_ns: int, data: bytes) -> None:
        self._at(time_ns).add_serial(time_ns, data)

    def add_image(
        self,
        time_ns: int,
        jpeg: bytes,
        frame_id: str = CAMERA_OPTICAL_LINK,
        taken_ns: int | None = None,
    ) -> None:
        self._at(time_ns).add_image(time_ns, jpeg, frame_id, taken_ns)

    def add_calibration(
        self, time_ns: int, camera: CameraIntrinsics, frame_id: str = CAMERA_OPTICAL_LINK
    ) -> None:
        self._calibration = (camera, frame_id)
        self._at(time_ns).add_calibration(time_ns, camera, frame_id)

    def add_joint_state(self, time_ns: int, state: JointState) -> None:
        self._at(time_ns).add_joint_state(time_ns, state)

    def add_transforms(self, time_ns: int, transforms: list[tuple[str, str, np.ndarray]]) -> None:
        self._at(time_ns).add_transforms(time_ns, transforms)

    def add_attachment_pose(
        self, time_ns: int, T_hitch_tee: np.ndarray, frame_id: str = "hitch_docking_spot"
    ) -> None:
        self._at(time_ns).add_attachment_pose(time_ns, T_hitch_tee, frame_id)

    def finish(self) -> None:
        self._writer.finish()

    def __enter__(self) -> SplitSessionWriter:
        return self

    def __exit__(self, *_exc) -> None:
        self.finish()


@dataclass
class Session:
    """A recording read back whole (a short one: tests and tools; the console replays any length
    from the file, console.recording.replay): per topic, (log time ns, message) in time order."""

    messages: dict[str, list[tuple[int, dict]]] = field(default_factory=lambda: defaultdict(list))
    serial: list[tuple[int, bytes]] = field(default_factory=list)
    images: list[tuple[int, bytes]] = field(default_factory=list)  # JPEG each
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = False  # False: the file was cut off (a crash); what came before is all here

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        """The camera's intrinsics as the recording's first calibration message holds them (None:
        it has none); KeyError, IndexError or TypeError where that message is malformed."""
        calibrations = self.messages[schemas.CALIBRATION]
        return intrinsics_of(calibrations[0][1]) if calibrations else None

    @property
    def start_ns(self) -> int:
        times = [m[0][0] for m in self.messages.values() if m]
        times += [m[0][0] for m in (self.serial, self.images) if m]
        return min(times) if times else 0


def intrinsics_of(calibration: dict) -> CameraIntrinsics:
    """The intrinsics a foxglove.CameraCalibration message holds; KeyError, IndexError or
    TypeError where it is malformed."""
    k = calibration["K"]
    return CameraIntrinsics(
        calibration["width"], calibration["height"], k[0], k[4], k[2], k[5], tuple(calibration["D"])
    )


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


def recording_intrinsics(index: RecordingIndex) -> CameraIntrinsics | None:
    """The camera's intrinsics from the recording's first calibration message (None: it has
    none), read through the index; KeyError, IndexError, TypeError or ValueError where that
    message is malformed."""
    with index.path.open("rb") as f:
        for item in messages(f, index, [schemas.CALIBRATION]):
            return intrinsics_of(encoding.json_message(item.data))
    return None


def read_session(path: Path) -> Session:
    """Every message of ``path`` in memory, decoded: up to the end of the file, or up to where
    it was cut off. RecordingError where it is not a recording."""
    index = open_index(path)
    session = Session(
        metadata=index.metadata, attachments=index.attachments, complete=index.complete
    )
    topics = {c.topic for c in index.channels.values()}
    with path.open("rb") as f:
        for item in messages(f, index, topics):
            if item.topic == schemas.IMAGE:
                session.images.append(
                    (item.log_time_ns, encoding.image_jpeg(item.encoding, item.data))
                )
            elif item.topic == schemas.SERIAL:
                session.serial.append(
                    (item.log_time_ns, encoding.serial_bytes(item.encoding, item.data))
                )
            elif item.encoding == encoding.JSON:
                session.messages[item.topic].append(
                    (item.log_time_ns, encoding.json_message(item.data))
                )
            # other encodings: an export's derived topics (console.recording.foxglove_view),
            # which nothing here reads
    return session


__all__ = ["RecordingError", "Session", "SessionWriter", "SplitSessionWriter", "read_session"]
