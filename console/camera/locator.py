"""From a camera image to the attachment in {W}: detect the tags, name them, apply eq. (3)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from console.camera.bundles import part_pose
from console.camera.detect import TagDetector, TagObservation, detect_tags
from console.camera.intrinsics import CameraIntrinsics
from console.core.model import Attachment, RobotModel
from console.core.tracking import (
    Sighting,
    TagPose,
    TrackingSettings,
    locate,
    tag_id_of,
    tag_registry,
)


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
        self.stream = stream
        self.detector = TagDetector(full_every=10 if stream else 0)

    def look(self, image: np.ndarray) -> ImageReport:
        if not self.stream:  # a photograph owes nothing to the one before
            self.detector.forget()
        observations = detect_tags(image, self.camera, self.registry.sizes_m, self.detector)
        return ImageReport(tuple(observations), self.sighting(observations))

    def sighting(self, observations: list[TagObservation]) -> Sighting:
        """What the tags of one image say: each part's tags posed as one (bundles.part_pose), the
        quick-hitch's said as {R}'s, an attachment's as its naming tag's; unknown ids as they
        are."""
        poses: list[TagPose] = []
        by_part: dict[str, list[TagObservation]] = {}
        for o in observations:
            part = self.registry.plates.get(o.tag_id, (None,))[0]
            if o.T_camera_tag is None:
                poses.append(TagPose(o.tag_id, None, float("nan"), float("nan")))
            elif part is None:
                poses.append(_tag_pose(o))
            else:  # an attachment's tags, or the quick-hitch's ({R} and the rest of its bundle)
                by_part.setdefault(part, []).append(o)
        plates = {tag_id: plate for tag_id, (_, plate) in self.registry.plates.items()}
        bundled: dict[int, tuple[int, ...]] = {}  # naming id -> every tag its pose rests on
        for part, seen in by_part.items():
            main = plates[tag_id_of(self.registry, part)]
            posed = part_pose(seen, plates, main, self.camera, self.tracking.max_view_angle_rad)
            if posed is None:
                poses += [_tag_pose(o) for o in seen]  # none usable: each says why
                continue
            together, bundled[main.tag_id] = posed
            poses.append(together)
            # the tags left out (seen too obliquely) still say so
            poses += [
                _tag_pose(o)
                for o in seen
                if not o.view_angle_rad <= self.tracking.max_view_angle_rad
            ]
        sighting = locate(
            self.robot,
            self.registry,
            poses,
            max_view_angle_rad=self.tracking.max_view_angle_rad,
            max_ambiguity=self.tracking.max_ambiguity,
            mirror_apart_rad=self.tracking.mirror_apart_rad,
        )
        # the panel marks every tag a pose rests on, not only the part's naming one
        used = tuple(i for u in sighting.used_ids for i in bundled.get(u, (u,)))
        return replace(sighting, used_ids=used)


def _tag_pose(o: TagObservation) -> TagPose:
    return TagPose(
        o.tag_id,
        o.T_camera_tag,
        o.view_angle_rad,
        o.ambiguity,
        o.T_camera_mirror,
        o.mirror_apart_rad,
    )
