"""Several pages on one console (SPEC 9): each its own view, one operator, observers read-only.

Two real pages (headless Chromium, each in a context of its own) on a
stepped console: one changes its view and its frames, the other's camera
and frames do not move; the observer clicks every control it has and
changes nothing of the session. Then hand-made websocket clients on a
console replaying the demo: an observer sending the operator's controls, and
the operator sending values out of range, change nothing; the operator's
valid values do; control passes with the operator code, and only with it.
"""

from __future__ import annotations

import logging
import socket
import time
from contextlib import contextmanager

import numpy as np
import pytest
import viser
from raw_page import RawPage
from replaying import replaying_console
from test_console_screenshots import stepped_console
from viser_browser import CHROMIUM, CHROMIUM_FLAGS, SCREENSHOT_DIR
from waiting import wait_for

from console.recording.replay import SPEEDS
from console.station import Role, Station
from console.view.camera_presets import TOP

CODE = "2468"
TIMEOUT_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def two_pages(server: viser.ViserServer, keep_alive):
    """Two browsers' pages on the server, the first connected first; with their clients.
    ``keep_alive`` beats every 0.2 s meanwhile (a stepped console beats only when stepped)."""
    import threading

    from playwright.sync_api import sync_playwright

    clients: list[viser.ClientHandle] = []
    server.on_client_connect(clients.append)
    closed = threading.Event()

    def beat() -> None:
        while not closed.wait(0.2):
            keep_alive()

    threading.Thread(target=beat, daemon=True).start()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS
        )
        try:
            pages = []
            for n in range(2):
                page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                page.goto(f"http://127.0.0.1:{server.get_port()}/", timeout=TIMEOUT_S * 1000)
                page.wait_for_selector("canvas[data-engine^='three.js']", timeout=TIMEOUT_S * 1000)
                assert wait_for(lambda n=n: len(clients) > n, timeout_s=TIMEOUT_S)
                pages.append(page)
            yield pages, clients
        finally:
            closed.set()
            browser.close()


def _camera(client: viser.ClientHandle) -> np.ndarray:
    return np.concatenate([client.camera.position, client.camera.look_at])


def test_each_page_has_its_own_view_and_an_observer_changes_nothing():
    with stepped_console() as (app, link, camera):
        beat = iter(enumerate(camera.frames))

        def step(count: int = 1) -> None:
            for _ in range(count):
                index, (at_s, _) = next(beat)
                camera.index, link.now = index, at_s
                app.step(at_s)

        step(40)  # the hammer in view, the stage under way
        view = app.view
        with two_pages(view.server, view.beat) as ((first, second), (operator, observer)):
            step(5)
            assert view.pages.page(operator.client_id).role is Role.OPERATOR
            assert view.pages.page(observer.client_id).role is Role.OBSERVER
            assert wait_for(lambda: "You are the operator" in first.inner_text("body"), 20.0)
            assert wait_for(lambda: "Observer" in second.inner_text("body"), 20.0)
            assert "Start a new change" not in second.inner_text("body")  # nothing to change with
            time.sleep(1.0)
            step(2)
            # kept to be looked at: the operator's panel, and the observer's without its controls
            (SCREENSHOT_DIR / "console_operator.png").write_bytes(first.screenshot())
            (SCREENSHOT_DIR / "console_observer.png").write_bytes(second.screenshot())
            theirs = _camera(observer)
            # the operator's page picks the top view and hides its frames: its own choices
            first.get_by_label("View").click()
            first.get_by_role("option", name=TOP).click()
            first.get_by_label("Show frames {B} {W} {T} {R} {C}").uncheck()
            assert wait_for(lambda: view.pages.page(operator.client_id).preset.value == TOP, 10.0)
            assert wait_for(lambda: not view.pages.page(operator.client_id).show_frames.value, 10.0)
            step(2)
            assert wait_for(lambda: view.pages.page(operator.client_id).frames_shown["B"] is False)
            assert wait_for(lambda: _camera(operator)[2] > 7.0, 10.0)  # from high above
            np.testing.assert_allclose(_camera(observer), theirs)  # the other page's view stays
            assert view.pages.page(observer.client_id).frames_shown["B"] is True
            # the observer tries all it has: control without the code; its own view and frames
            planner, stage_times = app.planner, app.state.guidance.stage_times_s
            mine = _camera(operator)
            second.get_by_role("button", name="Take control").click()
            assert wait_for(lambda: "wrong operator code" in second.inner_text("body"), 10.0)
            second.get_by_label("Show frames {B} {W} {T} {R} {C}").uncheck()
            second.get_by_label("View").click()
            second.get_by_role("option", name="Overview").click()
            time.sleep(1.0)
            step(2)
            assert view.pages.page(observer.client_id).role is Role.OBSERVER
            assert app.planner is planner  # no new change
            assert app.state.guidance.stage_times_s[app.state.guidance.stage] >= stage_times.get(
                app.state.guidance.stage, 0.0
            )
            np.testing.assert_allclose(_camera(operator), mine)  # the operator's view stays


