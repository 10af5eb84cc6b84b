"""The camera's side of the console: one camera frame to a tracked attachment, its plan and the
panel image.

Per camera frame: detect and locate the tags, put {T} in {B} through the
joints of the moment (eq. 3), track it, solve where to park and the docking
plan for it, and draw the detections on the image for the panel: ~20 ms of
work per frame. ``console.camera.worker`` runs it in a process of its own;
the deterministic tests step it in-process.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from console.camera.annotate import annotated_image, panel_jpeg
from console.camera.intrinsics import CameraIntrinsics, TrackingSettings
from console.camera.locator import AttachmentLocator
from console.core.compensation import tee_in_base
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import Attachment, RobotModel
from console.core.planner import Solution, solve_for_tee
from console.core.tracking import TeeTracker, TrackedPose


@dataclass(frozen=True)
class CameraJob:
    index: int  # the source's frame index
    at_s: float  # time.monotonic when the frame was taken in
    image: (
        np.ndarray | None
    )  # BGR, or None when ``jpeg`` carries it (a recording: 30x smaller to send)
    jpeg: bytes | None
    joints_rad: np.ndarray | None  # theta1..theta5 at the frame (None: no fresh sensor data)
    change: int  # which attachment change this frame belongs to: a new one starts the track afresh


@dataclass(frozen=True)
class CameraResult:
    index: int
    at_s: float
    change: int
    tracked: TrackedPose  # B_T_T tracked, at ``at_s``
    camera_in_base: np.ndarray | None  # B_T_C through the reference tag
    panel_jpeg: bytes  # the panel's image, detections drawn, as JPEG
    solution: Solution | None  # for tracked.hitch_to_tee, None when not tracking


class CameraSide:
    """See, track and solve, one frame at a time; no threads, no I/O."""

    def __init__(
        self,
        robot: RobotModel,
        attachments: dict[str, Attachment],
        intrinsics: CameraIntrinsics,
        tracking: TrackingSettings,
    ) -> None:
        self.robot, self.attachments, self.intrinsics, self.tracking = (
            robot,
            attachments,
            intrinsics,
            tracking,
        )
        self.locator = AttachmentLocator(robot, list(attachments.values()), intrinsics, tracking)
        self._change: int | None = None
        self._tracker: TeeTracker | None = None

    def _tracker_for(self, change: int) -> TeeTracker:
        if change != self._change or self._tracker is None:
            t = self.tracking
            # tracked in {B}, where the attachment stands still while the arm moves (in {W} it moves
            # with it)
            self._tracker = TeeTracker(
                jump_m=t.jump_m,
                jump_rad=t.jump_rad,
                confirm_frames=t.confirm_frames,
                smoothing=t.smoothing,
                lost_after_s=t.lost_after_s,
                max_speed_m_s=t.max_speed_m_s,
                max_turn_rad_s=t.max_turn_rad_s,
            )
            self._change = change
        return self._tracker

    def process(self, job: CameraJob) -> CameraResult:
        image = (
            job.image
            if job.image is not None
            else cv2.imdecode(np.frombuffer(job.jpeg, np.uint8), cv2.IMREAD_COLOR)
        )
        report = self.locator.look(image)
        sighting = report.sighting
        joints = job.joints_rad
        camera_in_base = None
        if joints is not None and np.isfinite(joints).all():
            if sighting.hitch_to_tee is not None:
                sighting = replace(
                    sighting,
                    hitch_to_tee=tee_in_base(self.robot, joints, sighting.hitch_to_tee),
                    alternatives=tuple(
                        tee_in_base(self.robot, joints, a) for a in sighting.alternatives
                    ),
                )
            if sighting.hitch_to_camera is not None:
                camera_in_base = (
                    forward_kinematics(self.robot.arm, joints)[FRAME_NAMES.index("W")]
                    @ sighting.hitch_to_camera
                )
        else:
            sighting = replace(
                sighting, hitch_to_tee=None
            )  # without the joints, {T} cannot be put in {B}
        tracked = self._tracker_for(job.change).update(job.at_s, sighting)
        solution = None
        if tracked.hitch_to_tee is not None and tracked.attachment in self.attachments:
            solution = solve_for_tee(
                self.robot, self.attachments[tracked.attachment], tracked.hitch_to_tee
            )
        panel = panel_jpeg(
            annotated_image(
                image, report.observations, sighting, self.locator.registry, self.intrinsics
            )
        )
        return CameraResult(
            job.index, job.at_s, job.change, tracked, camera_in_base, panel, solution
        )
