"""From a camera image to the attachment in {W}: detect the tags, name them, apply eq. (3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.camera.detect import TagDetector, TagObservation, detect_tags
from console.camera.intrinsics import CameraIntrinsics
from console.core.model import Attachment, RobotModel
from console.core.tracking import Sighting, TagPose, TrackingSettings, locate, tag_registry


@dataclass(frozen=True)
class ImageReport:
    observations: tuple[TagObservation, ...]
    sighting: Sighting


class AttachmentLocator:
    """One per camera: the detector, the tag registry and the settings, made once.

    A stream's frames are searched around the last frame's tags
    (detect.TagDetector); ``stream=False`` searches every image whole, as
    for photographs that have nothing to do with each other.
    """

    def __init__(
        self,
        robot: RobotModel,
        attachments: list[Attachment],
        camera: CameraIntrinsics,
        tracking: TrackingSettings,
        stream: bool = True,
    ) -> None:
        self.robot, self.camera, self.tracking = robot, camera, tracking
        self.registry = tag_registry(robot, attachments)
        self.detector = TagDetector(full_every=10 if stream else 0)

    def look(self, image: np.ndarray) -> ImageReport:
        observations = detect_tags(image, self.camera, self.registry.sizes_m, self.detector)
        poses = [
            TagPose(
                o.tag_id,
                o.T_camera_tag,
                o.view_angle_rad,
                o.ambiguity,
                o.T_camera_mirror,
                o.mirror_apart_rad,
            )
            for o in observations
            if o.T_camera_tag is not None
        ]
        unknown = [
            TagPose(o.tag_id, None, float("nan"), float("nan"))
            for o in observations
            if o.T_camera_tag is None
        ]
        sighting = locate(
            self.robot,
            self.registry,
            poses + unknown,
            max_view_angle_rad=self.tracking.max_view_angle_rad,
            max_ambiguity=self.tracking.max_ambiguity,
            mirror_apart_rad=self.tracking.mirror_apart_rad,
        )
        return ImageReport(tuple(observations), sighting)
