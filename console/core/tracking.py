"""Which tags are which, where the attachment is relative to the quick-hitch, and tracking it over frames.

Pure: the camera adapter hands in tag poses (C_T_tag) with their quality;
this says what they mean. The reference tag gives {R}; an attachment's tag
says which attachment it is and, through its constant offset, where its {T}
is. Eq. (3) then gives {T} in {W}, whatever the camera's mounting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from console.core.compensation import hitch_to_reference, part_from_tag, tee_in_hitch
from console.core.model import Attachment, RobotModel, TagPlate

REFERENCE = "reference"  # the part name of {R}


@dataclass(frozen=True)
class TagPose:
    """A tag as the camera saw it, in plain numbers."""

    tag_id: int
    camera_to_tag: np.ndarray | None  # C_T_tag; None for an id of unknown size
    view_angle_rad: float  # 0 face on, pi/2 grazing
    ambiguity: float  # IPPE's best/second-best reprojection error: near 1, the pose may be the mirror one


@dataclass(frozen=True)
class TagRegistry:
    """Tag id to (part, plate): the reference tag on the quick-hitch and one tag per attachment type."""

    plates: dict[int, tuple[str, TagPlate]]

    @property
    def sizes_m(self) -> dict[int, float]:
        return {tag_id: plate.size_m for tag_id, (_, plate) in self.plates.items()}


def tag_registry(robot: RobotModel, attachments: list[Attachment]) -> TagRegistry:
    plates: dict[int, tuple[str, TagPlate]] = {robot.reference_tag.tag_id: (REFERENCE, robot.reference_tag)}
    for attachment in attachments:
        if attachment.tag.tag_id in plates:
            raise ValueError(f"tag id {attachment.tag.tag_id} of {attachment.name} is also {plates[attachment.tag.tag_id][0]}'s")
        plates[attachment.tag.tag_id] = (attachment.name, attachment.tag)
    return TagRegistry(plates)


@dataclass(frozen=True)
class Sighting:
    """What one image says about the attachment.

    ``hitch_to_tee`` (W_T_T) is set when the reference tag and an attachment
    tag were both usable; ``problem`` says why not, or what else to know.
    """

    attachment: str | None
    hitch_to_tee: np.ndarray | None
    others: tuple[tuple[str, np.ndarray], ...]  # further attachments in view, W_T_T each
    unknown_ids: tuple[int, ...]
    rejected: tuple[str, ...]  # tags seen but not used, and why
    problem: str | None


def _usable(pose: TagPose, max_view_angle_rad: float, max_ambiguity: float) -> str | None:
    if pose.view_angle_rad > max_view_angle_rad:
        return f"tag {pose.tag_id} is seen at {math.degrees(pose.view_angle_rad):.0f} deg, too obliquely"
    if pose.ambiguity > max_ambiguity:
        return f"tag {pose.tag_id}'s pose is ambiguous (mirror solution almost as good)"
    return None


def locate(
    robot: RobotModel, registry: TagRegistry, tags: list[TagPose], *, max_view_angle_rad: float, max_ambiguity: float
) -> Sighting:
    """{T} in {W} from one image's tags (eq. 3), or why it cannot be had."""
    unknown = tuple(sorted(t.tag_id for t in tags if t.tag_id not in registry.plates))
    rejected, reference, seen = [], None, []
    for pose in tags:
        if pose.tag_id not in registry.plates:
            continue
        reason = _usable(pose, max_view_angle_rad, max_ambiguity)
        if reason:
            rejected.append(reason)
            continue
        part, plate = registry.plates[pose.tag_id]
        if part == REFERENCE:
            reference = pose
        else:
            seen.append((part, part_from_tag(pose.camera_to_tag, plate)))
    if not seen:
        attachment_tags = [t for t in tags if registry.plates.get(t.tag_id, (REFERENCE,))[0] != REFERENCE]
        if attachment_tags:
            problem = "the attachment tag is not usable"
        else:
            problem = "no tag in view" if not tags else "no attachment tag in view"
        return Sighting(None, None, (), unknown, tuple(rejected), problem)
    if reference is None:
        return Sighting(seen[0][0], None, (), unknown, tuple(rejected), "the reference tag on the quick-hitch is not in view")
    hitch_to_ref = hitch_to_reference(robot)
    located = [(name, tee_in_hitch(hitch_to_ref, reference.camera_to_tag, camera_to_tee)) for name, camera_to_tee in seen]
    located.sort(key=lambda item: float(np.linalg.norm(item[1][:3, 3])))  # the nearest to the quick-hitch first
    name, pose = located[0]
    problem = None
    if len(located) > 1:
        problem = f"{len(located)} attachments in view: guiding to the nearest, {name}"
    return Sighting(name, pose, tuple(located[1:]), unknown, tuple(rejected), problem)


