"""A replay reviewed by its operator (issue 13, item 6): pause freezes the session as it was,
the position follows the playback in mm:ss and a typed time seeks there, the link's counts are
the current play's, and a report says it came from a replay.

Hand-made websocket pages drive the demo replaying on its threads, as a
browser's controls would; a short simulated session loops fast for the counts.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import pytest
from raw_page import RawPage
from replaying import replaying_console
from test_console_pages import replaying  # noqa: F401 (a fixture)
from waiting import wait_for

from console.recording.session import read_session
from console.recording.simulate import Timeline, simulate
from console.reports import default_report_dir
from console.sensors.wire import FrameParser
from console.view.session_time import clock_text, parse_clock_text


def _value(page: RawPage, uuid: str, key: str):
    """What the page holds for one property of an element: its first props, then each update."""
    value = None
    for message in page.messages():
        if message.get("uuid") != uuid:
            continue
        if "props" in message and key in message["props"]:
            value = message["props"][key]
        if message["type"] == "GuiUpdateMessage" and key in message.get("updates", {}):
            value = message["updates"][key]
    return value


def _markdown_with(page: RawPage, pattern: str) -> str | None:
    """The uuid of the page's markdown whose content (first or as updated) matches."""
    for message in page.messages("GuiMarkdownMessage"):
        content = _value(page, message["uuid"], "_markdown") or ""
        if re.search(pattern, content):
            return message["uuid"]
    return None


def test_session_time_reads_and_writes_as_the_operator_does():
    assert [clock_text(s) for s in (0.0, 59.9, 61.0, 3599.0, 3723.0)] == [
        "00:00",
        "00:59",
        "01:01",
        "59:59",
        "1:02:03",
    ]
    assert parse_clock_text("01:30") == 90.0 and parse_clock_text(" 1:02:03 ") == 3723.0
    assert parse_clock_text("75") == 75.0 and parse_clock_text("90:00") == 5400.0
    assert parse_clock_text("0:12.5") == 12.5
    for text in ("", "1:", "a:10", "1:60", "-5", "-0:10", "1:2:3:4", "inf", "nan", "1e3"):
        with pytest.raises(ValueError, match="is not a time"):
            parse_clock_text(text)


def test_pause_freezes_the_session_as_it_was(replaying, caplog):  # noqa: F811
    app, replay, server = replaying
    operator = RawPage(server.get_port())
    try:
        pause = operator.element("GuiButtonMessage", "Pause")
        assert wait_for(lambda: app.state is not None and app.state.guidance.live, 30.0)
        operator.update(pause, value=True)
        assert wait_for(lambda: replay.paused, 5.0)
        at = replay.position_s()
        # a tick after the pause has drawn it (on a busy machine it may take a while)
        assert wait_for(
            lambda: (
                app.state.time_s == at
                and f"Replay paused at {clock_text(at)}" in app.view.instruction.content
            ),
            5.0,
        )
        time.sleep(0.3)  # and the panel's numbers of that moment
        state, numbers = app.state, app.view.numbers.content
        # far longer than data takes to turn stale (SPEC 5: lost after 1 s): it stays as it was
        time.sleep(2.5)
        assert app.state.guidance.live, app.state.guidance.why_not_live
        assert app.state.guidance.stage is state.guidance.stage
        assert app.state.guidance.stage_times_s == state.guidance.stage_times_s  # timers stopped
        assert app.state.time_s == state.time_s == at
        assert app.view.numbers.content == numbers and "N/A" not in numbers
        assert "replay paused" in app.view.link.content and "Hz, age" not in app.view.link.content
        assert "stalled" not in app.view.link.content
        assert _markdown_with(operator, rf"\*\*{clock_text(at)}\*\* of .*paused") is not None
        # resumed, it plays on from there, live
        operator.update(_value_uuid(operator, "GuiButtonMessage", "Play"), value=True)
        assert wait_for(lambda: not replay.paused and app.state.time_s > at + 0.5, 5.0)
        assert wait_for(lambda: app.state.guidance.live, 3.0), app.state.guidance.why_not_live
        assert "Replay paused" not in app.view.instruction.content
        stage = app.state.guidance.stage
        assert app.state.guidance.stage_times_s[stage] > state.guidance.stage_times_s[stage]
        assert "ignored" not in caplog.text  # the operator's own controls: none refused
    finally:
        operator.close()


def _value_uuid(page: RawPage, kind: str, label: str) -> str:
    """The uuid of an element whose label is now ``label`` (a button relabelled, say)."""
    for message in page.messages(kind):
        if _value(page, message["uuid"], "label") == label:
            return message["uuid"]
    raise AssertionError(f"no {kind} labelled {label!r} on the page")


