"""Sensor frame in -> pixels changed in headless Chromium (SPEC 7: within 100 ms); prints one JSON
line.

The console (a ConsoleApp and its viser server) runs in this process and reads a pty, to which this
script writes sensor frames at 100 Hz as the robot's board would: the arm held at one pose, then
switched to another (joint 2 by SWITCH_RAD) and held, back and forth. A headless Chromium (the
executable and flags of tests/viser_browser.py) shows the page, and a script in the page samples the
three.js canvas on every animation frame and notes when its pixels change. Per switch the figure is
the time from writing the first frame of the new pose to the link to the first animation frame whose
pixels differ (a switch never seen counts as the time to the next one; the p90 is what is held to
the target, the max beside it) (time.time and the page's performance.timeOrigin + now are both the
machine's clock). Changes while the arm is held are counted too: they should be none, or the sampler
sees something else move. Software WebGL here: the frame that draws the moved arm takes ~80-100 ms
to render at 1280 x 800 (half that at a quarter of the pixels: it is fill rate), which is most of
the figure and is reported beside it; a station's GPU renders it in milliseconds. Unpinned: the
console and the browser are two programs, each with a core.

    .venv/bin/python scripts/console_pixels.py
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import viser

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # one place for the Chromium executable and its flags
from viser_browser import browser_on, canvas_rect, robot_blue_px  # noqa: E402

from console.app import tune_process_for_ticks  # noqa: E402
from console.assembly import build_console  # noqa: E402
from console.camera.intrinsics import load_intrinsics  # noqa: E402
from console.camera.sources import CameraFrame, SourceHealth, SourceState  # noqa: E402
from console.config import load_console_configs  # noqa: E402
from console.core.sensing import JointEstimator  # noqa: E402
from console.sensors.pty import PtySink  # noqa: E402
from console.sensors.reader import SerialReader  # noqa: E402
from console.sensors.simulator import Trajectory, frames_for  # noqa: E402
from console.sensors.wire import encode_frame  # noqa: E402

RATE_HZ = 100.0
# the demo's arm 45 s in, in preparation
HELD_POSE_RAD = np.array([0.0, 2.157, -1.826, -1.543, 1.029])
SWITCH_RAD = math.radians(8.0)  # joint 2 between the two poses: the whole arm moves on the screen
SWITCHES = 16
HOLD_S = (
    0.6,
    1.0,
)  # each pose is held a random while in this range (not in step with the page's frames)
SETTLE_S = 4.0  # after the page shows the robot: meshes and the first frames rendered
ROBOT_MIN_PX = 1000  # robot-blue pixels: the page shows the robot (as scripts/console_startup.py)
VIEWPORT = (1280, 800)  # the page, as scripts/console_startup.py opens it

# Samples the largest canvas (three.js's) into a 200 x 125 2D canvas after every animation frame and
# keeps the time of each frame in which at least MIN_CHANGED of those pixels differ from the frame
# before by more than CHANNEL_STEP (summed over R, G and B): the renderer's own frame-to-frame
# shimmer (its antialiasing and shading noise) changes a few pixels by a few steps, the arm moving
# changes hundreds.
CHANNEL_STEP = 30
MIN_CHANGED = 40
SAMPLER_JS = """() => {
  const canvas = [...document.querySelectorAll("canvas")]
    .sort((a, b) => b.width * b.height - a.width * a.height)[0];
  const small = document.createElement("canvas");
  small.width = 200; small.height = 125;
  const context = small.getContext("2d", {willReadFrequently: true});
  window.__changes = [];
  window.__frames = [];
  let last = null;
  function sample() {
    context.drawImage(canvas, 0, 0, small.width, small.height);
    const data = context.getImageData(0, 0, small.width, small.height).data;
    if (last !== null) {
      let changed = 0;
      for (let i = 0; i < data.length; i += 4) {
        const step = Math.abs(data[i] - last[i]) + Math.abs(data[i + 1] - last[i + 1])
          + Math.abs(data[i + 2] - last[i + 2]);
        if (step > CHANNEL_STEP) changed++;
      }
      if (changed >= MIN_CHANGED) {
        window.__changes.push([performance.timeOrigin + performance.now(), changed]);
      }
    }
    last = data;
    window.__frames.push(performance.timeOrigin + performance.now());
    requestAnimationFrame(sample);
  }
  requestAnimationFrame(sample);
}"""


class NoCamera:
    """No camera: the robot is drawn from the sensor frames alone (the tag plays no part in this
    figure)."""

    name = "none"

    def start(self) -> NoCamera:
        return self

    def stop(self) -> None:
        pass

    def latest(self) -> CameraFrame | None:
        return None

    def health(self) -> SourceHealth:
        return SourceHealth(self.name, SourceState.OPENING, 0, None)


class Board:
    """Writes a frame every 1/RATE_HZ s at the pose asked for; notes when the first frame of a new
    pose went."""

    def __init__(self, sink: PtySink, estimator: JointEstimator) -> None:
        self.sink, self.estimator = sink, estimator
        self.pose = HELD_POSE_RAD.copy()
        self.switched_at: list[float] = []  # time.time of the first frame of each new pose
        self._asked: np.ndarray | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="board", daemon=True)

    def switch(self, pose: np.ndarray) -> None:
        with self._lock:
            self._asked = pose

    def _run(self) -> None:
        sequence, start = 0, time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                asked, self._asked = self._asked, None
            if asked is not None:
                self.pose = asked
            frame = frames_for(
                self.estimator,
                Trajectory(np.array([time.monotonic() - start]), self.pose[None, :]),
                first_sequence=sequence,
            )[0]
            wall = time.time()
            self.sink.write(encode_frame(frame))
            if asked is not None:
                self.switched_at.append(wall)
            sequence += 1
            self._stop.wait(max(0.0, start + sequence / RATE_HZ - time.monotonic()))

    def __enter__(self) -> Board:
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(2.0)


def _wait_for_robot(page, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while robot_blue_px(page.page.screenshot(), canvas_rect(page.page)[0]) < ROBOT_MIN_PX:
        if time.monotonic() > deadline:
            Path(tempfile.gettempdir(), "console_pixels_timeout.png").write_bytes(
                page.page.screenshot()
            )
            raise TimeoutError(
                "the page never showed the robot (its last screenshot: console_pixels_timeout.png "
                "in the temporary directory)"
            )
        time.sleep(0.2)


def measure(switches: int = SWITCHES) -> dict:
    configs = load_console_configs()
    estimator = configs.estimator
    rng = random.Random(0)
    with tempfile.TemporaryDirectory() as folder, contextlib.ExitStack() as stack:
        sink = PtySink(Path(folder) / "tty")
        stack.callback(sink.close)
        reader = SerialReader(str(sink.link), estimator).start()
        stack.callback(reader.stop)
        with contextlib.redirect_stdout(sys.stderr):  # viser's banner: stdout is the JSON line
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        stack.callback(server.stop)
        app = build_console(server, configs, reader, NoCamera(), load_intrinsics()).start()
        stack.callback(app.stop)
        tune_process_for_ticks()
        board = stack.enter_context(Board(sink, estimator))
        page = stack.enter_context(browser_on(server, width=VIEWPORT[0], height=VIEWPORT[1]))
        _wait_for_robot(page)
        time.sleep(SETTLE_S)
        page.page.evaluate(
            SAMPLER_JS.replace("CHANNEL_STEP", str(CHANNEL_STEP)).replace(
                "MIN_CHANGED", str(MIN_CHANGED)
            )
        )
        time.sleep(1.0)
        held_since = [time.time()]
        for k in range(switches):
            time.sleep(rng.uniform(*HOLD_S))
            pose = HELD_POSE_RAD + (0.0, SWITCH_RAD if k % 2 == 0 else 0.0, 0.0, 0.0, 0.0)
            board.switch(np.array(pose))
            held_since.append(time.time())
        time.sleep(HOLD_S[1])
        end = time.time()
        sampled = page.page.evaluate("window.__changes")
        frames = [t / 1000.0 for t in page.page.evaluate("window.__frames")]
        changes = [t / 1000.0 for t, _ in sampled]
        if "--debug" in sys.argv:
            page.page.screenshot(path=str(Path(tempfile.gettempdir()) / "console_pixels_last.png"))
            print(
                json.dumps([[round(t - sampled[0][0]), h] for t, h in sampled[:80]]),
                file=sys.stderr,
            )
    latencies, renders, seen = [], [], 0
    switched = board.switched_at
    for i, at in enumerate(switched):
        until = switched[i + 1] if i + 1 < len(switched) else end
        after = [c for c in changes if at <= c < until]
        if (
            not after
        ):  # never seen before the next switch: at least that long (the slowest, not left out)
            latencies.append(until - at)
            continue
        seen += 1
        latencies.append(after[0] - at)
        # the page's frame before the one that shows the change: the rest is that frame's rendering
        before = [f for f in frames if f < after[0]]
        if before:
            renders.append(after[0] - before[-1])
    # while held: the changes before the first switch (the page had settled), the arm still
    unprompted = (
        sum(1 for c in changes if held_since[0] <= c < switched[0]) if switched else len(changes)
    )
    ms = np.array(latencies) * 1e3
    return {
        "sensor_to_pixels_p50_ms": round(float(np.median(ms)), 1) if len(ms) else None,
        "sensor_to_pixels_p90_ms": round(float(np.percentile(ms, 90)), 1) if len(ms) else None,
        "sensor_to_pixels_max_ms": round(float(ms.max()), 1) if len(ms) else None,
        "sensor_to_pixels_switches_seen": f"{seen}/{len(switched)}",
        "pixel_changes_while_held": unprompted,
        # how long the browser took over the frame that showed the new pose: software WebGL's share
        "browser_frame_render_p50_ms": round(float(np.median(renders)) * 1e3, 1)
        if renders
        else None,
        "browser_viewport_px": list(VIEWPORT),
    }


if __name__ == "__main__":
    print(json.dumps(measure()))
