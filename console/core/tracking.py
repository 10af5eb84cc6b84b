"""Which tags are which, where the attachment is relative to the quick-hitch, and tracking it over
frames.

Pure: the camera adapter hands in tag poses (T_camera_tag) with their
quality; this says what they mean. The reference tag gives {R}; an
attachment's tag says which attachment it is and, through its constant
offset, where its {T} is. Eq. (3) then gives {T} in {W}, whatever the
camera's mounting. The tracker then filters {T} over frames in whichever
fixed frame it is given (the console tracks T_base_tee).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from console.core.compensation import (
    inverse_transform,
    part_in_camera,
    reference_in_hitch,
    tee_in_hitch,
)
from console.core.model import Attachment, RobotModel, TagPlate
from console.core.transforms import rotation_exp, rotation_log

REFERENCE = "reference"  # the part name of {R}


@dataclass(frozen=True)
class TrackingSettings:
    """Which tag poses are used and how the attachment's pose is filtered over frames
    (``assets/console.toml`` [tracking])."""

    max_view_angle_rad: float  # a tag seen more obliquely gives no pose
    max_ambiguity: float  # IPPE's best/second-best error ratio above this: maybe the mirror pose
    # ... when the two differ by more than this; closer (a tag face on) they are one pose
    mirror_apart_rad: float
    jump_m: float  # a pose farther than this from the track is an outlier ...
    jump_rad: float
    confirm_frames: int  # ... unless this many in a row agree on it
    smoothing: float  # weight of each new pose in the running average, (0, 1]
    lost_after_s: float  # no good pose for this long: lost
    max_speed_m_s: float = 0.5  # how fast the tracked {T} may truly move (the robot driving)
    max_turn_rad_s: float = 0.35
    # weight of each new pose's surprise in the track's velocity (an alpha-beta filter); 0: no
    # velocity, a steady motion is then followed a lag behind
    velocity_smoothing: float = 0.0


@dataclass(frozen=True)
class TagPose:
    """A tag as the camera saw it, in plain numbers."""

    tag_id: int
    T_camera_tag: np.ndarray | None  # None for an id of unknown size
    view_angle_rad: float  # 0 face on, pi/2 grazing
    ambiguity: float  # IPPE's best/second-best reprojection error: near 1, maybe the mirror pose
    T_camera_mirror: np.ndarray | None = None  # IPPE's other solution for the same tag
    mirror_apart_rad: float = float("nan")  # the rotation between the two solutions


@dataclass(frozen=True)
class TagRegistry:
    """Tag id to (part, plate): the reference tag on the quick-hitch and each attachment's tags
    (the first of them names it)."""

    plates: dict[int, tuple[str, TagPlate]]

    @property
    def sizes_m(self) -> dict[int, float]:
        return {tag_id: plate.size_m for tag_id, (_, plate) in self.plates.items()}


def tag_registry(robot: RobotModel, attachments: list[Attachment]) -> TagRegistry:
    plates: dict[int, tuple[str, TagPlate]] = {
        plate.tag_id: (REFERENCE, plate) for plate in robot.reference_tags
    }
    for attachment in attachments:
        for plate in attachment.tags:
            tag_id = plate.tag_id
            if tag_id in plates:
                raise ValueError(
                    f"tag id {tag_id} of {attachment.name} is also {plates[tag_id][0]}'s"
                )
            plates[tag_id] = (attachment.name, plate)
    return TagRegistry(plates)


@dataclass(frozen=True)
class Sighting:
    """What one image says about the attachment, in {W}.

    ``T_hitch_tee`` is set when the reference tag and an attachment tag were
    both usable; ``problem`` says why not, or what else to know.
    """

    attachment: str | None
    T_hitch_tee: np.ndarray | None
    others: tuple[tuple[str, np.ndarray], ...]  # further attachments in view, T_hitch_tee each
    unknown_ids: tuple[int, ...]
    rejected: tuple[str, ...]  # tags seen but not used, and why
    problem: str | None
    # T_hitch_tee had either tag's pose been IPPE's mirror solution: one image cannot always
    # tell, frames can
    alternatives: tuple[np.ndarray, ...] = ()
    # the tags this sighting rests on (the panel draws them apart from the rest)
    used_ids: tuple[int, ...] = ()
    # {C} in {W} through the reference tag: where the camera is
    T_hitch_camera: np.ndarray | None = None


def _usable(
    pose: TagPose, max_view_angle_rad: float, max_ambiguity: float, mirror_apart_rad: float
) -> str | None:
    # written as "not <= limit" so that NaN is refused too
    if pose.T_camera_tag is None or not np.isfinite(pose.T_camera_tag).all():
        return f"tag {pose.tag_id} has no pose"
    if not pose.view_angle_rad <= max_view_angle_rad:
        angle_deg = math.degrees(pose.view_angle_rad)
        return f"tag {pose.tag_id} is seen at {angle_deg:.0f} deg, too obliquely"
    # ambiguous only if the mirror solution is almost as good and another pose: face on, the two
    # coincide and their errors' ratio says nothing (a NaN angle counts as apart)
    if not pose.ambiguity <= max_ambiguity and not pose.mirror_apart_rad <= mirror_apart_rad:
        return f"tag {pose.tag_id}'s pose is ambiguous (mirror solution almost as good)"
    return None


def locate(
    robot: RobotModel,
    registry: TagRegistry,
    tags: list[TagPose],
    *,
    max_view_angle_rad: float,
    max_ambiguity: float,
    mirror_apart_rad: float = 0.0,
) -> Sighting:
    """{T} in {W} from one image's tags (eq. 3), or why it cannot be had."""
    unknown = tuple(sorted(t.tag_id for t in tags if t.tag_id not in registry.plates))
    rejected, reference, seen = [], None, []
    for pose in tags:
        if pose.tag_id not in registry.plates:
            continue
        reason = _usable(pose, max_view_angle_rad, max_ambiguity, mirror_apart_rad)
        if reason:
            rejected.append(reason)
            continue
        part, plate = registry.plates[pose.tag_id]
        if part == REFERENCE:
            reference = pose
        else:
            mirror = pose.T_camera_mirror
            T_camera_mirrored = None if mirror is None else part_in_camera(mirror, plate)
            seen.append((part, part_in_camera(pose.T_camera_tag, plate), T_camera_mirrored))
    T_hitch_reference = reference_in_hitch(robot)
    T_hitch_camera = (
        None if reference is None else T_hitch_reference @ inverse_transform(reference.T_camera_tag)
    )
    if not seen:
        attachment_tags = [
            t for t in tags if registry.plates.get(t.tag_id, (REFERENCE,))[0] != REFERENCE
        ]
        if attachment_tags:
            problem = "the attachment tag is not usable"
        else:
            problem = "no tag in view" if not tags else "no attachment tag in view"
        used = () if reference is None else (reference.tag_id,)
        return Sighting(
            None,
            None,
            (),
            unknown,
            tuple(rejected),
            problem,
            used_ids=used,
            T_hitch_camera=T_hitch_camera,
        )
    if reference is None:
        return Sighting(
            seen[0][0],
            None,
            (),
            unknown,
            tuple(rejected),
            "the reference tag on the quick-hitch is not in view",
            used_ids=tuple(tag_id_of(registry, name) for name, _, _ in seen),
        )
    references = [reference.T_camera_tag]
    if reference.T_camera_mirror is not None:
        references.append(reference.T_camera_mirror)
    located = []
    for name, T_camera_tee, T_camera_mirrored in seen:
        tees = [T_camera_tee] + ([] if T_camera_mirrored is None else [T_camera_mirrored])
        # the first: both tags' best poses
        poses = [tee_in_hitch(T_hitch_reference, r, t) for r in references for t in tees]
        located.append((name, poses))
    # the nearest to the quick-hitch first
    located.sort(key=lambda item: float(np.linalg.norm(item[1][0][:3, 3])))
    name, poses = located[0]
    problem = None
    if len(located) > 1:
        problem = f"{len(located)} attachments in view: guiding to the nearest, {name}"
    others = tuple((other, other_poses[0]) for other, other_poses in located[1:])
    used = (reference.tag_id,) + tuple(tag_id_of(registry, n) for n, _ in located)
    return Sighting(
        name,
        poses[0],
        others,
        unknown,
        tuple(rejected),
        problem,
        tuple(poses[1:]),
        used,
        T_hitch_camera,
    )


