"""The console on the shipped demo recording, in headless Chromium: one screenshot per stage (SPEC
6).

Deterministic: instead of a real-time replay, the test steps the console's
tick through the recording's camera frames in order, with the joint state
that was latest at each frame's time, through the same ConsoleApp the demo
runs. The browser's camera is the console's own: it follows the stage
through the per-stage presets. At chosen moments the page is captured and
checked: the highlighted stage, the Figure 7 band, the white wireframe, the
purple spheres where the planner put them (projected through the browser's
camera), the alignment paths, N/A during the tag loss, and at the end the
Table 3 comparison in the panel and in the report file.
"""

import io
import json
import math
from contextlib import contextmanager
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
import viser
from PIL import Image
from viser_browser import (
    CAMERA_WINDOW,
    SCREENSHOT_DIR,
    ViewCamera,
    browser_on,
    canvas_rect,
    robot_blue_px,
)

from console.assembly import build_console
from console.camera.sources import CameraFrame, SourceHealth, SourceState
from console.config import load_console_configs
from console.core.stages import Stage
from console.recording.session import read_session
from console.recording.simulate import demo_path
from console.reports import replay_source
from console.sensors.source import LinkHealth, LinkState, SensorReading
from console.sensors.wire import FrameParser, LinkCounters

WIDTH, HEIGHT = 1400, 850
PANEL_LEFT_PX = 1050  # the GUI panel covers the view right of this
MOMENTS = {
    "initialization": 28.0,
    "preparation": 45.0,
    "link_stale": 48.0,
    "tag_lost": 32.5,
    "range_alignment": 70.0,
    "angle_alignment": 81.0,
    "done": 87.0,
}
LINK_SILENT_S = (
    46.8,
    48.1,
)  # the robot's link sends nothing for this while (it stays connected): stale data


@dataclass
class Shot:
    state: object
    png: bytes
    text: str
    camera: ViewCamera  # the browser's camera at the moment
    spheres_m: list  # where the view put the purple spheres (world frame)
    frames_shown: dict
    lines: dict  # guidance lines as drawn, (N, 2, 3) world segments each (None: not shown)
    sphere_labels_shown: list
    turn_label: str | None  # the joint-4 turn still to go, as labelled in the scene
    # the 3D canvas on the page, (left, top, width, height) px: the camera window docks at the
    # page's left, and the canvas is what is beside it
    canvas: tuple[int, int, int, int] = (0, 0, WIDTH, HEIGHT)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels of world points in the screenshot's crop of the canvas (_view_pixels)."""
        left, top, width, height = self.canvas
        return self.camera.project(points, width, height) + (0, top)


def _drawn_lines(view) -> dict:
    def shown(line):
        return line._points if (line._live.visible or line._grey.visible) else None

    lines = {"wireframe": shown(view.wireframe), "band": shown(view.band.middle)}
    lines.update({name: shown(path) for name, path in view.paths.items()})
    return lines


def _fraction_on(
    mask: np.ndarray, shot: "Shot", line_segments: np.ndarray, per_segment: int = 12
) -> float:
    """Of points spread along drawn segments, the fraction with a mask pixel within 3 px of their
    projection."""
    t = np.linspace(0.0, 1.0, per_segment)[None, :, None]
    points = (line_segments[:, :1] * (1 - t) + line_segments[:, 1:] * t).reshape(-1, 3)
    uv = np.round(shot.project(points)).astype(int)
    inside = (
        (uv[:, 0] >= 3)
        & (uv[:, 0] < mask.shape[1] - 3)
        & (uv[:, 1] >= 3)
        & (uv[:, 1] < mask.shape[0] - 3)
    )
    hits = [mask[v - 3 : v + 4, u - 3 : u + 4].any() for u, v in uv[inside]]
    return float(np.mean(hits)) if hits else 0.0


