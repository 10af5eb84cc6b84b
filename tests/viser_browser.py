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
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
SCREENSHOT_DIR = Path(__file__).resolve().parent / "screenshots"


@dataclass
class ViewCamera:
    """A fixed framing, set from the server: OpenCV-style camera (X right, Y down, Z along the
    view)."""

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
        return np.c_[
            width / 2 + focal * local[:, 0] / local[:, 2],
            height / 2 + focal * local[:, 1] / local[:, 2],
        ]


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
        """A page screenshot once two in a row are identical (meshes arrive asynchronously)."""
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
        """The 3D view alone as (H, W, 3) uint8, rendered by the browser (deterministic,
        lossless)."""
        rgba = self.client.get_render(height, width, transport_format="png", timeout=60.0)
        return np.asarray(rgba)[..., :3]


@contextmanager
def browser_on(
    server: viser.ViserServer,
    width: int = 1280,
    height: int = 800,
    timeout_s: float = 90.0,
    keep_alive=None,
) -> Iterator[Page]:
    """A page on ``server``. ``keep_alive``, called every 0.2 s while the page is open, keeps a
    stepped console beating between its steps (it beats only when stepped, and the page says
    "console lost" after console.view.liveness.LOST_AFTER_S of silence)."""
    from playwright.sync_api import sync_playwright

    clients: list[viser.ClientHandle] = []
    camera_seen = threading.Event()
    closed = threading.Event()

    def beat() -> None:
        while not closed.wait(0.2):
            keep_alive()

    if keep_alive is not None:
        threading.Thread(target=beat, name="keep alive", daemon=True).start()

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        clients.append(client)

        @client.camera.on_update
        def _(_camera: viser.CameraHandle) -> None:
            camera_seen.set()

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS
        )
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(f"http://127.0.0.1:{server.get_port()}/", timeout=timeout_s * 1000)
            page.wait_for_selector("canvas[data-engine^='three.js']", timeout=timeout_s * 1000)
            page.wait_for_function(
                "document.body.innerText.includes('Connected')", timeout=timeout_s * 1000
            )
            if not camera_seen.wait(timeout_s):
                raise TimeoutError("the browser never sent a camera: no WebGL?")
            _close_software_webgl_notice(page)
            yield Page(page, clients[-1])
        finally:
            closed.set()
            browser.close()


def _close_software_webgl_notice(page) -> None:
    """Close viser's "Software WebGL rendering detected" notice, as an operator would: it is
    about this machine's software rendering (SPEC 6), not the console, and it covers the view's
    corner in every shot."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    notice = page.locator(
        ".mantine-Notification-root", has_text="Software WebGL rendering detected"
    )
    try:
        notice.locator("button").first.click(timeout=3000)
        notice.wait_for(state="detached", timeout=3000)
    except PlaywrightTimeout:  # not shown (a GPU), or already gone
        pass


def save_png(pixels: np.ndarray, name: str) -> Path:
    """Keep a render where a person can open it: tests/screenshots/<name>.png."""
    from PIL import Image

    SCREENSHOT_DIR.mkdir(exist_ok=True)
    path = SCREENSHOT_DIR / f"{name}.png"
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    path.write_bytes(buffer.getvalue())
    return path


# For the demo run as a subprocess (tests/test_console_browsers.py, scripts/console_startup.py).
PANEL_PX = 350  # the GUI panel on the right of a 1280-wide page: not the 3D view
# the camera window as it starts (console/view/console_view.py: 420 px wide, 12 px from the top
# left, a 16:9 image under its title bar)
CAMERA_WINDOW = (slice(0, 12 + 60 + 240 + 16), slice(0, 12 + 420 + 8))
GIZMO = (
    slice(-100, None),
    slice(0, 120),
)  # the axes widget, bottom left (its blue Z is not the robot)


def canvas_rect(page) -> tuple[int, int, int, int]:
    """The 3D canvas's (left, top, width, height) on a page, px ((0, 0, 0, 0): none yet). The
    camera window docks at a wide page's left: the canvas is what is beside it."""
    rect = page.evaluate(
        "(() => { const c = document.querySelector(\"canvas[data-engine^='three.js']\");"
        " if (!c) return [0, 0, 0, 0]; const r = c.getBoundingClientRect();"
        " return [r.left, r.top, r.width, r.height]; })()"
    )
    return tuple(int(round(v)) for v in rect)


