"""Fiducial tags in a camera image: AprilTag 36h11 through cv2.aruco, corners refined to a few
hundredths of a pixel, each tag's pose by IPPE_SQUARE.

Corners: the detector's, then the edges' lines (refine_corners), then for a
small tag the whole print fitted (console.camera.photometric), where a blur
spans its cells. Searched around the tags of the last frame when there were
any (a region of interest), the whole frame when one is lost and every few
frames, so that a tag coming into view is found.

A tag's frame is OpenCV's marker frame: origin at the tag's centre, X to the
right and Y up as printed, Z out of its face towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from console.camera.intrinsics import CameraIntrinsics
from console.camera.photometric import PatternFit, PatternModel, fit_pattern

DICTIONARY = cv2.aruco.DICT_APRILTAG_36h11


def tag_corners_m(size_m: float) -> np.ndarray:
    """The tag's corners in its own frame, in the order cv2.aruco and IPPE_SQUARE use."""
    h = size_m / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class TagObservation:
    """One tag seen in one image: its corners, and its pose in the camera if its size is known."""

    tag_id: int
    corners_px: np.ndarray  # (4, 2), subpixel
    T_camera_tag: np.ndarray | None  # 4x4; None for an id of unknown size
    reprojection_px: float  # RMS of the chosen pose
    # best / second-best reprojection error: near 1 means the pose may be the mirror one
    ambiguity: float
    view_angle_rad: float  # between the tag's normal and the line of sight: near pi/2 is grazing
    # IPPE's other solution, T_camera_tag too: a small tag far away may be this one
    T_camera_mirror: np.ndarray | None = None
    # the rotation between the two solutions: near 0 (face on) they are one pose, whatever the
    # ratio of their errors says
    mirror_apart_rad: float = float("nan")
    blur_px: float = float("nan")  # the blur the print's fit found (nan: not fitted)
    # every corner from fitted edges or the print's fit; False: an edge did not fit (its
    # corners are the detector's whole pixels, a pixel off, which at a grazing 60 degrees is
    # centimetres of depth), so the tag speaks last in a bundle (bundles.part_pose)
    refined: bool = True


# Edge refinement (see refine_corners): samples per edge; the profile across an
# edge reaches this far each side, but never past 40 % of a tag cell (where the
# next, inner edge begins); its step; how often the profile is centred afresh on
# the edge found; the most a corner may move, and the largest RMS distance of an
# edge's points from its fitted line (px); the least contrast across an edge (grey levels).
_EDGE_SAMPLES = 24
_PROFILE_HALF_PX = 5.0
_MIN_PROFILE_HALF_PX = 1.5  # a sharp edge's window: its pixel and the next each side
_PROFILE_STEP_PX = 0.125
_CENTRING_PASSES = 4
_MAX_CORNER_MOVE_PX = 3.0
_MAX_EDGE_RESIDUAL_PX = 0.25
_MIN_EDGE_CONTRAST = 20.0


