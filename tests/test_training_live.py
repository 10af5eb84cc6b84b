"""The training mode's live side (console/training/live.py, levers.py, scenarios.py and the page's
remote): the simulated robot in its own process feeding the console through a pty and a camera
source, driven by the levers; the remote on the operator's page only."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from replaying import free_port
from waiting import wait_for

from console.config import load_console_configs
from console.sensors.reader import SerialReader
from console.training.levers import NOTCH, LeverBoard, clipped
from console.training.live import SimulatedRobot
from console.training.machine import Function
from console.training.scenarios import RZ_RANGE_DEG, drawn_scenario, load_scenarios


def test_levers_are_clipped_notched_and_stopped_together():
    board = LeverBoard()
    assert board.set(Function.BOOM, 3.0) == 1.0
    assert board.set(Function.ARM, float("nan")) == 0.0
    assert clipped(-7) == -1.0
    generation = board.generation
    assert board.nudge(Function.SLEW, 1) == NOTCH
    assert board.nudge(Function.SLEW, -3) == -2 * NOTCH
    assert board.generation == generation + 2
    board.stop_all()
    assert set(board.positions().values()) == {0.0}
    before = board.generation
    board.stop_all()  # already stopped: no news to send
    assert board.generation == before


def test_scenarios_load_and_a_drawn_one_is_the_seeds():
    configs = load_console_configs()
    scenarios = load_scenarios(attachments=tuple(configs.attachments))
    assert {"easy", "offset", "grabber"} <= set(scenarios)
    for scenario in scenarios.values():
        assert scenario.attachment in configs.attachments
    a, b = drawn_scenario(7, "grabber"), drawn_scenario(7, "grabber")
    assert a == b and a != drawn_scenario(8, "grabber")
    rz = math.degrees(a.tee_xy_yaw_rz[3])
    assert RZ_RANGE_DEG[0] <= rz <= RZ_RANGE_DEG[1]
    tee_x, base_x = a.tee_xy_yaw_rz[0], a.base_xy_yaw[0]
    assert 3.8 <= tee_x - base_x <= 5.5


@pytest.fixture(scope="class")
def simulated(tmp_path_factory):
    """The easy scenario's robot and a reader on its pty, as `train` wires them."""
    configs = load_console_configs()
    scenario = load_scenarios()["easy"]
    folder = tmp_path_factory.mktemp("train")
    robot = SimulatedRobot(scenario, folder / "ttySIM", seed=3).start()
    reader = SerialReader(str(robot.link), configs.estimator).start()
    board = LeverBoard()
    robot.follow(board)
    try:
        yield robot, reader, board, scenario
    finally:
        reader.stop()
        robot.stop()


def _mean_joints(reader, seconds: float = 0.3) -> np.ndarray:
    """The joints over ``seconds`` of frames, averaged: one frame's sensor noise at the stowed
    pose is up to about +-0.3 degrees on theta2-theta5 (sigma 0.08-0.11 degrees, measured), so
    two single frames may differ by more than the bound below."""
    frames, seen = [], None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        reading = reader.latest()
        if reading is not None and reading is not seen:
            frames.append(reading.joints.joints_rad)
            seen = reading
        time.sleep(0.005)
    return np.mean(np.array(frames), axis=0)


