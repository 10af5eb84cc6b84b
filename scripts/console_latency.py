"""The console's own figures for the benchmark (SPEC 7): sensor frame in -> scene update sent, and traffic.

Runs the demo's pipeline in this process: the shipped recording replayed
through a pty at its 100 Hz (with its camera frames and their tag
detection), the SerialReader, the ConsoleApp and a viser server, with one
websocket client (a bare one, as a browser would connect) that records when
each message window arrives and how big it is. Per tick it reports the time
from the frame's arrival at the reader to the update leaving the view, and
to the first window the client receives after it; bytes per tick over the
steady state (after the first scene, which carries the meshes); and the
message types seen then, to show that no mesh goes out per tick. The
baseline is the same run with viser's default 1/60 s message window instead
of the console's flush per tick.
"""

from __future__ import annotations

import bisect
import struct
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
import viser
import zstandard
from websockets.sync.client import connect

from console.app import ConsoleApp
from console.camera.intrinsics import CameraIntrinsics, load_tracking
from console.config import attachment_names, load_attachment, load_calibration, load_robot, load_tolerances
from console.core.sensing import JointEstimator
from console.description.shapes import load_robot_shape
from console.recording import schemas
from console.recording.replay import Replay
from console.recording.session import read_session
from console.recording.simulate import demo_path
from console.sensors.reader import SerialReader

START_AT_S = 38.0  # into the demo: preparation, with every guidance number live
WARMUP_S = 3.0  # the first scene (meshes) arrives and settles
MEASURE_S = 10.0


class _Client:
    """A bare viser websocket client on a thread: arrival time, size and message types of each window."""

    def __init__(self, port: int) -> None:
        self.windows: list[tuple[float, int, tuple[str, ...]]] = []
        self._socket = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                               max_size=None, compression=None)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        decompress = zstandard.ZstdDecompressor()
        while not self._stop.is_set():
            try:
                data = self._socket.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return
            at = time.monotonic()
            size, compressed = struct.unpack_from("<QQ", data, 0)
            inner = msgspec.msgpack.decode(decompress.decompress(data[16:16 + compressed], max_output_size=size))
            self.windows.append((at, len(data), tuple(m["type"] for m in inner["messages"])))

    def close(self) -> None:
        self._stop.set()
        self._socket.close()
        self._thread.join(2.0)


def _percentiles_ms(values: list[float]) -> tuple[float, float]:
    return (round(float(np.percentile(values, 50)) * 1e3, 2), round(float(np.percentile(values, 99)) * 1e3, 2)) \
        if values else (float("nan"), float("nan"))


def run(flush_each_tick: bool = True) -> dict:
    session = read_session(demo_path())
    c = session.messages[schemas.CALIBRATION][0][1]
    intrinsics = CameraIntrinsics(c["width"], c["height"], c["K"][0], c["K"][4], c["K"][2], c["K"][5], tuple(c["D"]))
    robot = load_robot()
    attachments = {name: load_attachment(name) for name in attachment_names()}
    estimator = JointEstimator(robot, load_calibration(robot))
    with tempfile.TemporaryDirectory() as folder:
        replay = Replay(session, Path(folder) / "tty", speed=1.0, loop=True).start()
        replay.seek(START_AT_S)
        reader = SerialReader(replay.serial_url, estimator).start()
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        if not flush_each_tick:
            server.flush = lambda: None  # the baseline: viser's own message window
        app = ConsoleApp(server, robot, load_robot_shape(), attachments, reader, replay.camera, intrinsics,
                         load_tracking(), load_tolerances(), session_clock=replay.position_s)
        client = _Client(server.get_port())
        try:
            app.start()
            time.sleep(WARMUP_S)
            first_window = len(client.windows)
            begin = time.monotonic()
            frames_before = reader.health().counters.frames
            time.sleep(MEASURE_S)
            end = time.monotonic()
            frames = reader.health().counters.frames - frames_before
        finally:
            app.stop()
            client.close()
            reader.stop()
            replay.stop()
            server.stop()
    ticks = [(arrived, sent) for arrived, sent in app.tick_log if begin <= arrived and sent <= end]
    windows = [w for w in client.windows[first_window:] if begin <= w[0] <= end]
    arrivals = [w[0] for w in windows]
    to_sent = [sent - arrived for arrived, sent in ticks]
    to_client = []
    for arrived, sent in ticks:
        i = bisect.bisect_left(arrivals, sent)
        if i < len(arrivals):
            to_client.append(arrivals[i] - arrived)
    types = Counter(t for w in windows for t in w[2])
    first_scene = sum(w[1] for w in client.windows[:first_window])
    return {
        "ticks_per_s": round(len(ticks) / (end - begin), 1),
        "sensor_frames_per_s": round(frames / (end - begin), 1),
        "sent_ms": _percentiles_ms(to_sent),
        "received_ms": _percentiles_ms(to_client),
        "bytes_per_tick": round(sum(w[1] for w in windows) / max(1, len(ticks)), 0),
        "first_scene_bytes": first_scene,
        "message_types": sorted(types),
    }


if __name__ == "__main__":
    import json

    print(json.dumps({"console": run(), "baseline_viser_window": run(flush_each_tick=False)}))
