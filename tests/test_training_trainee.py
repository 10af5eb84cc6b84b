"""A trainer's session through a real page (issue 19): a `train` console in Chromium, a scripted
trainee (console/training/trainee.py) that reads the page's moves and numbers as a person does
and works the Remote's sliders (drive and turn for the tracks), guidance on, for up to
GUIDED_TRIES attempts (the trainer starts the next from the page); the Training folder then
starts an attempt with guidance off and a shorter time limit, in which the trainee, with nothing
to read, does not move; each attempt has its report and recording, and training-summary compares
them.

Asserted of the guided attempts: the trainee reads the moves, works the levers and completes the
change within GUIDED_TRIES attempts: every stage gone through and timed, the lock pin in (the
machine's truth), no collision, no drop. On the host it was first tuned on it completed on the
first attempt in 12 of 12 runs (23-32 s). On a host ~2.4x slower (2026-12-22: the camera's
numbers 0.35 s late at the median, a call to the page up to a second) it first did not
complete at all; the first session's fixes made it pass 3 of 3 runs here but time out in CI,
where the trainee's page read in the middle of a step took seconds (a 1.5 s step of the tracks
stopped after 3.4 s: the base 150 mm past its place). Since the second session's fixes it
completed on the first attempt in every run here (see the README's Training section for the
count and the times). The fixes, in the trainee: it steps, stops and looks as a person does
with a late picture (the base near its place; all of preparation, every joint in one step
held the same time, the boom before the arm; range alignment's path correction; angle
alignment, a careful first step until a step has shown how fast the angle closes); it opens a
refused pin. In this test: it sleeps through a step instead of reading the page, the levers
that change together go to the page in one call, the page waits between two controls on its
own clock, the software GPU process runs at nice 5 and the 3D view draws at 2.5 frames/s. In
the console: range alignment's path correction no longer leads back to preparation, nor does
angle alignment's start; preparation's moves never all read on target while a sphere is off;
an attempt whose change begins at once still times out; a lever change crossing the console's
echo is sent back. Earlier fixes: the quick-hitch's reference tags high enough to stay above
the floor where the hitch is lowest; the tracker leaving a track that began on a mirror pose;
the arm's move in preparation being what puts joint 4 on its sphere; preparation holding its
plan while the tool tilt turns the hitch's tags edge-on; angle alignment's numbers going on
from the joints once the docked hitch hides the attachment's tag.

Screenshots: each stage of the guided attempt, its end when it completed, and the unguided page."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from replaying import free_port
from viser_browser import (
    CHROMIUM,
    CHROMIUM_FLAGS,
    SCREENSHOT_DIR,
    _close_software_webgl_notice,
    calm_software_gpu_while,
)
from waiting import wait_for

from console.config import load_robot
from console.training.machine import load_machine_config
from console.training.trainee import ScriptedTrainee, read_moves
from console.training.trainer import LOCK_GRACE_S
from console.view.lever_controls import KEYS, page_positions

# The docking scenario starts the base short of the change area: from the easy scenario's 4.5 m the
# trainee's drive, read off the page's numbers a few tenths of a second late and through sliders
# that go one at a time, can swing the attachment out of the turret camera's view (the trainee
# then backs up until it is seen again, which costs this test time, not its outcome).
SCENARIO = "docking"
# the guided attempt's time limit: a run that docked did so in 23-32 s on the host this test was
# first tuned on, and in 32-40 s on this slower one (software rendering ~2.4x slower), where
# angle alignment was under way at 45 s in most runs that did not complete; the paper's guided
# change takes a person 135 s
GUIDED_LIMIT_S = 60.0
# how many guided attempts the trainee has to complete the change (the trainer starts the second
# from the page): see the module's docstring for how often the first was enough
GUIDED_TRIES = 2
UNGUIDED_LIMIT_S = 12  # the unguided one's, set on the page
STAGE = re.compile(r"▶ (initialization|preparation|range alignment|angle alignment)")
DONE_TEXT = ("attachment change complete", "docked and locked")
SLIDER_ORDER = list(KEYS)  # the Remote folder's sliders, top to bottom
# The trainee's page draws its 3D view 2.5 times a second: in software WebGL each frame a second
# costs the browser's GPU process ~10 % of a core here (47 % at 4 frames/s, 16 % at 1, measured on
# a train page), which the simulated robot and the console need. Not slower: viser's page takes
# in the console's messages once per frame (client/src/MessageHandler.tsx, a useFrame), the
# console's liveness beat among them, and at 1 frame/s with a software frame's own time on top
# the beats came further apart than liveness.LOST_AFTER_S: the console-lost layer stood over the
# page (and took its clicks) while the console was there.
SLOW_FRAMES = """
(() => {
  const later = (callback) => setTimeout(() => callback(performance.now()), 400);
  window.requestAnimationFrame = later;
})();
"""


# The console's liveness alarm (console/view/liveness.py): a layer over the whole page once its
# beats stop coming (a page slower than the alarm's delay to take them in shows it too). A person
# waits for it to go before touching the page, and lets go of the levers while it is up; so does
# the trainee.
LIVE_PAGE_S = 60.0


def _live(page) -> bool:
    """The page is not covered by the console-lost layer."""
    return page.evaluate("() => getComputedStyle(document.body, '::after').opacity") == "0"


def _when_live(page) -> None:
    assert wait_for(lambda: _live(page), LIVE_PAGE_S), "the page never came back live"


def _shot(page) -> bytes:
    """A screenshot, viser's software-WebGL notice closed first where it came back (it covered the
    camera's image in a shot); no wait where it is not there."""
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL rendering")
    if notice.count():
        _close_software_webgl_notice(page)
    return page.screenshot()


