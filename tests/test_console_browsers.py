"""The console page from the real `demo` command, in headless Chromium: several watchers,
reconnects, liveness.

One `demo` subprocess (4x speed) serves every test in this module, so what is
checked is what an operator's browser gets: several browsers (separate
contexts, each its own websocket) watching at once, a browser that
reconnects later getting the whole current state (meshes and panel, not just
what changed since it joined), and a page that keeps updating. The 3D view is
judged by its pixels: the robot's blue arm must be drawn left of the panel.
Screenshots land in tests/screenshots/console_browser_{n}.png (1 and 2
the watchers, 3 the reconnected page).

At 4x the demo recording (88 s) completes the change some 22 s after the
demo starts, and the console then shows "done" until the replay loops and
the stages start afresh: the active stage is marked "▶", or
"✔ attachment change complete" while done. Two browsers take ~17 s to connect on
a 2-core machine, so either mark is accepted; a blank panel has neither.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from viser_browser import (
    CHROMIUM,
    CHROMIUM_FLAGS,
    SCREENSHOT_DIR,
    canvas_rect,
    drain_lines,
    robot_blue_px,
    stop_demo,
    view_pixels,
)
from waiting import wait_for

from console.station import Access

REPO = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT = 1280, 800
ROBOT_MIN_PX = 1000  # the arm far away is ~3000 px; the gizmo alone ~110
STAGE_NAMES = ("initialization", "preparation", "range alignment", "angle alignment")
LIVE_LINES = (
    "Sensor link",
    "Camera ",
    "Base forward",
    "Joints to go",
    "Spheres",
    "{W}–{T}",
    "▶ ",
    *STAGE_NAMES,
)
PANEL_PARTS = ("angle alignment", "Base forward", "Sensor link", "Camera ")
TIMEOUT_S = 60.0
# Two watchers, not three: at 4x the demo alone keeps one of this machine's two cores busy, and each
# browser renders in software and handles every tick's update; three took ~30 s just to connect, two
# take ~17 s.
WATCHERS = 2
TOKEN = "station-7-token"


@dataclass
class Demo:
    """The `demo` subprocess and what it printed (read on threads, so its pipes never fill)."""

    process: subprocess.Popen
    url: str
    stdout: list[str] = field(default_factory=list)
    stderr: list[str] = field(default_factory=list)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Iterator[Demo]:
    port = _free_port()
    # with an access token, as a console reachable from the network runs: every page here opens
    # the URL the console prints, the token in its websocket's address
    url = Access(TOKEN).page_url("127.0.0.1", port)
    # sys.executable is .venv/bin/python when the suite runs as the README says; the timing report
    # the demo writes when the change completes goes to a temporary folder, not the repository's
    # reports/
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "console",
            "demo",
            "--port",
            str(port),
            "--speed",
            "4",
            "--seconds",
            "120",
            "--report-dir",
            str(tmp_path_factory.mktemp("reports")),
            "--token",
            TOKEN,
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    running = Demo(process, url)
    serving = threading.Event()
    threading.Thread(
        target=drain_lines,
        args=(process.stdout, running.stdout, serving, f"open {url}"),
        daemon=True,
    ).start()
    threading.Thread(target=drain_lines, args=(process.stderr, running.stderr), daemon=True).start()
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not serving.wait(0.1):  # and fail at once, not at the deadline, if it dies first
            if process.poll() is not None or time.monotonic() > deadline:
                time.sleep(0.2)  # the rest of its stderr
                raise RuntimeError(
                    f"the demo never said where to open it:\n{''.join(running.stderr)[-3000:]}"
                )
        yield running
    finally:
        stop_demo(process)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS
        )
        try:
            yield chromium
        finally:
            chromium.close()


def _goto(browser, url: str):
    """A page in a context of its own (own cookies, own websocket): another operator's browser."""
    context = browser.new_context(viewport={"width": WIDTH, "height": HEIGHT})
    page = context.new_page()
    page.goto(url, timeout=TIMEOUT_S * 1000)
    return page


def _ready(page) -> str:
    """Wait for the three.js canvas, "Connected" and the panel's parts; the panel's text then."""
    page.wait_for_selector("canvas[data-engine^='three.js']", timeout=TIMEOUT_S * 1000)
    page.wait_for_function(
        "document.body.innerText.includes('Connected')", timeout=TIMEOUT_S * 1000
    )
    # the markdown blocks arrive with the GUI state just after the connection, each rendered on its
    # own; a part that never comes is left to the caller's assertions, which show the text
    wait_for(lambda: all(part in page.inner_text("body") for part in PANEL_PARTS), 10.0)
    return page.inner_text("body")


@contextmanager
def console_page(browser, url: str) -> Iterator[tuple[object, str]]:
    page = _goto(browser, url)
    try:
        yield page, _ready(page)
    finally:
        page.context.close()


def _robot_screenshot(page, timeout_s: float = TIMEOUT_S) -> tuple[bytes, int]:
    """Screenshots until the robot is drawn (meshes arrive asynchronously, and the replay keeps
    moving, so consecutive screenshots never settle); the last one and its robot pixel count."""
    deadline = time.monotonic() + timeout_s
    while True:
        png = page.screenshot()
        count = robot_blue_px(png, canvas_rect(page)[0])
        if count > ROBOT_MIN_PX or time.monotonic() > deadline:
            return png, count
        time.sleep(0.1)


