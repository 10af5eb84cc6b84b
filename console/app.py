"""The console's tick: sources -> estimator -> planner -> view, one immutable snapshot per tick (SPEC 4).

The same loop serves the live robot (``serve``) and a recording (``demo``):
it reads a SerialReader and a camera source and cannot tell which is behind
them. A tick runs on each new sensor reading (the scene follows a 100 Hz
link with no backlog: a slow tick skips to the latest reading) and at least
every TICK_S, so stale data is shown as stale. Tag detection runs on a
thread of its own, so a camera frame never delays a sensor frame. Nothing
is ever sent to the robot.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import viser

from console.camera.annotate import annotated_image
from console.camera.intrinsics import CameraIntrinsics, TrackingSettings
from console.camera.locator import AttachmentLocator
from console.camera.sources import CameraFrame, CameraSource
from console.core.compensation import tee_in_base
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import Attachment, RobotModel
from console.core.planner import ConsoleState, Planner
from console.core.stages import StageMachine, Tolerances
from console.core.tracking import Sighting, TeeTracker
from console.description.shapes import RobotShape
from console.reports import write_timing_report
from console.sensors.reader import SerialReader
from console.snapshot import ConsoleSnapshot
from console.view.console_view import ConsoleView

log = logging.getLogger(__name__)
TICK_S = 0.05  # at least 20 Hz without sensor frames: ages and "stale" stay current
CAMERA_POLL_S = 0.005  # how often the detection thread looks for a new camera frame
TICK_LOG_LENGTH = 4096  # (sensor frame in, scene update sent) of the last this many ticks, for the benchmark


@dataclass(frozen=True)
class _Seen:
    """One camera image worked out: the sighting with {T} put in {B} (eq. 3 through the joints)."""

    index: int
    sighting: Sighting
    image_rgb: np.ndarray
    camera_in_base: np.ndarray | None
    at_s: float


class ConsoleApp:
    def __init__(self, server: viser.ViserServer, robot: RobotModel, shape: RobotShape,
                 attachments: dict[str, Attachment], reader: SerialReader, camera: CameraSource,
                 intrinsics: CameraIntrinsics, tracking: TrackingSettings, tolerances: Tolerances,
                 session_clock: Callable[[], float] | None = None, report_dir: Path | None = None,
                 paper_times_s: dict[str, dict[str, float]] | None = None) -> None:
        self.server, self.reader, self.camera = server, reader, camera
        # stage times run on the session's clock: the robot's time live, the recording's in a replay
        self._session_clock = session_clock or time.monotonic
        self.view = ConsoleView(server, robot, shape, attachments, paper_times_s or {})
        self.intrinsics = intrinsics
        self.locator = AttachmentLocator(robot, list(attachments.values()), intrinsics, tracking)
        # tracked in {B}, where the attachment stands still while the arm moves (in {W} it moves with the arm)
        self.tracker = TeeTracker(jump_m=tracking.jump_m, jump_rad=tracking.jump_rad,
                                  confirm_frames=tracking.confirm_frames, smoothing=tracking.smoothing,
                                  lost_after_s=tracking.lost_after_s, max_speed_m_s=tracking.max_speed_m_s,
                                  max_turn_rad_s=tracking.max_turn_rad_s)
        self.lost_after_s = tracking.lost_after_s
        self.robot = robot
        self.planner = Planner(robot, attachments, StageMachine(robot, tolerances))
        self.report_dir, self.paper_times_s = report_dir, paper_times_s or {}
        self.report_path: Path | None = None
        self.state: ConsoleState | None = None
        # (when the sensor frame arrived, when its scene update went out), time.monotonic seconds
        self.tick_log: collections.deque[tuple[float, float]] = collections.deque(maxlen=TICK_LOG_LENGTH)
        self._last_frame = -1
        self._pending: _Seen | None = None  # from the detection thread, not yet given to the tracker
        self._shown: _Seen | None = None  # the image on the panel
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._tick_loop, name="console tick", daemon=True),
                         threading.Thread(target=self._camera_loop, name="console camera", daemon=True)]

    def see(self, frame: CameraFrame, now_s: float) -> _Seen:
        """Detect and locate in one camera image, with the joints as they are now."""
        report = self.locator.look(frame.image)
        sighting = report.sighting
        reading = self.reader.latest()
        joints = None if reading is None else np.array(reading.joints.joints_rad)
        camera_in_base = None
        if joints is not None and np.isfinite(joints).all():
            if sighting.hitch_to_tee is not None:
                sighting = replace(sighting, hitch_to_tee=tee_in_base(self.robot, joints, sighting.hitch_to_tee),
                                   alternatives=tuple(tee_in_base(self.robot, joints, a) for a in sighting.alternatives))
            if sighting.hitch_to_camera is not None:
                camera_in_base = forward_kinematics(self.robot.arm, joints)[FRAME_NAMES.index("W")] @ sighting.hitch_to_camera
        else:
            sighting = replace(sighting, hitch_to_tee=None)  # without the joints, {T} cannot be put in {B}
        image = annotated_image(frame.image, report.observations, sighting, self.locator.registry, self.intrinsics)
        return _Seen(frame.index, sighting, image, camera_in_base, now_s)

    def tick(self, now_s: float) -> ConsoleSnapshot:
        """One planning and drawing step. Without the threads started, it also does the detection itself."""
        reading = self.reader.latest()
        joints = None if reading is None else np.array(reading.joints.joints_rad)
        with self._lock:
            seen, self._pending = self._pending, None
        if not self._threads[1].is_alive():
            frame = self.camera.latest()
            if frame is not None and frame.index != self._last_frame:
                self._last_frame = frame.index
                seen = self.see(frame, now_s)
        tracked = self.tracker.update(now_s, None if seen is None else seen.sighting)
        if seen is not None:
            self._shown = seen
        age = None if reading is None else reading.age_s
        lock = None if reading is None else reading.joints.lock_engaged
        state = self.planner.tick(self._session_clock(), joints, age, tracked.attachment, tracked.hitch_to_tee, lock)
        shown = self._shown
        camera_fresh = shown is not None and shown.camera_in_base is not None and now_s - shown.at_s <= self.lost_after_s
        snapshot = ConsoleSnapshot(state, self.reader.health(), self.camera.health(),
                                   None if shown is None else shown.image_rgb, -1 if shown is None else shown.index,
                                   tracked.age_s, shown.camera_in_base if camera_fresh else None)
        self.view.draw(snapshot)
        if state.guidance.stage == "done" and (self.state is None or self.state.guidance.stage != "done"):
            self._report(state)
        self.state = state
        return snapshot

    def _report(self, state: ConsoleState) -> None:
        if self.report_dir is None:
            return
        try:
            self.report_path = write_timing_report(self.report_dir, state.guidance.stage_times_s, self.paper_times_s,
                                                   state.attachment)
            log.info("attachment change complete: timing report %s", self.report_path)
        except OSError as exc:  # the console goes on; the panel keeps the table
            log.error("cannot write the timing report in %s: %s", self.report_dir, exc)

    def _tick_loop(self) -> None:
        count = 0
        while not self._stop.is_set():
            newer = self.reader.wait_for_reading(count, TICK_S)
            try:
                reading = self.reader.latest() if newer > count else None
                self.tick(time.monotonic())
                if reading is not None:
                    self.tick_log.append((reading.received_s, time.monotonic()))
            except Exception:  # the page must keep running and say so, not freeze
                log.exception("console tick failed")
            count = newer

    def _camera_loop(self) -> None:
        last = -1
        while not self._stop.wait(CAMERA_POLL_S):
            frame = self.camera.latest()
            if frame is None or frame.index == last:
                continue
            last = frame.index
            try:
                seen = self.see(frame, time.monotonic())
            except Exception:
                log.exception("camera frame %d could not be worked out", frame.index)
                continue
            with self._lock:
                self._pending = seen

    def start(self) -> ConsoleApp:
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)
