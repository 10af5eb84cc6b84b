"""The camera's estimate: one camera frame to the tags, the attachment's {T} in {B} tracked over
frames, and {C} in {B}. Nothing of the plan.

Per camera frame: detect and locate the tags ({T} in {W}, eq. 3), put {T}
in {B} through the joints of the frame's moment, and track it there (the
pipeline then draws the panel's image, console.pipeline). Pure of threads and I/O; the
console's camera pipeline (console.pipeline) runs it, in a process of its own
(console.camera.worker) or, for the stepped tests, in-process.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.detect import TagObservation
from console.camera.intrinsics import CameraIntrinsics
from console.camera.locator import AttachmentLocator
from console.core.compensation import tee_in_base
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import Attachment, RobotModel
from console.core.stages import Stage
from console.core.tracking import (
    Sighting,
    TeeCandidates,
    TeeTracker,
    TrackedPose,
    TrackingSettings,
)


@dataclass(frozen=True)
class CameraJob:
    """A camera frame to work out, with what the estimate needs from the rest of the console."""

    index: int  # the source's frame index
    at_s: float  # when the frame was taken in (the source's clock)
    image: np.ndarray | None  # BGR, or None when ``jpeg`` carries it (30x smaller to send)
    jpeg: bytes | None
    joints_rad: np.ndarray | None  # theta1..theta5 at the frame (None: no fresh sensor data)
    change: int  # which attachment change the frame belongs to: a new one starts the track afresh
    stage: Stage | None = None  # the change's stage as the console last had it: its guidance
    # the detections and the guidance drawn on the panel's image (off: the image as the camera
    # gave it, as a trainee without the planning sees it)
    annotate: bool = True


@dataclass(frozen=True)
class CameraEstimate:
    """What one camera frame says, each pose in one frame always."""

    index: int
    at_s: float
    change: int
    tags: tuple[TagObservation, ...]  # every tag detected, T_camera_tag each
    sighting: Sighting  # {T} in {W} from this image alone (T_hitch_tee), or why not
    tracked: TrackedPose  # {T} in {B}, filtered over frames (T_base_tee), as at ``at_s``
    T_base_camera: np.ndarray | None  # {C} in {B} through the reference tag and the joints
    joints_fresh: bool  # the frame came with fresh, finite joints (else nothing is placed in {B})


class CameraEstimator:
    """See and track, one frame at a time: the tracker is kept per attachment change."""

    def __init__(
        self,
        robot: RobotModel,
        attachments: dict[str, Attachment],
        intrinsics: CameraIntrinsics,
        tracking: TrackingSettings,
    ) -> None:
        self.robot, self.intrinsics, self.tracking = robot, intrinsics, tracking
        self.locator = AttachmentLocator(robot, list(attachments.values()), intrinsics, tracking)
        self._change: int | None = None
        self._tracker: TeeTracker | None = None

    def _tracker_for(self, change: int) -> TeeTracker:
        if change != self._change or self._tracker is None:
            # tracked in {B}, where the attachment stands still while the arm moves (in {W} it
            # moves with the arm)
            self._tracker = TeeTracker.from_settings(self.tracking)
            self._change = change
        return self._tracker

    def estimate(self, job: CameraJob) -> CameraEstimate:
        return self.see(job)[0]

    def see(self, job: CameraJob) -> tuple[CameraEstimate, np.ndarray]:
        """The estimate, and the frame's image (BGR) it was made from."""
        image = job.image
        if image is None:
            image = cv2.imdecode(np.frombuffer(job.jpeg, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise ValueError(f"camera frame {job.index} is not a readable JPEG")
        report = self.locator.look(image)
        sighting = report.sighting
        joints = job.joints_rad
        seen = T_base_camera = None
        # only fresh, finite joints put {T} in {B}: through stale angles a sighting is no sighting
        if joints is not None and np.isfinite(joints).all():
            if sighting.T_hitch_tee is not None:
                T_hitch_tee = (sighting.T_hitch_tee, *sighting.alternatives)
                seen = TeeCandidates(
                    sighting.attachment,
                    tuple(tee_in_base(self.robot, joints, T) for T in T_hitch_tee),
                )
            if sighting.T_hitch_camera is not None:
                T_base_hitch = forward_kinematics(self.robot.arm, joints)[FRAME_NAMES.index("W")]
                T_base_camera = T_base_hitch @ sighting.T_hitch_camera
        tracked = self._tracker_for(job.change).update(job.at_s, seen)
        estimate = CameraEstimate(
            job.index,
            job.at_s,
            job.change,
            report.observations,
            sighting,
            tracked,
            T_base_camera,
            joints is not None and bool(np.isfinite(joints).all()),
        )
        return estimate, image
