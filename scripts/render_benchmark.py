"""The rendered camera's time per frame (console/camera/rendered.py, issue 19): the simulated
change's scene (the robot, the breaker hammer, the floor; console.recording.simulate's motion)
from the turret camera at 1280 x 720 (fx 1000, the field of view of simulate's camera) and at
960 x 540 (simulate.CAMERA itself), 4x MSAA, the BGR image read back into numpy included.

Each size: the renderer built once (its start-up timed), one frame to warm it, then
``FRAMES`` frames cycling through moments from the drive to angle alignment; the median and
the worst. Target: 10 frames/s (100 ms) or better. Prints one JSON line when run alone;
``render_times()`` is what the project benchmark calls.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from console.camera.rendered import SceneRenderer, change_poses  # noqa: E402
from console.description.build import ROBOT_URDF, attachment_urdf_path  # noqa: E402
from console.recording.simulate import CAMERA  # noqa: E402

FRAMES = 40
MOMENTS_S = (20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 78.0, 82.0, 86.0)
TARGET_FPS = 10.0


def _cameras() -> dict:
    hd = dataclasses.replace(
        CAMERA,
        width_px=1280,
        height_px=720,
        fx_px=CAMERA.fx_px * 4 / 3,
        fy_px=CAMERA.fy_px * 4 / 3,
        cx_px=640.0,
        cy_px=360.0,
    )
    return {"1280x720": hd, "960x540": CAMERA}


def render_times(frames: int = FRAMES) -> dict:
    """Median and worst ms per frame at each size, the start-up, and what rendered them."""
    import moderngl

    poses = change_poses(MOMENTS_S)
    urdfs = (ROOT / ROBOT_URDF, {"breaker_hammer": ROOT / attachment_urdf_path("breaker_hammer")})
    out: dict = {"library": f"moderngl {moderngl.__version__} (EGL)"}
    for name, camera in _cameras().items():
        start = time.perf_counter()
        renderer = SceneRenderer(camera, *urdfs)
        built_s = time.perf_counter() - start
        try:
            renderer.render_pose(poses[0])  # the first frame compiles llvmpipe's shaders
            times = []
            for k in range(frames):
                start = time.perf_counter()
                renderer.render_pose(poses[k % len(poses)])
                times.append(time.perf_counter() - start)
        finally:
            renderer.close()
        median_ms = 1e3 * float(np.median(times))
        out[name] = {
            "median_ms": round(median_ms, 2),
            "max_ms": round(1e3 * max(times), 2),
            "fps": round(1e3 / median_ms, 1),
            "startup_ms": round(1e3 * built_s, 1),
            "target_met": 1e3 / median_ms >= TARGET_FPS,
        }
        out["gl_renderer"] = renderer.gl_renderer
        out["gl_version"] = renderer.gl_version
        out["msaa_samples"] = renderer.samples
    out["frames"] = frames
    out["target_fps"] = TARGET_FPS
    return out


if __name__ == "__main__":
    print(json.dumps(render_times()))