class SteppedLink:
    """The serial side at a chosen session time: the latest decoded frame, as a SerialReader would
    give it; and the session's clock (a replay's: ``seek`` is its jump)."""

    def __init__(self, session, estimator):
        parser, start = FrameParser(), session.start_ns
        self.states = []
        for t, data in session.serial:
            for frame in parser.feed(data):
                self.states.append(((t - start) / 1e9, estimator.estimate(frame)))
        self.times = np.array([t for t, _ in self.states])
        self.now = 0.0
        self.epoch = 0
        self.paused = False  # a paused replay: the session's time stands still
        self.count_restarts = 0  # how often the console restarted the link's counts
        # no frame arrives after this session time (None: they all do)
        self.silent_from: float | None = None

    def now_s(self) -> float:
        return self.now

    def seek(self, now_s: float) -> None:
        """The replay jumps (a seek, a loop): the console starts a new change."""
        self.now = now_s
        self.epoch += 1

    def restart_counts(self) -> None:
        self.count_restarts += 1

    def latest(self):
        last = self.now if self.silent_from is None else min(self.now, self.silent_from)
        i = int(np.searchsorted(self.times, last, side="right")) - 1
        if i < 0:
            return None
        at, state = self.states[i]
        return SensorReading(state, at, self.now - at)

    def reading_at(self, time_s: float):
        return self.latest()

    def health(self):
        reading = self.latest()
        return LinkHealth(
            "recording",
            LinkState.CONNECTED,
            None,
            100.0,
            None if reading is None else reading.age_s,
            LinkCounters(),
            0,
        )


class SteppedCamera:
    def __init__(self, session):
        start = session.start_ns
        self.frames = [((t - start) / 1e9, jpeg) for t, jpeg in session.images]
        self.index = -1

    def latest(self):
        if self.index < 0:
            return None
        at, jpeg = self.frames[self.index]
        return CameraFrame(
            cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), at, self.index, jpeg
        )

    def health(self):
        return SourceHealth("recording", SourceState.STREAMING, self.index + 1, 0.0)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser_camera(page) -> ViewCamera:
    camera = page.client.camera
    return ViewCamera(
        tuple(camera.position), tuple(camera.look_at), tuple(camera.up_direction), float(camera.fov)
    )


def stepped_frames(app, link, camera):
    """The demo's camera frames in turn, the console stepped to each (the link silent within
    LINK_SILENT_S): (session time, console state) each."""
    for index, (at_s, _) in enumerate(camera.frames):
        camera.index, link.now = index, at_s
        link.silent_from = LINK_SILENT_S[0] if LINK_SILENT_S[0] <= at_s < LINK_SILENT_S[1] else None
        yield at_s, app.step(at_s).state


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("reports")


@contextmanager
def stepped_console(report_dir=None):
    """The demo's console, built as ``demo`` builds it but with the camera's work in-process and
    stepped by hand: set ``camera.index`` and ``link.now``, then ``app.step``."""
    session = read_session(demo_path())
    configs = load_console_configs()
    link, camera = SteppedLink(session, configs.estimator), SteppedCamera(session)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    app = build_console(
        server,
        configs,
        link,
        camera,
        session.intrinsics,
        clock=link,
        report_dir=report_dir,
        report_source=replay_source(demo_path()),
    )
    try:
        yield app, link, camera
    finally:
        server.stop()


@pytest.fixture(scope="module")
def shots(report_dir):
    results = {}
    with stepped_console(report_dir=report_dir) as (app, link, camera):
        with browser_on(
            app.view.server, width=WIDTH, height=HEIGHT, keep_alive=app.view.beat
        ) as page:
            moments = sorted(MOMENTS.items(), key=lambda item: item[1])
            for at_s, state in stepped_frames(app, link, camera):
                while moments and at_s >= moments[0][1]:
                    name, _ = moments.pop(0)
                    image = page.settled_screenshot()
                    (SCREENSHOT_DIR / f"console_{name}.png").write_bytes(image)
                    view = app.view
                    results[name] = Shot(
                        state,
                        image,
                        page.page.inner_text("body"),
                        _browser_camera(page),
                        [sphere.position.copy() for sphere in view.spheres],
                        dict(view.pages.page(page.client.client_id).frames_shown),
                        _drawn_lines(view),
                        [label.visible for label in view.sphere_labels],
                        view.turn_label.text if view.turn_label.visible else None,
                        canvas_rect(page.page),
                    )
                if not moments:
                    break
    return results


