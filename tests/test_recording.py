"""Recordings (MCAP): the simulated session, reading it with the mcap package, replay timing,
record and replay round trips, and a file cut off as after a crash."""

import dataclasses
import os
import select
import signal
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from waiting import wait_for

from console.camera.sources import SourceState
from console.config import attachment_names, load_attachment, load_calibration, load_tracking
from console.core.sensing import JointEstimator
from console.recording import schemas
from console.recording.index import open_index
from console.recording.recorder import Recorder
from console.recording.replay import Replay
from console.recording.session import SessionWriter, read_session
from console.recording.simulate import CAMERA, Timeline, simulate
from console.sensors.pty import PtySink
from console.sensors.reader import SerialReader
from console.sensors.simulator import Trajectory, frames_for, play, stream
from console.sensors.wire import FrameParser

SHORT = Timeline(
    drive_s=4.0, prepare_s=3.0, range_s=1.0, angle_s=1.0, settle_s=1.0, tag_hidden_s=(6.0, 6.5)
)


@pytest.fixture(scope="module")
def short_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "short.mcap"
    summary = simulate(path, seed=7, timeline=SHORT, camera_fps=4.0)
    return path, summary


@pytest.fixture(scope="module")
def estimator(robot):
    return JointEstimator(robot, load_calibration(robot))


def test_simulation_is_deterministic_and_realistic(short_session, tmp_path):
    path, summary = short_session
    again = tmp_path / "again.mcap"
    simulate(again, seed=7, timeline=SHORT, camera_fps=4.0)
    assert again.read_bytes() == path.read_bytes()
    session = read_session(path)
    counters = summary["counters"]
    # the injected faults, seen by the real parser
    assert counters.corrupt >= 1 and counters.dropped >= 4
    assert summary["images"] == 40 and 0 < summary["attachment_poses"] < summary["images"]
    states = [m for _, m in session.messages[schemas.JOINTS]]
    # the hitch closes at the end
    assert states[0]["contact_closed"] is False and states[-1]["contact_closed"] is True
    times = [t for t, _ in session.messages[schemas.ATTACHMENT_POSE]]
    hidden = [t for t in times if 6.0 <= (t - session.start_ns) / 1e9 <= 6.5]
    assert hidden == []  # the tag's short loss: no attachment pose then