class TestOneSimulatedRobot:
    """One robot for these, stopped before the tests that start their own (with pages in a
    browser, two robots rendering at once would share the two cores with it)."""

    def test_the_simulated_robot_streams_at_the_links_rate_through_the_wire_format(self, simulated):
        robot, reader, _, scenario = simulated
        assert wait_for(lambda: reader.latest() is not None, 20.0), "a first sensor frame"
        first = reader.health().counters.frames
        time.sleep(2.0)
        frames = reader.health().counters.frames - first
        assert 170 <= frames <= 215  # 100 Hz
        counters = reader.health().counters
        assert counters.corrupt == 0 and counters.dropped == 0
        joints = np.array(reader.latest().joints.joints_rad)
        # at rest, with the cylinders' noise (0.2 mm through lever arms of ~0.1 m: ~2 mrad a frame)
        np.testing.assert_allclose(joints, scenario.joints_rad, atol=0.012)

    def test_the_links_frames_keep_their_pace_while_the_camera_renders(self, simulated):
        """A real link's frames come every 10 ms. When the renderer shared the machine's process,
        OpenGL's frame held its interpreter for ~60 ms ten times a second and the frames went out in
        bursts (median gap 6.7 ms, 40 % of the gaps under 2 ms): a tick then took several frames at
        once, and the console's 100 Hz figures fell to half."""
        robot, reader, _, _ = simulated
        assert wait_for(lambda: robot.camera.latest() is not None, 30.0), "the camera renders"
        gaps: list[float] = []
        for _ in range(4):  # the reader keeps the last 64 arrivals: 0.64 s of them each time
            time.sleep(0.6)
            gaps.extend(np.diff(reader.arrivals_after(0)))
        gaps_ms = np.array(gaps) * 1e3
        assert len(gaps_ms) > 150
        assert 8.0 <= float(np.median(gaps_ms)) <= 12.0
        assert float(np.mean(gaps_ms < 3.0)) < 0.1, np.percentile(gaps_ms, [1, 10, 50, 90, 99])

    def test_a_lever_moves_its_joint_at_the_machines_speed_not_at_once(self, simulated):
        robot, reader, board, _ = simulated
        assert wait_for(lambda: reader.latest() is not None, 20.0), "a first sensor frame"
        before = _mean_joints(reader)
        board.set(Function.BOOM, 1.0)
        time.sleep(0.05)
        early = np.array(reader.latest().joints.joints_rad)
        time.sleep(1.0)
        board.stop_all()
        time.sleep(0.5)
        after = _mean_joints(reader)
        moved = after - before
        assert moved[1] > math.radians(3.0)  # the boom went up (theta2 grows)
        assert abs(early[1] - before[1]) < math.radians(1.0)  # no jump: the flow takes time
        assert np.all(np.abs(np.delete(moved, 1)) < math.radians(0.3))  # the others stayed

    def test_the_simulated_camera_delivers_frames_the_console_can_read(self, simulated):
        robot = simulated[0]
        assert wait_for(lambda: robot.camera.latest() is not None, 30.0), "a first camera frame"
        first = robot.camera.latest().index
        time.sleep(2.0)
        frame = robot.camera.latest()
        assert frame.index - first >= 8  # its 10 Hz, give or take a busy machine
        assert frame.image.shape[2] == 3


