"""The console's tick: sources -> estimator -> planner -> view, one immutable snapshot per tick
(SPEC 4).

The same loop serves the live robot (``serve``) and a recording (``demo``):
it reads a SerialReader and a camera source and cannot tell which is behind
them. A tick runs on each new sensor reading (the scene follows a 100 Hz
link with no backlog: a slow tick skips to the latest reading) and at least
every TICK_S, so stale data is shown as stale. The camera's side (tags, the
track, the plan, the panel image) runs in a process of its own
(console.camera.side, run by console.camera.worker), so a camera frame never
holds up a sensor frame.
Nothing is ever sent to the robot.
"""

from __future__ import annotations

import collections
import gc
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import viser

from console.camera.intrinsics import CameraIntrinsics, TrackingSettings
from console.camera.side import CameraJob, CameraResult, CameraSide
from console.camera.sources import CameraFrame, CameraSource, new_frames
from console.camera.worker import CameraWorker
from console.core.model import Attachment, RobotModel
from console.core.planner import ConsoleState, Planner
from console.core.stages import StageMachine, Tolerances
from console.core.tracking import TrackedPose
from console.description.shapes import RobotShape
from console.reports import write_timing_report
from console.sensors.reader import SerialReader
from console.snapshot import ConsoleSnapshot
from console.view.console_view import ConsoleView

log = logging.getLogger(__name__)
TICK_S = 0.05  # at least 20 Hz without sensor frames: ages and "stale" stay current
MIN_TICK_S = 0.008  # at most 125 Hz: every frame of a 100 Hz link, not every frame of a 4x replay
SESSION_BACK_S = 0.5  # a session clock this far back is a replay's loop or seek: a new change
CAMERA_POLL_S = 0.005  # how often the camera thread looks for a new camera frame
DRAW_TIMEOUT_S = 1.0  # a draw the web server's loop has not run by then is given up (the loop is stuck or stopping)
# (sensor frame in, update complete, tick ended) of the last this many frames, for the benchmark
TICK_LOG_LENGTH = 4096


def tune_process_for_ticks() -> None:
    """Process settings for a 100 Hz tick (SPEC 7 latency).

    A thread waiting for the GIL waits up to the switch interval (5 ms by
    default) while another runs Python code (the web server's, the serial
    reader's): 1 ms keeps a sensor frame's update within the budget. What
    was built at start-up (meshes, the scene) is moved out of the garbage
    collector's sight, so its collections stay short while the console runs.
    """
    sys.setswitchinterval(0.001)
    gc.collect()
    gc.freeze()