def test_the_position_follows_playback_and_a_typed_time_seeks_there(replaying):  # noqa: F811
    app, replay, server = replaying
    operator, observer = RawPage(server.get_port()), RawPage(server.get_port())
    try:
        seek = operator.element("GuiSliderMessage", "Seek (s)")
        go_to = operator.element("GuiTextMessage", "Go to (mm:ss)")
        go = operator.element("GuiButtonMessage", "Go")
        length = clock_text(replay.duration_s)
        # every value the slider offers is a moment of the recording (its end rounded down)
        assert _value(operator, seek, "max") == math.floor(replay.duration_s)
        marks = _value(operator, seek, "_marks")
        assert marks[0]["label"] == "00:00" and marks[-1]["label"] == clock_text(
            math.floor(replay.duration_s)
        )

        def follows(page: RawPage) -> bool:
            line = _markdown_with(page, rf"of {length}, playing")
            if line is None:
                return False
            shown = parse_clock_text(_value(page, line, "_markdown").split("**")[1])
            return abs(shown - replay.position_s()) <= 2.0

        # the slider and the position line follow the playback (once a second), on every page
        start = replay.position_s()
        assert wait_for(lambda: replay.position_s() > start + 2.5, 10.0)

        def slider_follows() -> bool:
            return abs(_value(operator, seek, "value") - replay.position_s()) <= 2.0

        assert wait_for(slider_follows, 3.0)
        assert wait_for(lambda: follows(operator) and follows(observer), 3.0)
        assert "Go" not in observer.labels("GuiButtonMessage")  # the observer sees, not seeks

        # a typed time goes there; the same time again, once the playback moved on, too
        epoch = replay.epoch
        operator.update(go_to, value="01:10")
        operator.update(go, value=True)
        assert wait_for(lambda: replay.epoch == epoch + 1, 5.0)
        assert 70.0 <= replay.position_s() < 72.0
        assert wait_for(lambda: _value(operator, seek, "value") in (70.0, 71.0), 3.0)
        assert wait_for(lambda: replay.position_s() > 72.5, 10.0)
        operator.update(go, value=True)
        assert wait_for(lambda: replay.epoch == epoch + 2, 5.0)
        assert 70.0 <= replay.position_s() < 72.0
        # the slider sent the value it shows: a seek there as well
        operator.update(seek, value=50.0)
        assert wait_for(lambda: replay.epoch == epoch + 3, 5.0)
        assert 50.0 <= replay.position_s() < 52.0

        # a time not in the recording, or not a time, is said on the page and changes nothing
        for text in ("99:00", "a minute", "-0:10"):
            operator.update(go_to, value=text)
            operator.update(go, value=True)
            assert wait_for(lambda: _markdown_with(operator, "⚠") is not None, 5.0)
        time.sleep(0.5)
        assert replay.epoch == epoch + 3
        assert _markdown_with(operator, r"⚠ .*is not a time") is not None
    finally:
        observer.close()
        operator.close()


SHORT = Timeline(drive_s=3.0, prepare_s=2.0, range_s=1.0, angle_s=1.0, settle_s=1.0)


def test_the_link_counts_are_the_current_plays(tmp_path):
    """Looped many times, the panel counts what one play of the recording holds, not every jump
    back to its start as frames dropped."""
    path = tmp_path / "short.mcap"
    simulate(path, seed=11, timeline=SHORT, camera_fps=4.0)
    session = read_session(path)
    recorded = FrameParser()
    for _, data in session.serial:
        recorded.feed(data)
    with replaying_console(tmp_path, path, speed=8.0, start_s=0.0) as (app, replay, reader, _):
        assert wait_for(lambda: replay.epoch >= 4, 30.0)  # four loops
        time.sleep(0.5)
        counters = reader.health().counters
        assert counters.frames <= recorded.counters.frames  # one play's frames at most
        assert counters.dropped <= recorded.counters.dropped
        assert counters.corrupt <= recorded.counters.corrupt
        assert counters.restarts == 0  # the jump back to the start is no board restarting
        assert wait_for(
            lambda: f"dropped {reader.health().counters.dropped}" in app.view.link.content, 2.0
        )


def test_reports_go_to_the_users_state_folder_by_default(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    assert default_report_dir() == tmp_path / "state" / "demolition-console" / "reports"
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    home_state = tmp_path / "home" / ".local" / "state"
    assert default_report_dir() == home_state / "demolition-console" / "reports"
    ignored = (Path(__file__).parents[1] / ".gitignore").read_text().splitlines()
    assert "reports/" in ignored  # one written with --report-dir reports stays out of git too


def test_a_replayed_change_completes_at_the_top_speed(tmp_path):
    """The demo at 8 times real time, a page watching: the change the recording completes is
    completed on the console too (its report written) before the replay loops."""
    from console.recording.replay import SPEEDS

    reports = tmp_path / "reports"
    with replaying_console(tmp_path, speed=SPEEDS[1], start_s=0.0, report_dir=reports) as (
        app,
        replay,
        _reader,
        server,
    ):
        page = RawPage(server.get_port())
        try:
            assert wait_for(lambda: replay.epoch >= 1, 60.0)  # the first loop has ended
            done = list(reports.glob("attachment_change_*.json"))
            assert len(done) == 1, (done, app.state and app.state.guidance)
        finally:
            page.close()