def test_train_refuses_an_unknown_scenario():
    run = subprocess.run(
        [sys.executable, "-m", "console", "train", "--scenario", "nowhere", "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert "--scenario must be one of easy" in run.stderr and "Traceback" not in run.stderr


def test_train_serves_the_console_on_the_simulated_robot():
    port = free_port()
    run = subprocess.run(
        [sys.executable, "-m", "console", "train", "--port", str(port), "--seconds", "6"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert f"open http://127.0.0.1:{port}/" in run.stdout
    assert "Traceback" not in run.stderr
    assert "sensor link" in run.stderr and "connected" in run.stderr
    assert "camera simulated camera: streaming" in run.stderr


def test_the_operators_page_drives_the_simulated_robot_and_an_observer_cannot(tmp_path):
    """Two real pages on `train`'s console (in this process, as the command wires it): the
    operator's hotkeys and its Stop all move the simulated robot's levers, through the whole
    pipeline back to the console's sensor reading; the observer's page has no remote."""
    import viser
    from test_console_liveness import lost_fraction
    from test_console_pages import two_pages
    from viser_browser import SCREENSHOT_DIR

    from console.assembly import build_console
    from console.station import Role, Station
    from console.training.live import training_intrinsics
    from console.view.lever_controls import remote_for

    configs = load_console_configs()
    robot = SimulatedRobot(load_scenarios()["easy"], tmp_path / "ttySIM", seed=2).start()
    board = LeverBoard()
    robot.follow(board)
    reader = SerialReader(str(robot.link), configs.estimator).start()
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = build_console(
        server,
        configs,
        reader,
        robot.camera,
        training_intrinsics(),
        station=Station("1357"),
        remote=remote_for(configs.robot.controls, board),
    ).start()
    try:
        assert wait_for(lambda: reader.latest() is not None, 30.0)
        with two_pages(server, lambda: None) as ((first, second), (operator, observer)):
            pages = app.view.pages
            assert pages.page(operator.client_id).role is Role.OPERATOR
            assert wait_for(lambda: "Stop all" in first.inner_text("body"), 30.0)
            assert "Stop all" not in second.inner_text("body")  # the observer only watches
            before = np.array(reader.latest().joints.joints_rad)
            first.keyboard.press("q")
            first.keyboard.press("q")
            assert wait_for(lambda: board.positions()[Function.BOOM] == 2 * NOTCH, 10.0)
            time.sleep(1.5)
            raised = np.array(reader.latest().joints.joints_rad)
            assert raised[1] - before[1] > math.radians(2.0)  # the boom went up, as measured
            shot = first.screenshot()
            (SCREENSHOT_DIR / "training_operator.png").write_bytes(shot)
            assert lost_fraction(shot) < 0.05  # the console beat throughout: the page is live
            first.keyboard.press("Space")
            assert wait_for(lambda: not any(board.positions().values()), 10.0)
            stopped_s = time.monotonic()  # the reader's clock too

            def reading_from(at_s: float) -> np.ndarray:
                """The joints of a frame that arrived at ``at_s`` or later (a loaded host may
                deliver the link's frames late: the latest one then is from before)."""
                assert wait_for(lambda: reader.latest().received_s >= at_s, 10.0)
                return np.array(reader.latest().joints.joints_rad)

            held = reading_from(stopped_s + 0.6)  # the flow stops within its deceleration
            still = reading_from(stopped_s + 1.1)
            assert abs(still[1] - held[1]) < math.radians(0.3)
            (SCREENSHOT_DIR / "training_observer.png").write_bytes(second.screenshot())
    finally:
        app.stop()
        reader.stop()
        robot.stop()
        server.stop()


def test_an_attempt_is_recorded_with_its_levers_and_plays_in_demo(tmp_path):
    """The attempt's file (console/training/attempt.py): the console reader's bytes and joint
    states, the camera's frames, the levers at each change and who drove, in the console's
    format: `demo` opens it as any recording."""
    from console.cli import _open_recording
    from console.recording.index import messages, open_index
    from console.training.attempt import LEVERS, AttemptRecording, attempt_path
    from console.training.live import training_intrinsics

    configs = load_console_configs()
    scenario = load_scenarios()["easy"]
    robot = SimulatedRobot(scenario, tmp_path / "ttySIM", seed=4).start()
    board = LeverBoard()
    robot.follow(board)
    path = attempt_path(tmp_path, scenario.name, "Ada L.", time.time_ns())
    attempt = AttemptRecording(
        path,
        robot=configs.robot.name,
        attachment=scenario.attachment,
        urdf=None,
        intrinsics=training_intrinsics(),
        camera=robot.camera,
        board=board,
        metadata={"trainee": "Ada L.", "scenario": scenario.name, "guidance": "on"},
    )
    reader = SerialReader(
        str(robot.link),
        configs.estimator,
        on_bytes=attempt.on_bytes,
        on_reading=attempt.on_reading,
    ).start()
    attempt.start()
    try:
        assert wait_for(lambda: robot.camera.latest() is not None, 30.0)
        board.set(Function.ARM, -0.5)
        time.sleep(1.0)
        board.stop_all()
        time.sleep(1.0)
        # the camera renders at its rate when the machine has the cores for it: wait for it
        assert wait_for(lambda: attempt.images >= 10, 30.0)
    finally:
        reader.stop()
        attempt.stop()
        robot.stop()
    assert path.name.endswith("_easy_Ada-L-.mcap")
    index = open_index(path)
    assert index.topic_count("/serial/raw") > 100 and index.topic_count("/robot/joint_states") > 150
    assert index.topic_count("/camera/image") >= 10
    assert index.topic_count(LEVERS) >= 3  # at rest, the arm's lever, stop all
    assert index.metadata["session"]["trainee"] == "Ada L."
    with path.open("rb") as f:
        arm = [json.loads(item.data)["positions"]["arm"] for item in messages(f, index, [LEVERS])]
    assert -0.5 in arm and arm[-1] == 0.0
    _open_recording(path)  # what demo checks before it serves: a whole recording


def test_train_refuses_a_record_dir_it_cannot_write_before_serving():
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "console",
            "train",
            "--record-dir",
            "/proc/no/such",
            "--seconds",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert run.returncode == 2, run.stderr
    assert "cannot record the attempt in /proc/no/such" in run.stderr
    assert "Traceback" not in run.stderr and "open http" not in run.stdout


def test_a_lever_change_lost_on_the_way_is_put_back_on_the_page():
    """viser's page sends its panel's changes through one 50-ms throttle that keeps only the latest
    message: two sliders moved within 50 ms lose one change on the way, and the page would show a
    lever the machine does not have. The remote sends the machine's levers back to sliders left
    alone (LeverControls.echo): within a few seconds every slider reads the machine's value."""
    import threading

    import viser
    from playwright.sync_api import sync_playwright
    from viser_browser import CHROMIUM, CHROMIUM_FLAGS

    from console.config import load_robot
    from console.view.lever_controls import KEYS, LeverControls, page_positions, remote_for

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    board = LeverBoard()
    remote = remote_for(load_robot().controls, board)
    controls: list[LeverControls] = []
    server.on_client_connect(
        lambda client: controls.append(
            LeverControls(
                client.gui, board, remote.labels, remote.words, lambda c, w: True, order=1.0
            )
        )
    )
    done = threading.Event()

    def echo() -> None:  # as the console's draw does, at its rate
        while not done.wait(0.1):
            for lever in list(controls):
                lever.echo()

    threading.Thread(target=echo, daemon=True).start()
    functions = list(KEYS)
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(
                executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS
            )
            page = browser.new_context(viewport={"width": 1200, "height": 800}).new_page()
            page.goto(f"http://127.0.0.1:{server.get_port()}/", timeout=60_000)
            page.wait_for_selector("[role=slider]", timeout=60_000)

            def box(i: int):
                return (
                    page.locator("[role=slider]")
                    .nth(i)
                    .locator(
                        "xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]"
                        "//input[contains(@class,'mantine-NumberInput-input')]"
                    )
                )

            def shown() -> list[int]:
                thumbs = page.locator("[role=slider]")
                return [int(thumbs.nth(i).get_attribute("aria-valuenow")) for i in range(8)]

            def machine() -> list[int]:
                positions = page_positions(board.positions())
                return [round(positions[lever] * 100) for lever in functions]

            def type_at_once(indices: tuple[int, ...], value: int) -> None:
                """Type ``value`` into these sliders' boxes within the same few milliseconds, as
                React sees typing (the native setter, then an input event)."""
                page.evaluate(
                    """([indices, value]) => {
                        const thumbs = document.querySelectorAll('[role=slider]');
                        const set = Object.getOwnPropertyDescriptor(
                            HTMLInputElement.prototype, 'value').set;
                        for (const i of indices) {
                            const row = thumbs[i].closest('.mantine-Flex-root');
                            const box = row.querySelector('input.mantine-NumberInput-input');
                            set.call(box, String(value));
                            box.dispatchEvent(new Event('input', {bubbles: true}));
                        }
                    }""",
                    [list(indices), value],
                )

            box(0)  # the boxes are there
            lost = 0
            for value in (40, -30, 75, 10, -55, 20):
                type_at_once((5, 6, 1), value)  # drive, steer and the arm, at once
                time.sleep(0.3)
                lost += shown() != machine()
            assert lost > 0, "the page lost no change on the way: nothing to put back"
            # the page comes back to the machine's levers, whatever was lost on the way
            assert wait_for(lambda: shown() == machine(), 10.0), (shown(), machine(), lost)
            browser.close()
    finally:
        done.set()
        server.stop()


def test_the_simulated_robot_goes_when_its_console_is_killed(tmp_path):
    """A console killed outright (no stop) leaves no simulated robot behind: the machine's
    process, blocked on a pty nobody reads, and the camera's both end."""
    script = tmp_path / "a_console.py"  # not console.py: that would shadow the package
    script.write_text(
        "import sys, time\n"
        "from pathlib import Path\n"
        "from console.training.live import SimulatedRobot\n"
        "from console.training.scenarios import load_scenarios\n"
        "if __name__ == '__main__':\n"
        "    robot = SimulatedRobot(load_scenarios()['easy'], Path(sys.argv[1]), seed=1).start()\n"
        "    print(*robot.pids, flush=True)\n"
        "    time.sleep(120)\n"
    )
    console = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "ttySIM")], stdout=subprocess.PIPE, text=True
    )
    try:
        pids = [int(pid) for pid in console.stdout.readline().split()]
        assert len(pids) == 2
        time.sleep(15.0)  # the pty's buffer fills (~12 s of frames here): nobody reads it
        console.kill()
        console.wait(10)

        def gone(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return True
            return False

        assert wait_for(lambda: all(gone(pid) for pid in pids), 10.0), pids
    finally:
        console.kill()


def test_a_lever_change_that_crosses_the_consoles_echo_is_sent_back_once(monkeypatch):
    """The echo (or a stop's) on its way to a page that moves the same slider meanwhile leaves
    the page showing the echo's value while the machine has the page's change: a change that
    arrives within CROSSING_S of a value sent to its slider is sent back to the page, once."""
    import viser

    from console.config import load_robot
    from console.view import lever_controls, viser_private
    from console.view.lever_controls import CROSSING_S, LeverControls, Steering, remote_for

    now = [100.0]
    monkeypatch.setattr(lever_controls.time, "monotonic", lambda: now[0])
    sent_back: list[object] = []
    monkeypatch.setattr(viser_private, "resend_value", sent_back.append)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        board = LeverBoard()
        remote = remote_for(load_robot().controls, board)
        controls = LeverControls(
            server.gui, board, remote.labels, remote.words, lambda c, w: True, order=1.0
        )
        drive = controls.sliders[Steering.DRIVE]

        def from_page(percent: int) -> None:  # as viser hands the page's change to its callback
            drive._impl.value = percent
            for callback in drive._impl.update_cb:
                callback(viser.GuiEvent(None, 7, drive))

        sent_back.clear()
        now[0] += 5.0
        controls.echo()  # every slider sent the machine's value: drive's 0
        assert drive in sent_back  # resent as the server's copy agrees
        sent_back.clear()
        now[0] += 0.3  # the page's 20 % left before the echo came
        from_page(20)
        assert board.positions()[Function.TRACK_LEFT] == pytest.approx(0.2)  # the machine has it
        assert sent_back == [drive]  # ... and the page is sent it back, to show what it has
        now[0] += 0.1
        from_page(25)  # the hand goes on moving it: not fought
        assert sent_back == [drive]
        # long after an echo, a change is the page's own and is not sent back
        now[0] += CROSSING_S + 5.0
        from_page(30)
        assert sent_back == [drive]
    finally:
        server.stop()