def edge_points(
    gray: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    half_px: float | np.ndarray,
    passes: int = _CENTRING_PASSES,
) -> tuple[np.ndarray, np.ndarray]:
    """Where each edge from ``starts[i]`` to ``ends[i]`` (N, 2) crosses _EDGE_SAMPLES pixel rows
    (an edge nearer upright) or columns (nearer level): the points (N, K, 2) and whether each
    was found (N, K).

    Each crossing is the centroid of the intensity's gradient along the row,
    the row's pixels joined by straight lines: the centroid of the step, which
    a pixel's mean over its square keeps, so it is unbiased at any angle and
    wherever the edge falls within a pixel. The row is sampled on a fixed grid
    of eighths of a pixel, so that the joins at the pixels' centres are
    sampled exactly, and never resampled across rows (bilinear profiles across
    the edge, and a halfway crossing on them, are off by up to 0.08 px on a
    sharp edge). The window reaches ``half_px`` each side, across the edge (one
    for all edges, or one per edge), and is centred afresh on each crossing
    found: centred, a symmetric blur cuts it evenly. The edges of several tags
    go through in one call: the work is per sample, the overhead per call.
    """
    h, w = gray.shape
    flat = gray.ravel()
    along = ends - starts
    upright = np.abs(along[:, 1]) >= np.abs(along[:, 0])  # (N,): crossings along rows
    s = np.linspace(0.15, 0.85, _EDGE_SAMPLES)
    base = starts[:, None, :] + s[None, :, None] * along[:, None, :]  # (N, K, 2)
    run_axis = np.where(upright, 0, 1)[:, None]  # the coordinate along the row (x for a row)
    fixed_axis = 1 - run_axis
    fixed = np.round(np.take_along_axis(base, fixed_axis[..., None], axis=2)[..., 0])
    a_run = np.take_along_axis(along, run_axis, axis=1)  # (N, 1)
    a_fixed = np.take_along_axis(along, fixed_axis, axis=1)
    s_run = np.take_along_axis(starts, run_axis, axis=1)
    s_fixed = np.take_along_axis(starts, fixed_axis, axis=1)
    crossing = s_run + (fixed - s_fixed) * a_run / a_fixed  # (N, K): the line's, to start
    # along the row, the window is longer than across the edge by 1 / cos of the edge's slant
    stretch = np.linalg.norm(along, axis=1, keepdims=True) / np.abs(a_fixed)  # (N, 1)
    half = np.broadcast_to(np.asarray(half_px, dtype=np.float64), (len(starts),))[:, None]
    reach = half * stretch  # (N, 1)
    limit_run = np.where(upright, w, h)[:, None, None]
    limit_fixed = np.where(upright, h, w)[:, None]
    found = (fixed >= 1) & (fixed < limit_fixed - 1)
    fixed_i = np.clip(fixed, 0, limit_fixed - 1).astype(np.intp)
    # the image's flat index of a row's pixel: the row's start plus the run times its stride
    stride = np.where(upright, 1, w)[:, None, None]
    row_start = np.where(upright[:, None], fixed_i * w, fixed_i)[..., None]  # (N, K, 1)
    start_crossing = crossing.copy()
    for n in range(passes):
        steps = int(np.ceil(float(reach.max()) / _PROFILE_STEP_PX))
        grid = np.arange(-steps, steps + 1) * _PROFILE_STEP_PX  # (M,)
        # the eighth-pixel grid's point nearest the crossing, and the samples either side
        at = np.round(crossing / _PROFILE_STEP_PX)[..., None] * _PROFILE_STEP_PX + grid
        offset = at - crossing[..., None]  # (N, K, M): from the crossing, exact and small
        within = np.abs(offset) <= reach[..., None]
        left = np.floor(at)
        fraction = at - left
        left = left.astype(np.intp)
        inside = (left >= 0) & (left + 1 < limit_run)
        np.clip(left, 0, limit_run - 2, out=left)
        index = row_start + left * stride
        before = flat[index].astype(np.float64)
        values = before + fraction * (flat[index + stride] - before)
        gradient = np.diff(values, axis=2)
        gradient *= within[..., 1:] & within[..., :-1]
        middles = offset[..., :-1] + 0.5 * _PROFILE_STEP_PX  # from the crossing
        step = gradient.sum(axis=2)  # the contrast across the edge, signed
        ok = (inside | ~within).all(axis=2) & (np.abs(step) > _MIN_EDGE_CONTRAST)
        moved = (gradient * middles).sum(axis=2) / np.where(ok, step, 1.0)
        ok &= np.abs(moved) < reach  # a centroid outside its window is no edge
        if n == 0:
            # the window narrowed to what the edge's blur needs (4 sigma each side): the
            # samples far out carry only the image's noise, weighted by their distance
            spread = (gradient * (middles - moved[..., None]) ** 2).sum(axis=2) / np.where(
                ok, step, 1.0
            )
            sigma = np.sqrt(np.clip(spread, 0.0, None)) / stretch  # across the edge, px
            typical = np.where(ok.any(axis=1), _masked_median(sigma, ok), half[:, 0])
            reach = np.clip(4.0 * typical[:, None], _MIN_PROFILE_HALF_PX, half) * stretch
        crossing = np.where(ok, crossing + moved, crossing)
        found &= ok
    found &= np.abs(crossing - start_crossing) <= _MAX_CORNER_MOVE_PX
    points = np.empty(base.shape)
    np.put_along_axis(points, run_axis[..., None].repeat(_EDGE_SAMPLES, 1), crossing[..., None], 2)
    np.put_along_axis(points, fixed_axis[..., None].repeat(_EDGE_SAMPLES, 1), fixed[..., None], 2)
    return points, found


