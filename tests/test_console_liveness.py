"""A page that has lost its console says so over the whole view (SPEC 9), within 2 s.

The console, stepped through the demo as the screenshot tests step it, in
headless Chromium: the page is clear while the console beats; when the
beats stop (a frozen console) the "console lost" layer covers the 3D view
and the panel, and goes with the next fresh beat; when the server stops, it
covers the page again. Kept as tests/screenshots/console_lost.png.
"""

import io
import time

import numpy as np
from PIL import Image
from test_console_screenshots import stepped_console
from viser_browser import SCREENSHOT_DIR, browser_on

from console.view import liveness

WIDTH, HEIGHT = 1280, 800


def lost_fraction(png: bytes) -> float:
    """Of the whole page, the fraction in the alarm's dark red (the view and the panel both)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return float(((r > 80) & (r < 140) & (g < 30) & (b < 30)).mean())


def _covered_within(page, seconds: float, step=None) -> tuple[float, bytes]:
    started = time.monotonic()
    while True:
        if step is not None:
            step()
        png = page.page.screenshot()
        if lost_fraction(png) > 0.8 or time.monotonic() - started > seconds:
            return time.monotonic() - started, png
        time.sleep(0.1)


def test_a_lost_console_covers_the_page_and_a_live_one_does_not():
    with stepped_console() as (app, link, camera):
        frames = iter(enumerate(camera.frames))

        def step():
            index, (at_s, _) = next(frames)
            camera.index, link.now = index, at_s
            app.step(at_s)

        with browser_on(app.view.server, width=WIDTH, height=HEIGHT) as page:
            deadline = time.monotonic() + 3 * liveness.LOST_AFTER_S
            while time.monotonic() < deadline:  # beating: never covered
                step()
                assert lost_fraction(page.page.screenshot()) < 0.05
                time.sleep(0.2)
            # the console freezes (no draw, no beat): the page covers itself within 2 s
            took_s, frozen = _covered_within(page, 4.0)
            assert lost_fraction(frozen) > 0.8 and took_s < 2.0, took_s
            # fresh data again: the layer goes with the next beat
            time.sleep(liveness.BEAT_S)
            step()
            time.sleep(0.3)
            assert lost_fraction(page.page.screenshot()) < 0.05
            # the server goes: covered again, within 2 s, while viser only says "Connecting..."
            app.view.server.stop()
            took_s, lost = _covered_within(page, 4.0)
            (SCREENSHOT_DIR / "console_lost.png").write_bytes(lost)
            assert lost_fraction(lost) > 0.8 and took_s < 2.0, took_s
