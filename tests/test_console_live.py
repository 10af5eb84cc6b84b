"""The console running as it does live, on its threads: links that drop and return, and the serve
command.

The demo recording is replayed at 1x and its serial bytes relayed through a
TCP port the test can take away and give back (a serial server going off
the network), so the reader sees a real outage; the camera goes through a
gate that can stop its frames (a camera that stalls). The panel must say
what is wrong, show N/A instead of the last numbers, keep ticking, and be
live again once the data returns. Nothing may ever come back from the
console on the link.
"""

import html
import math
import os
import re
import select
import socket
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest
import viser
from waiting import wait_for

from console.app import TickLog
from console.assembly import build_console
from console.camera.sources import SourceHealth, SourceState
from console.config import load_calibration, load_console_configs
from console.core.sensing import JointEstimator
from console.core.stages import Stage
from console.recording.replay import Replay
from console.recording.session import read_session
from console.recording.simulate import demo_path
from console.sensors.reader import SerialReader

LIVE_FROM_S = 40.0  # into the demo: preparation, the attachment in view and every number live


class Relay:
    """Replay's pty -> a TCP port, which can vanish and return; records anything the console sends
    back."""

    def __init__(self, tty: str) -> None:
        self.port = _free_port()
        self.back_from_console = b""
        self._fd = os.open(tty, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.up()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def up(self) -> None:
        with self._lock:
            self._server = socket.create_server(("127.0.0.1", self.port))
            self._server.setblocking(False)

    def down(self) -> None:
        with self._lock:
            for sock in (self._client, self._server):
                if sock is not None:
                    sock.close()
            self._client = self._server = None

    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._fd], [], [], 0.05)
            data = os.read(self._fd, 65536) if readable else b""
            with self._lock:
                if self._server is not None and self._client is None:
                    try:
                        self._client, _ = self._server.accept()
                        self._client.setblocking(False)
                    except BlockingIOError:
                        pass
                if self._client is not None:
                    try:
                        self.back_from_console += self._client.recv(4096)
                    except BlockingIOError:
                        pass
                    except OSError:
                        pass
                    try:
                        if data:
                            self._client.sendall(data)
                    except OSError:
                        self._client.close()
                        self._client = None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.down()
        os.close(self._fd)


class GatedCamera:
    """A camera source whose frames can be stopped, as a camera that stalls: health says so by the
    age."""

    def __init__(self, source) -> None:
        self.source, self.name = source, "gated"
        self.open = True
        self._held = None

    def start(self):
        return self

    def stop(self) -> None:
        pass

    def latest(self):
        if self.open:
            self._held = self.source.latest()
        return self._held

    def health(self) -> SourceHealth:
        if self._held is None:
            return SourceHealth(self.name, SourceState.OPENING, 0, None)
        age = time.monotonic() - self._held.received_s
        state = SourceState.STREAMING if age < 1.0 else SourceState.STALLED
        return SourceHealth(self.name, state, self._held.index + 1, age)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def live(robot, tmp_path):
    session = read_session(demo_path())
    replay = Replay(demo_path(), tmp_path / "tty", speed=1.0, loop=True).start()
    replay.seek(LIVE_FROM_S)
    relay = Relay(replay.serial_url)
    estimator = JointEstimator(robot, load_calibration(robot))
    reader = SerialReader(relay.url, estimator, clock=replay.running_s).start()
    camera = GatedCamera(replay.camera)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    ticks = TickLog()
    app = build_console(
        server,
        load_console_configs(),
        reader,
        camera,
        session.intrinsics,
        clock=replay,
        observer=ticks,
    ).start()
    try:
        yield app, relay, camera, reader
    finally:
        app.stop()
        reader.stop()
        relay.close()
        replay.stop()
        server.stop()


def _numbers(app) -> str:
    """The numbers block as it reads on the page: its HTML's text."""
    return html.unescape(re.sub(r"<[^>]+>", "", app.view.numbers.content))


def _panel(app) -> str:
    view = app.view
    return "\n".join([view.instruction.content, _numbers(app), view.link.content])


def _ticks_on(app, seconds: float) -> bool:
    before = app.state.time_s if app.state is not None else None
    time.sleep(seconds)
    return app.state is not None and app.state.time_s != before