def _active_stage(text: str) -> str | None:
    """The stage marked "▶" in the panel, "done" once the change is complete, None with neither."""
    marked = re.search(r"▶ (" + "|".join(STAGE_NAMES) + ")", text)
    if marked:
        return marked.group(1)
    return "done" if "attachment change complete" in text else None


def _line(text: str, start: str) -> str:
    lines = [line for line in text.splitlines() if line.startswith(start)]
    assert lines, f"no {start!r} line in the panel:\n{text}"
    return lines[0]


def _assert_full_panel(text: str) -> None:
    for name in STAGE_NAMES:
        assert name in text, text
    assert _active_stage(text) is not None, text
    # any state: it is shown
    assert re.match(r"Sensor link .+: \d+ Hz, age ", _line(text, "Sensor link")), text
    assert re.match(r"Camera .+, tag age ", _line(text, "Camera")), text
    assert _line(text, "Base forward"), text


def _live_lines(text: str) -> list[str]:
    """The panel lines that follow the robot: stage times, numbers, link health."""
    return [line for line in text.splitlines() if line.startswith(LIVE_LINES)]


def _save(png: bytes, n: int) -> None:
    SCREENSHOT_DIR.mkdir(exist_ok=True)
    (SCREENSHOT_DIR / f"console_browser_{n}.png").write_bytes(png)


def test_several_browsers_watch_at_once(demo, browser):
    pages = [_goto(browser, demo.url) for _ in range(WATCHERS)]  # all load before any is waited on
    try:
        for text in [_ready(page) for page in pages]:
            _assert_full_panel(text)
        # they watch one console: all show the same stage (read again if one moved on between the
        # reads)
        assert wait_for(
            lambda: len({_active_stage(page.inner_text("body")) for page in pages}) == 1, 20.0
        )
        for n, page in enumerate(pages, start=1):
            png, count = _robot_screenshot(page)
            _save(png, n)
            assert count > ROBOT_MIN_PX, f"browser {n}: the 3D view shows no robot ({count} px)"
    finally:
        for page in pages:
            page.context.close()


def test_a_browser_that_reconnects_gets_the_whole_state(demo, browser):
    with console_page(browser, demo.url) as (page, first_text):
        _assert_full_panel(first_text)
        count = _robot_screenshot(page)[1]
        assert count > ROBOT_MIN_PX, f"the first page shows no robot ({count} px)"
    time.sleep(3.0)  # 12 s of replay: the robot and the stage times move on without this browser
    with console_page(browser, demo.url) as (page, text):
        _assert_full_panel(text)
        png, count = _robot_screenshot(page)
        _save(png, WATCHERS + 1)
        # the meshes were sent once, before this page existed: drawn only if a new client gets the
        # scene too
        assert count > ROBOT_MIN_PX, f"the reconnected page shows no robot ({count} px)"
    # (its stage times cannot be compared with the first page's: at 4x the replay loops every 22 s,
    # and a loop starts the change, and its times, afresh)
    _stage_seconds(text)  # but they are there, one per stage


def _stage_seconds(text: str) -> int:
    times = [re.search(rf"{name}\s+(-?\d+) s", text) for name in STAGE_NAMES]
    assert all(times), text
    return sum(int(t.group(1)) for t in times)


def test_the_page_keeps_updating(demo, browser):
    with console_page(browser, demo.url) as (page, before):
        # the numbers, the stage times, the link's rate and the tag's age move with the replay,
        # though not all at every moment (during the tag loss the numbers are N/A, once done the
        # times stop); a frozen page's never
        assert _live_lines(before)
        assert wait_for(
            lambda: _live_lines(page.inner_text("body")) != _live_lines(before), 10.0
        ), before
        # and the 3D view moves: the robot drives and turns in the replay
        first = view_pixels(_robot_screenshot(page)[0])
        deadline = time.monotonic() + 10.0
        while np.array_equal(view_pixels(page.screenshot()), first):
            assert time.monotonic() < deadline, "the 3D view did not change in 10 s"


def test_the_demo_logged_no_errors(demo):
    assert demo.process.poll() is None, "the demo exited while browsers watched"
    errors = "".join(demo.stderr)
    assert "Traceback" not in errors and "console tick failed" not in errors, errors[-3000:]


def test_a_page_without_the_token_gets_nothing(demo, browser):
    """The page itself loads (it is viser's, and holds nothing of the session), but its
    websocket is refused: no panel, no scene, never "Connected"."""
    context = browser.new_context(viewport={"width": WIDTH, "height": HEIGHT})
    try:
        page = context.new_page()
        page.goto(demo.url.split("?")[0], timeout=TIMEOUT_S * 1000)
        time.sleep(5.0)
        text = page.inner_text("body")
        assert "Connected" not in text
        assert not any(part in text for part in PANEL_PARTS), text
        assert robot_blue_px(page.screenshot(), canvas_rect(page)[0]) < ROBOT_MIN_PX
    finally:
        context.close()
