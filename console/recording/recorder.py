"""Record a live session: the serial bytes as they arrive, every camera frame, and what they decode
to.

The raw data come first and never wait for the derived: the serial reader's
thread writes the bytes and the decoded joint states, the camera thread
writes every image as it comes, and the attachment's pose is located on a
thread of its own, on the newest image, at most ``pose_hz`` times a second
(locating a 1280x720 image takes ~30 ms of CPU; at 30 Hz that would be a
core, and the pose can be located again from the images). Nothing queues up:
a frame the camera thread could not take in time is counted as missed.

A write that fails (a full disk, a vanished drive) stops the recording
there, once, with the reason in ``failure`` and the log: the file ends at
its last whole chunk and reads as a cut-off file does.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import cv2

from console.camera.intrinsics import CameraIntrinsics
from console.camera.locator import AttachmentLocator
from console.camera.sources import CameraFrame, CameraSource, new_frames
from console.core.model import Attachment, RobotModel
from console.core.sensing import JointEstimator
from console.core.tracking import TrackingSettings
from console.description.urdf import CAMERA_OPTICAL_LINK
from console.recording.session import SessionWriter, SplitSessionWriter
from console.sensors.reader import SerialReader
from console.sensors.source import SensorReading

log = logging.getLogger(__name__)

JPEG_QUALITY = 85
CAMERA_POLL_S = 0.005  # well under a 30 Hz camera's 33 ms: every frame is taken
POSE_HZ = 5.0  # the attachment's pose, located this often at most (see the module's docstring)


class Recorder:
    """Taps a serial link and a camera into a writer; ``stop()`` ends the file (or files)."""

    def __init__(
        self,
        writer: SessionWriter | SplitSessionWriter,
        serial_url: str,
        camera: CameraSource,
        *,
        robot: RobotModel,
        estimator: JointEstimator,
        attachments: list[Attachment],
        intrinsics: CameraIntrinsics,
        tracking: TrackingSettings,
        baudrate: int = 115200,
        pose_hz: float = POSE_HZ,
    ) -> None:
        self._writer = writer
        self._lock = threading.Lock()
        # the reader's monotonic clock to wall time
        self._offset_ns = time.time_ns() - time.monotonic_ns()
        self.reader = SerialReader(
            serial_url, estimator, baudrate=baudrate, on_bytes=self._bytes, on_reading=self._reading
        )
        self.camera = camera
        self._locator = AttachmentLocator(robot, attachments, intrinsics, tracking)
        self._pose_every_s = 1.0 / pose_hz
        self._stop = threading.Event()
        self.failed = threading.Event()  # set once a write failed: see ``failure``
        self.failure: OSError | None = None
        self._newest: CameraFrame | None = None  # for the pose thread
        self._newest_ready = threading.Condition()
        self._threads = [
            threading.Thread(target=self._watch_camera, name="recorder camera", daemon=True),
            threading.Thread(target=self._locate, name="recorder poses", daemon=True),
        ]
        self.images = self.images_missed = self.poses = 0
        self._write(self._writer.add_calibration, time.time_ns(), intrinsics)

    def _time_ns(self, monotonic_s: float) -> int:
        return int(monotonic_s * 1e9) + self._offset_ns

    def _write(self, write: Callable[..., None], *args: object) -> bool:
        """``write(*args)`` under the lock; False once the recording has stopped on a failed
        write."""
        with self._lock:
            if self.failure is not None:
                return False
            try:
                write(*args)
                return True
            except OSError as exc:
                self.failure = exc
        log.error(
            "recording stopped: cannot write %s: %s; it ends at its last whole chunk (half a "
            "second at most before this) and reads as a file cut off",
            self._writer.path,
            self.failure.strerror or self.failure,
        )
        self.failed.set()
        return False

    def _bytes(self, received_s: float, data: bytes) -> None:
        self._write(self._writer.add_serial, self._time_ns(received_s), data)

    def _reading(self, reading: SensorReading) -> None:
        self._write(self._writer.add_joint_state, self._time_ns(reading.received_s), reading.joints)

    def _watch_camera(self) -> None:
        last = None
        for frame in new_frames(self.camera, self._stop, CAMERA_POLL_S):
            if last is not None and frame.index > last + 1:
                self.images_missed += frame.index - last - 1
            last = frame.index
            jpeg = frame.jpeg
            if jpeg is None:
                ok, encoded = cv2.imencode(
                    ".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
                )
                jpeg = encoded.tobytes()
            received_ns, taken_ns = self._time_ns(frame.received_s), self._time_ns(frame.taken_s)
            if not self._write(
                self._writer.add_image, received_ns, jpeg, CAMERA_OPTICAL_LINK, taken_ns
            ):
                return
            self.images += 1
            with self._newest_ready:
                self._newest = frame
                self._newest_ready.notify()

    def _locate(self) -> None:
        while not self._stop.is_set() and not self.failed.is_set():
            with self._newest_ready:
                while self._newest is None and not self._stop.is_set():
                    self._newest_ready.wait(0.2)
                frame, self._newest = self._newest, None
            if frame is None:
                continue
            began = time.monotonic()
            try:
                sighting = self._locator.look(frame.image).sighting
            except ValueError as exc:  # an image that does not decode
                log.warning("recording: camera frame %d not located: %s", frame.index, exc)
                continue
            if sighting.T_hitch_tee is not None:
                time_ns = self._time_ns(frame.received_s)
                if self._write(self._writer.add_attachment_pose, time_ns, sighting.T_hitch_tee):
                    self.poses += 1
            self._stop.wait(max(0.0, self._pose_every_s - (time.monotonic() - began)))

    def start(self) -> Recorder:
        self.reader.start()
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        """Stop, and finish the file (its summary and index) unless a write failed."""
        self._stop.set()
        with self._newest_ready:
            self._newest_ready.notify_all()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)
        self.reader.stop()
        with self._lock:
            try:
                self._writer.finish()
            except OSError as exc:
                if self.failure is None:
                    self.failure = exc
                    self.failed.set()
                    log.error(
                        "recording: cannot finish %s: %s; it reads as a file cut off",
                        self._writer.path,
                        exc.strerror or exc,
                    )