def tag_id_of(registry: TagRegistry, part: str) -> int:
    """The tag id of a part."""
    return next(tag_id for tag_id, (name, _) in registry.plates.items() if name == part)


def rotation_angle_rad(r: np.ndarray) -> float:
    """The angle of a rotation matrix."""
    return math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0)))


def _project_to_rotation(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


@dataclass(frozen=True)
class TeeCandidates:
    """One image's poses of {T} for the tracker, in {B}: the best first, then those it would be
    had either tag's pose been IPPE's mirror solution."""

    attachment: str
    T_base_tee: tuple[np.ndarray, ...]


class TrackState(StrEnum):
    WAITING = "waiting"  # never had a pose
    TRACKING = "tracking"
    LOST = "lost"  # had one, too old now


@dataclass(frozen=True)
class TrackedPose:
    """The attachment as the console shows it: the pose, its age, and whether it may be shown as
    live."""

    state: TrackState
    attachment: str | None
    T_base_tee: np.ndarray | None  # the filtered pose, None unless tracking
    age_s: float | None  # since the last good sighting
    outliers: int  # sightings rejected as jumps, in all


def aged(pose: TrackedPose, at_s: float, now_s: float, lost_after_s: float) -> TrackedPose:
    """A track as a frame at ``at_s`` left it, aged to ``now_s``: lost once too old, as the
    tracker itself would say at ``now_s``."""
    if pose.age_s is None:
        return pose
    age = pose.age_s + max(0.0, now_s - at_s)
    if pose.T_base_tee is not None and age > lost_after_s:
        return replace(pose, state=TrackState.LOST, T_base_tee=None, age_s=age)
    return replace(pose, age_s=age)


WAITING = TrackedPose(TrackState.WAITING, None, None, None, 0)


class TeeTracker:
    """Smooths {T}'s pose over frames and never shows a pose one frame alone vouches for.

    The poses are in one fixed frame (the console tracks T_base_tee: in {B}
    the attachment stands still while the arm moves). A track starts only
    once ``confirm_frames`` sightings in a row agree (with the first of them,
    so a slow drift cannot creep in); each sighting offers its best pose and
    the ones it would have with either tag's mirror IPPE solution, and
    agreement may come through any of them, which is what resolves a far
    tag's flip; of the ways through that agree, the one that most sightings'
    best solutions took wins. While tracking, the candidate nearest the track
    is blended in; a sighting with none near is an outlier, and the track
    moves only once ``confirm_frames`` such sightings agree (the attachment
    really moved). A track held only through mirror solutions while
    ``confirm_frames`` best solutions in a row agree elsewhere moves to them
    (it had started on a mirror pose).
    Seeing a different attachment is treated the same way. A lost track starts
    afresh. Time is passed in, so this stays pure and testable.
    """

    def __init__(
        self,
        *,
        jump_m: float,
        jump_rad: float,
        confirm_frames: int,
        smoothing: float,
        lost_after_s: float,
        max_speed_m_s: float = 0.0,
        max_turn_rad_s: float = 0.0,
        velocity_smoothing: float = 0.0,
    ) -> None:
        self._jump_m, self._jump_rad = jump_m, jump_rad
        # how fast the tracked frame may truly move (the robot driving): a sighting dt later may be
        # this much further
        self._speed, self._turn = max_speed_m_s, max_turn_rad_s
        self._confirm, self._alpha, self._lost_after = confirm_frames, smoothing, lost_after_s
        self._beta = velocity_smoothing
        self._pose: np.ndarray | None = None
        # the track's velocity in the fixed frame: m/s, and rad/s as a rotation vector
        self._velocity, self._spin = np.zeros(3), np.zeros(3)
        self._attachment: str | None = None
        self._last_good_s: float | None = None
        self._pending: list[tuple[float, str, list[np.ndarray]]] = []  # sightings waiting to agree
        # for each first candidate: its latest agreeing one, and how many best solutions it took
        self._hypotheses: list[tuple[np.ndarray, int]] = []
        self._outliers = 0

    @classmethod
    def from_settings(cls, settings: TrackingSettings) -> TeeTracker:
        """The tracker the console runs: every setting of ``[tracking]``, the speeds included."""
        return cls(
            jump_m=settings.jump_m,
            jump_rad=settings.jump_rad,
            confirm_frames=settings.confirm_frames,
            smoothing=settings.smoothing,
            lost_after_s=settings.lost_after_s,
            max_speed_m_s=settings.max_speed_m_s,
            max_turn_rad_s=settings.max_turn_rad_s,
            velocity_smoothing=settings.velocity_smoothing,
        )

    def _near(self, a: np.ndarray, b: np.ndarray, dt_s: float = 0.0) -> bool:
        return (
            np.linalg.norm(a[:3, 3] - b[:3, 3]) <= self._jump_m + self._speed * dt_s
            and rotation_angle_rad(a[:3, :3].T @ b[:3, :3]) <= self._jump_rad + self._turn * dt_s
        )

    def update(self, now_s: float, seen: TeeCandidates | None) -> TrackedPose:
        """The track after one image: ``seen`` holds its candidates (None: it gave no pose)."""
        if self._pose is not None and now_s - self._last_good_s > self._lost_after:
            self._pose = None  # lost: the next track starts afresh
        if seen is not None and seen.T_base_tee:
            candidates = list(seen.T_base_tee)
            if self._pose is not None and seen.attachment == self._attachment:
                dt = now_s - self._last_good_s
                predicted = self._predicted(dt)
                nearest = min(
                    candidates, key=lambda c: float(np.linalg.norm(c[:3, 3] - predicted[:3, 3]))
                )
                if self._near(nearest, predicted, dt):
                    self._blend(predicted, nearest, dt)
                    self._last_good_s = now_s
                    if nearest is candidates[0] or self._near(candidates[0], predicted, dt):
                        self._pending.clear()
                    else:
                        # held through a mirror solution while the image's best disagrees: if
                        # confirm_frames best solutions in a row agree with one another, the
                        # track was the mirror one, and it moves to theirs
                        self._confirm_pending(now_s, seen.attachment, candidates[:1])
                    return self.current(now_s)
                self._outliers += 1
            self._confirm_pending(now_s, seen.attachment, candidates)
        return self.current(now_s)

    def _confirm_pending(self, now_s: float, attachment: str, candidates: list[np.ndarray]) -> None:
        def fresh() -> None:
            self._pending = [(now_s, attachment, candidates)]
            # each hypothesis: its latest pose, and how many sightings' best solutions it took
            self._hypotheses = [(c, int(i == 0)) for i, c in enumerate(candidates)]

        if not self._pending or self._pending[0][1] != attachment:
            fresh()
            return
        # each hypothesis follows, sighting by sighting, a candidate near its last one (allowing
        # the time between)
        dt = now_s - self._pending[-1][0]
        followed = []
        for hypothesis, best_taken in self._hypotheses:
            near = [i for i, c in enumerate(candidates) if self._near(hypothesis, c, dt)]
            if near:
                i = min(
                    near,
                    key=lambda k: float(np.linalg.norm(candidates[k][:3, 3] - hypothesis[:3, 3])),
                )
                followed.append((candidates[i], best_taken + int(i == 0)))
        if not followed:
            fresh()
            return
        self._pending.append((now_s, attachment, candidates))
        self._hypotheses = followed
        if len(self._pending) >= self._confirm:
            # several ways through agree: the one most sightings' best solutions (IPPE's) took,
            # the first sighting's best on a tie (a far tag's first sighting may be its mirror)
            pose, _ = max(followed, key=lambda h: h[1])
            self._pose, self._attachment = pose.copy(), attachment
            self._velocity, self._spin = np.zeros(3), np.zeros(3)
            self._pending, self._hypotheses = [], []
            self._last_good_s = now_s

    def _predicted(self, dt_s: float) -> np.ndarray:
        """The track carried ``dt_s`` on at its velocity."""
        pose = self._pose.copy()
        pose[:3, 3] += self._velocity * dt_s
        pose[:3, :3] = rotation_exp(self._spin * dt_s) @ pose[:3, :3]
        return pose

    def _blend(self, predicted: np.ndarray, measured: np.ndarray, dt_s: float) -> None:
        """An alpha-beta filter on SE(3): the prediction moved by ``smoothing`` of the surprise,
        the velocity by ``velocity_smoothing`` of it per second (a steady motion is then
        followed without the lag a plain running average keeps)."""
        a, b = self._alpha, self._beta
        surprise = measured[:3, 3] - predicted[:3, 3]
        turn = rotation_log(measured[:3, :3] @ predicted[:3, :3].T)
        pose = np.eye(4)
        pose[:3, 3] = predicted[:3, 3] + a * surprise
        pose[:3, :3] = _project_to_rotation(rotation_exp(a * turn) @ predicted[:3, :3])
        self._pose = pose
        if b > 0.0 and dt_s > 1e-3:
            self._velocity = self._velocity + b * surprise / dt_s
            self._spin = self._spin + b * turn / dt_s

    def current(self, now_s: float) -> TrackedPose:
        if self._last_good_s is None:
            return TrackedPose(TrackState.WAITING, None, None, None, self._outliers)
        age = now_s - self._last_good_s
        if self._pose is None or age > self._lost_after:
            return TrackedPose(TrackState.LOST, self._attachment, None, age, self._outliers)
        return TrackedPose(
            TrackState.TRACKING, self._attachment, self._pose.copy(), age, self._outliers
        )