def _view_pixels(shot: "Shot") -> np.ndarray:
    """The 3D view's pixels: the canvas, left of the GUI panel (its columns from the canvas's
    left edge)."""
    image = np.asarray(Image.open(io.BytesIO(shot.png)).convert("RGB")).astype(int)
    view = image[:, shot.canvas[0] : PANEL_LEFT_PX].copy()
    view[CAMERA_WINDOW] = 0  # the camera window floats there: its image is no part of the scene
    return view


def _purple(view: np.ndarray) -> np.ndarray:
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    return (b > 120) & (r > 80) & (g < 0.6 * b) & (r < b + 30)


def test_each_stage_is_highlighted_in_turn(shots):
    for name in ("initialization", "preparation", "range_alignment", "angle_alignment"):
        shot = shots[name]
        stage = Stage(name.replace("_", " "))
        assert shot.state.guidance.stage is stage, (
            name,
            shot.state.guidance.stage,
            shot.state.guidance.why_not_live,
        )
        assert f"▶ {stage}" in shot.text
    times = shots["done"].state.guidance.stage_times_s
    assert (
        shots["done"].state.guidance.stage is Stage.DONE
        and "attachment change complete" in shots["done"].text
    )
    assert all(times[s] > 0 for s in times) and sum(times.values()) == pytest.approx(87.0, abs=15.0)


def test_initialization_draws_the_wireframe_and_the_figure_7_band(shots):
    shot = shots["initialization"]
    view = _view_pixels(shot)
    white = view.min(axis=-1) > 220  # unlit white lines render at 226 through the tone mapping
    # the assistance wireframe is white where it was drawn (the robot's tracks may hide a little of
    # it)
    # 0.52 here: the tracks hide the rest
    assert _fraction_on(white, shot, shot.lines["wireframe"]) > 0.4
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    band = (g > r + 25) & (g > b + 5) & (g > 60)  # the translucent green band over the dark floor
    assert band.sum() > 1200  # 2.4k px here: the recommended band is only 23 cm deep
    # where drawn (0.67: the attachment lies on it)
    assert _fraction_on(band, shot, shot.lines["band"]) > 0.5


def test_preparation_spheres_are_where_the_planner_put_them(shots):
    shot = shots["preparation"]
    view = _view_pixels(shot)
    purple = _purple(view)
    assert purple.sum() > 150
    patches = []
    for centre in shot.spheres_m:
        u, v = shot.project(np.asarray(centre)[None, :])[0]
        assert 0 <= u < purple.shape[1] and 0 <= v < HEIGHT, (u, v)  # both in the stage's view
        patches.append(
            purple[max(0, int(v) - 12) : int(v) + 13, max(0, int(u) - 12) : int(u) + 13].mean()
        )
    # joint 4's sphere shows at its projected centre; joint 3's may be behind the boom as it swings
    # up to it (seen here), which is why each sphere has a label drawn over everything
    assert patches[1] > 0.3, patches
    assert all(shot.sphere_labels_shown)


def test_alignment_draws_the_paths_and_the_turn_still_to_go(shots):
    for name in ("range_alignment", "angle_alignment"):
        shot = shots[name]
        view = _view_pixels(shot)
        r, g, b = view[..., 0], view[..., 1], view[..., 2]
        # {W}'s path (60, 200, 255) renders as (122, 205, 225)
        cyan = (g > 185) & (b > 205) & (r < 150)
        red = (r > 200) & (g < 90) & (b < 90)  # the collision ellipse
        assert _fraction_on(cyan, shot, shot.lines["hitch"]) > 0.6, name
        assert _fraction_on(red, shot, shot.lines["ellipse"]) > 0.6, name
        assert shot.lines["lift"] is not None and shot.lines["edge"] is not None
        angle = math.degrees(shot.state.guidance.measures.angle_left_rad)
        assert shot.turn_label == f"turn joint 4: {angle:.1f}°"
        assert "collision margin N/A" not in shots[name].text


