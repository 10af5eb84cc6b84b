"""The console on the shipped demo recording, in headless Chromium: one screenshot per stage (SPEC 6).

Deterministic: instead of a real-time replay, the test steps the console's
tick through the recording's camera frames in order, with the joint state
that was latest at each frame's time, through the same ConsoleApp the demo
runs. At chosen moments the page is captured and checked: the highlighted
stage, the white wireframe, the purple spheres, and N/A during the tag loss.
"""

import io

import cv2
import numpy as np
import pytest
import viser
from PIL import Image

from console.app import ConsoleApp
from console.camera.intrinsics import CameraIntrinsics, load_tracking
from console.camera.sources import CameraFrame, SourceHealth
from console.config import attachment_names, load_attachment, load_calibration, load_robot, load_tolerances
from console.core.sensing import JointEstimator
from console.description.shapes import load_robot_shape
from console.recording import schemas
from console.recording.session import read_session
from console.recording.simulate import demo_path
from console.sensors.reader import LinkHealth, SensorReading
from console.sensors.wire import FrameParser, LinkCounters
from viser_browser import SCREENSHOT_DIR, ViewCamera, browser_on

VIEW = ViewCamera(position=(-2.5, -4.5, 2.6), look_at=(-1.3, 0.0, 0.6), fov_rad=0.8)
MOMENTS = {"initialization": 28.0, "preparation": 45.0, "tag_lost": 53.5, "range_alignment": 70.0,
           "angle_alignment": 81.0, "done": 87.0}


class SteppedLink:
    """The serial side at a chosen session time: the latest decoded frame, as a SerialReader would give it."""

    def __init__(self, session, estimator):
        parser, start = FrameParser(), session.start_ns
        self.states = []
        for t, data in session.serial:
            for frame in parser.feed(data):
                self.states.append(((t - start) / 1e9, estimator.estimate(frame)))
        self.times = np.array([t for t, _ in self.states])
        self.now = 0.0

    def latest(self):
        i = int(np.searchsorted(self.times, self.now, side="right")) - 1
        if i < 0:
            return None
        at, state = self.states[i]
        return SensorReading(state, at, self.now - at)

    def health(self):
        reading = self.latest()
        return LinkHealth("recording", True, "connected", 100.0, None if reading is None else reading.age_s,
                          LinkCounters(), 0)


class SteppedCamera:
    def __init__(self, session):
        start = session.start_ns
        self.frames = [((t - start) / 1e9, jpeg) for t, jpeg in session.images]
        self.index = -1

    def latest(self):
        if self.index < 0:
            return None
        at, jpeg = self.frames[self.index]
        return CameraFrame(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), at, self.index, jpeg)

    def health(self):
        return SourceHealth("recording", "streaming", self.index + 1, 0.0)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def shots():
    session = read_session(demo_path())
    c = session.messages[schemas.CALIBRATION][0][1]
    intrinsics = CameraIntrinsics(c["width"], c["height"], c["K"][0], c["K"][4], c["K"][2], c["K"][5], tuple(c["D"]))
    robot = load_robot()
    attachments = {n: load_attachment(n) for n in attachment_names()}
    link, camera = SteppedLink(session, JointEstimator(robot, load_calibration(robot))), SteppedCamera(session)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    app = ConsoleApp(server, robot, load_robot_shape(), attachments, link, camera, intrinsics, load_tracking(),
                     load_tolerances(), session_clock=lambda: link.now)
    results = {}
    try:
        with browser_on(server, width=1400, height=850) as page:
            page.set_camera(VIEW)
            moments = sorted(MOMENTS.items(), key=lambda item: item[1])
            for index, (at_s, _) in enumerate(camera.frames):
                camera.index, link.now = index, at_s
                state = app.tick(at_s)
                while moments and at_s >= moments[0][1]:
                    name, _ = moments.pop(0)
                    image = page.settled_screenshot()
                    (SCREENSHOT_DIR / f"console_{name}.png").write_bytes(image)
                    results[name] = (state, image, page.page.inner_text("body"))
                if not moments:
                    break
    finally:
        server.stop()
    return results


def _view_pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[:, :1050]  # left of the panel


def test_each_stage_is_highlighted_in_turn(shots):
    for name in ("initialization", "preparation", "range_alignment", "angle_alignment"):
        state, _, text = shots[name]
        stage = name.replace("_", " ")
        assert state.guidance.stage == stage, (name, state.guidance.stage, state.guidance.why_not_live)
        assert f"▶ {stage}" in text
    state, _, text = shots["done"]
    assert state.guidance.stage == "done" and "attachment change complete" in text
    times = state.guidance.stage_times_s
    assert all(times[s] > 0 for s in times) and sum(times.values()) == pytest.approx(87.0, abs=15.0)


def test_wireframe_and_spheres_are_drawn(shots):
    white = (_view_pixels(shots["initialization"][1]).min(axis=-1) > 220).sum()
    assert white > 2000  # the assistance wireframe (unlit white lines render at 226 through the tone mapping)
    view = _view_pixels(shots["preparation"][1])
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    purple = (b > 120) & (r > 80) & (g < 0.6 * b) & (r < b + 30)
    assert purple.sum() > 150  # the spheres at the joint 3 and 4 targets


def test_tag_loss_shows_na(shots):
    state, _, text = shots["tag_lost"]
    assert not state.guidance.live and "not in view" in state.guidance.why_not_live
    assert "N/A" in text and "guidance paused" in text
