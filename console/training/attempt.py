"""A training attempt as a recording in the console's own format (issue 19: replayable in `demo`,
exported for Foxglove as any recording), with what the trainee did: the serial bytes as the
console's reader took them in, the joint states they decode to, every camera frame, the
calibration, and the remote's levers at each change (``/training/levers``), the trainee, the
scenario and the seed in the file's metadata.

It taps the console's own reader (its ``on_bytes`` and ``on_reading``) rather than opening the
port again: a pty has one reader.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

from console.camera.intrinsics import CameraIntrinsics
from console.camera.sources import CameraSource, new_frames
from console.description.urdf import CAMERA_OPTICAL_LINK
from console.recording import schemas
from console.recording.session import SessionWriter
from console.sensors.source import SensorReading
from console.training.levers import LeverBoard
from console.training.machine import Function

log = logging.getLogger(__name__)

LEVERS = "/training/levers"
LEVERS_SCHEMA = {
    "type": "object",
    "title": "console.TrainingLevers",
    "description": "The remote's levers, each from -1 (full one way) to 1 (full the other)",
    "properties": {
        "timestamp": {"type": "object"},
        "positions": {
            "type": "object",
            "properties": {f.value: {"type": "number"} for f in Function},
        },
    },
}
POLL_S = 0.01  # the levers looked at as often as the simulated robot reads them


def attempt_path(
    folder: Path, scenario: str, trainee: str, start_ns: int, attempt: int | None = None
) -> Path:
    """``<UTC start>_<scenario>_<trainee>[_<attempt>].mcap``: the attempts sort in time."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start_ns / 1e9))
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in trainee) or "trainee"
    number = "" if attempt is None else f"_{attempt}"
    return folder / f"{stamp}_{scenario.replace(' ', '-')}_{safe}{number}.mcap"


class RecordingTap:
    """The console reader's taps, handed to the attempt being recorded now (one reader for the
    session, a file per attempt)."""

    def __init__(self) -> None:
        self.current: AttemptRecording | None = None

    def on_bytes(self, received_s: float, data: bytes) -> None:
        recording = self.current
        if recording is not None:
            recording.on_bytes(received_s, data)

    def on_reading(self, reading: SensorReading) -> None:
        recording = self.current
        if recording is not None:
            recording.on_reading(reading)


class AttemptRecording:
    """One attempt's file: hand ``on_bytes``/``on_reading`` to the console's SerialReader, then
    ``start`` (the camera's and the levers' taps) and ``stop`` (the file indexed and closed)."""

    def __init__(
        self,
        path: Path,
        *,
        robot: str,
        attachment: str,
        urdf: bytes | None,
        intrinsics: CameraIntrinsics,
        camera: CameraSource,
        board: LeverBoard,
        metadata: dict[str, str],
    ) -> None:
        self.path = path
        self._writer = SessionWriter(
            path,
            robot=robot,
            attachment=attachment,
            urdf=urdf,
            extra_metadata={"training": "true", **metadata},
            exclusive=True,
            extra_topics={LEVERS: LEVERS_SCHEMA},
        )
        self._camera, self._board = camera, board
        self._lock = threading.Lock()
        self._offset_ns = time.time_ns() - time.monotonic_ns()  # the reader's clock to wall time
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._watch_camera, name="attempt camera", daemon=True),
            threading.Thread(target=self._watch_levers, name="attempt levers", daemon=True),
        ]
        self.failure: OSError | None = None
        self._closed = False  # stopped: whatever still comes is not this attempt's
        self.images = self.lever_changes = 0
        self._write(self._writer.add_calibration, time.time_ns(), intrinsics)

    def _write(self, write, *args) -> None:
        with self._lock:
            if self.failure is not None or self._closed:
                return
            try:
                write(*args)
            except OSError as exc:  # a full disk: the attempt goes on, its file ends here
                self.failure = exc
                log.error("attempt recording %s stopped: %s", self.path, exc.strerror or exc)

    def on_bytes(self, received_s: float, data: bytes) -> None:
        self._write(self._writer.add_serial, int(received_s * 1e9) + self._offset_ns, data)

    def on_reading(self, reading: SensorReading) -> None:
        time_ns = int(reading.received_s * 1e9) + self._offset_ns
        self._write(self._writer.add_joint_state, time_ns, reading.joints)

    def start(self) -> AttemptRecording:
        for thread in self._threads:
            thread.start()
        log.info("recording the attempt to %s", self.path)
        return self

    def _watch_camera(self) -> None:
        for frame in new_frames(self._camera, self._stop, 0.005):
            if frame.jpeg is None:
                continue
            # logged when it came, stamped when it was taken: the simulated camera's renders
            # come some tenths of a second after the state they show, and a replay that matched
            # them with the joints of their arrival put the attachment where it was not
            self._write(
                self._writer.add_image,
                int(frame.received_s * 1e9) + self._offset_ns,
                frame.jpeg,
                CAMERA_OPTICAL_LINK,
                int(frame.taken_s * 1e9) + self._offset_ns,
            )
            self.images += 1

    def _watch_levers(self) -> None:
        seen = -1
        while not self._stop.wait(POLL_S):
            if self._board.generation == seen:
                continue
            seen = self._board.generation
            positions = self._board.positions()
            time_ns = time.time_ns()
            message = {
                "timestamp": schemas.stamp(time_ns),
                "positions": {f.value: v for f, v in positions.items()},
            }
            self._write(self._writer.add_json, LEVERS, time_ns, message)
            self.lever_changes += 1

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
        log.info(
            "attempt recorded: %s (%d images, %d lever changes)",
            self.path,
            self.images,
            self.lever_changes,
        )
