"""The camera image as the panel shows it: detections drawn, reduced to panel size, RGB.

Green: a tag the attachment's pose rests on (its axes drawn from the pose);
orange: seen but not used (grazing, ambiguous, a second attachment); red: an
id nobody registered. The top line says what the image gives, or why not.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from console.camera.detect import TagObservation
from console.camera.intrinsics import CameraIntrinsics
from console.camera.labels import Label, draw_labels, place_labels
from console.core.tracking import WAITING, Sighting, TagRegistry, TrackedPose, TrackState

PANEL_WIDTH_PX = 640  # wide enough to read the tag ids, small enough to send at the camera's rate
USED_BGR, UNUSED_BGR, UNKNOWN_BGR = (60, 220, 60), (0, 160, 255), (60, 60, 255)
JPEG_QUALITY = 80
LABEL_SCALE = 0.7  # Hershey's, per stroke unit: ~10 px tall on the panel image
USED_RANK, UNUSED_RANK = 2, 3  # after the guidance's (console.camera.overlay)


def _draw_axes(
    out: np.ndarray,
    T_camera_tag: np.ndarray,
    length_m: float,
    camera: CameraIntrinsics,
    width: int,
) -> None:
    """The tag's X (red), Y (green), Z (blue) axes (cv2.drawFrameAxes, without its warning at the
    image edge)."""
    points = np.array([[0, 0, 0], [length_m, 0, 0], [0, length_m, 0], [0, 0, length_m]], float)
    rvec, _ = cv2.Rodrigues(T_camera_tag[:3, :3])
    pixels, _ = cv2.projectPoints(
        points, rvec, T_camera_tag[:3, 3], camera.matrix, camera.distortion
    )
    origin, *ends = [tuple(int(round(v)) for v in p) for p in pixels.reshape(-1, 2)]
    for end, colour in zip(ends, ((0, 0, 255), (0, 255, 0), (255, 0, 0))):
        cv2.line(out, origin, end, colour, width, cv2.LINE_AA)


def banner(sighting: Sighting, tracked: TrackedPose, joints_fresh: bool) -> tuple[str, bool]:
    """The image's status line, and whether it is good news: what the console makes of the
    attachment (the tracked pose, as the panel says it), not what this image alone shows."""
    if sighting.problem is not None:
        return sighting.problem, False
    if sighting.T_hitch_tee is not None and not joints_fresh:
        return f"{sighting.attachment} seen; sensor data stale: not placed", False
    if tracked.state is TrackState.TRACKING:
        held = sighting.T_hitch_tee is None  # not in this frame: the track holds it a moment
        return f"{tracked.attachment} located" + (" (held)" if held else ""), True
    if sighting.T_hitch_tee is not None:  # the tracker waits for frames that agree
        return f"{sighting.attachment} seen, confirming", False
    return ("the attachment is not in view" if tracked.state is TrackState.LOST else ""), False


def annotated_image(
    image_bgr: np.ndarray,
    observations: tuple[TagObservation, ...],
    sighting: Sighting,
    registry: TagRegistry,
    camera: CameraIntrinsics,
    tracked: TrackedPose = WAITING,
    joints_fresh: bool = True,
    guidance: Callable[[np.ndarray, int], list[Label]] | None = None,
    detections: bool = True,
) -> np.ndarray:
    """A copy of the image with the detections drawn, at most PANEL_WIDTH_PX wide, as RGB; its
    status line says what the console makes of the attachment (``tracked``). ``guidance(out,
    line)`` draws the stage's guidance on the full image first (console.camera.overlay).
    ``detections`` False: nothing drawn, the image only (scaled as the panel shows it)."""
    out = image_bgr.copy() if image_bgr.ndim == 3 else cv2.cvtColor(image_bgr, cv2.COLOR_GRAY2BGR)
    line = max(1, round(out.shape[1] / PANEL_WIDTH_PX))  # about 2 px wide once scaled down
    labels: list[Label] = []
    if guidance is not None:  # under the detections: the tags stay readable
        labels += guidance(out, line)
    for o in observations if detections else ():
        known = o.tag_id in registry.plates
        colour = USED_BGR if o.tag_id in sighting.used_ids else UNUSED_BGR if known else UNKNOWN_BGR
        corners = np.round(o.corners_px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [corners], True, colour, 2 * line, cv2.LINE_AA)
        if o.tag_id in sighting.used_ids and o.T_camera_tag is not None:
            size = registry.plates[o.tag_id][1].size_m
            _draw_axes(out, o.T_camera_tag, 0.75 * size, camera, 2 * line)
        name = registry.plates[o.tag_id][0] if known else "unknown"
        top_left = o.corners_px.min(axis=0)  # the text starts at the tag's top left
        rank = USED_RANK if o.tag_id in sighting.used_ids else UNUSED_RANK
        labels.append(Label(f"{o.tag_id} {name}", tuple(top_left), colour, rank))
    status, ok = banner(sighting, tracked, joints_fresh)
    status_box = (0, 0, out.shape[1], 28 * line) if status and detections else (0, 0, 0, 0)
    # no label on the status line or on a tag's outline (what it names must stay in sight)
    tag_boxes = tuple(
        (
            *np.floor(o.corners_px.min(axis=0)).astype(int),
            *np.ceil(o.corners_px.max(axis=0)).astype(int),
        )
        for o in (observations if detections else ())
    )
    placed = place_labels(
        labels,
        (out.shape[1], out.shape[0]),
        LABEL_SCALE * line,
        2 * line,
        4 * line,
        (status_box, *tag_boxes),
    )
    draw_labels(out, placed, LABEL_SCALE * line, 2 * line)
    if status and detections:
        cv2.rectangle(out, (0, 0), (out.shape[1], 28 * line), (20, 20, 20), -1)
        cv2.putText(
            out,
            status,
            (8 * line, 20 * line),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.65 * line,
            USED_BGR if ok else UNUSED_BGR,
            line,
            cv2.LINE_AA,
        )
    if out.shape[1] > PANEL_WIDTH_PX:
        scale = PANEL_WIDTH_PX / out.shape[1]
        out = cv2.resize(
            out, (PANEL_WIDTH_PX, round(out.shape[0] * scale)), interpolation=cv2.INTER_AREA
        )
    return np.ascontiguousarray(out[..., ::-1])


def panel_jpeg(image_rgb: np.ndarray) -> bytes:
    """The panel image as the browsers get it: JPEG at JPEG_QUALITY (encoded where the camera
    side runs, so the console process moves ~40 kB per camera frame rather than the 0.7 MB of
    pixels, and never encodes)."""
    ok, encoded = cv2.imencode(
        ".jpg", np.ascontiguousarray(image_rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
    )
    if not ok:
        raise RuntimeError("the panel image could not be encoded as JPEG")
    return encoded.tobytes()