def _masked_median(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """np.median of each row's kept values (N, K) -> (N,); a row with none gives inf."""
    ordered = np.sort(np.where(keep, values, np.inf), axis=1)
    count = keep.sum(axis=1)
    rows = np.arange(len(values))
    upper = ordered[rows, np.clip(count // 2, 0, values.shape[1] - 1)]
    lower = ordered[rows, np.clip((count - 1) // 2, 0, values.shape[1] - 1)]
    return np.where(count > 0, 0.5 * (upper + lower), np.inf)


def _fit_lines(points: np.ndarray, found: np.ndarray) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Each edge's total-least-squares line through its found points (N, K, 2): (a point, the
    unit direction), or None where too few were found or they stray from the line."""
    count = found.sum(axis=1)  # (N,)
    weight = found[..., None].astype(np.float64)
    centre = (points * weight).sum(axis=1) / np.maximum(count, 1)[:, None]
    spread = (points - centre[:, None, :]) * weight
    scatter = np.einsum("nki,nkj->nij", spread, spread)  # (N, 2, 2)
    values, vectors = np.linalg.eigh(scatter)  # ascending: the line's direction is the last
    residual = np.sqrt(np.clip(values[:, 0], 0.0, None) / np.maximum(count, 1))  # RMS off it
    good = (count >= _EDGE_SAMPLES // 2) & (residual <= _MAX_EDGE_RESIDUAL_PX)
    return [(centre[i], vectors[i, :, 1]) if good[i] else None for i in range(len(points))]


def _undistorted(points_px: np.ndarray, lens: CameraIntrinsics) -> np.ndarray:
    """Pixel positions (N, 2) as a lens without distortion would have put them."""
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
    ideal = cv2.undistortPoints(
        points_px.reshape(-1, 1, 2).astype(np.float64),
        lens.matrix,
        lens.distortion,
        None,
        None,
        lens.matrix,
        criteria=criteria,
    )
    return ideal.reshape(-1, 2)


def _distorted(points_px: np.ndarray, lens: CameraIntrinsics) -> np.ndarray:
    """Ideal (undistorted) pixel positions (N, 2) where the lens really puts them."""
    rays = np.c_[
        (points_px - [lens.cx_px, lens.cy_px]) / [lens.fx_px, lens.fy_px], np.ones(len(points_px))
    ]
    projected, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), lens.matrix, lens.distortion)
    return projected.reshape(-1, 2)


def _distorts(lens: CameraIntrinsics | None) -> bool:
    return lens is not None and bool(np.any(lens.distortion != 0.0))


def edge_lines_of_tags(
    gray: np.ndarray,
    tags_corners_px: list[np.ndarray],
    lens: CameraIntrinsics | None = None,
    passes: int = _CENTRING_PASSES,
) -> list[list[tuple[np.ndarray, np.ndarray] | None]]:
    """Each tag's four edges (edge i from corner i to corner i + 1) as fitted lines, (a point,
    the unit direction) each, or None where an edge was not found cleanly; every tag's edges
    measured together.

    Through a lens with distortion a straight edge is curved in the image: its
    points are then undistorted before the line is fitted, and the lines are in
    undistorted pixels (as the lens's pinhole would see them)."""
    corners = [np.asarray(c, dtype=np.float64) for c in tags_corners_px]
    lines: list[list[tuple[np.ndarray, np.ndarray] | None]] = [[None] * 4 for _ in corners]
    measured, halves = [], []
    for k, c in enumerate(corners):
        length = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
        if np.isfinite(length).all() and length.min() >= 8.0:
            measured.append(k)
            # 8 cells across the black square: the profile stays within 40 % of one
            halves.append(min(_PROFILE_HALF_PX, 0.4 * float(length.min()) / 8.0))
    if not measured:
        return lines
    starts = np.concatenate([corners[k] for k in measured])
    ends = np.concatenate([np.roll(corners[k], -1, axis=0) for k in measured])
    points, found = edge_points(gray, starts, ends, np.repeat(halves, 4), passes)
    if _distorts(lens):
        points = _undistorted(points.reshape(-1, 2), lens).reshape(points.shape)
    fitted = _fit_lines(points, found)
    for j, k in enumerate(measured):
        lines[k] = fitted[4 * j : 4 * j + 4]
    return lines


def edge_lines(
    gray: np.ndarray, corners_px: np.ndarray, lens: CameraIntrinsics | None = None
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """One tag's edge_lines_of_tags."""
    return edge_lines_of_tags(gray, [corners_px], lens)[0]


def _corners_from_lines(
    corners_px: np.ndarray,
    lines: list[tuple[np.ndarray, np.ndarray] | None],
    lens: CameraIntrinsics | None,
) -> np.ndarray:
    """The four edges' lines intersected: corner i joins edge i - 1 and edge i; a corner keeps
    ``corners_px``'s value unless both of its edges fit their lines closely."""
    c = np.asarray(corners_px, dtype=np.float64)
    refined = c.copy()
    for i in range(4):  # corner i joins edge i - 1 (into it) and edge i (out of it)
        if lines[i - 1] is None or lines[i] is None:
            continue
        (p, d), (q, e) = lines[i - 1], lines[i]
        # p + t d = q + s e, by Cramer's rule (d and e are unit vectors: the determinant is the
        # sine of the angle between the edges)
        sine = e[0] * d[1] - d[0] * e[1]
        if abs(sine) < 1e-6:
            continue
        r = q - p
        corner = p + ((e[0] * r[1] - r[0] * e[1]) / sine) * d
        if _distorts(lens):
            corner = _distorted(corner[None], lens)[0]
        if np.isfinite(corner).all() and np.linalg.norm(corner - c[i]) <= _MAX_CORNER_MOVE_PX:
            refined[i] = corner
    return refined


def refine_corners(
    gray: np.ndarray, corners_px: np.ndarray, lens: CameraIntrinsics | None = None
) -> np.ndarray:
    """Corners as the intersections of lines fitted to each edge's subpixel points (edge_points),
    in image pixels (through ``lens``'s distortion, if it has any).

    cv2's SUBPIX refinement is made for X-corners; on a tag's L-shaped corners
    it pulls them inwards by a few tenths of a pixel, which at 3 m is
    centimetres of depth. Its APRILTAG refinement fits the edges properly but
    costs ~0.15 s a frame. This fits them from a few hundred pixels. A corner
    keeps the detector's value unless both of its edges fit their lines closely.
    """
    return refine_corners_of_tags(gray, [corners_px], lens)[0]


def refine_corners_of_tags(
    gray: np.ndarray,
    tags_corners_px: list[np.ndarray],
    lens: CameraIntrinsics | None = None,
    passes: list[int] | None = None,
) -> list[np.ndarray]:
    """refine_corners for several tags, their edges measured together (edge_lines_of_tags), each
    with its number of centring passes (``passes``; all of them by default)."""
    passes = passes or [_CENTRING_PASSES] * len(tags_corners_px)
    refined: list[np.ndarray | None] = [None] * len(tags_corners_px)
    for count in sorted(set(passes)):
        group = [k for k, n in enumerate(passes) if n == count]
        lines = edge_lines_of_tags(gray, [tags_corners_px[k] for k in group], lens, count)
        for k, fits in zip(group, lines):
            refined[k] = _corners_from_lines(tags_corners_px[k], fits, lens)
    return refined


# Through a lens with distortion the print's fit (a homography in the image) is used only where
# the lens bends the tag's outline by less than this (px) off the homography of its corners:
# a small, far tag, where the fit matters, nearly always.
_FIT_MAX_BEND_PX = 0.03


def _bend_px(corners_px: np.ndarray, lens: CameraIntrinsics) -> float:
    """How far the lens puts the tag's edge midpoints off the straight lines between its
    corners: what a homography in the image cannot follow."""
    ideal = _undistorted(corners_px, lens)
    middles_ideal = 0.5 * (ideal + np.roll(ideal, -1, axis=0))
    middles = _distorted(middles_ideal, lens)
    chords = 0.5 * (corners_px + np.roll(corners_px, -1, axis=0))
    return float(np.linalg.norm(middles - chords, axis=1).max())


# A tag whose print will be fitted needs its edges only as the fit's start and as the measure
# of how far it moved since the last frame (TagDetector.fit_start): two centring passes, not
# four; the fit takes out what is left, and a tag that is not fitted after all is measured again
# with all four.
_START_PASSES = 2


def _cell_px(corners_px: np.ndarray) -> float:
    """Pixels per tag cell along the black square's shortest edge."""
    c = np.asarray(corners_px, dtype=np.float64)
    return float(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).min()) / 8.0


# Below this many pixels per tag cell the edge profiles (at most 40 % of a cell each side) are
# narrower than a blur of 1.5 px spans, and the white data cells inside the black border pull
# the edges outwards (1 % of the distance at 4 m): such a tag's whole print is fitted instead.
# Above it the edges are unbiased and ten times cheaper.
FIT_BELOW_CELL_PX = 8.0


def make_detector() -> cv2.aruco.ArucoDetector:
    parameters = cv2.aruco.DetectorParameters()
    # the corners are refined here (refine_corners, fit_pattern): cv2's own would be undone
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    # two threshold windows (3 and 13 px) instead of three: the third (23 px) found no tag in
    # the tests' scenes that these missed, and costs a third of the search
    parameters.adaptiveThreshWinSizeMax = 13
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), parameters)


# The print's fit of a tag seen in the last frame starts where that fit ended (console.camera.
# photometric stops at the first step under 0.01 px: one rendering instead of two for a tag
# that has not moved): as it was, where the tag's edges moved by less than _STILL_PX since (a
# still tag's two-pass edge corners move 0.03-0.06 px from frame to frame under a sensor's noise
# of 2 grey levels at 2.5-3.5 m, measured: within 0.15 px the move is the noise's, and the fit's
# first step takes out what is real); moved by the edges' move, where they moved by less than
# _FOLLOW_PX (the edges' blur bias is the same a frame later); from the edges, as for a tag not
# seen before, farther.
_STILL_PX = 0.15
_FOLLOW_PX = 3.0


class TagDetector:
    """cv2's 36h11 search, over the whole frame or around the tags it found last.

    One per camera stream: it remembers where the tags were. A frame is
    searched around them (each tag's box grown by ``margin`` of its size and
    ``motion_px``) while every tag of the last frame is found again there;
    the whole frame is searched when one is missing, and every
    ``full_every`` frames, so that a tag coming into view is found. It
    remembers each tag's last print fit too, where the next one starts
    (fit_start).
    """

    def __init__(self, full_every: int = 10, margin: float = 0.5, motion_px: float = 40.0) -> None:
        self.full_every, self.margin, self.motion_px = full_every, margin, motion_px
        self._aruco = make_detector()
        self._last: dict[int, np.ndarray] = {}
        self._since_full = 0
        self._models: dict[int, PatternModel] = {}
        self._fits: dict[int, tuple[np.ndarray, PatternFit]] = {}  # id -> (its edges, its fit)
        self.full_searches = 0  # counted, for the benchmark

    def forget(self) -> None:
        """As a new stream: no last tags and no last fits (the print models are kept)."""
        self._last, self._fits, self._since_full = {}, {}, 0

    def fit_start(self, tag_id: int, edges_px: np.ndarray) -> dict:
        """fit_pattern's start for this tag: its corners_px, and the last fit's covariance_px2
        and window where they apply, from its edges now and its last fit (_STILL_PX,
        _FOLLOW_PX)."""
        last = self._fits.get(tag_id)
        if last is None:
            return {"corners_px": edges_px}
        edges_then, fit = last
        moved = float(np.abs(edges_px - edges_then).max())
        if moved <= _STILL_PX:  # the same pixels compared again
            return {
                "corners_px": fit.corners_px,
                "covariance_px2": fit.covariance_px2,
                "window": fit.window,
            }
        if moved <= _FOLLOW_PX:
            return {
                "corners_px": fit.corners_px + (edges_px - edges_then),
                "covariance_px2": fit.covariance_px2,
            }
        return {"corners_px": edges_px}

    def remember_fit(self, tag_id: int, edges_px: np.ndarray, fit: PatternFit | None) -> None:
        if fit is None:
            self._fits.pop(tag_id, None)
        else:
            self._fits[tag_id] = (np.array(edges_px, dtype=np.float64), fit)

    def model(self, tag_id: int) -> PatternModel:
        if tag_id not in self._models:
            marker = cv2.aruco.generateImageMarker(
                cv2.aruco.getPredefinedDictionary(DICTIONARY), tag_id, 8, borderBits=1
            )
            self._models[tag_id] = PatternModel((marker > 127).astype(np.float64))
        return self._models[tag_id]

    def _search(self, gray: np.ndarray, x0: int = 0, y0: int = 0) -> dict[int, np.ndarray]:
        corners, ids, _ = self._aruco.detectMarkers(gray)
        found = {}
        for tag_corners, tag_id in zip(corners, [] if ids is None else ids.ravel()):
            found[int(tag_id)] = tag_corners.reshape(4, 2).astype(np.float64) + (x0, y0)
        return found

    def _regions(self, shape: tuple[int, int]) -> list[tuple[int, int, int, int]]:
        """Boxes (x0, y0, x1, y1) around the last tags, overlapping ones merged."""
        h, w = shape
        boxes = []
        for corners in self._last.values():
            size = float(np.ptp(corners, axis=0).max())
            grow = self.margin * size + self.motion_px
            lo, hi = corners.min(axis=0) - grow, corners.max(axis=0) + grow
            boxes.append(
                [
                    max(0, int(lo[0])),
                    max(0, int(lo[1])),
                    min(w, int(hi[0]) + 1),
                    min(h, int(hi[1]) + 1),
                ]
            )
        merged = True
        while merged and len(boxes) > 1:
            merged = False
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    a, b = boxes[i], boxes[j]
                    if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                        boxes[i] = [
                            min(a[0], b[0]),
                            min(a[1], b[1]),
                            max(a[2], b[2]),
                            max(a[3], b[3]),
                        ]
                        del boxes[j]
                        merged = True
                        break
                if merged:
                    break
        return [tuple(b) for b in boxes]

    def find(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """Tag id -> its four corners as cv2 found them (px, the frame's), unrefined."""
        found: dict[int, np.ndarray] = {}
        if self._last and self._since_full < self.full_every:
            for x0, y0, x1, y1 in self._regions(gray.shape):
                found.update(self._search(gray[y0:y1, x0:x1], x0, y0))
            if set(self._last) <= set(found):
                self._since_full += 1
                self._last = found
                return self._found(found)
        self.full_searches += 1
        self._since_full = 0
        found = self._search(gray)
        self._last = found
        return self._found(found)

    def _found(self, found: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """The last fits of tags not found in this frame are forgotten: one that comes back
        starts afresh."""
        self._fits = {k: v for k, v in self._fits.items() if k in found}
        return found


def pose_from_rodrigues(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """T_camera_tag from solvePnP's rotation vector and translation."""
    T_camera_tag = np.eye(4)
    T_camera_tag[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_camera_tag[:3, 3] = tvec.ravel()
    return T_camera_tag


def tag_pose(
    corners_px: np.ndarray, size_m: float, camera: CameraIntrinsics
) -> tuple[np.ndarray, float, float, np.ndarray | None] | None:
    """(T_camera_tag, RMS reprojection px, ambiguity, the mirror solution) from IPPE_SQUARE, or
    None if it fails.

    Ambiguity is 1 (fully ambiguous) when the second solution cannot be
    compared; a pose that is not finite is no pose.
    """
    try:
        found, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            tag_corners_m(size_m),
            corners_px.astype(np.float64),
            camera.matrix,
            camera.distortion,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
    except cv2.error:
        return None
    errors = np.asarray(errors, dtype=float).ravel()
    if not found or len(errors) == 0:
        return None
    poses = [pose_from_rodrigues(r, t) for r, t in zip(rvecs, tvecs)]
    order = np.argsort(np.where(np.isfinite(errors), errors, np.inf))
    best = int(order[0])
    if not (np.isfinite(errors[best]) and np.isfinite(poses[best]).all()):
        return None
    mirror, ambiguity = None, 1.0
    if len(poses) > 1:
        second = int(order[1])
        if np.isfinite(errors[second]) and errors[second] > 0 and np.isfinite(poses[second]).all():
            mirror, ambiguity = poses[second], float(errors[best] / errors[second])
    return poses[best], float(errors[best]), ambiguity, mirror


def rotation_between_rad(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """The angle of the rotation that takes one pose's orientation to the other's."""
    cosine = (float(np.trace(T_a[:3, :3].T @ T_b[:3, :3])) - 1.0) / 2.0
    return float(np.arccos(np.clip(cosine, -1.0, 1.0)))


def _fitted(
    gray: np.ndarray,
    tag_id: int,
    edges_px: np.ndarray,
    detector: TagDetector,
    lens: CameraIntrinsics | None,
) -> PatternFit | None:
    """The print's fit of a small tag seen through a lens straight enough for it, from where the
    detector says it starts (TagDetector.fit_start); None where it is not fitted or the fit
    fails. The detector remembers the fit, or that there is none."""
    straight = not _distorts(lens) or _bend_px(edges_px, lens) <= _FIT_MAX_BEND_PX
    fit = None
    if _cell_px(edges_px) < FIT_BELOW_CELL_PX and straight:
        start = detector.fit_start(tag_id, edges_px)
        fit = fit_pattern(gray, model=detector.model(tag_id), **start)
        if fit is None and len(start) > 1:  # the last fit led astray: from the edges
            fit = fit_pattern(gray, edges_px, detector.model(tag_id))
    detector.remember_fit(tag_id, edges_px, fit)
    return fit


def corners_of(
    gray: np.ndarray,
    tag_id: int,
    found_px: np.ndarray,
    detector: TagDetector,
    lens: CameraIntrinsics | None = None,
    edges_px: np.ndarray | None = None,
    coarse: bool = False,
):
    """(corners, the blur px the print's fit found or nan, whether every corner was refined):
    the edges' lines (``edges_px`` where refine_corners has already given them; ``coarse``: with
    _START_PASSES only), and for a small tag the fit of its whole print from them."""
    corners = refine_corners(gray, found_px, lens) if edges_px is None else edges_px
    fit = _fitted(gray, tag_id, corners, detector, lens)
    if fit is None and coarse:
        # the edges of _START_PASSES only: measured in full, they may put the tag on the other
        # side of a fit's limits (FIT_BELOW_CELL_PX, _MIN_CELL_PX), so the fit is tried again
        corners = refine_corners(gray, found_px, lens)
        fit = _fitted(gray, tag_id, corners, detector, lens)
    if fit is not None:
        return fit.corners_px, fit.blur_px, True
    # refine_corners leaves a corner at the detector's value where one of its edges did not fit
    kept = bool(np.any(np.all(corners == np.asarray(found_px, dtype=np.float64), axis=1)))
    return corners, float("nan"), not kept


def detect_tags(
    image: np.ndarray,
    camera: CameraIntrinsics,
    sizes_m: dict[int, float],
    detector: TagDetector | None = None,
) -> list[TagObservation]:
    """Every 36h11 tag in the image; those whose id has a size get a pose."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    detector = detector or TagDetector()
    observations = []
    found = sorted(detector.find(gray).items())
    # the tags whose print will likely be fitted (as the detector's corners say) need only the
    # edges' start (_START_PASSES)
    coarse = [
        tag_id in sizes_m and _cell_px(corners) < FIT_BELOW_CELL_PX for tag_id, corners in found
    ]
    passes = [_START_PASSES if c else _CENTRING_PASSES for c in coarse]
    edges = refine_corners_of_tags(gray, [corners for _, corners in found], camera, passes)
    for (tag_id, found_px), edges_px, rough in zip(found, edges, coarse):
        size = sizes_m.get(tag_id)
        if size is None:
            observations.append(
                TagObservation(tag_id, edges_px, None, float("nan"), float("nan"), float("nan"))
            )
            continue
        points, blur, refined = corners_of(
            gray, tag_id, found_px, detector, camera, edges_px, rough
        )
        solved = tag_pose(points, size, camera)
        if solved is None:
            observations.append(
                TagObservation(
                    tag_id,
                    points,
                    None,
                    float("nan"),
                    1.0,
                    float("nan"),
                    None,
                    float("nan"),
                    blur,
                    refined,
                )
            )
            continue
        pose, error, ambiguity, mirror = solved
        to_tag = pose[:3, 3] / np.linalg.norm(pose[:3, 3])
        view = float(np.arccos(np.clip(-(pose[:3, 2] @ to_tag), -1.0, 1.0)))
        apart = float("nan") if mirror is None else rotation_between_rad(pose, mirror)
        observations.append(
            TagObservation(
                tag_id, points, pose, error, ambiguity, view, mirror, apart, blur, refined
            )
        )
    return observations
