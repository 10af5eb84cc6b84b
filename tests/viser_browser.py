"""Headless Chromium looking at a viser server, for screenshot tests (SPEC 6).

Launch flags and wait conditions are the ones seen to work on this machine:
software WebGL2 through SwiftShader; the page is ready when the three.js
canvas exists, the page says "Connected" and the server has received the
client's first camera update (without WebGL it never sends one).
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
SCREENSHOT_DIR = Path(__file__).resolve().parent / "screenshots"


@dataclass
class ViewCamera:
    """A fixed framing, set from the server: OpenCV-style camera (X right, Y down, Z along the view)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_rad: float = 0.9

    def project(self, points: np.ndarray, width: int, height: int) -> np.ndarray:
        """Pixel (u, v) of world points (N, 3) in a render of width x height."""
        z = np.subtract(self.look_at, self.position)
        z /= np.linalg.norm(z)
        x = np.cross(z, self.up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        local = (np.asarray(points) - self.position) @ np.c_[x, y, z]
        focal = (height / 2) / np.tan(self.fov_rad / 2)
        return np.c_[width / 2 + focal * local[:, 0] / local[:, 2], height / 2 + focal * local[:, 1] / local[:, 2]]


class Page:
    """The browser page and its viser client."""

    def __init__(self, page, client: viser.ClientHandle) -> None:
        self.page = page
        self.client = client

    def set_camera(self, camera: ViewCamera) -> None:
        self.client.camera.up_direction = camera.up
        self.client.camera.fov = camera.fov_rad
        self.client.camera.position = camera.position
        self.client.camera.look_at = camera.look_at

    def settled_screenshot(self, timeout_s: float = 60.0) -> bytes:
        """A page screenshot once two consecutive ones are identical (meshes arrive asynchronously)."""
        deadline = time.monotonic() + timeout_s
        previous = self.page.screenshot()
        while time.monotonic() < deadline:
            time.sleep(0.5)
            current = self.page.screenshot()
            if current == previous:
                return current
            previous = current
        raise TimeoutError("the page did not settle")

    def render(self, width: int, height: int) -> np.ndarray:
        """The 3D view alone as (H, W, 3) uint8, rendered by the browser (deterministic, lossless)."""
        rgba = self.client.get_render(height, width, transport_format="png", timeout=60.0)
        return np.asarray(rgba)[..., :3]


@contextmanager
def browser_on(server: viser.ViserServer, width: int = 1280, height: int = 800, timeout_s: float = 90.0) -> Iterator[Page]:
    from playwright.sync_api import sync_playwright

    clients: list[viser.ClientHandle] = []
    camera_seen = threading.Event()

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        clients.append(client)

        @client.camera.on_update
        def _(_camera: viser.CameraHandle) -> None:
            camera_seen.set()

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(f"http://127.0.0.1:{server.get_port()}/", timeout=timeout_s * 1000)
            page.wait_for_selector("canvas[data-engine^='three.js']", timeout=timeout_s * 1000)
            page.wait_for_function("document.body.innerText.includes('Connected')", timeout=timeout_s * 1000)
            if not camera_seen.wait(timeout_s):
                raise TimeoutError("the browser never sent a camera: no WebGL?")
            yield Page(page, clients[-1])
        finally:
            browser.close()


def save_png(pixels: np.ndarray, name: str) -> Path:
    """Keep a render where a person can open it: tests/screenshots/<name>.png."""
    from PIL import Image

    SCREENSHOT_DIR.mkdir(exist_ok=True)
    path = SCREENSHOT_DIR / f"{name}.png"
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    path.write_bytes(buffer.getvalue())
    return path
