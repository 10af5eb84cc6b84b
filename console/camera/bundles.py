"""Several tags on one rigid part posed as one: every visible corner in one PnP.

A part may carry tags on several faces (its config's [[extra_tags]]). Each
tag alone is a small square, whose pose IPPE may mirror and whose corners a
grazing view blurs; their corners together pin the part down, so one tag
hidden or seen edge-on costs nothing and a single square's ambiguity goes.
The answer is said as the pose of the part's first (naming) tag, so what
follows (console.core.tracking.locate) is the same for one tag or many.
"""

from __future__ import annotations

import cv2
import numpy as np

from console.camera.detect import TagObservation, pose_from_rodrigues, tag_corners_m
from console.camera.intrinsics import CameraIntrinsics
from console.core.compensation import frame_in_link
from console.core.model import TagPlate
from console.core.tracking import TagPose
from console.core.transforms import inverse_transform

# A tag of a bundle whose corners reproject worse than this (RMS px) after the fit of all
# disagrees with the others (seen nearly edge-on, or not where the config says): it is left out.
MAX_TAG_RMS_PX = 0.5
_ITERATIONS = 10  # Gauss-Newton steps of the weighted fit, from each start


def _in_main(main: TagPlate, plate: TagPlate) -> np.ndarray:
    """T_main_plate: a tag's frame in the part's naming tag's frame (both fixed on the part)."""
    return inverse_transform(frame_in_link(main.frame)) @ frame_in_link(plate.frame)


def _as_main(observation: TagObservation, T_main_plate: np.ndarray, main: TagPlate) -> TagPose:
    """One tag's own pose, said as the naming tag's."""
    T_plate_main = inverse_transform(T_main_plate)
    mirror = observation.T_camera_mirror
    return TagPose(
        main.tag_id,
        observation.T_camera_tag @ T_plate_main,
        observation.view_angle_rad,
        observation.ambiguity,
        None if mirror is None else mirror @ T_plate_main,
        observation.mirror_apart_rad,
    )


def _fit(usable, in_main, plates, main, camera) -> tuple[np.ndarray, np.ndarray] | None:
    """(T_camera_main from all the tags' corners, each tag's RMS reprojection px), or None."""
    object_points = np.concatenate(
        [
            (in_main[o.tag_id] @ np.c_[tag_corners_m(plates[o.tag_id].size_m), np.ones(4)].T).T[
                :, :3
            ]
            for o in usable
        ]
    )
    image_points = np.concatenate([o.corners_px for o in usable]).astype(np.float64)
    # from each tag's pose and its mirror: the corners of all decide between them
    starts = [_as_main(o, in_main[o.tag_id], main) for o in usable]
    guesses = [p.T_camera_tag for p in starts] + [
        p.T_camera_mirror for p in starts if p.T_camera_mirror is not None
    ]
    # each tag's corners weighted by how finely the image resolves it: its shortest side in
    # pixels (a tag seen nearly edge-on has short sides and corners that are only roughly placed)
    sides = np.array(
        [
            np.linalg.norm(o.corners_px - np.roll(o.corners_px, -1, axis=0), axis=1).min()
            for o in usable
        ]
    )
    weights = np.repeat((sides / sides.max()) ** 2, 4)  # per corner, the best-resolved tag at 1
    best, best_cost, best_each = None, np.inf, None
    for guess in guesses:
        rvec = cv2.Rodrigues(guess[:3, :3])[0].ravel()
        tvec = guess[:3, 3].copy()
        for _ in range(_ITERATIONS):
            projected, jacobian = cv2.projectPoints(
                object_points, rvec, tvec, camera.matrix, camera.distortion
            )
            residual = (image_points - projected.reshape(-1, 2)) * weights[:, None]
            J = jacobian[:, :6].reshape(-1, 2, 6) * weights[:, None, None]
            J = J.reshape(-1, 6)
            try:
                step = np.linalg.lstsq(J, residual.ravel(), rcond=None)[0]
            except np.linalg.LinAlgError:
                break
            rvec, tvec = rvec + step[:3], tvec + step[3:]
            if np.abs(step).max() < 1e-9:
                break
        if not (np.isfinite(rvec).all() and np.isfinite(tvec).all()) or not tvec[2] > 0:
            continue
        projected, _ = cv2.projectPoints(
            object_points, rvec, tvec, camera.matrix, camera.distortion
        )
        squared = np.sum((projected.reshape(-1, 2) - image_points) ** 2, axis=1)
        cost = float(np.sum(weights**2 * squared))
        if np.isfinite(cost) and cost < best_cost:
            best, best_cost = pose_from_rodrigues(rvec, tvec), cost
            best_each = np.sqrt(squared.reshape(-1, 4).mean(axis=1))
    return None if best is None else (best, best_each)


def part_pose(
    observations: list[TagObservation],
    plates: dict[int, TagPlate],
    main: TagPlate,
    camera: CameraIntrinsics,
    max_view_angle_rad: float,
) -> tuple[TagPose, tuple[int, ...]] | None:
    """The part's pose from its tags in one image, as its naming tag's TagPose, and the ids of
    the tags it rests on; None if none of them is usable (each then speaks for itself)."""
    usable = [
        o
        for o in observations
        if o.T_camera_tag is not None and o.view_angle_rad <= max_view_angle_rad
    ]
    if not usable:
        return None
    # the most trustworthy first: every corner refined, then the least ambiguous, then face-on
    usable.sort(key=lambda o: (not o.refined, o.ambiguity, o.view_angle_rad))
    in_main = {o.tag_id: _in_main(main, plates[o.tag_id]) for o in usable}
    single = (_as_main(usable[0], in_main[usable[0].tag_id], main), (usable[0].tag_id,))
    if len(usable) == 1:
        return single
    while len(usable) > 1:
        fitted = _fit(usable, in_main, plates, main, camera)
        if fitted is None:
            return single
        best, per_tag_rms = fitted
        worst = int(np.argmax(per_tag_rms))
        if per_tag_rms[worst] <= MAX_TAG_RMS_PX:
            break
        if len(usable) == 2:
            # two tags that disagree share the misfit by their weights, not by which is wrong
            # (seen in training: the better-resolved tag, with two corners the edges could not
            # refine, 10 cm deeper than the other; the fit followed it and the other, the
            # right one, had the larger misfit): the more trustworthy one stands alone
            return single
        # of three or more, the tag whose corners disagree with the others' (seen edge-on, or
        # not where the config says) is left out, and the rest fitted again
        usable = usable[:worst] + usable[worst + 1 :]
    if len(usable) == 1:
        return _as_main(usable[0], in_main[usable[0].tag_id], main), (usable[0].tag_id,)
    view = min(o.view_angle_rad for o in usable)
    # one pose for all the corners: no mirror to confuse it with
    return TagPose(main.tag_id, best, view, 0.0, None, 0.0), tuple(o.tag_id for o in usable)
