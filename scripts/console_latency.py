"""The console's own figures for the benchmark (SPEC 7): sensor frame in -> scene update sent, and
traffic.

Runs the demo's pipeline in this process: the shipped recording replayed
through a pty at its 100 Hz (with its camera frames and their tag
detection), the SerialReader, the ConsoleApp and a viser server. One
websocket client (a bare one, as a browser would connect) runs in a process
of its own on the other core, as a browser would, and records when each
message window arrives (time.monotonic is the same clock in both processes)
and how big it is. Per tick it reports the time
from the frame's arrival at the reader to the end of the server's websocket
send of the first window after the tick's update was complete (timed by
wrapping the websockets library's send for the run), and to the first
window the client receives after it; bytes per tick over the
steady state (after the first scene, which carries the meshes); and the
message types seen then, to show that no mesh goes out per tick. The
baseline is the same run with viser's default 1/60 s message window instead
of the console's flush per tick.
"""

from __future__ import annotations

import bisect
import contextlib
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
import viser
import zstandard
from websockets.asyncio.server import ServerConnection
from websockets.sync.client import connect

from console.app import TickLog, tune_process_for_ticks
from console.assembly import build_console, start_camera_worker
from console.config import load_console_configs
from console.recording.replay import Replay
from console.recording.session import read_session
from console.recording.simulate import demo_path
from console.sensors.reader import SerialReader

START_AT_S = 38.0  # into the demo: preparation, with every guidance number live
WARMUP_S = 3.0  # the first scene (meshes) arrives and settles
MEASURE_S = 10.0


def client_main(port: int, seconds: float, out: str) -> None:
    """The client process: every window's arrival time, size and message types, for ``seconds``, to
    ``out``."""
    # off the console's core, as a browser would be (the mask inherited from a pinned console is
    # that core)
    others = set(range(os.cpu_count() or 1)) - {int(os.environ.get("CONSOLE_CORE", "-1"))}
    if others:
        os.sched_setaffinity(0, others)
    decompress = zstandard.ZstdDecompressor()
    windows = []
    end = time.monotonic() + seconds
    with connect(
        f"ws://127.0.0.1:{port}",
        subprotocols=[f"viser-v{viser.__version__}"],
        max_size=None,
        compression=None,
    ) as socket:
        # viser counts a client as connected (one that is drawn for) once its camera arrives, as a
        # browser's does
        socket.send(
            msgspec.msgpack.encode(
                {
                    "type": "ViewerCameraMessage",
                    "wxyz": (1.0, 0.0, 0.0, 0.0),
                    "position": (-3.0, -6.0, 3.0),
                    "fov": 0.9,
                    "near": 0.01,
                    "far": 1000.0,
                    "image_height": 850,
                    "image_width": 1400,
                    "look_at": (-1.0, 0.0, 0.8),
                    "up_direction": (0.0, 0.0, 1.0),
                }
            )
        )
        while time.monotonic() < end:
            try:
                data = socket.recv(timeout=0.5)
            except TimeoutError:
                continue
            at = time.monotonic()
            size, compressed = struct.unpack_from("<QQ", data, 0)
            inner = msgspec.msgpack.decode(
                decompress.decompress(data[16 : 16 + compressed], max_output_size=size)
            )
            windows.append(
                (at, len(data), [m["type"] for m in inner["messages"]], inner["timestampSec"])
            )
    Path(out).write_text(json.dumps(windows))


def _start_client(port: int, seconds: float, out: Path) -> subprocess.Popen:
    core = max(os.sched_getaffinity(0)) if len(os.sched_getaffinity(0)) == 1 else -1
    return subprocess.Popen(
        [sys.executable, __file__, "--client", str(port), str(seconds), str(out)],
        env={**os.environ, "CONSOLE_CORE": str(core)},
    )


def _steal_ticks(core: int | None) -> int | None:
    """The hypervisor's steal time so far (USER_HZ ticks), on ``core`` or all cores; None where
    unknown.

    On a shared VM the host takes a core away now and then for milliseconds: over a run it is what
    the p99 cannot be blamed on the console for, and it is reported beside it.
    """
    label = "cpu" if core is None else f"cpu{core}"
    try:
        with open("/proc/stat") as stat:
            for line in stat:
                fields = line.split()
                if fields and fields[0] == label:
                    return int(fields[8])
    except (OSError, IndexError, ValueError):
        pass
    return None


def _percentiles_ms(values: list[float]) -> tuple[float, float]:
    return (
        (
            round(float(np.percentile(values, 50)) * 1e3, 2),
            round(float(np.percentile(values, 99)) * 1e3, 2),
        )
        if values
        else (float("nan"), float("nan"))
    )


@contextlib.contextmanager
def _websocket_sends():
    """(start, end) time.monotonic of each websocket message the server sends while the block
    runs."""
    sends: list[tuple[float, float]] = []
    original = ServerConnection.send

    async def timed_send(self, message, *args, **kwargs):
        start = time.monotonic()
        try:
            return await original(self, message, *args, **kwargs)
        finally:
            sends.append((start, time.monotonic()))

    ServerConnection.send = timed_send
    try:
        yield sends
    finally:
        ServerConnection.send = original


