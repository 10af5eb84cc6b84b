"""The camera's side of the console, from a camera frame to what the sensor tick takes (SPEC 4).

One camera frame flows through two named stages, off the 100 Hz sensor tick:

    CameraSource.latest()                        (console/camera/sources.py, replay.py)
      -> CameraJob: the frame, the joints of its moment, the attachment change it belongs to
      -> estimate: tags, {T} in {B} tracked, {C} in {B}             (camera/estimator.py)
      -> solve: where to park, the docking point, its joint angles  (core/planner.py)
      -> annotate: the detections and the stage's guidance drawn    (camera/annotate.py,
         on the image, as JPEG for the panel                         camera/overlay.py)
      -> CameraUpdate, kept by the CameraStage as the latest        (here)
      -> the tick (console/app.py) takes the latest with each sensor reading

The docking solve depends on {T} in {B} alone, which changes only with a
camera frame, and costs milliseconds: on the tick (5 ms at 100 Hz, SPEC 7) it
would not fit, so it is the second stage of the camera's work. Both stages
run in a process of their own (console.camera.worker) or, for the stepped
tests, in-process (:class:`InProcessCamera`); nothing in them knows which.
Only the camera stage's own thread (or the stepping caller) writes the latest
update; the tick only reads it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from console.camera.annotate import annotated_image, panel_jpeg
from console.camera.estimator import CameraEstimate, CameraEstimator, CameraJob
from console.camera.intrinsics import CameraIntrinsics
from console.camera.labels import Label
from console.camera.overlay import draw_guidance
from console.camera.sources import CameraFrame, CameraSource, new_frames
from console.core.model import Attachment, RobotModel
from console.core.planner import (
    ConsoleState,
    DockingSolution,
    Planner,
    SolvedAttachment,
    solve_for_tee,
)
from console.core.stages import Stage
from console.core.tracking import WAITING, TrackedPose, TrackingSettings, aged
from console.sensors.source import SensorReading, SensorSource

log = logging.getLogger(__name__)
CAMERA_POLL_S = 0.005  # how often the camera stage looks for a new camera frame


@dataclass(frozen=True)
class CameraUpdate:
    """A camera frame worked out: its estimate, the docking solution for the {T} it tracks, and
    the panel's image."""

    estimate: CameraEstimate
    solution: DockingSolution | None  # for estimate.tracked.T_base_tee; None unless tracking
    # the image with the detections and the job's stage's guidance drawn, as the panel shows it
    panel_jpeg: bytes


class CameraPipeline:
    """The three stages, one frame at a time: estimate, the docking solve, the panel's image.
    No threads."""

    def __init__(
        self,
        robot: RobotModel,
        attachments: dict[str, Attachment],
        intrinsics: CameraIntrinsics,
        tracking: TrackingSettings,
    ) -> None:
        self.robot, self.attachments, self.intrinsics = robot, attachments, intrinsics
        self.estimator = CameraEstimator(robot, attachments, intrinsics, tracking)

    def process(self, job: CameraJob) -> CameraUpdate:
        estimate, image = self.estimator.see(job)
        tracked = estimate.tracked
        solution = None
        if tracked.T_base_tee is not None and tracked.attachment in self.attachments:
            attachment = self.attachments[tracked.attachment]
            solution = solve_for_tee(self.robot, attachment, tracked.T_base_tee)

        def guidance(out: np.ndarray, line: int) -> list[Label]:
            if job.annotate and job.stage is not None and estimate.T_base_camera is not None:
                return draw_guidance(
                    out,
                    self.intrinsics,
                    estimate.T_base_camera,
                    self.robot,
                    job.stage,
                    solution,
                    tracked.T_base_tee,
                    line,
                )
            return []

        panel = annotated_image(
            image,
            estimate.tags,
            estimate.sighting,
            self.estimator.locator.registry,
            self.intrinsics,
            tracked,
            estimate.joints_fresh,
            guidance,
            detections=job.annotate,
        )
        return CameraUpdate(estimate, solution, panel_jpeg(panel))


class CameraProcessor(Protocol):
    """Where the pipeline runs: in this process or in a worker process."""

    def process(self, job: CameraJob) -> CameraUpdate:
        """Raises RuntimeError when the frame cannot be worked out (it is then skipped)."""

    def stop(self) -> None: ...


class InProcessCamera:
    """The pipeline on the caller's thread (the stepped tests; a console without a worker)."""

    def __init__(self, pipeline: CameraPipeline) -> None:
        self.pipeline = pipeline

    def process(self, job: CameraJob) -> CameraUpdate:
        try:
            return self.pipeline.process(job)
        except ValueError as exc:  # an unreadable frame: skipped, as a worker would
            raise RuntimeError(str(exc)) from exc

    def stop(self) -> None:
        pass


