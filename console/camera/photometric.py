"""A tag's corners from its whole picture: the printed pattern, blurred, fitted to the image.

Edges alone (console.camera.detect.refine_corners) are exact on a sharp
image, but a blur wider than a tag cell mixes the black border with the
white data cells inside it, and every edge detector then moves the border
outwards: at 4 m and a blur of 1.5 px that is 1 % of the distance. Since the
tag's id says exactly what is printed, the fit renders that print through
the homography of the four corners, area-sampled as pixels integrate light
and blurred by a Gaussian, and moves the corners, the blur, the contrast and
the brightness until the rendering matches the image (Gauss-Newton, the
Jacobian from the rendering's gradient). The blur is then part of the model,
not a bias of the answer.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

# The model reaches this far into the white quiet zone around the black square (cells): the
# printed plates have 1.6 (tag_drawing.QUIET_ZONE x 8); beyond is whatever is behind the plate.
MODEL_QUIET_CELLS = 1.0
_SUPERSAMPLING = 4  # rendering samples per pixel each way, averaged: a pixel's area
_ITERATIONS = 5
_CONVERGED_PX = 0.01  # a step that moves no corner farther than this ends the fit
_MAX_MOVE_PX = 3.0  # from the starting corners: farther, the fit has found something else
_MAX_BLUR_PX = 4.0  # sigma; a tag blurred more than this keeps its starting corners
_MIN_CELL_PX = 2.5  # a tag this small has too few pixels per cell to fit
# A window (the pixels compared) is used again for starting corners this close to those it was
# made from (px): a tag creeping a little each frame gets a new one every few frames
_WINDOW_REUSE_PX = 0.15


@dataclass(frozen=True)
class PatternFit:
    corners_px: np.ndarray  # (4, 2), the detector's order
    blur_px: float  # the Gaussian's sigma (the mean of its axes') beyond the pixels' own area
    rms: float  # grey levels, of the fitted pixels
    pixels: int
    covariance_px2: np.ndarray  # (2, 2): the blur's, whose mean axis blur_px is
    # the pixels it compared, from its starting corners: the next frame's fit of a tag that has
    # not moved compares the same ones (fit_pattern's ``window``)
    window: _Window | None = field(default=None, repr=False, compare=False)


_SQUARE = np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 8.0], [0.0, 8.0]])


def _system(corners_px: np.ndarray) -> np.ndarray:
    """The 8x8 matrix A of A h = corners (u0, v0, u1, ...) for the homography's first 8
    entries (the last is 1)."""
    A = np.zeros((8, 8))
    for i, ((x, y), (u, v)) in enumerate(zip(_SQUARE, corners_px)):
        A[2 * i] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        A[2 * i + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
    return A


def _homography(corners_px: np.ndarray) -> np.ndarray:
    """Cell coordinates (column, row; the black square from 0 to 8, row 0 at the top as printed)
    to pixels, in double precision (cv2's is single): the square-to-quadrilateral mapping in
    closed form (Heckbert, "Fundamentals of Texture Mapping", 1989), no linear solve."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = np.asarray(corners_px, dtype=np.float64)
    sx, sy = x0 - x1 + x2 - x3, y0 - y1 + y2 - y3
    dx1, dx2, dy1, dy2 = x1 - x2, x3 - x2, y1 - y2, y3 - y2
    det = dx1 * dy2 - dx2 * dy1
    g = (sx * dy2 - dx2 * sy) / det
    h = (dx1 * sy - sx * dy1) / det
    unit = np.array(
        [
            [x1 - x0 + g * x1, x3 - x0 + h * x3, x0],
            [y1 - y0 + g * y1, y3 - y0 + h * y3, y0],
            [g, h, 1.0],
        ]
    )
    return unit * [1.0 / 8.0, 1.0 / 8.0, 1.0]  # the unit square's columns scaled to 8 cells


def _apply(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = points @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:]


class PatternModel:
    """A tag's print (8 x 8 cells and the quiet zone), as a picture fine enough to render from."""

    def __init__(self, cells: np.ndarray, px_per_cell: int = 24) -> None:
        q = MODEL_QUIET_CELLS
        self.px_per_cell = px_per_cell
        margin = int(round((q + 2.0) * px_per_cell))  # white beyond the model's reach, for the blur
        picture = np.kron(cells.astype(np.float32), np.ones((px_per_cell, px_per_cell), np.float32))
        self.picture = cv2.copyMakeBorder(
            picture, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=1.0
        )
        self.margin_cells = margin / px_per_cell

    def render(self, H: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """The print (0 black, 1 white) as the pixels of ``box`` (x0, y0, x1, y1) see it, each
        the mean over its area."""
        x0, y0, x1, y1 = box
        s, r = _SUPERSAMPLING, self.px_per_cell
        # picture pixel j covers cell coordinates [j / r - margin, (j + 1) / r - margin): its
        # centre is at cell (j + 0.5) / r - margin
        picture_from_cell = np.array(
            [
                [r, 0.0, r * self.margin_cells - 0.5],
                [0.0, r, r * self.margin_cells - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )
        # fine pixel k of the box: its centre at image x0 - 0.5 + (k + 0.5) / s
        image_from_fine = np.array(
            [[1.0 / s, 0.0, x0 - 0.5 + 0.5 / s], [0.0, 1.0 / s, y0 - 0.5 + 0.5 / s], [0, 0, 1]]
        )
        fine_to_picture = picture_from_cell @ np.linalg.inv(H) @ image_from_fine
        size = (s * (x1 - x0), s * (y1 - y0))
        fine = cv2.warpPerspective(
            self.picture,
            fine_to_picture,
            size,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=1.0,
        )
        return cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA).astype(np.float64)


def _homography_derivative(corners_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(h, dh/dc): the homography's first 8 entries for these corners, and how they move per
    pixel that one of the corners' 8 coordinates moves (8 x 8), from the 8x8 linear system of
    the four correspondences, differentiated."""
    A = _system(corners_px)
    h = np.linalg.solve(A, corners_px.astype(np.float64).ravel())
    # A(c) h = c: d/dc_k gives A dh + (dA/dc_k) h = e_k, dA/dc_k nonzero in row k only
    rhs = np.eye(8)
    for k in range(8):
        x, y = _SQUARE[k // 2]
        rhs[k, k] += h[6] * x + h[7] * y  # the row's -u x, -u y entries, differentiated
    return h, np.linalg.solve(A, rhs)


_CENTRAL_DIFFERENCE = np.array([[-0.5, 0.0, 0.5]])  # d/dx, as cv2.filter2D correlates
_SECOND_DIFFERENCES = (
    np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 1.0], [0.0, 0.0, 0.0]]),  # d2/dx2
    np.array([[0.0, 1.0, 0.0], [0.0, -2.0, 0.0], [0.0, 1.0, 0.0]]),  # d2/dy2
    np.array([[1.0, 0.0, -1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 1.0]]) / 4.0,  # d2/dxdy
)


def _largest_variance(covariance: np.ndarray) -> float:
    """The larger eigenvalue of a symmetric 2x2 matrix (px^2: the blur's long axis), in closed
    form."""
    a, b, c = float(covariance[0, 0]), float(covariance[0, 1]), float(covariance[1, 1])
    return 0.5 * (a + c) + float(np.hypot(0.5 * (a - c), b))


def _blurred(picture: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """The picture through a Gaussian of ``covariance`` (2x2, px^2): round for focus, long
    along the travel for motion."""
    largest = _largest_variance(covariance)
    if largest <= 1e-4:
        return picture
    if abs(covariance[0, 1]) < 1e-6 and abs(covariance[0, 0] - covariance[1, 1]) < 1e-6:
        sigma = float(np.sqrt(covariance[0, 0]))
        return cv2.GaussianBlur(picture, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    radius = int(np.ceil(3.0 * np.sqrt(largest)))
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1].astype(np.float64)
    # a floor under the narrow axis: a sharp direction is a delta on the pixel grid
    inverse = np.linalg.inv(covariance + np.eye(2) * 0.02)
    kernel = np.exp(
        -0.5 * (inverse[0, 0] * x * x + 2 * inverse[0, 1] * x * y + inverse[1, 1] * y * y)
    )
    return cv2.filter2D(picture, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)


@dataclass(frozen=True)
class _Window:
    """The pixels a fit compares: those the model reaches (the black square and MODEL_QUIET_CELLS
    of white around it), in a box grown by the blur's reach for the rendering; and what the
    model's derivative needs of each, from the starting corners."""

    box: tuple[int, int, int, int]  # x0, y0, x1, y1: the rendered pixels
    pad_px: int  # the box's margin beyond the fitted pixels
    image_shape: tuple[int, int]  # of the image it was made for
    corners_px: np.ndarray  # (4, 2): the corners it was made from
    inside: np.ndarray  # (N,): the fitted pixels' flat indices in the box
    target: np.ndarray  # (N,) their grey levels
    cells: np.ndarray  # (2, N): their cell coordinates (column, row)
    pixels: np.ndarray  # (2, N): their x, y in the box (from its corner: small numbers)
    inverse_depth: np.ndarray  # (N,): 1 / the homography's third coordinate there
    h_from_corners: np.ndarray  # (8, 8): the box's homography entries per corner coordinate


def _pad_px(covariance: np.ndarray) -> int:
    """The rendering's margin that a blur of ``covariance`` needs: 3 sigma of its long axis,
    and a pixel for the gradient's neighbours."""
    return int(np.ceil(3.0 * np.sqrt(max(_largest_variance(covariance), 0.0)))) + 1


def _window(gray: np.ndarray, corners: np.ndarray, pad_px: int) -> _Window | None:
    h, w = gray.shape
    q = MODEL_QUIET_CELLS
    H = _homography(corners)
    outline = np.array([[-q, -q], [8 + q, -q], [8 + q, 8 + q], [-q, 8 + q]])
    reach = _apply(H, outline)
    x0, y0 = np.floor(reach.min(axis=0)).astype(int) - pad_px
    x1, y1 = np.ceil(reach.max(axis=0)).astype(int) + pad_px
    if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
        return None  # the print is cut by the image's border
    # the fitted pixels: those whose cell coordinates lie within the model's reach (a hair
    # inside it). A homography maps that square's edges to the edges of a convex quad, so they
    # are the pixels inside the quad: four half-planes over the box, and the cell coordinates
    # worked out for those pixels only
    edge = q - 0.05
    quad = _apply(
        H, np.array([[-edge, -edge], [8 + edge, -edge], [8 + edge, 8 + edge], [-edge, 8 + edge]])
    )
    xs = np.arange(x0, x1, dtype=np.float64)[None, :]
    ys = np.arange(y0, y1, dtype=np.float64)[:, None]
    (ux, uy), (wx, wy) = quad[1] - quad[0], quad[2] - quad[1]
    turn = np.sign(ux * wy - uy * wx)  # the quad's winding in the image
    inside_box = np.ones((y1 - y0, x1 - x0), dtype=bool)
    for i in range(4):
        (ax, ay), (dx, dy) = quad[i], quad[(i + 1) % 4] - quad[i]
        inside_box &= (dx * (ys - ay) - dy * (xs - ax)) * turn > 0.0
    inside = np.flatnonzero(inside_box)  # indexing by these is quicker than by the mask
    rows, columns = np.nonzero(inside_box)
    pixels = np.array([columns, rows], dtype=np.float64)  # in the box, from its corner
    # the homography in the box's own pixels, and its derivative by the corners: from these
    # corners once (the fit moves them by tenths of a pixel, which changes these by less than a
    # thousandth)
    h, h_from_corners = _homography_derivative(corners - (x0, y0))
    H_box = np.append(h, 1.0).reshape(3, 3)
    cells = _apply(np.linalg.inv(H_box), pixels.T).T
    inverse_depth = 1.0 / (h[6] * cells[0] + h[7] * cells[1] + 1.0)
    target = gray[y0:y1, x0:x1].ravel()[inside].astype(np.float64)
    box = (int(x0), int(y0), int(x1), int(y1))
    return _Window(
        box,
        pad_px,
        gray.shape,
        np.array(corners, dtype=np.float64),
        inside,
        target,
        cells,
        pixels,
        inverse_depth,
        h_from_corners,
    )


def _corner_columns(window: _Window, gx: np.ndarray, gy: np.ndarray, out: np.ndarray) -> None:
    """d(model)/d(h) into ``out`` (N, 8), for the gradient (gx, gy) of the model at the fitted
    pixels: the print moves with the homography, so a pixel sees what was that far the other
    way. With u = (h0 x + h1 y + h2) / w and v = (h3 x + h4 y + h5) / w, each column is
    -(gx du/dh_k + gy dv/dh_k); times h_from_corners it is per corner coordinate."""
    x, y = window.cells
    u, v = window.pixels
    a = -gx * window.inverse_depth
    b = -gy * window.inverse_depth
    c = -(a * u + b * v)
    for k, column in enumerate((a * x, a * y, a, b * x, b * y, b, c * x, c * y)):
        out[:, k] = column


def fit_pattern(
    gray: np.ndarray,
    corners_px: np.ndarray,
    model: PatternModel,
    blur_px: float = 0.7,
    covariance_px2: np.ndarray | None = None,
    window: _Window | None = None,
) -> PatternFit | None:
    """The corners (and the blur) at which the rendered print best matches the image, from
    starting corners within a pixel or two and a starting blur (round, ``blur_px``, or a
    covariance, px^2: the last frame's); None where it cannot be fitted. It stops at the
    first step that moves no corner by _CONVERGED_PX: from the last frame's answer, for a
    tag that has not moved, that is the first. ``window``: the last frame's fit's pixels (its
    PatternFit.window), compared again in this image where they were made for an image of its
    size and from corners within _WINDOW_REUSE_PX of the starting ones (the pixels' cell
    coordinates then differ by a few thousandths, as within one fit); else made afresh."""
    start = corners_px.astype(np.float64)
    corners = start.copy()
    sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    if not np.isfinite(sides).all() or sides.min() / 8.0 < _MIN_CELL_PX:
        return None
    covariance = (  # the blur's, px^2
        np.eye(2) * blur_px**2 if covariance_px2 is None else _covariance(covariance_px2)
    )
    if (
        window is not None
        and window.pad_px >= _pad_px(covariance)
        and window.image_shape == gray.shape
        and np.abs(window.corners_px - corners).max() <= _WINDOW_REUSE_PX
    ):
        x0, y0, x1, y1 = window.box
        target = gray[y0:y1, x0:x1].ravel()[window.inside].astype(np.float64)
        window = replace(window, target=target)
    else:
        window = _window(gray, corners, _pad_px(covariance))
    contrast = brightness = None
    rms = np.inf
    iterations = 0
    while iterations < _ITERATIONS:
        if window is None:
            return None
        if _pad_px(covariance) > window.pad_px:  # the blur grew past the rendering's margin
            window = _window(gray, corners, _pad_px(covariance))  # (at most 13 px: a few times)
            continue
        iterations += 1
        inside, target = window.inside, window.target
        picture = model.render(_homography(corners), window.box)
        blurred = _blurred(picture, covariance)
        if contrast is None:  # the grey levels of black and white, by least squares
            seen = blurred.ravel()[inside]
            spread = float(np.var(seen))
            if not spread > 0.0:
                return None
            contrast = float(np.mean((seen - seen.mean()) * (target - target.mean()))) / spread
            brightness = float(target.mean()) - contrast * float(seen.mean())
            if not contrast > 10.0:
                return None
        modelled = brightness + contrast * blurred
        residual = target - modelled.ravel()[inside]
        rms = float(np.sqrt(np.mean(residual**2)))
        J = _jacobian(window, modelled, blurred, contrast)
        step = _solved(_normal(window, J), window, J.T @ residual)
        if step is None:
            return None
        corners = corners + step[:8].reshape(4, 2)
        covariance = _covariance(covariance + np.array([[step[8], step[10]], [step[10], step[9]]]))
        contrast, brightness = contrast + step[11], brightness + step[12]
        if not np.isfinite(corners).all() or np.abs(corners - start).max() > _MAX_MOVE_PX:
            return None
        if np.abs(step[:8]).max() < _CONVERGED_PX:
            break
    blur = float(np.sqrt(0.5 * np.trace(covariance)))  # the axes' mean variance
    return PatternFit(corners, blur, rms, len(window.target), covariance, window)


def _jacobian(
    window: _Window, modelled: np.ndarray, blurred: np.ndarray, contrast: float
) -> np.ndarray:
    """d(model)/d(the 8 homography entries, the blur's 3, contrast, brightness) at the fitted
    pixels (N, 13)."""
    inside = window.inside
    # central differences (np.gradient's; the box's border rows, where they differ, are
    # never fitted: the pad is at least a pixel)
    gx = cv2.filter2D(modelled, -1, _CENTRAL_DIFFERENCE).ravel()[inside]
    gy = cv2.filter2D(modelled, -1, _CENTRAL_DIFFERENCE.T).ravel()[inside]
    J = np.empty((len(inside), 13))
    _corner_columns(window, gx, gy, J[:, :8])  # d(model)/d(h), turned to corners in _normal
    # the heat equation: d(blurred)/d(covariance_ij) = d2(blurred)/dx_i dx_j / 2 (the
    # off-diagonal entry counted twice)
    for k, (weight, kernel) in enumerate(zip((0.5, 0.5, 1.0), _SECOND_DIFFERENCES)):
        second = cv2.filter2D(blurred, -1, kernel, borderType=cv2.BORDER_REFLECT)
        J[:, 8 + k] = weight * contrast * second.ravel()[inside]
    J[:, 11] = blurred.ravel()[inside]
    J[:, 12] = 1.0
    return J


def _turn(window: _Window) -> np.ndarray:
    """The Jacobian's columns per homography entry to per corner coordinate (13 x 13)."""
    turn = np.eye(13)
    turn[:8, :8] = window.h_from_corners
    return turn


def _normal(window: _Window, J: np.ndarray) -> np.ndarray:
    """The Gauss-Newton normal matrix per corner coordinate: the Jacobian's first 8 columns
    times h_from_corners, applied to the 13 x 13 products rather than to every pixel's row;
    a hair of damping on its diagonal."""
    turn = _turn(window)
    normal = turn.T @ (J.T @ J) @ turn
    normal.flat[:: len(normal) + 1] *= 1.0 + 1e-6
    return normal


def _solved(normal: np.ndarray, window: _Window, gradient: np.ndarray) -> np.ndarray | None:
    """The step (8 corner coordinates, the blur's 3, contrast, brightness) for J^T r =
    ``gradient`` per homography entry; None if the system is singular."""
    try:
        return np.linalg.solve(normal, _turn(window).T @ gradient)
    except np.linalg.LinAlgError:
        return None


def _covariance(matrix: np.ndarray) -> np.ndarray:
    """A blur's covariance kept a covariance: symmetric, its axes between 0 and _MAX_BLUR_PX."""
    symmetric = 0.5 * (matrix + matrix.T)
    largest = _largest_variance(symmetric)
    smallest = float(np.trace(symmetric)) - largest
    if 0.0 <= smallest and largest <= _MAX_BLUR_PX**2:
        return symmetric  # within bounds already (the usual case): nothing to clip
    values, vectors = np.linalg.eigh(symmetric)
    values = np.clip(values, 0.0, _MAX_BLUR_PX**2)
    return vectors @ np.diag(values) @ vectors.T