def _stage(text: str) -> str:
    if any(done in text for done in DONE_TEXT):
        return "done"
    match = STAGE.search(text)
    return match.group(1) if match else ""


# viser's page sends its panel's changes through one sender throttled to 50 ms that keeps only the
# latest message: a second control changed within 50 ms of another loses the first's change
# (viser/client/src/WebsocketUtils.ts, makeThrottledMessageSender). A person works one lever at a
# time; the trainee lets this long pass between two on the page's own clock (a timer of the page
# set after the change, so it fires after the sender's: on a loaded host the page's timers run
# late, and a wait on the test's clock let two changes into one window, the first lost).
BETWEEN_CONTROLS_MS = 70
# the longest step the trainee makes (TraineeStyle.step_most_s, 4 s): one longer is a bug
LONGEST_STEP_S = 5.0


class PageRemote:
    """The Remote folder's sliders, set as an operator types a value into each one's box."""

    def __init__(self, page) -> None:
        self.page = page
        self.values = dict.fromkeys(SLIDER_ORDER, 0)
        self.history: list = []  # (lever, percent) as set
        self.put_back = 0  # sliders the page showed elsewhere than the trainee had set them

    def set_all(self, levers, look: bool = True) -> None:
        """Every lever to the trainee's value (5 % steps); its two tracks' as the page's drive
        and steer (console.training.levers.Steering). The page's changes go one at a time
        (BETWEEN_CONTROLS_MS apart), so, as a person does, it stops a lever first, then moves the
        one furthest from where it should be, and lets a change under 10 points be. ``look``:
        first read where the sliders are; not at a step's end, where the let-go is due now (a
        call to this host's page takes up to a second: a look first made the stop that late)."""
        page = page_positions(levers)
        wanted = {lever: int(round(page.get(lever, 0.0) * 20)) * 5 for lever in SLIDER_ORDER}
        # where the sliders are on the page now, as a person sees them: a change lost on the way
        # shows there once the console puts the machine's lever back (LeverControls.echo)
        shown = (
            ()
            if not look
            else self.page.evaluate(
                "() => [...document.querySelectorAll('[role=slider]')]"
                ".map((thumb) => Number(thumb.getAttribute('aria-valuenow')))"
            )
        )
        if len(shown) >= len(SLIDER_ORDER):
            shown_values = dict(zip(SLIDER_ORDER, (int(v) for v in shown)))
            # the console put a slider back to the machine's lever: a change that did not arrive
            self.put_back += sum(
                shown_values[lever] != self.values[lever] for lever in SLIDER_ORDER
            )
            self.values = shown_values
        changes = [
            lever
            for lever, percent in wanted.items()
            if percent != self.values[lever]
            and (
                percent == 0
                or abs(percent - self.values[lever]) >= 10
                or percent * self.values[lever] <= 0
            )
        ]
        changes.sort(
            key=lambda lever: (wanted[lever] != 0, -abs(wanted[lever] - self.values[lever]))
        )
        self.set_many([(lever, wanted[lever]) for lever in changes])

    def set(self, lever, percent: int) -> None:
        self.set_many([(lever, percent)])

    def set_many(self, changes) -> None:
        """Sliders' boxes typed in, in this order (the native setter and an input event, as
        React sees typing: what Playwright's fill does, without its round trips), in one call
        to the page: a call's round trip takes this host's page, drawing in software, up to a
        second, and one call per slider let a step's stop of the fourth lever come seconds
        after it was due (seen: the arm's steps in preparation twice and five times as long as
        meant)."""
        changes = [(lever, percent) for lever, percent in changes if self.values[lever] != percent]
        if not changes:
            return
        self.page.evaluate(
            """async ([changes, betweenMs]) => {
                const set = Object.getOwnPropertyDescriptor(
                    HTMLInputElement.prototype, 'value').set;
                for (const [index, value] of changes) {
                    const thumb = document.querySelectorAll('[role=slider]')[index];
                    const box = thumb.closest('.mantine-Flex-root')
                        .querySelector('input.mantine-NumberInput-input');
                    set.call(box, String(value));
                    box.dispatchEvent(new Event('input', {bubbles: true}));
                    // a task later (React's work for the change done), then the sender's window
                    await new Promise((done) => setTimeout(done, 0));
                    await new Promise((done) => setTimeout(done, betweenMs));
                }
            }""",
            [
                [[SLIDER_ORDER.index(lever), percent] for lever, percent in changes],
                BETWEEN_CONTROLS_MS,
            ],
        )
        for lever, percent in changes:
            self.values[lever] = percent
            self.history.append((lever, percent))