def test_serial_link_drops_and_returns(live):
    app, relay, _, reader = live
    assert wait_for(lambda: app.state is not None and app.state.guidance.live, timeout_s=20.0), (
        _panel(app)
    )
    # the tick's state is set before its drawing, which runs on viser's loop a moment after
    assert wait_for(lambda: re.search(r"θ2 [+−]\d+\.\d °", _numbers(app)), 2.0), _panel(app)
    assert "Sensor link** connected" in app.view.link.content

    relay.down()
    assert wait_for(lambda: "disconnected" in app.view.link.content, timeout_s=10.0), (
        app.view.link.content
    )
    assert wait_for(lambda: not app.state.guidance.live, timeout_s=5.0)
    assert app.state.guidance.why_not_live == "sensor data is stale"
    # the tick's state is set before its drawing, which runs on viser's loop a moment after
    assert wait_for(lambda: "guidance paused: sensor data is stale" in _panel(app), 1.0)
    panel = _panel(app)
    assert "θ2 N/A" in panel and "forward N/A" in panel  # not the last numbers, shown as if live
    assert wait_for(lambda: "Hz" not in app.view.link.content, 2.0), app.view.link.content
    assert "last frame" in app.view.link.content  # the rate of frames that do not come: not shown
    assert _ticks_on(app, 0.5)  # the page keeps updating (ages, states) while the link is down

    relay.up()
    assert wait_for(lambda: app.state.guidance.live, timeout_s=20.0), _panel(app)
    assert wait_for(lambda: "Sensor link** connected" in app.view.link.content, 2.0), _panel(app)
    assert reader.health().reconnects >= 1
    assert relay.back_from_console == b""  # nothing is ever sent to the robot


def test_camera_stalls_and_returns(live):
    app, _, camera, _ = live
    assert wait_for(lambda: app.state is not None and app.state.guidance.live, timeout_s=20.0), (
        _panel(app)
    )
    camera.open = False
    assert wait_for(lambda: "Camera** stalled" in app.view.link.content, timeout_s=5.0), (
        app.view.link.content
    )
    assert wait_for(lambda: not app.state.guidance.live, timeout_s=5.0)
    assert "not in view" in app.state.guidance.why_not_live
    assert wait_for(lambda: "{W}–{T} N/A" in _numbers(app), 2.0), _panel(app)
    assert _ticks_on(app, 0.5)
    camera.open = True
    assert wait_for(lambda: app.state.guidance.live, timeout_s=10.0), _panel(app)
    assert wait_for(lambda: "Camera** streaming" in app.view.link.content, 2.0), _panel(app)


def test_ticks_follow_the_100_hz_link_without_backlog(live):
    """A tick per sensor frame (or the latest, if one was slower), never a queue of old ones."""
    app, _, _, reader = live
    assert wait_for(lambda: len(app.observer.entries) > 50, timeout_s=20.0)
    time.sleep(2.0)
    log = list(app.observer.entries)[-150:]
    arrivals = np.array([a for a, _, _ in log])
    delays = np.array([s - a for a, _, s in log])
    assert np.all(np.diff(arrivals) >= 0)  # each tick takes a newer frame than the last
    assert (arrivals[-1] - arrivals[0]) / len(log) < 0.03  # ~100 Hz: most frames get their own tick
    assert np.median(delays) < 0.05  # no growing queue (a backlog would reach seconds here)


def _write_video(path, session, seconds: float = 6.0) -> None:
    start = session.start_ns
    frames = [(t - start) / 1e9 for t, _ in session.images]
    first = int(np.searchsorted(frames, LIVE_FROM_S))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (1280, 720))
    for _, jpeg in session.images[first : first + int(10 * seconds)]:
        writer.write(
            cv2.resize(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), (1280, 720))
        )
    writer.release()