def test_frames_include_the_reference_tag_and_the_camera(shots):
    shown = shots["preparation"].frames_shown
    assert all(shown[name] for name in ("B", "W", "T", "R", "C")), shown


def test_tag_loss_shows_na_and_the_last_guidance_greyed(shots):
    shot = shots["tag_lost"]
    # the image's own reason: the reference tag is seen, the hammer's is not
    why = shot.state.guidance.why_not_live
    assert not shot.state.guidance.live and why == (
        "the attachment is not located: no attachment tag in view"
    ), why
    assert "N/A" in shot.text and "guidance paused" in shot.text
    assert shot.state.solution is None  # nothing live to draw from ...
    view = _view_pixels(shot)
    white = view.min(axis=-1) > 220
    spread = view.max(axis=-1) - view.min(axis=-1)
    grey = (spread < 25) & (view.min(axis=-1) > 85) & (view.max(axis=-1) < 190)
    # ... so the wireframe is the last one, where it was, in grey: not white, not gone
    assert _fraction_on(grey, shot, shot.lines["wireframe"]) > 0.4
    assert _fraction_on(white, shot, shot.lines["wireframe"]) < 0.15
    # lost while the base drives (initialization): no spheres yet, none labelled (in preparation
    # a loss holds the plan made when the attachment was last seen: test_stages.py)
    assert _purple(view).sum() < 20 and not any(shot.sphere_labels_shown)


def test_a_silent_link_greys_the_robot_at_its_last_pose(shots):
    shot, live = shots["link_stale"], shots["preparation"]
    assert (
        not shot.state.guidance.live and shot.state.guidance.why_not_live == "sensor data is stale"
    )
    assert (
        shot.state.joints_rad is None and "θ2 N/A" in shot.text and "guidance paused" in shot.text
    )
    # the link, open but silent, says stale, with no rate of frames that do not come
    link_line = next(line for line in shot.text.splitlines() if line.startswith("Sensor link"))
    assert "connected, stale: no frame for 1." in link_line and "Hz" not in link_line, link_line
    # the robot is still drawn where it last was, but grey: none of its blue shows, as it does when
    # live
    live_blue = robot_blue_px(live.png, live.canvas[0])
    assert live_blue > 3000 and robot_blue_px(shot.png, shot.canvas[0]) < 0.05 * live_blue
    grey = _view_pixels(shot)
    spread = grey.max(axis=-1) - grey.min(axis=-1)
    assert ((spread < 20) & (grey.min(axis=-1) > 60)).sum() > 3000  # the grey robot
    # its quick-hitch and reference tag, where they were
    assert shot.frames_shown["W"] and shot.frames_shown["R"]


def test_the_numbers_are_those_of_the_stage(shots):
    """The joints' and spheres' lines while they are the goal; from alignment on, {W}-{T} and the
    turn."""
    for name in ("initialization", "preparation"):
        assert "Joints to go" in shots[name].text and "Spheres" in shots[name].text
    for name in ("range_alignment", "angle_alignment", "done"):
        text = shots[name].text
        assert "Joints to go" not in text and "Spheres" not in text, name
        assert "angle left" in text and "collision margin" in text and "Base forward" in text


def test_the_end_shows_and_saves_the_table_3_comparison(shots, report_dir):
    text = shots["done"].text
    # the paper's totals
    assert "paper, without planning" in text and "250 s" in text and "135 s" in text
    # done, the docked quick-hitch hides the tag: nothing is left to guide, no pause to warn of
    assert not shots["done"].state.guidance.live and "guidance paused" not in text
    reports = list(report_dir.glob("attachment_change_*.md"))
    assert len(reports) == 1
    report = reports[0].read_text()
    times = shots["done"].state.guidance.stage_times_s
    assert f"| total | {sum(times.values()):.0f} s | 250 s | 135 s |" in report
    # seen on a replay, and which: not to be taken for a change on the robot
    assert f"Seen on: a replay of the recording {demo_path().name} ({demo_path()})" in report
    data = json.loads(reports[0].with_suffix(".json").read_text())
    assert data["source"] == replay_source(demo_path())
