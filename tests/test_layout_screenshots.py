"""The console at a station's screen sizes, in headless Chromium (issue 16): per stage and at the
end at 1920x1080, 1280x720 and 768x1024, and with the link stale. The stage, the instruction
and the main move show without scrolling; the 3D view keeps the parking place and the
attachment in the part of the page the panel leaves (a portrait tablet too). The images are
kept in tests/screenshots/ to be looked at."""

import numpy as np
import pytest
from test_console_screenshots import (
    SCREENSHOT_DIR,
    _browser_camera,
    stepped_console,
    stepped_frames,
)
from test_guidance_screenshots import _bottom_px
from viser_browser import browser_on, canvas_rect

from console.core.stages import Stage

SIZES = ((1920, 1080), (1280, 720), (768, 1024))
# every stage of the demo's change, its end, and the link stale (test_console_screenshots's times)
MOMENTS = {
    "initialization": 28.0,
    "preparation": 45.0,
    "link_stale": 48.0,
    "range_alignment": 70.0,
    "angle_alignment": 81.0,
    "done": 87.0,
}
PANEL_PX = 340  # the GUI panel over the canvas's right, with its margin


@pytest.fixture(scope="module")
def layouts():
    """Per moment and page size: the screenshot, the page's text, where the stage, instruction
    and main move end on screen, the canvas, the browser's camera, and the view's {T} and
    wireframe in the world. A page of its own per size: a page's camera window is placed by the
    shape it first has."""
    shots = {}
    for width, height in SIZES:
        with stepped_console() as (app, link, camera):
            with browser_on(
                app.view.server, width=width, height=height, keep_alive=app.view.beat
            ) as page:
                moments = sorted(MOMENTS.items(), key=lambda item: item[1])
                for at_s, _ in stepped_frames(app, link, camera):
                    if not moments or at_s < moments[0][1]:
                        continue
                    name, _ = moments.pop(0)
                    for _ in range(4):  # the page's shape reaches the console: it refits
                        page.page.wait_for_timeout(250)
                        app.step(at_s)
                    state = app.state
                    guidance = state.guidance
                    texts = [guidance.instruction.split(",")[0][:20]]
                    # the stage's row in the table; at the end, the banner of how it ended
                    texts.append("✔" if guidance.stage is Stage.DONE else f"▶ {guidance.stage}")
                    if guidance.moves:
                        texts.append(guidance.moves[0].text())
                    png = page.settled_screenshot()
                    (SCREENSHOT_DIR / f"layout_{name}_{width}x{height}.png").write_bytes(png)
                    view = app.view
                    shots[(name, (width, height))] = {
                        "state": state,
                        "text": page.page.inner_text("body"),
                        "bottoms": {t: _bottom_px(page.page, t) for t in texts},
                        "canvas": canvas_rect(page.page),
                        "camera": _browser_camera(page),
                        "tee": None if view._p_world_tee is None else view._p_world_tee.copy(),
                        "wireframe": view.wireframe._points,
                    }
                    if not moments:
                        break
    return shots


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("moment", list(MOMENTS))
def test_the_stage_the_instruction_and_the_main_move_need_no_scrolling(layouts, moment, size):
    shot = layouts[(moment, size)]
    for text, bottom in shot["bottoms"].items():
        assert bottom is not None and bottom <= size[1], (moment, size, text, bottom)


@pytest.mark.parametrize("size", SIZES)
def test_the_parking_place_and_the_attachment_are_in_view(layouts, size):
    shot = layouts[("initialization", size)]
    assert shot["state"].guidance.stage is Stage.INITIALIZATION
    left, top, width, height = shot["canvas"]
    points = [shot["tee"], *shot["wireframe"].reshape(-1, 3)]
    uv = shot["camera"].project(np.array(points), width, height)
    # within the canvas, left of the panel over it: in the part of the page that shows
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < width - PANEL_PX).all(), (size, uv)
    assert (uv[:, 1] > 0).all() and (uv[:, 1] < height).all(), (size, uv)


def test_the_stale_state_greys_the_numbers_on_every_size(layouts):
    for size in SIZES:
        shot = layouts[("link_stale", size)]
        assert not shot["state"].guidance.live
        assert "guidance paused: sensor data is stale" in shot["text"]
        assert "stale" in shot["text"] and "numbers held" in shot["text"]