def test_serve_runs_live_and_reports_link_events(tmp_path):
    """`serve` on a TCP serial server and a video file: URL printed, link events logged, clean
    stop."""
    session = read_session(demo_path())
    video = tmp_path / "camera.avi"
    _write_video(video, session)
    replay = Replay(demo_path(), tmp_path / "tty", speed=1.0, loop=True).start()
    replay.seek(LIVE_FROM_S)
    relay = Relay(replay.serial_url)
    port = _free_port()
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "console",
            "serve",
            "--serial",
            relay.url,
            "--camera",
            str(video),
            "--port",
            str(port),
            "--seconds",
            "12",
            "--report-dir",
            str(tmp_path / "reports"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = []
        while not lines or "open http" not in lines[-1]:  # viser's banner comes first
            lines.append(process.stdout.readline())
            assert lines[-1], lines  # not the end of the output
        assert f"open http://127.0.0.1:{port}/" in lines[-1]
        time.sleep(3.0)
        relay.down()
        time.sleep(2.0)
        relay.up()
        out, err = process.communicate(timeout=30)
    finally:
        process.kill()
        relay.close()
        replay.stop()
    assert process.returncode == 0, err
    events = [line for line in err.splitlines() if "sensor link" in line]
    assert any("connected" in e and "disconnected" not in e for e in events)
    assert any("disconnected" in e for e in events), err
    assert "connected" in events[-1] and "disconnected" not in events[-1]  # back at the end
    # the file ran out: said so
    assert any("camera" in line and "ended" in line for line in err.splitlines())
    assert "Traceback" not in err
    assert relay.back_from_console == b""


def test_serve_refuses_a_bad_port_or_intrinsics(tmp_path):
    bad = subprocess.run(
        [sys.executable, "-m", "console", "serve", "--serial", "socket://nohost", "--camera", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        bad.returncode == 2 and "socket://host:port" in bad.stderr and bad.stderr.count("\n") == 1
    )
    missing = subprocess.run(
        [
            sys.executable,
            "-m",
            "console",
            "serve",
            "--serial",
            "loop://",
            "--camera",
            "0",
            "--intrinsics",
            str(tmp_path / "none.toml"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 2 and "none.toml" in missing.stderr


def test_a_new_change_starts_afresh_on_request_and_when_a_replay_goes_back(robot):
    """Stepped through the demo (as the screenshot tests do): into preparation, then back to the
    start."""
    from test_console_screenshots import stepped_console

    with stepped_console() as (app, link, camera):
        for index, (at_s, _) in enumerate(camera.frames):
            camera.index, link.now = index, at_s
            state = app.step(at_s).state
            if state.guidance.stage is Stage.PREPARATION:
                break
        assert (
            state.guidance.stage is Stage.PREPARATION
            and state.guidance.stage_times_s[Stage.INITIALIZATION] > 20.0
        )
        app.request_new_change()
        state = app.step(link.now + 0.1).state
        assert state.guidance.stage is Stage.INITIALIZATION
        assert state.guidance.stage_times_s[Stage.INITIALIZATION] == pytest.approx(0.0, abs=0.2)
        resumed = index
        for index, (at_s, _) in enumerate(camera.frames[resumed : resumed + 40], start=resumed):
            camera.index, link.now = index, at_s
            state = app.step(at_s).state
        # the parked robot passes initialization again at once
        assert state.guidance.stage is Stage.PREPARATION
        camera.index = 0
        link.seek(0.0)  # the replay loops: it says so
        state = app.step(0.0).state
        assert (
            state.guidance.stage is Stage.INITIALIZATION
            and sum(state.guidance.stage_times_s.values()) < 0.2
        )


def test_panel_numbers_refresh_at_a_readable_rate_and_changes_of_state_at_once(robot, monkeypatch):
    """The scene follows every tick; the panel's numbers every PANEL_REFRESH_S; a new stage on its
    tick."""
    from types import SimpleNamespace

    from test_console_screenshots import stepped_console

    from console.view import console_view

    wall = SimpleNamespace(now=1000.0)
    monkeypatch.setattr(console_view, "time", SimpleNamespace(monotonic=lambda: wall.now))
    step_s = 0.3 * console_view.PANEL_REFRESH_S
    with stepped_console() as (app, link, camera):
        for index, (at_s, _) in enumerate(camera.frames):
            camera.index, link.now = index, at_s
            state = app.step(at_s).state
            if state.guidance.stage is Stage.PREPARATION and at_s > LIVE_FROM_S:
                break
        assert state.guidance.live
        shown = app.view.numbers.content
        states = []
        # three ticks within the refresh time, on both clocks: the arm moves, the text waits
        for _ in range(3):
            link.now += step_s
            wall.now += step_s
            states.append(app.step(link.now).state)
        deltas = state.guidance.measures.joint_deltas_rad
        assert states[-1].guidance.measures.joint_deltas_rad != deltas
        assert app.view.numbers.content == shown
        link.now += step_s
        wall.now += step_s  # past the refresh time: the numbers are this tick's
        state = app.step(link.now).state
        theta2 = math.degrees(state.guidance.measures.joint_deltas_rad[1])
        signed = f"{theta2:+.1f}".replace("-", "−")  # the page's minus sign
        assert f"θ2 {signed} °" in _numbers(app) and app.view.numbers.content != shown
        app.request_new_change()  # a new stage shows on its tick, inside the refresh time
        link.now += 0.01
        wall.now += 0.01
        state = app.step(link.now).state
        assert state.guidance.stage is Stage.INITIALIZATION
        assert state.guidance.instruction in app.view.instruction.content
        assert "**▶ initialization**" in app.view.stage_list.content


# the panel, after the server went
@pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")
def test_ticks_draw_on_the_servers_loop_and_do_not_hang_once_it_stops(live):
    """Drawn on viser's event-loop thread: each tick's update is complete when the tick ends;
    with the server gone the ticks go on (the panel's state is kept) without waiting for a loop
    that will not run."""
    app, _, _, _ = live
    assert wait_for(lambda: len(app.observer.entries) > 20, timeout_s=20.0)
    arrived, drawn, ended = app.observer.entries[-1]
    assert drawn is not None and arrived <= drawn <= ended
    loop_threads = []
    original = app.view.draw

    def recording_draw(snapshot):
        loop_threads.append(threading.current_thread().name)
        original(snapshot)

    app.view.draw = recording_draw
    assert wait_for(lambda: len(loop_threads) > 5, timeout_s=5.0)
    assert "console tick" not in loop_threads  # never on the tick's own thread
    app.view.server.stop()
    before = len(app.observer.entries)
    started = time.monotonic()
    # ~100 Hz still, no 1 s waits
    assert wait_for(lambda: len(app.observer.entries) > before + 20, timeout_s=5.0)
    assert time.monotonic() - started < 2.0
    assert all(
        d is None for _, d, _ in list(app.observer.entries)[-10:]
    )  # and none counted as drawn


def test_garbage_on_the_link_ages_the_data_by_the_clock(tmp_path):
    """Bytes keep coming but no frame: the link's age grows with wall time (not with ticks or
    chunks), the panel says stale within the tolerance and shows no rate, the corrupt count
    climbs."""
    from console.recording.replay import ReplayCamera
    from console.sensors.pty import PtySink
    from console.sensors.simulator import Trajectory, frames_for, stream

    configs = load_console_configs()
    sink = PtySink(tmp_path / "tty")
    reader = SerialReader(str(sink.link), configs.estimator).start()
    camera = ReplayCamera("none", time.monotonic).start()
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    app = build_console(
        server, configs, reader, camera, read_session(demo_path()).intrinsics
    ).start()
    stop = threading.Event()
    try:
        assert wait_for(lambda: reader.health().state.value == "connected", 5.0)
        t = np.arange(0.0, 0.5, 0.01)
        pose = np.tile(np.radians([0, 87.3, -99.6, -58.6, 103.5]), (t.size, 1))
        for chunk in stream(frames_for(configs.estimator, Trajectory(t, pose))):
            sink.write(chunk.data)
            time.sleep(0.01)
        assert wait_for(lambda: app.state is not None and app.state.joints_rad is not None, 5.0)
        rng = np.random.default_rng(0)

        def garbage() -> None:
            while not stop.is_set():
                sink.write(rng.integers(1, 256, 200, dtype=np.uint8).tobytes() + b"\x00")
                time.sleep(0.005)

        threading.Thread(target=garbage, daemon=True).start()
        started = time.monotonic()
        ages = []
        for _ in range(8):
            time.sleep(0.25)
            ages.append((time.monotonic() - started, reader.health().last_frame_age_s))
        # the age keeps up with the clock: within a tick of it, never standing still
        assert all(age >= elapsed - 0.1 for elapsed, age in ages), ages
        assert all(b[1] > a[1] for a, b in zip(ages, ages[1:], strict=False)), ages
        link = app.view.link.content
        assert "**stale**" in link and "Hz" not in link, link
        assert app.state.guidance.why_not_live == "sensor data is stale"
        assert reader.health().counters.corrupt > 20
    finally:
        stop.set()
        app.stop()
        reader.stop()
        camera.stop()
        server.stop()
        sink.close()
