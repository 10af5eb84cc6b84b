"""The console's tick: sources -> estimator -> planner -> view, one immutable state per tick (SPEC 4).

The same loop serves the live robot (``serve``) and a recording (``demo``):
it reads a SerialReader and a camera source and cannot tell which is behind
them. Nothing is ever sent to the robot.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace

import numpy as np
import viser

from console.camera.intrinsics import CameraIntrinsics, TrackingSettings
from console.camera.locator import AttachmentLocator
from console.camera.sources import CameraSource
from console.core.compensation import tee_in_base
from console.core.model import Attachment, RobotModel
from console.core.planner import ConsoleState, Planner
from console.core.stages import StageMachine, Tolerances
from console.core.tracking import TeeTracker
from console.description.shapes import RobotShape
from console.sensors.reader import SerialReader
from console.view.console_view import ConsoleView

log = logging.getLogger(__name__)
TICK_S = 0.05  # 20 Hz: the scene follows the robot without flooding the browser


class ConsoleApp:
    def __init__(self, server: viser.ViserServer, robot: RobotModel, shape: RobotShape,
                 attachments: dict[str, Attachment], reader: SerialReader, camera: CameraSource,
                 intrinsics: CameraIntrinsics, tracking: TrackingSettings, tolerances: Tolerances,
                 session_clock=None) -> None:
        self.server, self.reader, self.camera = server, reader, camera
        # stage times run on the session's clock: the robot's time live, the recording's in a replay
        self._session_clock = session_clock or time.monotonic
        self.view = ConsoleView(server, robot, shape, attachments)
        self.locator = AttachmentLocator(robot, list(attachments.values()), intrinsics, tracking)
        # tracked in {B}, where the attachment stands still while the arm moves (in {W} it moves with the arm)
        self.tracker = TeeTracker(jump_m=tracking.jump_m, jump_rad=tracking.jump_rad,
                                  confirm_frames=tracking.confirm_frames, smoothing=tracking.smoothing,
                                  lost_after_s=tracking.lost_after_s, max_speed_m_s=tracking.max_speed_m_s,
                                  max_turn_rad_s=tracking.max_turn_rad_s)
        self.robot = robot
        self.planner = Planner(robot, attachments, StageMachine(robot, tolerances))
        self.state: ConsoleState | None = None
        self._last_frame = -1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="console tick", daemon=True)

    def tick(self, now_s: float) -> ConsoleState:
        reading = self.reader.latest()
        frame = self.camera.latest()
        joints = None if reading is None else np.array(reading.joints.joints_rad)
        sighting = None
        if frame is not None and frame.index != self._last_frame:
            self._last_frame = frame.index
            sighting = self.locator.look(frame.image).sighting
            if sighting.hitch_to_tee is not None and joints is not None and np.isfinite(joints).all():
                sighting = replace(sighting, hitch_to_tee=tee_in_base(self.robot, joints, sighting.hitch_to_tee),
                                   alternatives=tuple(tee_in_base(self.robot, joints, a) for a in sighting.alternatives))
            else:
                sighting = replace(sighting, hitch_to_tee=None)  # without the joints, {T} cannot be put in {B}
        tracked = self.tracker.update(now_s, sighting)
        age = None if reading is None else reading.age_s
        lock = None if reading is None else reading.joints.lock_engaged
        state = self.planner.tick(self._session_clock(), joints, age, tracked.attachment, tracked.hitch_to_tee, lock)
        self.view.draw(state, self.reader.health(), self.camera.health(), frame, tracked.age_s)
        self.state = state
        return state

    def _loop(self) -> None:
        while not self._stop.wait(TICK_S):
            try:
                self.tick(time.monotonic())
            except Exception:  # the page must keep running and say so, not freeze
                log.exception("console tick failed")

    def start(self) -> ConsoleApp:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