@pytest.fixture()
def replaying(tmp_path):
    """The demo replaying in real time, with its controls, on its threads."""
    with replaying_console(tmp_path, station=Station(CODE)) as (app, replay, _reader, server):
        yield app, replay, server


def test_only_the_operator_changes_the_session_whatever_a_page_sends(replaying, caplog):
    app, replay, server = replaying
    caplog.set_level(logging.INFO)
    ids: list[int] = []  # the pages' client ids, as they connect
    server.on_client_connect(lambda client: ids.append(client.client_id))
    operator = RawPage(server.get_port())  # the first page from this machine
    new_change = operator.element("GuiButtonMessage", "Start a new change")
    speed = operator.element("GuiSliderMessage", "Speed")
    seek = operator.element("GuiSliderMessage", "Seek (s)")
    pause = operator.element("GuiButtonMessage", "Pause")
    observer = RawPage(server.get_port())
    assert wait_for(lambda: len(ids) == 2, 10.0)
    station = app.view.pages.station
    assert station.operator == ids[0]
    try:
        take = observer.element("GuiButtonMessage", "Take control")
        code = observer.element("GuiTextMessage", "Operator code")
        assert "Start a new change" not in observer.labels("GuiButtonMessage")
        assert "Speed" not in observer.labels("GuiSliderMessage")  # no playback controls at all
        assert wait_for(lambda: app.state is not None, 20.0)
        epoch, planner = replay.epoch, app.planner
        # the observer sends the operator's controls, as a hand-made client could
        observer.update(new_change, value=True)
        observer.update(speed, value=1e308)
        observer.update(seek, value=10.0)
        observer.update(pause, value=True)
        time.sleep(1.0)
        assert replay.epoch == epoch and replay.speed == 1.0 and not replay.paused
        assert app.planner is planner
        assert "ignored a control message from page" in caplog.text
        # the operator's values out of range are refused, and the control put back
        for value in (1e308, SPEEDS[1] + 1.0, 0.0, -1.0, float("nan")):
            operator.update(speed, value=value)
        for position in (-5.0, replay.duration_s + 100.0, float("inf")):
            operator.update(seek, value=position)
        time.sleep(1.0)
        assert replay.speed == 1.0 and replay.epoch == epoch
        assert "ignored speed" in caplog.text and "ignored a seek" in caplog.text
        # ... and its valid ones go through
        operator.update(speed, value=2.0)
        assert wait_for(lambda: replay.speed == 2.0, 5.0)
        operator.update(new_change, value=True)
        assert wait_for(lambda: app.planner is not planner, 5.0)
        # control passes with the code only
        observer.update(code, value="1357")
        observer.update(take, value=True)
        time.sleep(0.5)
        assert station.role(ids[1]) is Role.OBSERVER
        observer.update(code, value=CODE)
        observer.update(take, value=True)
        assert wait_for(lambda: station.operator == ids[1], 5.0)
        assert wait_for(lambda: "Start a new change" in observer.labels("GuiButtonMessage"), 5.0)
        planner = app.planner
        operator.update(new_change, value=True)  # its old control is gone, and refused
        time.sleep(0.5)
        assert app.planner is planner
    finally:
        observer.close()
        operator.close()