def rotation_angle_rad(r: np.ndarray) -> float:
    """The angle of a rotation matrix."""
    return math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0)))


def _project_to_rotation(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


@dataclass(frozen=True)
class TrackedPose:
    """The attachment as the console shows it: the pose, its age, and whether it may be shown as live."""

    state: str  # "tracking", "lost" (had one, too old now) or "waiting" (never had one)
    attachment: str | None
    hitch_to_tee: np.ndarray | None  # the filtered W_T_T, None unless tracking
    age_s: float | None  # since the last good sighting
    outliers: int  # sightings rejected as jumps, in all


class TeeTracker:
    """Smooths W_T_T over frames and refuses single-frame jumps (a flipped pose, a misread).

    A sighting far from the tracked pose is held back until ``confirm_frames``
    in a row agree with each other: then the attachment really moved, and the
    track restarts there. Time is passed in, so this stays pure and testable.
    """

    def __init__(self, *, jump_m: float, jump_rad: float, confirm_frames: int, smoothing: float, lost_after_s: float) -> None:
        self._jump_m, self._jump_rad = jump_m, jump_rad
        self._confirm, self._alpha, self._lost_after = confirm_frames, smoothing, lost_after_s
        self._pose: np.ndarray | None = None
        self._attachment: str | None = None
        self._last_good_s: float | None = None
        self._candidates: list[np.ndarray] = []
        self._outliers = 0

    def _near(self, a: np.ndarray, b: np.ndarray) -> bool:
        return (np.linalg.norm(a[:3, 3] - b[:3, 3]) <= self._jump_m
                and rotation_angle_rad(a[:3, :3].T @ b[:3, :3]) <= self._jump_rad)

    def update(self, now_s: float, sighting: Sighting | None) -> TrackedPose:
        if sighting is not None and sighting.hitch_to_tee is not None:
            measured = sighting.hitch_to_tee
            if self._pose is None or sighting.attachment != self._attachment or self._near(measured, self._pose):
                if self._pose is None or sighting.attachment != self._attachment:
                    self._pose, self._attachment = measured.copy(), sighting.attachment
                else:
                    self._blend(measured)
                self._candidates.clear()
                self._last_good_s = now_s
            else:
                self._outliers += 1
                if self._candidates and not self._near(measured, self._candidates[-1]):
                    self._candidates.clear()
                self._candidates.append(measured)
                if len(self._candidates) >= self._confirm:
                    self._pose = self._candidates[-1].copy()
                    self._candidates.clear()
                    self._last_good_s = now_s
        return self.current(now_s)

    def _blend(self, measured: np.ndarray) -> None:
        a = self._alpha
        pose = np.eye(4)
        pose[:3, 3] = (1 - a) * self._pose[:3, 3] + a * measured[:3, 3]
        pose[:3, :3] = _project_to_rotation((1 - a) * self._pose[:3, :3] + a * measured[:3, :3])
        self._pose = pose

    def current(self, now_s: float) -> TrackedPose:
        if self._last_good_s is None:
            return TrackedPose("waiting", None, None, None, self._outliers)
        age = now_s - self._last_good_s
        if age > self._lost_after:
            return TrackedPose("lost", self._attachment, None, age, self._outliers)
        return TrackedPose("tracking", self._attachment, self._pose.copy(), age, self._outliers)

