"""Record a live session: the serial bytes as they arrive, the camera's frames, and what they decode
to."""

from __future__ import annotations

import threading
import time

import cv2

from console.camera.intrinsics import CameraIntrinsics
from console.camera.locator import AttachmentLocator
from console.camera.sources import CameraSource, new_frames
from console.core.model import Attachment, RobotModel
from console.core.sensing import JointEstimator
from console.core.tracking import TrackingSettings
from console.recording.session import SessionWriter
from console.sensors.reader import SerialReader
from console.sensors.source import SensorReading

JPEG_QUALITY = 85
CAMERA_POLL_S = 0.01


class Recorder:
    """Taps a serial link and a camera into a :class:`SessionWriter`; ``stop()`` ends the file."""

    def __init__(
        self,
        writer: SessionWriter,
        serial_url: str,
        camera: CameraSource,
        *,
        robot: RobotModel,
        estimator: JointEstimator,
        attachments: list[Attachment],
        intrinsics: CameraIntrinsics,
        tracking: TrackingSettings,
        baudrate: int = 115200,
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
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._watch_camera, name="recorder camera", daemon=True
        )
        with self._lock:
            self._writer.add_calibration(time.time_ns(), intrinsics)
        self.images = 0

    def _time_ns(self, monotonic_s: float) -> int:
        return int(monotonic_s * 1e9) + self._offset_ns

    def _bytes(self, received_s: float, data: bytes) -> None:
        with self._lock:
            self._writer.add_serial(self._time_ns(received_s), data)

    def _reading(self, reading: SensorReading) -> None:
        with self._lock:
            self._writer.add_joint_state(self._time_ns(reading.received_s), reading.joints)

    def _watch_camera(self) -> None:
        for frame in new_frames(self.camera, self._stop, CAMERA_POLL_S):
            jpeg = frame.jpeg
            if jpeg is None:
                ok, encoded = cv2.imencode(
                    ".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
                )
                jpeg = encoded.tobytes()
            sighting = self._locator.look(frame.image).sighting
            time_ns = self._time_ns(frame.received_s)
            with self._lock:
                self._writer.add_image(time_ns, jpeg)
                if sighting.T_hitch_tee is not None:
                    self._writer.add_attachment_pose(time_ns, sighting.T_hitch_tee)
            self.images += 1

    def start(self) -> Recorder:
        self.reader.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.reader.stop()
        with self._lock:
            self._writer.finish()