def _drive(page, remote: PageRemote, trainee: ScriptedTrainee, controls, until, shots=None):
    """Read the page, work the levers, until ``until()``; a screenshot at each new stage."""
    seen = set()
    started, last_note, loops = time.monotonic(), -1.0, 0
    while not until():
        if not _live(page):  # the console-lost layer: nothing on the page to go by
            remote.set_all({})
            time.sleep(0.2)
            continue
        text = page.inner_text("body")
        stage = _stage(text)
        at_s, loops = time.monotonic() - started, loops + 1
        if at_s - last_note >= 1.0 or stage not in seen:  # what it read, for a failure's message
            line = next((ln for ln in text.splitlines() if "Base forward" in ln or "{W}" in ln), "")
            line += " " + next((ln for ln in text.splitlines() if "not in view" in ln), "")
            line += " " + next((ln for ln in text.splitlines() if "lock " in ln), "")
            read = "; ".join(f"{m.axis} {m.signed:+.3f}" for m in read_moves(text, controls))
            print(f"{at_s:5.1f} s #{loops} {stage or '-'}: {read} | {line[:160]}", flush=True)
            last_note = at_s
        if shots is not None and stage and stage not in seen:
            # a screenshot takes the page a second or more in software WebGL: the levers are
            # stopped for it (a trainee looking away stops the machine), then taken up again
            seen.add(stage)
            remote.set_all({})
            time.sleep(0.5)  # the stop goes out before the screenshot holds the page up
            # and a look at the remote before looking away: a slider the console's echo showed
            # at 0 while the page's own change was on its way shows the machine's lever by now
            remote.set_all({})
            shots[stage] = _shot(page)
        moves = read_moves(text, controls)
        refused = "lock pin refused" in text
        remote.set_all(trainee.levers(stage, moves, time.monotonic(), refused))
        # a step of the levers: let go when it is due, as a person counting a step lets go
        # without looking up first, then read the page again. Not a read of the page in between:
        # one takes this host up to seconds, and a step's stop after it came that late (seen in
        # CI: a 1.5 s step of the tracks stopped after 3.4 s, the base 150 mm past its place)
        while trainee.due_s is not None:
            due_s = trainee.due_s
            assert due_s - time.monotonic() <= LONGEST_STEP_S, "a step longer than it makes"
            time.sleep(max(0.0, due_s - time.monotonic()))
            remote.set_all(trainee.levers(stage, moves, time.monotonic(), refused), look=False)
            assert trainee.due_s is None or trainee.due_s > due_s, "a step that never ends"
        time.sleep(0.05)
    remote.set_many([(function, 0) for function in SLIDER_ORDER])
    return seen


