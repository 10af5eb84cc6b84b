"""The camera's intrinsics, read from (and written to) ``assets/camera.toml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from console.config import assets_dir, read_config_file


@dataclass(frozen=True)
class CameraIntrinsics:
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion_coefficients: tuple[float, ...]  # OpenCV: k1, k2, p1, p2, k3
    rms_reprojection_px: float = 0.0

    @property
    def matrix(self) -> np.ndarray:
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    @property
    def distortion(self) -> np.ndarray:
        return np.array(self.distortion_coefficients, dtype=float)


def load_intrinsics(path: Path | None = None) -> CameraIntrinsics:
    root = read_config_file(path or assets_dir() / "camera.toml")
    table = root.table("camera")
    width, height = table.integer("width_px", minimum=1), table.integer("height_px", minimum=1)
    distortion = table.numbers("distortion", (4, 5, 8))  # OpenCV's order
    intrinsics = CameraIntrinsics(
        width,
        height,
        table.number("fx_px", positive=True),
        table.number("fy_px", positive=True),
        table.number("cx_px"),
        table.number("cy_px"),
        distortion,
        table.number("rms_reprojection_px") if table.has("rms_reprojection_px") else 0.0,
    )
    table.done()
    root.done()
    return intrinsics


def scaled_intrinsics(camera: CameraIntrinsics, scale: float) -> CameraIntrinsics:
    """The same camera imaging ``scale`` times as many pixels each way (a lower resolution of
    the same lens): focal lengths and the principal point scaled about the pixel grid's corner
    (OpenCV's pixel centres sit at whole coordinates: x -> (x + 0.5) s - 0.5); the distortion,
    in normalised coordinates, is the lens's and stays."""
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"a camera scale must be in (0, 1], got {scale}")
    return CameraIntrinsics(
        max(1, round(camera.width_px * scale)),
        max(1, round(camera.height_px * scale)),
        camera.fx_px * scale,
        camera.fy_px * scale,
        (camera.cx_px + 0.5) * scale - 0.5,
        (camera.cy_px + 0.5) * scale - 0.5,
        camera.distortion_coefficients,
        camera.rms_reprojection_px * scale,
    )


def intrinsics_toml(camera: CameraIntrinsics, source: str) -> str:
    """The text of ``camera.toml`` for a calibration result."""
    distortion = ", ".join(f"{v:.8g}" for v in camera.distortion_coefficients)
    return (
        f"# The camera's intrinsics (SPEC 5), written by {source}.\n"
        "[camera]\n"
        f"width_px = {camera.width_px}\nheight_px = {camera.height_px}\n"
        f"fx_px = {camera.fx_px:.6f}\nfy_px = {camera.fy_px:.6f}\n"
        f"cx_px = {camera.cx_px:.6f}\ncy_px = {camera.cy_px:.6f}\n"
        f"distortion = [{distortion}]   # k1, k2, p1, p2, k3\n"
        f"rms_reprojection_px = {camera.rms_reprojection_px:.4f}\n"
    )
