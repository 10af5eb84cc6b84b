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

# one Foxglove viewer for the bridge's tests and this benchmark (tests/foxglove_client.py)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from foxglove_client import listen  # noqa: E402

START_AT_S = 38.0  # into the demo: preparation, with every guidance number live
WARMUP_S = 3.0  # the first scene (meshes) arrives and settles
# A Foxglove viewer joining: its start (Python, seconds here) and its subscription to every topic
# (the scene's models, MBs) take a while, and until it has joined the console's ticks wait (seen:
# the first 0.8-1.2 s of frames after a 3 s warm-up waited up to 1.3 s; with a 6 s warm-up p99
# 10 ms). The bridge run's warm-up starts once the viewer has the models; the join's own time is
# reported (foxglove_viewer_joined_s), and the stall of a join is an open question of its own.
MODELS_TOPIC = "/scene/models"
JOIN_TIMEOUT_S = 10.0  # the pages' client listens this much longer in the bridge run
MEASURE_S = 10.0


def _page(port: int, seconds: float, windows: list) -> None:
    """One page: every window's arrival time, size, message types and serialisation time."""
    decompress = zstandard.ZstdDecompressor()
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


def client_main(port: int, seconds: float, out: str, viewers: int = 1) -> None:
    """The client process: ``viewers`` pages, each reading every window for ``seconds``; their
    windows (one list per page) to ``out``."""
    import threading

    # off the console's core, as a browser would be (the mask inherited from a pinned console is
    # that core)
    others = set(range(os.cpu_count() or 1)) - {int(os.environ.get("CONSOLE_CORE", "-1"))}
    if others:
        os.sched_setaffinity(0, others)
    pages: list[list] = [[] for _ in range(viewers)]
    threads = [
        threading.Thread(target=_page, args=(port, seconds, windows), daemon=True)
        for windows in pages
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    Path(out).write_text(json.dumps(pages))


def foxglove_client_main(port: int, seconds: float, out: str) -> None:
    """A Foxglove viewer (the protocol spoken raw, as Foxglove Studio does) subscribed to every
    topic the bridge advertises, off the console's core: messages and bytes per topic to
    ``out``."""
    others = set(range(os.cpu_count() or 1)) - {int(os.environ.get("CONSOLE_CORE", "-1"))}
    if others:
        os.sched_setaffinity(0, others)
    # the scene's models in: the viewer has joined (run() starts its warm-up then)
    joined = (MODELS_TOPIC, lambda: Path(out + ".joined").write_text(str(time.monotonic())))
    _, received = listen(f"ws://127.0.0.1:{port}/", seconds, joined, JOIN_TIMEOUT_S)
    counts = {topic: len(messages) for topic, messages in received.items()}
    # each message's frame as it came: the payload and its 13 bytes of opcode, subscription, time
    sizes = {
        topic: sum(13 + len(data) for _, data in messages) for topic, messages in received.items()
    }
    Path(out).write_text(json.dumps({"messages": counts, "bytes": sizes}))


def _start_client(port: int, seconds: float, out: Path, viewers: int) -> subprocess.Popen:
    core = max(os.sched_getaffinity(0)) if len(os.sched_getaffinity(0)) == 1 else -1
    return _off_console_core(
        subprocess.Popen(
            [sys.executable, __file__, "--client", str(port), str(seconds), str(out), str(viewers)],
            env={**os.environ, "CONSOLE_CORE": str(core)},
        )
    )


def _off_console_core(process: subprocess.Popen) -> subprocess.Popen:
    """A helper process (a viewer) moved off the console's core as soon as it is started: it
    inherits the pinned console's core, and its start-up (Python, numpy, viser: seconds of CPU on
    this host) ran there until it moved itself, into the measured window (seen with the Foxglove
    viewer: the first 0.8 s of frames waited up to 0.9 s, the run's p99 1.7 s)."""
    others = set(range(os.cpu_count() or 1)) - set(os.sched_getaffinity(0))
    if others:
        try:
            os.sched_setaffinity(process.pid, others)
        except OSError:  # gone already, or not ours to move: it moves itself once started
            pass
    return process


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
    """(connection, start, end) of each websocket message the server sends while the block runs:
    the connection's id, and time.monotonic seconds."""
    sends: list[tuple[int, float, float]] = []
    original = ServerConnection.send

    async def timed_send(self, message, *args, **kwargs):
        start = time.monotonic()
        try:
            return await original(self, message, *args, **kwargs)
        finally:
            sends.append((id(self), start, time.monotonic()))

    ServerConnection.send = timed_send
    try:
        yield sends
    finally:
        ServerConnection.send = original


@contextlib.contextmanager
def _demo_sources(folder: Path, configs):
    """The shipped recording replayed: (reader, camera, intrinsics, clock)."""
    session = read_session(demo_path())
    replay = Replay(demo_path(), folder / "tty", speed=1.0, loop=True).start()
    replay.seek(START_AT_S)
    reader = SerialReader(replay.serial_url, configs.estimator, clock=replay.running_s).start()
    try:
        yield reader, replay.camera, session.intrinsics, replay
    finally:
        reader.stop()
        replay.stop()


@contextlib.contextmanager
def _training_sources(folder: Path, configs):
    """train's simulated robot (issue 19): its 100 Hz link through a pty and its rendered camera
    at 10 frames/s, in a process of its own on the other core (another program, as the browser
    is), the boom and the slew swinging so that every frame moves: (reader, camera, intrinsics,
    clock)."""
    import threading

    from console.training.levers import LeverBoard
    from console.training.live import SimulatedRobot, training_intrinsics
    from console.training.machine import Function
    from console.training.scenarios import load_scenarios

    robot = SimulatedRobot(load_scenarios()["docking"], folder / "ttySIM", seed=1).start()
    others = set(range(os.cpu_count() or 1)) - set(os.sched_getaffinity(0))
    if others:
        for pid in robot.pids:
            _move_to(pid, others)
    board = LeverBoard()
    robot.follow(board)
    reader = SerialReader(str(robot.link), configs.estimator).start()
    done = threading.Event()

    def swing() -> None:  # 2 s each way: the arm stays where the camera sees the attachment
        sign = 1.0
        while not done.wait(2.0):
            board.set(Function.BOOM, -0.2 * sign)
            board.set(Function.SLEW, 0.1 * sign)
            sign = -sign

    threading.Thread(target=swing, daemon=True).start()
    try:
        yield reader, robot.camera, training_intrinsics(), None
    finally:
        done.set()
        reader.stop()
        robot.stop()


def run(
    flush_each_tick: bool = True,
    camera_process: bool = True,
    viewers: int = 1,
    foxglove: bool = False,
    training: bool = False,
) -> dict:
    """One run of the demo's pipeline with ``viewers`` pages reading (and, with ``foxglove``,
    the live Foxglove bridge on, a Foxglove viewer subscribed to all of it; with ``training``,
    train's simulated robot and rendered camera as the sources instead of the recording); its
    figures."""
    configs = load_console_configs()
    sources = _training_sources if training else _demo_sources
    with (
        tempfile.TemporaryDirectory() as folder,
        _websocket_sends() as sends,
        sources(Path(folder), configs) as (reader, camera, intrinsics, clock),
    ):
        with contextlib.redirect_stdout(
            sys.stderr
        ):  # viser's banner: stdout is the benchmark's JSON line
            server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        if not flush_each_tick:
            server.flush = lambda: None  # the baseline: viser's own message window
        worker = start_camera_worker() if camera_process else None
        ticks = TickLog()
        app = client = bridge = fox_client = None
        try:
            if foxglove:
                bridge = _bridge(configs)
                fox_client = _off_console_core(
                    subprocess.Popen(
                        [
                            sys.executable,
                            __file__,
                            "--foxglove-client",
                            str(bridge.port),
                            str(WARMUP_S + MEASURE_S + 1.0),
                            str(Path(folder) / "foxglove.json"),
                        ],
                        env={**os.environ, "CONSOLE_CORE": str(_console_core())},
                    )
                )
            app = build_console(
                server,
                configs,
                reader,
                camera,
                intrinsics,
                worker=worker,
                clock=clock,
                observer=ticks,
                publisher=bridge,
            )
            windows_file = Path(folder) / "windows.json"
            client = _start_client(
                server.get_port(),
                WARMUP_S + MEASURE_S + 1.0 + (JOIN_TIMEOUT_S if foxglove else 0.0),
                windows_file,
                viewers,
            )
            tune_process_for_ticks()  # as the demo and serve commands do
            app.start()
            started = time.monotonic()
            joined_s = None
            if fox_client is not None:
                joined = Path(folder) / "foxglove.json.joined"
                while not joined.exists() and time.monotonic() - started < JOIN_TIMEOUT_S:
                    time.sleep(0.05)
                joined_s = round(time.monotonic() - started, 2) if joined.exists() else None
            time.sleep(WARMUP_S)
            core = max(os.sched_getaffinity(0)) if len(os.sched_getaffinity(0)) == 1 else None
            steal_before = _steal_ticks(core)
            begin = time.monotonic()
            frames_before = reader.health().counters.frames
            images_before = camera.health().frames
            time.sleep(MEASURE_S)
            end = time.monotonic()
            steal_after = _steal_ticks(core)
            frames = reader.health().counters.frames - frames_before
            images = camera.health().frames - images_before
            client.wait(timeout=30)
            bridge_dropped = None if bridge is None else bridge.dropped
            if fox_client is not None:
                fox_client.wait(timeout=30)
                heard = json.loads((Path(folder) / "foxglove.json").read_text())
            all_pages = [[tuple(w) for w in page] for page in json.loads(windows_file.read_text())]
        finally:
            if client is not None:
                client.kill()
            if fox_client is not None:
                fox_client.kill()
            if app is not None:
                app.stop()
            if worker is not None:  # stopped by the app already, unless it was never built
                worker.stop()
            server.stop()
            if bridge is not None:
                bridge.stop()
    frame_log = [
        t for t in ticks.entries if begin <= t[0] and t[2] <= end
    ]  # every frame, skipped ones too
    ticks_drawn = len({d for _, d, _ in frame_log})
    # the link's pace as the reader saw it: a real link's frames come every 10 ms; a source that
    # sends them in bursts (train's simulated robot did) makes a tick take several at once
    arrived = sorted(t[0] for t in frame_log)
    gaps = list(np.diff(arrived)) if len(arrived) > 1 else []
    # frame in -> the end of the send, on every page's connection, of the first window that left
    # after the update showing it was complete (the last page's counts); a frame whose update
    # never completed (a failed or timed-out draw) counts until its tick gave up
    by_connection: dict[int, list[tuple[float, float]]] = {}
    for connection, start, finish in sends:
        by_connection.setdefault(connection, []).append((start, finish))
    connections = [c for c in by_connection.values() if any(begin <= t <= end for t, _ in c)]
    starts = [[start for start, _ in connection] for connection in connections]
    to_sent = []
    for arrived, drawn, ended in frame_log:
        latest = arrived
        for connection, connection_starts in zip(connections, starts, strict=True):
            i = len(connection) if drawn is None else bisect.bisect_left(connection_starts, drawn)
            latest = max(latest, connection[i][1] if i < len(connection) else ended)
        to_sent.append(latest - arrived)
    # frame in -> the first window at each page that the server serialised (its timestampSec,
    # the same monotonic clock) after the update showing the frame was complete
    to_client, lag, updates_per_tick, bytes_per_tick = [], [], [], []
    for page in all_pages:
        windows = [w for w in page if begin <= w[0] <= end]
        moving = sorted(
            (serialised, at)
            for at, _, kinds, serialised in windows
            if any(k.startswith("Set") for k in kinds)
        )
        serialised_at = [m[0] for m in moving]
        for arrived, drawn, _ in frame_log:
            i = bisect.bisect_left(serialised_at, drawn) if drawn is not None else len(moving)
            if i < len(moving):
                to_client.append(moving[i][1] - arrived)
        # how long each window waited between the server serialising it and the page having it:
        # a page that falls behind sees this grow
        lag.extend(at - serialised for serialised, at in moving)
        updates_per_tick.append(len(moving) / max(1, ticks_drawn))
        bytes_per_tick.append(sum(w[1] for w in windows) / max(1, ticks_drawn))
    first = all_pages[0] if all_pages else []
    types = Counter(t for w in first if begin <= w[0] <= end for t in w[2])
    first_scene = sum(w[1] for w in first if w[0] < begin)
    figures_foxglove = None
    if foxglove:
        # the bridge process's work per tick, after the warm-up's first quarter
        measured = bridge.send_s[len(bridge.send_s) // 4 :]
        figures_foxglove = {
            # the bridge thread's work per tick (building and logging its messages)
            "send_per_tick_ms": _percentiles_ms(measured),
            "send_max_ms": round(max(measured, default=0.0) * 1e3, 2),
            "ticks_not_sent": bridge_dropped,
            # from the console's start to the viewer having the scene's models (the warm-up and
            # the measured window come after it)
            "viewer_joined_s": joined_s,
            "viewer_messages_per_s": {
                topic: round(n / (WARMUP_S + MEASURE_S), 1)
                for topic, n in heard["messages"].items()
            },
            "viewer_kbytes_per_s": round(
                sum(heard["bytes"].values()) / (WARMUP_S + MEASURE_S) / 1e3, 1
            ),
        }
    return {
        "foxglove": figures_foxglove,
        "viewers": viewers,
        "pages_connected": len(connections),
        "ticks_per_s": round(ticks_drawn / (end - begin), 1),
        "sensor_frames_per_s": round(frames / (end - begin), 1),
        # between two frames' arrivals at the reader, p50 and p99 (ms)
        "sensor_gap_ms": _percentiles_ms(gaps),
        "camera_frames_per_s": round(images / (end - begin), 1),
        # frame in -> the update's window sent on every page's websocket
        "sent_ms": _percentiles_ms(to_sent),
        "sent_s": to_sent,  # each frame's, for pooling runs
        "received_s": to_client,
        # frame in -> the window with it at the client process (every page's)
        "received_ms": _percentiles_ms(to_client),
        # serialised -> at the page, every page's windows
        "page_lag_ms": _percentiles_ms(lag),
        # scene updates each page got per tick drawn: the slowest page's (1.0: not one missed)
        "slowest_page_updates_per_tick": round(min(updates_per_tick, default=0.0), 3),
        "bytes_per_tick": round(float(np.mean(bytes_per_tick)) if bytes_per_tick else 0.0, 0),
        "bytes_per_tick_per_viewer": [round(b) for b in bytes_per_tick],
        "first_scene_bytes": first_scene,
        "message_types": sorted(types),
        # what the hypervisor took from the console's core (or the machine) while measuring, ms
        "steal_ms": None
        if steal_before is None or steal_after is None
        else round((steal_after - steal_before) * 1000 / os.sysconf("SC_CLK_TCK")),
    }


def _move_to(pid: int, cores: set[int]) -> None:
    """Every thread of process ``pid`` onto ``cores`` (a mask is a thread's: those it started
    before, a software renderer's among them, would stay on the console's core)."""
    try:
        threads = [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    except (OSError, ValueError):
        threads = [pid]
    for tid in threads:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(tid, cores)


def _console_core() -> int:
    return max(os.sched_getaffinity(0)) if len(os.sched_getaffinity(0)) == 1 else -1


def _bridge(configs):
    """The live Foxglove bridge on a free loopback port (its process times its work per tick)."""
    import socket

    from console.foxglove_bridge import FoxgloveBridge

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bridge = FoxgloveBridge(configs, "127.0.0.1", port).start()
    # off the console's core, as the viewers' client is: another program, which the OS would
    # schedule on a free core (the console is pinned to one to measure SPEC 7)
    others = set(range(os.cpu_count() or 1)) - set(os.sched_getaffinity(0))
    if others and bridge.pid is not None:
        _move_to(bridge.pid, others)
    return bridge


if __name__ == "__main__":
    if sys.argv[1:2] == ["--client"]:
        client_main(int(sys.argv[2]), float(sys.argv[3]), sys.argv[4], int(sys.argv[5]))
    elif sys.argv[1:2] == ["--foxglove-client"]:
        foxglove_client_main(int(sys.argv[2]), float(sys.argv[3]), sys.argv[4])
    elif sys.argv[1:2] == ["--foxglove"]:  # one run with the Foxglove bridge on
        figures = run(foxglove=True)
        print(json.dumps({k: v for k, v in figures.items() if k not in ("sent_s", "received_s")}))
    elif sys.argv[1:2] == ["--training"]:  # one run on train's simulated robot
        figures = run(training=True)
        print(json.dumps({k: v for k, v in figures.items() if k not in ("sent_s", "received_s")}))
    elif sys.argv[1:2] == ["--viewers"]:  # one run with that many pages
        figures = run(viewers=int(sys.argv[2]))
        print(json.dumps({k: v for k, v in figures.items() if k not in ("sent_s", "received_s")}))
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
