"""The guidance at a glance, in a real headless Chromium (issue 16): a joint sitting on its target
keeps its target in sight (a ring wider than the arm, green) while the other's is amber, the
numbers in the machine's words with their marks, and the stage, the instruction and the main
move on screen without scrolling at 1920x1080, 1280x720 and 768x1024. The images are kept in
tests/screenshots/ to be looked at."""

import dataclasses
import io
import math

import numpy as np
import pytest
from PIL import Image
from test_console_screenshots import SCREENSHOT_DIR, _browser_camera, stepped_console
from viser_browser import browser_on

from console.core.directions import Closeness
from console.view.pages import CAMERA_MAIN, CAMERA_MARGIN_PX, CAMERA_WINDOW, PANEL_PX

PREPARED_AT_S = 62.0  # the demo's preparation, both spheres ~33 mm from their targets
SIZES = ((1920, 1080), (1280, 720), (768, 1024))
# what an operator must see without scrolling: the stage, the instruction, the main move
ON_SCREEN = ("▶ preparation", "Move joints 2-4", "arm out 2.5°")


def _guidance_font_px(page) -> float:
    """The computed font size of the panel's guidance block, px."""
    return page.evaluate(
        "parseFloat(getComputedStyle(document.querySelector('.demolition-guidance')).fontSize)"
    )


def _bottom_px(page, text: str) -> float | None:
    """Where the innermost element whose text starts with ``text`` ends on the screen (px from
    the top of the viewport; None: no such element, or not shown)."""
    return page.evaluate(
        """(text) => {
            const hits = [...document.querySelectorAll('body *')].filter(
                (e) => e.children.length === 0 || [...e.childNodes].some(
                    (n) => n.nodeType === 3 && n.textContent.trim().length > 0))
              .filter((e) => (e.textContent || '').trim().startsWith(text));
            const shown = hits.map((e) => e.getBoundingClientRect())
              .filter((r) => r.width > 0 && r.height > 0);
            return shown.length ? Math.max(...shown.map((r) => r.bottom)) : null;
        }""",
        text,
    )


def _camera_rects(page) -> tuple[list[float], list[float]] | None:
    """The camera window's and its image's (left, top, width, height) on the page, px."""
    return page.evaluate(
        """() => {
            const tab = [...document.querySelectorAll('[data-dock-tab]')].find(
                (e) => e.textContent.startsWith('Camera'));
            if (!tab) return null;
            const id = tab.getAttribute('data-dock-tab');
            const win = document.querySelector(
                `[data-floating-window]:has([data-dock-tab="${id}"])`);
            const img = win && win.querySelector('img');
            if (!win || !img) return null;
            const r = (e) => { const b = e.getBoundingClientRect();
                               return [b.left, b.top, b.width, b.height]; };
            return [r(win), r(img)];
        }"""
    )


def _hold(link, joints_rad):
    """From now on the link reads ``joints_rad`` (the rest of its latest frame as it was): the
    recording's later frames are dropped."""
    upto = int(np.searchsorted(link.times, link.now, side="right"))
    _, state = link.states[upto - 1]
    held = dataclasses.replace(state, joints_rad=tuple(float(a) for a in joints_rad))
    link.states = link.states[:upto] + [(link.now, held)]
    link.times = np.append(link.times[:upto], link.now)


@pytest.fixture(scope="module")
def joint3_on_target():
    """The demo's console in preparation with the boom on its plan (joint 3 on its sphere) and
    the arm 2.5 degrees off (joint 4 not on its own): one screenshot per page size."""
    shots = {}
    large_type = [None, None]  # the guidance's font size (px) before and after
    camera_main = {}  # per size: the camera's rects as a window, as the main view, and after
    with stepped_console() as (app, link, camera):
        for index, (at_s, _) in enumerate(camera.frames):
            if at_s > PREPARED_AT_S:
                break
            camera.index, link.now = index, at_s
            app.step(at_s)
        target = np.array(app.state.solution.ik.joints_rad)
        joints = target.copy()
        joints[2] -= math.radians(2.5)
        _hold(link, joints)
        state = app.step(link.now).state
        for width, height in SIZES:
            with browser_on(
                app.view.server, width=width, height=height, keep_alive=app.view.beat
            ) as page:
                app.step(link.now)
                png = page.settled_screenshot()
                (SCREENSHOT_DIR / f"guidance_joint_on_target_{width}x{height}.png").write_bytes(png)
                shots[(width, height)] = (
                    png,
                    page.page.inner_text("body"),
                    _browser_camera(page),
                    {text: _bottom_px(page.page, text) for text in ON_SCREEN},
                )
                # the camera made this page's main view, then back to its window
                (mine,) = app.view.pages.all()
                window = _camera_rects(page.page)
                mine.camera_size.value = CAMERA_MAIN
                page.page.wait_for_timeout(1000)
                app.step(link.now)
                png = page.settled_screenshot()
                (SCREENSHOT_DIR / f"guidance_camera_main_{width}x{height}.png").write_bytes(png)
                main = _camera_rects(page.page)
                panel_top = page.page.evaluate(
                    "[...document.querySelectorAll('[data-floating-window]')].find("
                    "(e) => e.textContent.startsWith('Connected')).getBoundingClientRect().top"
                )
                mine.camera_size.value = CAMERA_WINDOW
                page.page.wait_for_timeout(1000)
                camera_main[(width, height)] = (
                    window,
                    main,
                    _camera_rects(page.page),
                    png,
                    panel_top,
                )
                if (width, height) == (1280, 720):  # this page switches to large type
                    large_type[0] = _guidance_font_px(page.page)
                    (mine,) = app.view.pages.all()
                    mine.large_type.value = True
                    page.page.wait_for_timeout(1000)
                    large_type[1] = _guidance_font_px(page.page)
                    png = page.settled_screenshot()
                    (SCREENSHOT_DIR / "guidance_large_type_1280x720.png").write_bytes(png)
        spheres = [s.position.copy() for s in app.view.spheres]
        # the base stands in its wireframe: drawn green, the white one hidden
        parked = (app.view.wireframe_on._live.visible, app.view.wireframe._live.visible)
    return state, shots, spheres, parked, large_type, camera_main


