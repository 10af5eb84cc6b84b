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
import gc
import logging
import os
import sys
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
from console.core.tracking import Sighting, TeeTracker, TrackedPose
from console.description.shapes import RobotShape
from console.reports import write_timing_report
from console.sensors.reader import SerialReader
from console.snapshot import ConsoleSnapshot
from console.view.console_view import ConsoleView

log = logging.getLogger(__name__)
TICK_S = 0.05  # at least 20 Hz without sensor frames: ages and "stale" stay current
MIN_TICK_S = 0.008  # at most 125 Hz: every frame of a 100 Hz link, not every frame of a 4x replay
SESSION_BACK_S = 0.5  # a session clock this far back is a replay's loop or seek: a new change
CAMERA_POLL_S = 0.005  # how often the detection thread looks for a new camera frame
CAMERA_NICE = 10  # the detection thread's niceness: it yields the core to the sensor tick
TICK_LOG_LENGTH = 4096  # (sensor frame in, update complete, flushed) of the last this many ticks, for the benchmark


def tune_process_for_ticks() -> None:
    """Process settings for a 100 Hz tick sharing the interpreter with tag detection (SPEC 7 latency).

    A thread waiting for the GIL waits up to the switch interval (5 ms by
    default) while the camera thread runs Python code: 1 ms keeps a sensor
    frame's update within the budget. What was built at start-up (meshes,
    the scene) is moved out of the garbage collector's sight, so its
    collections stay short while the console runs.
    """
    sys.setswitchinterval(0.001)
    gc.collect()
    gc.freeze()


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
        self.robot, self.attachments, self.tracking, self.tolerances = robot, attachments, tracking, tolerances
        self.lost_after_s = tracking.lost_after_s
        self._lock = threading.Lock()
        self._generation = 0
        self._shown: _Seen | None = None  # the latest camera image worked out
        self._new_change()
        self._reset_requested = threading.Event()
        self._last_session_s: float | None = None

        @self.view.new_change.on_click
        def _(_event) -> None:
            self.request_new_change()

        self.report_dir, self.paper_times_s = report_dir, paper_times_s or {}
        self.report_path: Path | None = None
        # (when the sensor frame arrived, when its scene update was complete, when it was flushed to the
        # browsers), time.monotonic seconds
        self.tick_log: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=TICK_LOG_LENGTH)
        self._last_frame = -1
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._tick_loop, name="console tick", daemon=True),
                         threading.Thread(target=self._camera_loop, name="console camera", daemon=True)]

    def request_new_change(self) -> None:
        """Start the stages afresh at the next tick (the tick thread resets, between two ticks)."""
        self._reset_requested.set()

    def _new_change(self) -> None:
        """A fresh stage machine, plan and track: the start of an attachment change."""
        t = self.tracking
        with self._lock:
            # tracked in {B}, where the attachment stands still while the arm moves (in {W} it moves with the arm)
            self.tracker = TeeTracker(jump_m=t.jump_m, jump_rad=t.jump_rad, confirm_frames=t.confirm_frames,
                                      smoothing=t.smoothing, lost_after_s=t.lost_after_s,
                                      max_speed_m_s=t.max_speed_m_s, max_turn_rad_s=t.max_turn_rad_s)
            self.planner = Planner(self.robot, self.attachments, StageMachine(self.robot, self.tolerances))
            self._generation += 1  # a camera frame worked out for the change before is dropped
            self._track: tuple[TrackedPose, float] | None = None
        self.state = None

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

    def _follow(self, seen: _Seen) -> None:
        """Track the attachment through one worked-out image, and solve the plan for where it now is.

        The plan depends on {T} alone and takes ~6 ms (where to park, then
        the docking point): solving it here, once per camera frame, keeps it
        off the sensor tick, which then finds it solved.
        """
        with self._lock:
            tracker, planner, generation = self.tracker, self.planner, self._generation
        tracked = tracker.update(seen.at_s, seen.sighting)
        if tracked.hitch_to_tee is not None and tracked.attachment in self.attachments:
            planner.solve(tracked.attachment, tracked.hitch_to_tee)
        with self._lock:
            if generation == self._generation:
                self._track = (tracked, seen.at_s)
            self._shown = seen
        self.view.show_camera_image(seen.index, seen.image_rgb)

    def _tracked(self, now_s: float) -> TrackedPose:
        """The track as last left by a camera frame, aged to now (lost once too old, as the tracker would say)."""
        with self._lock:
            track = self._track
        if track is None:
            return TrackedPose("waiting", None, None, None, 0)
        pose, at_s = track
        if pose.age_s is None:
            return pose
        age = pose.age_s + max(0.0, now_s - at_s)
        if pose.hitch_to_tee is not None and age > self.lost_after_s:
            return replace(pose, state="lost", hitch_to_tee=None, age_s=age)
        return replace(pose, age_s=age)

    def tick(self, now_s: float) -> ConsoleSnapshot:
        """One planning and drawing step. Without the threads started, it also works out new camera frames."""
        session_s = self._session_clock()
        # the operator asked for a new change, or a replay went back (a loop, a seek): start afresh
        went_back = self._last_session_s is not None and session_s < self._last_session_s - SESSION_BACK_S
        if self._reset_requested.is_set() or went_back:
            self._reset_requested.clear()
            self._new_change()
            log.info("new attachment change%s", " (the recording went back)" if went_back else "")
        self._last_session_s = session_s
        if not self._threads[1].is_alive():
            frame = self.camera.latest()
            if frame is not None and frame.index != self._last_frame:
                self._last_frame = frame.index
                self._follow(self.see(frame, now_s))
        reading = self.reader.latest()
        joints = None if reading is None else np.array(reading.joints.joints_rad)
        tracked = self._tracked(now_s)
        age = None if reading is None else reading.age_s
        lock = None if reading is None else reading.joints.lock_engaged
        state = self.planner.tick(session_s, joints, age, tracked.attachment, tracked.hitch_to_tee, lock)
        with self._lock:
            shown = self._shown
        camera_fresh = shown is not None and shown.camera_in_base is not None and now_s - shown.at_s <= self.lost_after_s
        snapshot = ConsoleSnapshot(state, self.reader.health(), self.camera.health(), tracked.age_s,
                                   shown.camera_in_base if camera_fresh else None)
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
        count, last = 0, 0.0
        while not self._stop.is_set():
            rest = MIN_TICK_S - (time.monotonic() - last)
            if rest > 0.0 and self._stop.wait(rest):
                return
            newer = self.reader.wait_for_reading(count, TICK_S)
            last = time.monotonic()
            try:
                reading = self.reader.latest() if newer > count else None
                self.tick(time.monotonic())
                if reading is not None:
                    self.tick_log.append((reading.received_s, self.view.drawn_s, time.monotonic()))
            except Exception:  # the page must keep running and say so, not freeze
                log.exception("console tick failed")
            count = newer

    def _camera_loop(self) -> None:
        try:  # below the sensor tick: when both want the core, the tick goes first (Linux: per-thread nice)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), CAMERA_NICE)
        except (AttributeError, OSError):
            pass
        last = -1
        while not self._stop.wait(CAMERA_POLL_S):
            frame = self.camera.latest()
            if frame is None or frame.index == last:
                continue
            last = frame.index
            try:
                self._follow(self.see(frame, time.monotonic()))
            except Exception:  # one bad frame must not stop the camera side
                log.exception("camera frame %d could not be worked out", frame.index)

    def start(self) -> ConsoleApp:
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)