def view_pixels(png: bytes, left_px: int = 0) -> np.ndarray:
    """The 3D view of a page screenshot as (H, W, 3) ints: from the canvas's left edge
    (``left_px``) to the panel, the axes widget blanked."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    view = rgb[:, left_px : rgb.shape[1] - PANEL_PX].copy()
    view[GIZMO] = 0
    view[CAMERA_WINDOW] = 0  # the camera window floats there: its image is no part of the scene
    return view


def robot_blue_px(png: bytes, left_px: int = 0) -> int:
    """Robot-blue pixels in the 3D view of a page screenshot (the arm and the base are blue; floor,
    panel and the camera window not), the canvas starting at ``left_px``."""
    view = view_pixels(png, left_px)
    r, b = view[..., 0], view[..., 2]
    return int(((b > r + 40) & (b > 120)).sum())


def drain_lines(
    stream, lines: list[str], seen: threading.Event | None = None, marker: str = ""
) -> None:
    """Read a subprocess's output to the end (so its pipe never fills), setting ``seen`` at
    ``marker``."""
    for line in stream:
        lines.append(line)
        if seen is not None and marker in line:
            seen.set()


def stop_demo(process) -> None:
    """Ctrl-C first (the demo then stops what it started), a kill if that hangs."""
    import signal
    import subprocess

    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


# Chromium raises its GPU process to nice -8 (its display-critical threads), as it may as root.
# With a GPU that process costs little; here it is SwiftShader drawing WebGL on the CPU, and at
# -8 it takes the cores from the console, the simulated robot and the camera's worker (nice 10)
# whenever it has a frame to draw: the page then shows the camera's numbers seconds late. A
# station's browser draws on its GPU; the tests that time a page against the console put the
# software GPU process back among the ordinary processes.
SOFTWARE_GPU_NICE = 5


def _descendants(root_pid: int) -> set[int]:
    """Every process under ``root_pid`` (read from /proc)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {root_pid}
    while frontier:
        frontier = {pid for pid, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def calm_software_gpu(root_pid: int, nice: int = SOFTWARE_GPU_NICE) -> int:
    """Every thread of the Chromium GPU processes under ``root_pid`` to ``nice``; how many were
    changed. Chromium may raise a thread again (a new one, a changed role): call it again."""
    import os

    changed = 0
    for pid in _descendants(root_pid):
        try:
            if b"--type=gpu-process" not in Path(f"/proc/{pid}/cmdline").read_bytes():
                continue
            tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
        except OSError:
            continue
        for tid in tids:
            try:
                if os.getpriority(os.PRIO_PROCESS, tid) != nice:
                    os.setpriority(os.PRIO_PROCESS, tid, nice)
                    changed += 1
            except OSError:  # gone, or not ours to change
                continue
    return changed


@contextmanager
def calm_software_gpu_while(root_pid: int, every_s: float = 1.0) -> Iterator[list[int]]:
    """:func:`calm_software_gpu` now and every ``every_s`` until the block ends; yields a list
    that counts the threads changed at each call."""
    done, counts = threading.Event(), []

    def keep() -> None:
        while True:
            counts.append(calm_software_gpu(root_pid))
            if done.wait(every_s):
                return

    thread = threading.Thread(target=keep, daemon=True)
    thread.start()
    try:
        yield counts
    finally:
        done.set()
        thread.join(timeout=5)