def run(flush_each_tick: bool = True, camera_process: bool = True) -> dict:
    session = read_session(demo_path())
    configs = load_console_configs()
    with tempfile.TemporaryDirectory() as folder, _websocket_sends() as sends:
        replay = Replay(session, Path(folder) / "tty", speed=1.0, loop=True).start()
        replay.seek(START_AT_S)
        reader = SerialReader(replay.serial_url, configs.estimator, clock=replay.running_s).start()
        with contextlib.redirect_stdout(
            sys.stderr
        ):  # viser's banner: stdout is the benchmark's JSON line
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        if not flush_each_tick:
            server.flush = lambda: None  # the baseline: viser's own message window
        worker = start_camera_worker() if camera_process else None
        ticks = TickLog()
        app = client = None
        try:
            app = build_console(
                server,
                configs,
                reader,
                replay.camera,
                session.intrinsics,
                worker=worker,
                clock=replay,
                observer=ticks,
            )
            windows_file = Path(folder) / "windows.json"
            client = _start_client(server.get_port(), WARMUP_S + MEASURE_S + 1.0, windows_file)
            tune_process_for_ticks()  # as the demo and serve commands do
            app.start()
            time.sleep(WARMUP_S)
            core = max(os.sched_getaffinity(0)) if len(os.sched_getaffinity(0)) == 1 else None
            steal_before = _steal_ticks(core)
            begin = time.monotonic()
            frames_before = reader.health().counters.frames
            time.sleep(MEASURE_S)
            end = time.monotonic()
            steal_after = _steal_ticks(core)
            frames = reader.health().counters.frames - frames_before
            client.wait(timeout=30)
            all_windows = [tuple(w) for w in json.loads(windows_file.read_text())]
        finally:
            if client is not None:
                client.kill()
            if app is not None:
                app.stop()
            if worker is not None:  # stopped by the app already, unless it was never built
                worker.stop()
            reader.stop()
            replay.stop()
            server.stop()
    frame_log = [
        t for t in ticks.entries if begin <= t[0] and t[2] <= end
    ]  # every frame, skipped ones too
    windows = [w for w in all_windows if begin <= w[0] <= end]
    # frame in -> the end of the send of the first window that left after the update showing it was
    # complete; a frame whose update never completed (a failed or timed-out draw) counts until its
    # tick gave up
    send_starts = [start for start, _ in sends]
    to_sent = []
    for arrived, drawn, ended in frame_log:
        i = len(sends) if drawn is None else bisect.bisect_left(send_starts, drawn)
        to_sent.append(sends[i][1] - arrived if i < len(sends) else ended - arrived)
    # frame in -> the first window at the client that the server serialised (its timestampSec, the
    # same monotonic clock) after the update showing the frame was complete
    moving = sorted(
        (serialised, at)
        for at, _, kinds, serialised in windows
        if any(k.startswith("Set") for k in kinds)
    )
    serialised_at = [m[0] for m in moving]
    to_client = []
    for arrived, drawn, _ in frame_log:
        i = bisect.bisect_left(serialised_at, drawn) if drawn is not None else len(moving)
        if i < len(moving):
            to_client.append(moving[i][1] - arrived)
    types = Counter(t for w in windows for t in w[2])  # message types sent in the steady state
    first_scene = sum(w[1] for w in all_windows if w[0] < begin)
    return {
        "ticks_per_s": round(len({d for _, d, _ in frame_log}) / (end - begin), 1),
        "sensor_frames_per_s": round(frames / (end - begin), 1),
        # frame in -> the update's window sent on the server's websocket
        "sent_ms": _percentiles_ms(to_sent),
        "sent_s": to_sent,  # each frame's, for pooling runs
        "received_s": to_client,
        # frame in -> the window with it at the client process
        "received_ms": _percentiles_ms(to_client),
        "bytes_per_tick": round(
            sum(w[1] for w in windows) / max(1, len({d for _, d, _ in frame_log})), 0
        ),
        "first_scene_bytes": first_scene,
        "message_types": sorted(types),
        # what the hypervisor took from the console's core (or the machine) while measuring, ms
        "steal_ms": None
        if steal_before is None or steal_after is None
        else round((steal_after - steal_before) * 1000 / os.sysconf("SC_CLK_TCK")),
    }


if __name__ == "__main__":
    if sys.argv[1:2] == ["--client"]:
        client_main(int(sys.argv[2]), float(sys.argv[3]), sys.argv[4])
    else:
        runs = {"console": run(), "baseline_viser_window": run(flush_each_tick=False)}
        print(
            json.dumps(
                {
                    name: {k: v for k, v in figures.items() if k not in ("sent_s", "received_s")}
                    for name, figures in runs.items()
                }
            )
        )