class ConsoleApp:
    def __init__(
        self,
        server: viser.ViserServer,
        robot: RobotModel,
        shape: RobotShape,
        attachments: dict[str, Attachment],
        reader: SerialReader,
        camera: CameraSource,
        intrinsics: CameraIntrinsics,
        tracking: TrackingSettings,
        tolerances: Tolerances,
        session_clock: Callable[[], float] | None = None,
        report_dir: Path | None = None,
        paper_times_s: dict[str, dict[str, float]] | None = None,
        camera_worker: CameraWorker | None = None,
    ) -> None:
        """``camera_worker``: the camera side's process, best started early (its imports then
        overlap the console's); without one the camera side runs on a thread of this process."""
        self.server, self.reader, self.camera = server, reader, camera
        # stage times run on the session's clock: the robot's time live, the recording's in a replay
        self._session_clock = session_clock or time.monotonic
        self.view = ConsoleView(server, robot, shape, attachments, paper_times_s or {})
        self.robot, self.attachments, self.tolerances = robot, attachments, tolerances
        self.lost_after_s = tracking.lost_after_s
        # in-process for stepped ticks (tests), a child process once the threads start
        self._camera_side = CameraSide(robot, attachments, intrinsics, tracking)
        self._worker: CameraWorker | CameraSide | None = camera_worker
        self._worker_args = (robot, attachments, intrinsics, tracking)
        self._threaded = (
            False  # the threads run: the camera thread, not the tick, works out camera frames
        )
        self._out_of_process = False
        self.report_dir, self.paper_times_s = report_dir, paper_times_s or {}
        self.report_path: Path | None = None
        # (when a sensor frame arrived, when the update that first showed it was complete (None: the
        # draw failed or timed out), when the tick ended), time.monotonic seconds: every frame,
        # skipped ones too
        self.tick_log: collections.deque[tuple[float, float | None, float]] = collections.deque(
            maxlen=TICK_LOG_LENGTH
        )
        self.drawn_s: float | None = (
            None  # the last tick's update complete (time.monotonic); None: not drawn
        )
        self._lock = threading.Lock()
        self._change = (
            0  # the attachment change under way; camera results of an earlier one are dropped
        )
        self._track: tuple[TrackedPose, float] | None = None
        self._shown: CameraResult | None = None  # the latest camera frame worked out
        self._last_frame = -1
        self._new_change()
        self._reset_requested = threading.Event()
        self._last_session_s: float | None = None
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._tick_loop, name="console tick", daemon=True),
            threading.Thread(target=self._camera_loop, name="console camera", daemon=True),
        ]

        @self.view.new_change.on_click
        def _(_event) -> None:
            self.request_new_change()

    def request_new_change(self) -> None:
        """Start the stages afresh at the next tick (the tick thread resets, between two ticks)."""
        self._reset_requested.set()

    def _new_change(self) -> None:
        """A fresh stage machine, plan and track: the start of an attachment change."""
        with self._lock:
            self.planner = Planner(
                self.robot, self.attachments, StageMachine(self.robot, self.tolerances)
            )
            self._change += 1  # the camera side starts a fresh track with the next frame
            self._track = None
        self.state = None

    def _job(self, frame: CameraFrame) -> CameraJob:
        reading = self.reader.latest()
        # only fresh joints put {T} in {B}: with the link down, a sighting through frozen angles is
        # no sighting
        fresh = reading is not None and reading.age_s <= self.tolerances.stale_after_s
        joints = np.array(reading.joints.joints_rad) if fresh else None
        with self._lock:
            change = self._change
        # to another process, a recording's frame goes as its JPEG (30x smaller); a camera's as
        # pixels
        image = None if frame.jpeg is not None and self._out_of_process else frame.image
        return CameraJob(
            frame.index,
            frame.received_s,
            image,
            frame.jpeg if image is None else None,
            joints,
            change,
        )

    def _publish(self, result: CameraResult) -> None:
        """A worked-out camera frame: its track and plan for the ticks, its image for the panel."""
        with self._lock:
            if result.change == self._change:
                self._track = (result.tracked, result.at_s)
                if result.solution is not None:
                    self.planner.accept(
                        result.tracked.attachment, result.tracked.hitch_to_tee, result.solution
                    )
            self._shown = result
        self.view.show_camera_image(result.index, result.panel_jpeg)

    def _tracked(self, now_s: float) -> TrackedPose:
        """The track as last left by a camera frame, aged to now (lost once too old, as the tracker
        would say)."""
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
        """One planning and drawing step. Without the threads started, it also works out new camera
        frames."""
        session_s = self._session_clock()
        # the operator asked for a new change, or a replay went back (a loop, a seek): start afresh
        went_back = (
            self._last_session_s is not None and session_s < self._last_session_s - SESSION_BACK_S
        )
        if self._reset_requested.is_set() or went_back:
            self._reset_requested.clear()
            self._new_change()
            log.info("new attachment change%s", " (the recording went back)" if went_back else "")
        self._last_session_s = session_s
        if not self._threaded:
            frame = self.camera.latest()
            if frame is not None and frame.index != self._last_frame:
                self._last_frame = frame.index
                self._publish(self._camera_side.process(replace(self._job(frame), at_s=now_s)))
        reading = self.reader.latest()
        joints = None if reading is None else np.array(reading.joints.joints_rad)
        tracked = self._tracked(now_s)
        age = None if reading is None else reading.age_s
        lock = None if reading is None else reading.joints.lock_engaged
        state = self.planner.tick(
            session_s, joints, age, tracked.attachment, tracked.hitch_to_tee, lock
        )
        with self._lock:
            shown = self._shown
        camera_fresh = (
            shown is not None
            and shown.camera_in_base is not None
            and now_s - shown.at_s <= self.lost_after_s
        )
        snapshot = ConsoleSnapshot(
            state,
            self.reader.health(),
            self.camera.health(),
            tracked.age_s,
            shown.camera_in_base if camera_fresh else None,
        )
        self._draw(snapshot)
        if state.guidance.stage == "done" and (
            self.state is None or self.state.guidance.stage != "done"
        ):
            self._report(state)
        self.state = state
        return snapshot

    def _draw(self, snapshot: ConsoleSnapshot) -> None:
        """Draw the snapshot: on the web server's event-loop thread once the threads run, here in a
        stepped tick.

        Every viser setter queues a message, and closing the update block and flushing it wake the
        event loop. From the tick's thread each wake-up is a thread switch, and the loop then takes
        the interpreter lock in the middle of the tick (~0.6 ms a tick on one core, and more in the
        p99). Drawn on the loop's own thread, the update is built and sent in one go, with no switch
        in between (SPEC 7). The tick waits for it, so there is one snapshot in flight at most.
        """
        if not self._threaded:
            self.view.draw(snapshot)
            self.drawn_s = self.view.drawn_s
            return
        done = threading.Event()

        def draw() -> None:
            try:
                self.view.draw(snapshot)
            except (
                Exception
            ):  # logged here: the loop would only log it without the tick's name on it
                log.exception("console draw failed")
            finally:
                done.set()

        loop = self.server.get_event_loop()
        if not loop.is_running():  # the server has stopped: nothing to draw on
            return
        try:
            loop.call_soon_threadsafe(draw)
        except RuntimeError:  # closed meanwhile
            return
        if done.wait(DRAW_TIMEOUT_S):
            self.drawn_s = self.view.drawn_s
        elif not self._stop.is_set():
            log.warning("the web server did not draw a tick within %.1f s", DRAW_TIMEOUT_S)

    def _report(self, state: ConsoleState) -> None:
        if self.report_dir is None:
            return
        try:
            self.report_path = write_timing_report(
                self.report_dir, state.guidance.stage_times_s, self.paper_times_s, state.attachment
            )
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
            self.drawn_s = None
            try:
                self.tick(time.monotonic())
            except Exception:  # the page must keep running and say so, not freeze
                log.exception("console tick failed")
            ended = time.monotonic()
            # every frame since the last tick, the ones a slow tick skipped too (they waited
            # longest)
            for arrived in self.reader.arrivals_after(count) if newer > count else ():
                self.tick_log.append((arrived, self.drawn_s, ended))
            count = newer

    def _camera_loop(self) -> None:
        for frame in new_frames(self.camera, self._stop, CAMERA_POLL_S):
            try:
                self._publish(self._worker.process(self._job(frame)))
            except (
                RuntimeError
            ) as exc:  # a bad frame, a worker being replaced: the tag goes stale, and says so
                if not self._stop.is_set():
                    log.warning("camera frame %d could not be worked out: %s", frame.index, exc)
            except Exception:  # a bug must not stop the camera side
                log.exception("camera frame %d could not be worked out", frame.index)

    def start(self) -> ConsoleApp:
        # with a worker, the camera side runs in its process; without, on the camera thread here
        self._out_of_process = isinstance(self._worker, CameraWorker)
        self._worker = (
            self._worker.setup(*self._worker_args) if self._out_of_process else self._camera_side
        )
        self._threaded = True
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._out_of_process:
            self._worker.stop()  # first: a camera thread waiting on it is let go at once
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)
