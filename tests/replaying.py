"""A console on a recording replaying in real time on its threads, as ``demo`` runs it: the
replay's serial bytes through a pty to a SerialReader on the replay's running clock, its camera
frames through the camera stage, its controls in the operator's panel."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import viser

from console.app import ConsoleApp, TickObserver, TickPublisher
from console.assembly import build_console
from console.config import load_console_configs
from console.recording.replay import Replay
from console.recording.session import recording_intrinsics
from console.recording.simulate import demo_path
from console.sensors.reader import SerialReader
from console.station import Station


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def replaying_console(
    folder: Path,
    recording: Path | None = None,
    *,
    speed: float = 1.0,
    start_s: float = 40.0,
    station: Station | None = None,
    observer: TickObserver | None = None,
    report_dir: Path | None = None,
    publisher: TickPublisher | None = None,
) -> Iterator[tuple[ConsoleApp, Replay, SerialReader, viser.ViserServer]]:
    """The console on the recording at ``recording`` (default: the demo) looping from
    ``start_s``; everything stopped on the way out."""
    configs = load_console_configs()
    replay = Replay(recording or demo_path(), folder / "tty", speed=speed, loop=True).start()
    if start_s:
        replay.seek(start_s)
    reader = SerialReader(replay.serial_url, configs.estimator, clock=replay.running_s).start()
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    app = build_console(
        server,
        configs,
        reader,
        replay.camera,
        recording_intrinsics(replay.index),
        clock=replay,
        playback=replay,
        station=station,
        observer=observer,
        report_dir=report_dir,
        publisher=publisher,
    ).start()
    try:
        yield app, replay, reader, server
    finally:
        app.stop()
        reader.stop()
        replay.stop()
        server.stop()
