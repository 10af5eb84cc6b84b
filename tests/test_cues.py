"""Sound cues (console/view/cues.py): which change gives which cue, and in headless Chromium that
a page plays them (what its player records), says when the browser blocks sound, unlocks on a
click, and stays silent when the page switched its cues off."""

import time

from test_console_screenshots import stepped_console
from viser_browser import browser_on
from waiting import wait_for

from console.core.stages import Stage
from console.sensors.source import LinkState
from console.view.cues import Cue, CueState, cue_state, cues

PREPARATION = CueState(Stage.PREPARATION, True, False, True)


def test_which_change_gives_which_cue():
    assert cues(None, PREPARATION) == []  # the first snapshot: nothing changed
    ahead = CueState(Stage.RANGE_ALIGNMENT, True, False, True)
    assert cues(PREPARATION, ahead) == [Cue.STAGE_DONE]
    assert cues(ahead, PREPARATION) == []  # a stage stepped back is said on the page, not rung
    done = CueState(Stage.DONE, True, True, True)
    assert cues(CueState(Stage.ANGLE_ALIGNMENT, True, False, True), done) == [
        Cue.STAGE_DONE,
        Cue.LOCKED,
    ]
    assert cues(PREPARATION, CueState(Stage.PREPARATION, False, False, True)) == [Cue.WARNING]
    assert cues(PREPARATION, CueState(Stage.PREPARATION, True, False, False)) == [Cue.WARNING]
    assert cues(PREPARATION, PREPARATION) == []
    assert cue_state(Stage.DONE, True, None, LinkState.CONNECTED).locked is False


def _played(page) -> list[str]:
    return page.page.evaluate("window.demolitionCues ? window.demolitionCues.played : null")


def test_a_page_plays_the_cues_after_a_click_and_not_when_switched_off():
    with stepped_console() as (app, link, camera):
        with browser_on(app.view.server, width=1280, height=720, keep_alive=app.view.beat) as page:
            frames = iter(enumerate(camera.frames))

            def step_to(until_s: float, silent_from: float | None = None) -> None:
                for index, (at_s, _) in frames:
                    camera.index, link.now = index, at_s
                    link.silent_from = silent_from
                    app.step(at_s)
                    if at_s >= until_s:
                        return

            # preparation: the tag was lost a while as the base drove (the demo's hose, 31-33 s),
            # then initialization completed
            step_to(60.0)
            assert wait_for(lambda: _played(page) == ["warning", "stage"], 20.0), _played(page)
            base = _played(page)
            # the page draws the last cue's element again (a reconnect, or the panel rebuilt
            # around it, as seen in a full suite run: "stage" twice): it is not played again
            (mine,) = app.view.pages.all()
            mine.sound.content = mine.sound.content.replace("cue:", "cue: ")
            page.page.wait_for_timeout(1500)
            assert _played(page) == base, _played(page)
            # A station's browser keeps a page silent until it has had a click: its audio stays
            # suspended. Headless Chromium here lets it run at once (also with
            # --autoplay-policy=user-gesture-required), so the test suspends it as such a
            # browser would: the page says sound is blocked, and a click brings it back.
            page.page.evaluate("window.demolitionCues.ctx.suspend()")
            blocked = "sound blocked by the browser: click anywhere on this page to allow it"
            assert wait_for(
                lambda: page.page.inner_text(".demolition-sound-status") == blocked, 5.0
            )
            page.page.mouse.click(300, 300)  # a click in the 3D view: the browser allows sound
            assert wait_for(
                lambda: page.page.evaluate("window.demolitionCues.status()") == "sound on", 10.0
            )
            assert wait_for(
                lambda: "sound on" in page.page.inner_text(".demolition-sound-status"), 5.0
            )
            step_to(63.5)  # into range alignment: preparation completed
            assert app.state.guidance.stage is Stage.RANGE_ALIGNMENT
            assert wait_for(lambda: _played(page) == [*base, "stage"], 10.0), _played(page)
            # the link falls silent: the guidance is no longer live
            step_to(64.5, silent_from=63.6)
            assert not app.state.guidance.live
            assert wait_for(lambda: _played(page) == [*base, "stage", "warning"], 10.0), _played(
                page
            )
            # this page switches its cues off: the next cue is not played on it
            (mine,) = app.view.pages.all()
            mine.sound_on.value = False
            assert wait_for(lambda: "sound cues off" in page.page.inner_text("body"), 10.0)
            step_to(66.0)  # the link is back: live again (no cue), then the next transitions
            link.silent_from = None
            app.step(link.now)
            time.sleep(1.0)
            assert _played(page) == [*base, "stage", "warning"]