class CameraStage:
    """Each new frame of a camera source, with the joints of its moment, through the pipeline;
    the latest update of the change under way kept for the tick.

    ``run`` is the camera thread's body; ``step`` works out the source's
    latest frame on the caller's thread (the stepped tests).
    """

    def __init__(
        self,
        camera: CameraSource,
        sensors: SensorSource,
        processor: CameraProcessor,
        *,
        stale_after_s: float,
        stage: Callable[[], Stage | None] = lambda: None,
        annotate: Callable[[], bool] = lambda: True,
    ) -> None:
        """``stage()``: the change's stage as the console has it now (its guidance is drawn on
        the image); ``annotate()``: whether anything is drawn on it (training without
        guidance: no)."""
        self.camera, self.sensors, self.processor = camera, sensors, processor
        self.stale_after_s = stale_after_s  # older joints put no {T} in {B}
        self.stage, self.annotate = stage, annotate
        self._lock = threading.Lock()
        self._change = 0
        self._latest: CameraUpdate | None = None
        self._last_index = -1

    def new_change(self) -> None:
        """A new attachment change: updates of the earlier one are dropped, the track restarts."""
        with self._lock:
            self._change += 1
            self._latest = None

    def latest(self) -> CameraUpdate | None:
        with self._lock:
            return self._latest

    def _job(self, frame: CameraFrame, at_s: float) -> CameraJob:
        # the joints of the image's moment: with later ones, {T} measured while the arm moves
        # is off by the arm's motion since (at 7 deg/s of the boom, 0.1 s is 4 cm at the hitch)
        reading = self.sensors.reading_at(frame.taken_s)
        fresh = reading is not None and abs(reading.age_s) <= self.stale_after_s
        joints = np.array(reading.joints.joints_rad) if fresh else None
        with self._lock:
            change = self._change
        # a recording's frame goes as its JPEG (30x smaller to send to a worker, decoded there)
        image = None if frame.jpeg is not None else frame.image
        return CameraJob(
            frame.index, at_s, image, frame.jpeg, joints, change, self.stage(), self.annotate()
        )

    def _work_out(self, frame: CameraFrame, at_s: float, stop: threading.Event | None) -> None:
        try:
            update = self.processor.process(self._job(frame, at_s))
        except RuntimeError as exc:
            # a bad frame, a worker being replaced: the tag ages, and the panel says so
            if stop is None or not stop.is_set():
                log.warning("camera frame %d could not be worked out: %s", frame.index, exc)
            return
        with self._lock:
            if update.estimate.change == self._change:  # not one of a change given up meanwhile
                self._latest = update

    def step(self, now_s: float) -> None:
        """Work out the source's latest frame if it is new, taken in at ``now_s``."""
        frame = self.camera.latest()
        if frame is not None and frame.index != self._last_index:
            self._last_index = frame.index
            self._work_out(frame, now_s, None)

    def run(self, stop: threading.Event) -> None:
        """The camera thread: each new frame, until ``stop`` is set."""
        for frame in new_frames(self.camera, stop, CAMERA_POLL_S):
            try:
                self._work_out(frame, frame.received_s, stop)
            except Exception:  # a bug must not stop the camera side
                log.exception("camera frame %d could not be worked out", frame.index)


def attachment_at(update: CameraUpdate | None, now_s: float, lost_after_s: float) -> TrackedPose:
    """The track as the latest camera frame left it, aged to ``now_s`` (its camera's clock)."""
    if update is None:
        return WAITING
    estimate = update.estimate
    return aged(estimate.tracked, estimate.at_s, now_s, lost_after_s)


def solved_attachment(update: CameraUpdate | None, tracked: TrackedPose) -> SolvedAttachment | None:
    """The attachment as the planner takes it: tracked now, with its docking solution."""
    if update is None or tracked.T_base_tee is None or update.solution is None:
        return None
    return SolvedAttachment(tracked.attachment, tracked.T_base_tee, update.solution)


@dataclass(frozen=True)
class PlannedTick:
    state: ConsoleState
    tracked: TrackedPose  # the attachment's track, aged to the tick
    image_recent: bool  # the camera's last image is recent enough to speak for now


def plan_tick(
    planner: Planner,
    time_s: float,
    now_s: float,
    reading: SensorReading | None,
    update: CameraUpdate | None,
    lost_after_s: float,
) -> PlannedTick:
    """One tick's planning from the latest sensor reading and camera update, the same live, in a
    replay and offline (console.recording.derive): ``time_s`` the session's time for the stage
    times, ``now_s`` the clock the camera's updates are stamped with."""
    tracked = attachment_at(update, now_s, lost_after_s)
    joints = None if reading is None else np.array(reading.joints.joints_rad)
    estimate = None if update is None else update.estimate
    image_recent = estimate is not None and now_s - estimate.at_s <= lost_after_s
    # what a recent image said when it located nothing ("the reference tag ... is not in
    # view"); an old one says nothing about now
    why_unseen = estimate.sighting.problem if image_recent else None
    state = planner.tick(
        time_s,
        joints,
        None if reading is None else reading.age_s,
        solved_attachment(update, tracked),
        None if reading is None else reading.joints.lock_engaged,
        why_unseen,
        None if reading is None else reading.joints.contact_closed,
    )
    return PlannedTick(state, tracked, image_recent)