def test_the_file_opens_with_the_mcap_reader(short_session):
    path, _ = short_session
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {
            **{topic: name for topic, (name, _) in schemas.SCHEMAS.items()},
            schemas.IMAGE: "foxglove.CompressedImage",
        }
        # the images in protobuf (the JPEG's bytes as they are), the rest JSON
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert encodings.pop(schemas.IMAGE) == "protobuf"
        assert set(encodings.values()) == {"json"}
        # the file's own schema decodes an image, as Foxglove does with it: no class of ours
        (image_channel,) = [c for c in summary.channels.values() if c.topic == schemas.IMAGE]
        schema = summary.schemas[image_channel.schema_id]
        pool = descriptor_pool.DescriptorPool()
        for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(file)
        image_class = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        _, _, message = next(reader.iter_messages(topics=[schemas.IMAGE]))
        image = image_class.FromString(message.data)
        assert image.format == "jpeg" and image.frame_id == "camera_optical"  # REP-103
        assert image.data[:2] == b"\xff\xd8"  # a JPEG, as it was
        assert image.timestamp.ToNanoseconds() == message.log_time
        counts = summary.statistics.channel_message_counts
        by_topic = {summary.channels[i].topic: n for i, n in counts.items()}
        assert (
            by_topic[schemas.IMAGE] == 40
            and by_topic[schemas.SERIAL] > 0
            and by_topic[schemas.CALIBRATION] == 1
        )
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert (
            metadata["session"]["robot"] and metadata["session"]["attachment"] == "breaker_hammer"
        )
        assert metadata["session"]["software"].startswith("demolition-console ")
        (urdf,) = list(reader.iter_attachments())
        assert urdf.name == "demolition_robot.urdf" and urdf.data.startswith(b"<?xml")
    calibration = read_session(path).messages[schemas.CALIBRATION][0][1]
    assert (calibration["width"], calibration["K"][0]) == (CAMERA.width_px, CAMERA.fx_px)
    # read back as it was written (the fit's RMS error is no part of the message)
    assert read_session(path).intrinsics == dataclasses.replace(CAMERA, rms_reprojection_px=0.0)


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_replay_timing(short_session, tmp_path, speed):
    """Serial chunks arrive when the recording says, at 1x and at 4x (within 40 ms on this shared
    machine)."""
    path, _ = short_session
    session = read_session(path)
    start = session.start_ns
    expected = [(t - start) / 1e9 / speed for t, _ in session.serial][: int(40 * speed)]
    arrivals: list[float] = []
    with Replay(path, tmp_path / "tty", speed=speed) as replay:
        began = time.monotonic()
        fd = os.open(replay.serial_url, os.O_RDONLY | os.O_NOCTTY)
        try:
            received = 0
            needed = sum(len(d) for _, d in session.serial[: len(expected)])
            while received < needed and time.monotonic() - began < 10:
                if select.select([fd], [], [], 0.5)[0]:
                    chunk = os.read(fd, 65536)
                    arrivals.extend([time.monotonic() - began] * max(1, len(chunk) // 49))
                    received += len(chunk)
        finally:
            os.close(fd)
    # compare the arrival of the last expected chunk, and a chunk in the middle
    total = time.monotonic() - began
    assert total < 10
    assert abs(arrivals[len(arrivals) // 2] - expected[len(expected) // 2]) < 0.04 + 0.02 * speed
    assert abs(arrivals[-1] - expected[-1]) < 0.04 + 0.02 * speed


def test_record_then_replay_gives_back_the_same_bytes_and_frames(
    robot, short_session, estimator, tmp_path
):
    path, _ = short_session
    original = read_session(path)
    out = tmp_path / "recorded.mcap"
    attachments = [load_attachment(n) for n in attachment_names()]
    # the pty exists from here, but the replay plays only once the recorder listens: pyserial drops
    # whatever was waiting in a port when it opens it
    replay = Replay(path, tmp_path / "tty", speed=4.0)
    writer = SessionWriter(out, robot=robot.name, attachment="breaker_hammer")
    recorder = Recorder(
        writer,
        replay.serial_url,
        replay.camera,
        robot=robot,
        estimator=estimator,
        attachments=attachments,
        intrinsics=CAMERA,
        tracking=load_tracking(),
    ).start()
    assert wait_for(lambda: recorder.reader.health().connected, timeout_s=5.0)
    with replay:
        total = len(original.messages[schemas.JOINTS])
        assert wait_for(lambda: replay.camera.health().state is SourceState.ENDED, timeout_s=10.0)
        assert wait_for(lambda: recorder.reader.health().counters.frames >= total, timeout_s=5.0)
        recorder.stop()
    recorded = read_session(out)
    assert recorded.complete
    assert b"".join(d for _, d in recorded.serial) == b"".join(d for _, d in original.serial)
    assert [j for _, j in recorded.images] == [j for _, j in original.images]
    decoded = [m["sequence"] for _, m in recorded.messages[schemas.JOINTS]]
    assert decoded == [m["sequence"] for _, m in original.messages[schemas.JOINTS]]


def test_a_cut_off_file_replays_up_to_the_cut(short_session, estimator, tmp_path):
    path, _ = short_session
    data = path.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    whole, partial = read_session(path), read_session(cut)
    assert whole.complete and not partial.complete
    assert 0 < len(partial.images) < len(whole.images)
    assert partial.images == whole.images[: len(partial.images)]  # what is there is right
    serial = b"".join(d for _, d in partial.serial)
    frames = FrameParser().feed(serial)
    assert frames and frames[0].sequence == 0
    with (
        Replay(cut, tmp_path / "tty", speed=8.0) as replay,
        SerialReader(replay.serial_url, estimator) as reader,
    ):
        assert wait_for(lambda: replay.camera.health().state is SourceState.ENDED, timeout_s=10.0)
        assert wait_for(lambda: reader.latest() is not None)
        assert replay.camera.latest().jpeg == partial.images[-1][1]


def test_writer_survives_a_crash_mid_session(tmp_path, robot):
    """Messages written before the writer dies are on disk: the chunks reach the file as the session
    runs."""
    path = tmp_path / "live.mcap"
    writer = SessionWriter(path, robot=robot.name, attachment="breaker_hammer")
    for i in range(4000):
        writer.add_serial(1_000_000_000 + i * 10_000_000, bytes(range(49)))
    # no finish(): as if the process were killed here
    partial = read_session(path)
    assert not partial.complete and len(partial.serial) > 3000
    writer.finish()
    assert read_session(path).complete


def test_the_shipped_demo_recording(robot):
    from console.recording.simulate import demo_path

    path = demo_path()
    assert path.is_file() and path.stat().st_size <= 10 * 1024 * 1024
    session = read_session(path)
    assert session.complete and session.metadata["session"]["simulated"] == "true"
    assert len(session.images) > 200 and len(session.messages[schemas.JOINTS]) > 5000
    np.testing.assert_equal(session.messages[schemas.JOINTS][-1][1]["contact_closed"], True)


def test_replay_loops_and_seeks(short_session, tmp_path):
    path, _ = short_session
    with Replay(path, tmp_path / "tty", speed=8.0, loop=True) as replay:
        assert wait_for(lambda: replay.position_s() > replay.duration_s + 0.5, timeout_s=5.0)
        assert replay.camera.health().state is SourceState.STREAMING  # looping, not ended
        replay.pause()
        replay.seek(2.0)
        assert replay.position_s() == pytest.approx(2.0) and replay.paused
        replay.resume()
        replay.set_speed(1.0)
        assert 2.0 <= replay.position_s() < 2.5


def _video_and_board(tmp_path, estimator, seconds: float):
    """A video file for the camera (60 grey frames, 320x240 MJPG) and a simulated board's pty
    with its player thread (not started) and the event that stops it."""
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for i in range(60):
        writer.write(np.full((240, 320, 3), 4 * i, np.uint8))
    writer.release()
    sink = PtySink(tmp_path / "ttyROBOT")
    t = np.arange(0.0, seconds, 0.01)
    frames = frames_for(
        estimator, Trajectory(t, np.tile(np.radians([0, 87.3, -99.6, -58.6, 103.5]), (t.size, 1)))
    )
    stop = threading.Event()
    board = threading.Thread(target=play, args=(sink, stream(frames), stop), daemon=True)
    return video, sink, board, stop


def test_record_command_ends_cleanly_on_ctrl_c(estimator, tmp_path):
    """A subprocess records a simulated board and a video camera; SIGINT leaves an indexed file."""
    video, sink, board, stop = _video_and_board(tmp_path, estimator, 8.0)
    board.start()
    out = tmp_path / "live.mcap"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "console",
            "record",
            "--serial",
            str(sink.link),
            "--camera",
            str(video),
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout.readline().startswith("recording to")
        time.sleep(2.5)
        process.send_signal(signal.SIGINT)
        stdout, _ = process.communicate(timeout=20)
    finally:
        stop.set()
        board.join(5)
        sink.close()
    assert process.returncode == 0 and stdout.startswith("stopped: ")
    session = read_session(out)
    assert session.complete  # summary and index written on Ctrl-C
    assert len(session.serial) > 10 and len(session.images) > 5
    assert FrameParser().feed(b"".join(d for _, d in session.serial))


def test_a_socket_stream_is_recorded_in_blocks_not_bytes(robot, short_session, estimator, tmp_path):
    """socket:// says only 0 or 1 byte waiting: read so, 10 s of a 4.9 kB/s stream was 48,902
    one-byte messages. Read what is there: about one message per chunk the server sent."""
    import socket

    from console.recording.replay import ReplayCamera

    path, _ = short_session
    original = read_session(path)
    chunks = [data for _, data in original.serial][:300]
    server = socket.create_server(("127.0.0.1", 0))

    def serve() -> None:
        conn, _ = server.accept()
        time.sleep(0.3)  # the reader has the port open: nothing is flushed away
        for data in chunks:
            conn.sendall(data)
            time.sleep(0.003)
        time.sleep(0.5)
        conn.close()

    threading.Thread(target=serve, daemon=True).start()
    out = tmp_path / "socket.mcap"
    camera = ReplayCamera("none", time.monotonic).start()
    recorder = Recorder(
        SessionWriter(out, robot=robot.name, attachment="breaker_hammer"),
        f"socket://127.0.0.1:{server.getsockname()[1]}",
        camera,
        robot=robot,
        estimator=estimator,
        attachments=[load_attachment(n) for n in attachment_names()],
        intrinsics=CAMERA,
        tracking=load_tracking(),
    ).start()
    sent = sum(len(c) for c in chunks)
    try:
        assert wait_for(lambda: recorder.reader.health().counters.bytes >= sent, 20.0)
    finally:
        recorder.stop()
        camera.stop()
        server.close()
    recorded = read_session(out)
    assert b"".join(d for _, d in recorded.serial) == b"".join(chunks)  # every byte, in order
    assert len(recorded.serial) <= 2 * len(chunks), (len(recorded.serial), len(chunks), sent)


def test_a_full_disk_stops_the_recording_with_the_reason_and_leaves_it_readable(
    estimator, tmp_path
):
    """The file may grow to 400 kB only (RLIMIT_FSIZE: the kernel's 'File too large', as a full
    disk's 'No space left'): `record` stops by itself, says why, exits 1; what it wrote reads
    as a file cut off, its serial bytes the board's from the start."""
    import resource

    limit = 400_000
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    rng = np.random.default_rng(0)
    for _ in range(100):
        writer.write(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8))  # ~30 kB each
    writer.release()
    sink = PtySink(tmp_path / "ttyROBOT")
    t = np.arange(0.0, 20.0, 0.01)
    frames = frames_for(
        estimator, Trajectory(t, np.tile(np.radians([0, 87.3, -99.6, -58.6, 103.5]), (t.size, 1)))
    )
    sent = stream(frames)
    stop = threading.Event()
    board = threading.Thread(target=play, args=(sink, sent, stop), daemon=True)
    out = tmp_path / "full.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "console", "record", "--serial", str(sink.link)]
        + ["--camera", str(video), "--out", str(out), "--seconds", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)),
    )
    try:
        assert process.stdout.readline().startswith("recording to")
        board.start()
        stdout, stderr = process.communicate(timeout=25)  # well before its 30 s
    finally:
        stop.set()
        if board.is_alive():
            board.join(5)
        sink.close()
        if process.poll() is None:
            process.kill()
    assert process.returncode == 1, stderr
    assert "recording stopped: cannot write" in stderr and "File too large" in stderr
    (line,) = [x for x in stderr.splitlines() if x.startswith("demolition-console: error:")]
    assert "recording stopped early" in line and "reads as a file cut off" in line
    assert "Traceback" not in stderr
    assert stdout.startswith("stopped: ")
    index = open_index(out)
    assert not index.complete and index.size_bytes <= limit
    session = read_session(out)
    assert len(session.images) >= 1
    recorded = b"".join(d for _, d in session.serial)
    assert recorded and FrameParser().feed(recorded)  # whole frames, decodable


def test_record_splits_a_live_stream_into_files_that_each_play(estimator, tmp_path):
    """`record --split-minutes` end to end on a live link (a pty fed at the board's pace) and a
    camera: files named in time order, each finished and indexed, with the camera's images and
    the calibration, the serial stream whole across them, every frame decodable."""
    from console.recording.index import open_index

    video, sink, board, stop = _video_and_board(tmp_path, estimator, 20.0)
    out = tmp_path / "shift.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "console", "record", "--serial", str(sink.link)]
        + ["--camera", str(video), "--out", str(out), "--seconds", "4"]
        + ["--split-minutes", "0.025"],  # a file every 1.5 s
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout.readline().startswith("recording to")
        board.start()
        stdout, stderr = process.communicate(timeout=40)
    finally:
        stop.set()
        if board.is_alive():
            board.join(5)
        sink.close()
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, stderr
    paths = sorted(tmp_path.glob("shift_*.mcap"))
    assert len(paths) >= 2 and not out.exists(), (paths, stdout)
    serial = b""
    for path in paths:
        assert open_index(path).complete, path
        session = read_session(path)
        assert session.intrinsics is not None and session.images, path  # each plays alone
        serial += b"".join(d for _, d in session.serial)
    decoded = FrameParser().feed(serial)
    assert len(decoded) > 200  # ~4 s at 100 Hz, minus the start
    sequences = [f.sequence for f in decoded]
    assert sequences == list(range(sequences[0], sequences[0] + len(sequences)))  # none lost


@pytest.mark.parametrize("where", ["missing_folder/x.mcap", "a_folder", "a_file/x.mcap"])
def test_record_to_a_place_it_cannot_write_is_one_line(tmp_path, where):
    """An --out in a folder that is not there, one that is a folder, or one under a file: one
    line, exit 2, before anything is opened."""
    (tmp_path / "a_folder").mkdir()
    (tmp_path / "a_file").write_text("not a folder")
    done = subprocess.run(
        [sys.executable, "-m", "console", "record", "--serial", "loop://", "--camera", "0"]
        + ["--out", str(tmp_path / where), "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "cannot write" in done.stderr, done.stderr
