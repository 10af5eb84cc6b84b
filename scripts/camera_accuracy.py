"""The camera's accuracy and time per frame, beside a peer's on the same frames (issue 17).

Frames are ray-cast (tests/exact_scenes.py, not the console's own renderer):
one 0.15 m tag at 1 to 4 m, face on and turned by 30 and 55 degrees, under
four conditions (clean; a blur of 1.5 px; dim light with noise; JPEG at 80);
the figures per condition and distance (median and worst of the views) and
per view angle.
Each frame is posed by the console (console.camera.detect) and by
pupil-apriltags (the AprilTag 3 library's bindings, a test extra), each on
one thread, the image already decoded; the JPEG decode of the frame is timed
beside. Prints one JSON line when run alone; scripts/benchmark.py puts it
under "camera".
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from exact_scenes import Faults, Tag, facing, render  # noqa: E402

from console.camera.detect import TagDetector, detect_tags, rotation_between_rad  # noqa: E402
from console.camera.intrinsics import load_intrinsics  # noqa: E402

SIZE_M = 0.15
CONDITIONS = {
    "clean": Faults(),
    "blur_1p5px": Faults(blur_px=1.5),
    "dim_noisy": Faults(gain=0.45, noise=3.0),
    "jpeg_80": Faults(noise=1.0, jpeg_quality=80),
}
# apriltag's tag frame has X to the left of the print and Z into the tag; the console's
# (OpenCV's marker frame) X to the right and Z out (measured: R_peer^T R_ours = diag(-1, 1, -1))
APRILTAG_TO_MARKER = np.diag([-1.0, 1.0, -1.0])


def _peer():
    try:
        from pupil_apriltags import Detector
    except ImportError:
        return None
    return Detector(families="tag36h11", nthreads=1, quad_decimate=1.0, refine_edges=1)


def _timed(function, repeats: int = 3) -> tuple[object, float]:
    """(the result, the least of ``repeats`` timings in ms)."""
    best, result = math.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return result, best * 1e3


def _errors(T_found: np.ndarray | None, T_true: np.ndarray) -> tuple[float, float]:
    if T_found is None:
        return math.inf, math.inf
    position_mm = float(np.linalg.norm(T_found[:3, 3] - T_true[:3, 3])) * 1e3
    return position_mm, math.degrees(rotation_between_rad(T_found, T_true))


def _summary(values: list[float]) -> dict:
    finite = [v for v in values if math.isfinite(v)]
    return {
        "median": round(float(np.median(finite)), 3) if finite else None,
        "worst": round(float(np.max(finite)), 3) if finite else None,
        "missed": len(values) - len(finite),
    }


def run(distances_m=(1.0, 2.0, 3.0, 4.0), angles_deg=(0.0, 30.0, 55.0)) -> dict:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    camera = load_intrinsics()
    peer = _peer()
    fx, fy, cx, cy = camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px
    table: dict = {}
    # per condition, per view angle, per distance: (position mm, rotation deg), ours and peer's
    by_view: dict = {}
    ours_ms, peer_ms, decode_ms = [], [], []
    for name, faults in CONDITIONS.items():
        rows = {"ours": {}, "peer": {}}
        views = by_view.setdefault(name, {f"{a:g}deg": {} for a in angles_deg})
        for distance in distances_m:
            errors = {"ours": [], "peer": []}
            for k, angle in enumerate(angles_deg):
                T_true = facing(distance, 8.0 * (k % 2) - 4.0, angle)
                T_true[:3, 3] += (0.08 * (k - 1), -0.05, 0.0)
                image = render(camera, [Tag(1, SIZE_M, T_true)], faults)
                gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
                _, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
                decode_ms.append(_timed(lambda j=jpeg: cv2.imdecode(j, cv2.IMREAD_COLOR))[1])
                seen, ms = _timed(
                    lambda g=gray: detect_tags(g, camera, {1: SIZE_M}, TagDetector(0))
                )
                ours_ms.append(ms)
                pose = next((o.T_camera_tag for o in seen if o.tag_id == 1), None)
                errors["ours"].append(_errors(pose, T_true))
                if peer is not None:
                    found, ms = _timed(
                        lambda g=gray: peer.detect(
                            g,
                            estimate_tag_pose=True,
                            camera_params=(fx, fy, cx, cy),
                            tag_size=SIZE_M,
                        )
                    )
                    peer_ms.append(ms)
                    theirs = next((d for d in found if d.tag_id == 1), None)
                    pose = None
                    if theirs is not None and theirs.pose_R is not None:
                        pose = np.eye(4)
                        pose[:3, :3] = theirs.pose_R @ APRILTAG_TO_MARKER
                        pose[:3, 3] = np.ravel(theirs.pose_t)
                    errors["peer"].append(_errors(pose, T_true))
            for k, angle in enumerate(angles_deg):
                views[f"{angle:g}deg"][f"{distance:g}m"] = {
                    who: [None if not math.isfinite(v) else round(v, 3) for v in errors[who][k]]
                    for who in (("ours", "peer") if peer is not None else ("ours",))
                }
            for who in ("ours", "peer") if peer is not None else ("ours",):
                position = [e[0] for e in errors[who]]
                rotation = [e[1] for e in errors[who]]
                rows[who][f"{distance:g}m"] = {
                    "position_mm": _summary(position),
                    "rotation_deg": _summary(rotation),
                }
        table[name] = rows
    cv2.setNumThreads(threads)
    return {
        "frames": len(ours_ms),
        "ours_detect_pose_median_ms": round(float(np.median(ours_ms)), 2),
        "ours_detect_pose_worst_ms": round(float(np.max(ours_ms)), 2),
        "peer_detect_pose_median_ms": round(float(np.median(peer_ms)), 2) if peer_ms else None,
        "peer_detect_pose_worst_ms": round(float(np.max(peer_ms)), 2) if peer_ms else None,
        "jpeg_decode_median_ms": round(float(np.median(decode_ms)), 2),
        "peer": "pupil-apriltags (AprilTag 3), one thread" if peer else "not installed",
        "accuracy": table,
        # [position mm, rotation deg] per view: face on, turned 30 and 55 degrees (None: missed)
        "accuracy_by_view": by_view,
    }


if __name__ == "__main__":
    print(json.dumps(run()))