def _rgb(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def test_a_joint_on_its_target_shows_a_green_ring_the_other_amber(joint3_on_target):
    state, shots, spheres, parked, *_ = joint3_on_target
    assert parked == (True, False)
    moves = {m.axis: m for m in state.guidance.moves}
    assert moves["theta2"].closeness is Closeness.ON_TARGET  # the boom placed joint 3
    assert moves["theta3"].closeness is not Closeness.ON_TARGET
    assert moves["theta3"].text().startswith("arm out 2.5°")
    png, text, camera, _ = shots[(1920, 1080)]
    image = _rgb(png)
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    green = (g > 150) & (g > r + 60) & (g > b + 40)
    amber = (r > 190) & (g > 120) & (g < r - 30) & (b < 90)
    height, width = image.shape[:2]
    found = []
    for centre, mask in zip(spheres, (green, amber)):
        u, v = camera.project(np.asarray(centre)[None, :], width, height)[0]
        patch = mask[max(0, int(v) - 40) : int(v) + 41, max(0, int(u) - 40) : int(u) + 41]
        found.append(int(patch.sum()))
    # each ring shows round its target, in its colour: the joint inside does not hide it
    assert found[0] > 60 and found[1] > 60, found
    assert "✔ on target" in text and "boom" in text and "arm out 2.5°" in text


@pytest.mark.parametrize("size", SIZES)
def test_the_stage_and_the_main_move_need_no_scrolling(joint3_on_target, size):
    _, shots, *_ = joint3_on_target
    _, _, _, bottoms = shots[size]
    width, height = size
    for text, bottom in bottoms.items():
        assert bottom is not None and bottom <= height, (size, text, bottom)


def test_large_type_enlarges_the_guidance_on_that_page(joint3_on_target):
    *_, (before, after), _ = joint3_on_target
    assert after == pytest.approx(1.5 * before, rel=0.02), (before, after)


@pytest.mark.parametrize("size", SIZES)
def test_the_camera_becomes_the_main_view_with_the_guidance_on_it(joint3_on_target, size):
    """Issue 16 item 6: one setting of the page makes the camera its main view (the width beside
    the panel, or the page's on an upright tablet with the panel below it, within the page's
    height), its image grown to fill it with the guidance drawn on it; setting it back gives the
    window again."""
    *_, camera_main = joint3_on_target
    window, main, back, png, panel_top = camera_main[size]
    width, height = size
    assert window is not None and main is not None and back is not None
    narrow = width <= 900  # an upright tablet: the page's width, the panel below the image
    beside = width - 2 * CAMERA_MARGIN_PX if narrow else width - PANEL_PX - 3 * CAMERA_MARGIN_PX
    by_height = (height - 2 * CAMERA_MARGIN_PX - 45) * 16 / 9
    (left, top, w, h), (img_left, img_top, img_w, img_h) = main
    assert w == pytest.approx(min(beside, by_height), abs=2.0), (size, main)
    assert left == pytest.approx(CAMERA_MARGIN_PX, abs=1) and top == pytest.approx(
        CAMERA_MARGIN_PX, abs=1
    )
    assert top + h <= height + 1 and left + w <= width + 1
    assert w > 1.5 * window[0][2] and img_w > 1.5 * window[1][2]
    assert img_w >= w - 40  # the image fills the window
    assert back[0][2] == pytest.approx(window[0][2], abs=1)  # its window again
    if narrow:  # the panel starts below the camera's image
        assert panel_top >= top + h - 1, (panel_top, main)
    # the guidance on the camera image: the docking spot's pink (255, 90, 170) cross and label
    # (the joint targets are above the camera's view here)
    image = _rgb(png)[int(img_top) : int(img_top + img_h), int(img_left) : int(img_left + img_w)]
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    pink = (r > 200) & (g < 140) & (b > 120) & (r > b + 40)
    assert pink.sum() > 300 * (img_w / 640) ** 2, pink.sum()