def _reports(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("training_attempt_*.json"))]


def test_a_scripted_trainee_docks_with_guidance_and_not_without(tmp_path):
    from playwright.sync_api import sync_playwright

    reports, recordings = tmp_path / "reports", tmp_path / "recordings"
    port = free_port()
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "console",
            "train",
            "--scenario",
            SCENARIO,
            "--port",
            str(port),
            "--trainee",
            "Scripted",
            "--time-limit",
            str(GUIDED_LIMIT_S),
            "--report-dir",
            str(reports),
            "--record-dir",
            str(recordings),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    robot = load_robot()
    machine = load_machine_config(robot)
    speeds = {drive.function: drive.max_speed_rad_s for drive in machine.joints}
    shots: dict[str, bytes] = {}
    try:
        # the software GPU process at an ordinary priority, as it is light on a station's GPU
        with sync_playwright() as playwright, calm_software_gpu_while(os.getpid()) as calmed:
            browser = playwright.chromium.launch(
                executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS
            )
            context = browser.new_context(viewport={"width": 1100, "height": 760})
            context.add_init_script(SLOW_FRAMES)
            page = context.new_page()
            assert wait_for(lambda: _up(port), 60.0), "train serves its page"
            page.goto(f"http://127.0.0.1:{port}/", timeout=60_000)
            page.wait_for_selector("canvas[data-engine^='three.js']", timeout=60_000)
            assert wait_for(lambda: "Attempt 1" in page.inner_text("body"), 60.0)
            _close_software_webgl_notice(page)  # it covers the camera's image in every shot
            remote = PageRemote(page)

            # guidance on: the page shows the moves; the trainee reads them and works the levers,
            # and the machine answers (the numbers it reads change). A trainee has up to
            # GUIDED_TRIES attempts (the trainer starts the next from the page) to complete it.
            readings: list[tuple[str, ...]] = []
            guided: list[dict] = []
            for attempt in range(1, GUIDED_TRIES + 1):
                if attempt > 1:
                    _when_live(page)
                    page.get_by_role("button", name="Start attempt").click()
                    assert wait_for(lambda n=attempt: f"Attempt {n}" in page.inner_text("body"), 20)
                    # the new change's first stage on the page, not the last one's end (a trainee
                    # reading that closed the lock pin on nothing at the scenario's start)
                    assert wait_for(
                        lambda: _stage(page.inner_text("body")) == "initialization", 20.0
                    )
                trainee = ScriptedTrainee(
                    speeds,
                    machine.lock_travel_s,
                    machine.track_max_speed_m_s,
                    track_gauge_m=machine.track_gauge_m,
                )

                def note_reading(n=attempt) -> bool:
                    text = page.inner_text("body")
                    readings.append(tuple(m.axis for m in read_moves(text, robot.controls)))
                    return len(_reports(reports)) >= n

                seen = _drive(
                    page, remote, trainee, robot.controls, until=note_reading, shots=shots
                )
                report = _reports(reports)[-1]
                guided.append(report)
                print(
                    f"attempt {attempt}: {len(remote.history)} lever changes set, "
                    f"{remote.put_back} seen put back by the console",
                    flush=True,
                )
                assert report["guidance"] is True and report["trainee"] == "Scripted", report
                assert report["outcome"] in ("completed", "timed out"), report
                # done, the attempt runs on LOCK_GRACE_S at most for the lock pin
                assert report["duration_s"] <= GUIDED_LIMIT_S + LOCK_GRACE_S + 2.0, report
                if report["outcome"] == "completed" and report["locked"]:
                    break
                shots.clear()  # the stages of the attempt that completes
            outcomes = [(r["outcome"], r["reached"], r["duration_s"]) for r in guided]
            print("guided attempts:", outcomes)
            # the guidance took the trainee as far as the docking itself
            assert any(r["stage_times_s"]["range alignment"] > 0.0 for r in guided), outcomes
            # the change completed, guided, through the page: every stage gone through and
            # timed, the lock pin in, no collision, no drop
            completed = guided[-1]
            stages = ("initialization", "preparation", "range alignment", "angle alignment")
            assert completed["outcome"] == "completed", outcomes
            assert completed["reached"] == "done" and completed["locked"], outcomes
            assert all(completed["stage_times_s"][stage] > 0.0 for stage in stages), completed
            assert completed["collisions"] == 0 and completed["drops"] == 0, completed
            assert set(stages) <= seen, seen
            # the page says so too, once it has caught up with the lock switch (the report is
            # written as the pin goes in; this host's page shows it a moment later)
            assert wait_for(lambda: "docked and locked" in page.inner_text("body"), 10.0)
            shots["done"] = _shot(page)
            assert sum(1 for axes in readings if axes) >= 5  # the moves were there to read
            moved = {f for f, v in remote.history if v}
            assert moved, "the trainee worked the levers through the page"

            # the trainer: guidance off and a shorter limit for the next attempt, on the page
            _when_live(page)
            page.get_by_text("Guidance", exact=True).click()  # unticks the checkbox
            limit_box = page.get_by_text("Time limit (s)", exact=True).locator(
                "xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]"
                "//input[contains(@class,'mantine-NumberInput-input')]"
            )
            _when_live(page)
            limit_box.fill(str(UNGUIDED_LIMIT_S))
            limit_box.press("Enter")
            time.sleep(0.2)  # the page's changes go one at a time (BETWEEN_CONTROLS_MS)
            _when_live(page)
            page.get_by_role("button", name="Start attempt").click()
            unguided_n = len(guided) + 1
            assert wait_for(lambda: f"Attempt {unguided_n}" in page.inner_text("body"), 20.0)
            assert wait_for(lambda: "Guidance off" in page.inner_text("body"), 20.0)
            time.sleep(3.0)
            text = page.inner_text("body")
            assert "guidance off" in text.lower() and "no targets, no numbers" in text
            # no stage list, no moves, no numbers: the camera and the robot only
            assert "Base forward" not in text and read_moves(text, robot.controls) == ()
            assert STAGE.search(text) is None
            shots["guidance off"] = _shot(page)
            _drive(
                page,
                remote,
                ScriptedTrainee(speeds, machine.lock_travel_s, machine.track_max_speed_m_s),
                robot.controls,
                until=lambda: len(_reports(reports)) >= unguided_n,
            )
            browser.close()
            print("software GPU threads put back to nice 5, per second:", calmed[:20], flush=True)
            assert sum(calmed) > 0, "the browser's GPU process was found"
    finally:
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
        print("the console's log, its end:\n" + "\n".join(err.splitlines()[-40:]), flush=True)
    for stage, png in shots.items():
        (SCREENSHOT_DIR / f"training_{stage.replace(' ', '_')}.png").write_bytes(png)
    assert "Traceback" not in err, err[-3000:]
    unguided = _reports(reports)[-1]
    assert unguided["guidance"] is False and unguided["time_limit_s"] == UNGUIDED_LIMIT_S
    assert unguided["outcome"] == "timed out", unguided  # nothing to read: it never moved
    assert abs(unguided["duration_s"] - UNGUIDED_LIMIT_S) < 2.0
    files = sorted(recordings.glob("*.mcap"))
    assert len(files) == unguided_n and files[0].name.endswith("_1.mcap"), files
    from console.recording.index import open_index

    assert open_index(files[-1]).metadata["session"]["guidance"] == "off"
    summary = subprocess.run(
        [sys.executable, "-m", "console", "training-summary", str(reports), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    data = json.loads(summary.stdout)["summary"]
    completions = sum(r["outcome"] == "completed" for r in guided)
    assert data["guidance_on"]["attempts"] == len(guided)
    assert data["guidance_on"]["completed"] == completions
    assert data["guidance_off"]["attempts"] == 1 and data["guidance_off"]["completed"] == 0


def _up(port: int) -> bool:
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as reply:
            return reply.status == 200
    except OSError:
        return False
