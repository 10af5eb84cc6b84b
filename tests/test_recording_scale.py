"""Recordings at a station's scale, small enough for CI: the replay reads the file as it plays
(memory and the work before the first image do not grow with the length), a seek goes through
the index, a cut-off file is indexed as the finished one and says so on every page, a long
recording splits into files that each play, a full disk stops the recorder with the reason and
leaves a readable file, `info`, and the recordings of before (JSON images) still play."""

import json
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from raw_page import RawPage
from replaying import replaying_console
from waiting import wait_for

from console.camera.sources import SourceState
from console.config import load_calibration, load_robot
from console.core.sensing import JointEstimator
from console.recording import index as index_module
from console.recording import schemas
from console.recording.index import open_index
from console.recording.replay import SEEK_LOOKBACK_S, Replay
from console.recording.session import FLUSH_EVERY_NS, SplitSessionWriter, read_session
from console.recording.simulate import CAMERA, Timeline, simulate
from console.sensors.reader import SerialReader
from console.station import Station

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from recording_scale import camera_images, write_long_recording  # noqa: E402

LEGACY = Path(__file__).parent / "data" / "session_json_images_v1.mcap"  # JSON images, as before
SHORT = Timeline(
    drive_s=4.0, prepare_s=3.0, range_s=1.0, angle_s=1.0, settle_s=1.0, tag_hidden_s=(6.0, 6.5)
)
CAMERA_HZ = 30.0
SMALL = (320, 180)  # the images of the generated recordings: CI's disk and time
READ_AHEAD = 1024 * 1024  # the replays' read-ahead here: well under the recordings' length


@pytest.fixture(scope="module")
def images():
    return camera_images(30, SMALL)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, images):
    """A 20 s and an 80 s recording (30 Hz camera, the demo's serial), the same but the length."""
    folder = tmp_path_factory.mktemp("long")
    paths = {}
    for seconds in (20, 80):
        paths[seconds] = folder / f"{seconds}s.mcap"
        write_long_recording(paths[seconds], seconds, images, CAMERA_HZ)
    return paths


@pytest.fixture(scope="module")
def estimator(robot):
    return JointEstimator(robot, load_calibration(robot))


@pytest.fixture(scope="module")
def short_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "short.mcap"
    simulate(path, seed=5, timeline=SHORT, camera_fps=4.0)
    return path


class ChunkReads:
    """Counts the chunks the recording module reads (their payloads: the work that scales)."""

    def __init__(self, monkeypatch) -> None:
        self.count = 0
        original = index_module._chunk_records

        def counted(f, chunk):
            self.count += 1
            return original(f, chunk)

        monkeypatch.setattr(index_module, "_chunk_records", counted)


def _image_at(replay: Replay, images: list[bytes]) -> bytes:
    """The image the recording shows at the replay's position (the one at or before it)."""
    return images[int(np.floor(replay.position_s() * CAMERA_HZ + 1e-6)) % len(images)]


def test_the_replay_reads_as_it_plays_whatever_the_length(
    recordings, images, tmp_path, monkeypatch
):
    """Four times the length: the same chunks read before the first image, the same memory."""
    reads = ChunkReads(monkeypatch)
    figures = {}
    for seconds, path in recordings.items():
        reads.count = 0
        tracemalloc.start()
        replay = Replay(path, tmp_path / f"tty{seconds}", read_ahead_bytes=READ_AHEAD)
        opened_reads = reads.count
        with replay:
            assert wait_for(lambda r=replay: r.camera.latest() is not None, 10.0)
            first_reads = reads.count
            replay.set_speed(8.0)
            peak_buffer = 0
            until = time.monotonic() + 2.0
            while time.monotonic() < until:
                peak_buffer = max(peak_buffer, replay.read_ahead_bytes)
                time.sleep(0.01)
            replay.seek(0.5 * replay.duration_s)
            assert wait_for(lambda r=replay: r.position_s() > 0.5 * r.duration_s + 1.0, 5.0)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        figures[seconds] = (opened_reads, first_reads, peak, peak_buffer)
    (open_20, first_20, peak_20, _), (open_80, first_80, peak_80, buffer_80) = figures.values()
    # a finished file opens from its summary: no payload read; by the first image, the chunks
    # of one read-ahead at most (it goes on reading while the image is shown), at any length
    assert open_20 == open_80 == 0
    index = open_index(recordings[80])
    chunk_bytes = index.size_bytes / len(index.chunks)
    assert max(first_20, first_80) <= READ_AHEAD / chunk_bytes + 2, (first_20, first_80)
    # memory: the read-ahead's bound, not the file's length (80 s of it: ~30 MB of images)
    image_bytes = max(len(j) for j in images)
    assert buffer_80 <= READ_AHEAD + image_bytes
    assert peak_80 < 1.3 * peak_20 + 1e6, figures
    assert peak_80 < 12 * READ_AHEAD, figures


def test_a_seek_goes_through_the_index(recordings, images, tmp_path, monkeypatch):
    """To 90 % of the file: the image there shown, from the few chunks around it, not a scan."""
    reads = ChunkReads(monkeypatch)
    path = recordings[80]
    index = open_index(path)
    chunk_bytes = index.size_bytes / len(index.chunks)
    lookback_chunks = SEEK_LOOKBACK_S / (FLUSH_EVERY_NS / 1e9) + 2
    with Replay(path, tmp_path / "tty", read_ahead_bytes=READ_AHEAD) as replay:
        assert wait_for(lambda: replay.camera.latest() is not None, 10.0)
        replay.pause()
        for fraction in (0.9, 0.15, 0.6):
            shown = replay.camera.latest().index
            reads.count = 0
            replay.seek(fraction * replay.duration_s)
            assert wait_for(lambda s=shown: replay.camera.latest().index > s, 5.0)
            # the lookback's chunks (1 s: half a second each) and one read-ahead's, not a scan
            # of the chunks before (~140 at 90 %)
            assert reads.count <= lookback_chunks + READ_AHEAD / chunk_bytes + 1, reads.count
            assert replay.camera.latest().jpeg == _image_at(replay, images)


def test_a_cut_off_file_is_indexed_as_the_finished_one(short_session, tmp_path):
    whole = open_index(short_session)
    data = short_session.read_bytes()
    for fraction in (0.3, 0.6, 0.95):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        partial = open_index(cut)
        assert whole.complete and not partial.complete
        assert partial.cut.size_bytes == cut.stat().st_size
        assert partial.cut.at_byte <= partial.cut.size_bytes
        n = len(partial.chunks)
        assert 0 < n < len(whole.chunks)
        assert [
            (c.chunk_start_offset, c.message_start_time, c.message_end_time) for c in partial.chunks
        ] == [
            (c.chunk_start_offset, c.message_start_time, c.message_end_time)
            for c in whole.chunks[:n]
        ]
        assert partial.metadata == whole.metadata and partial.attachments == whole.attachments
        assert {c.topic for c in partial.channels.values()} == set(schemas.SCHEMAS) | {
            schemas.IMAGE
        }
        # its counts are those of the messages it holds, read back whole
        session = read_session(cut)
        assert partial.topic_count(schemas.IMAGE) == len(session.images)
        assert partial.topic_count(schemas.SERIAL) == len(session.serial)
        assert partial.cut.last_message_ns == partial.end_ns


def test_a_cut_off_file_says_so_in_the_log_and_on_every_page(short_session, tmp_path):
    data = short_session.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    index = open_index(cut)
    cut_text = f"at 00:0{int(index.duration_s)}"
    with replaying_console(tmp_path, cut, start_s=0.0, station=Station("123456")) as (
        _app,
        replay,
        _reader,
        server,
    ):
        assert replay.capabilities.cut_off_at_s == pytest.approx(index.duration_s)
        pages = [RawPage(server.get_port()), RawPage(server.get_port())]  # operator, observer
        try:
            for page in pages:
                assert wait_for(
                    lambda p=page: any(
                        "Cut off" in str(m) and cut_text in str(m) for m in p.messages()
                    ),
                    10.0,
                ), cut_text
        finally:
            for page in pages:
                page.close()
    done = subprocess.run(
        [sys.executable, "-m", "console", "demo", "--recording", str(cut), "--seconds", "2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "was cut off (the recorder never finished it): it plays up to 00:0" in done.stderr


def test_a_long_recording_splits_into_files_that_each_play(tmp_path, images, robot, estimator):
    """3.5 splits of 2 s: four files named in time order, each finished, each with the
    metadata and the calibration, the serial stream whole across them."""
    start_ns = 1_767_225_600_000_000_000
    writer = SplitSessionWriter(
        tmp_path / "shift.mcap", 2.0, start_ns, robot=robot.name, attachment="breaker_hammer"
    )
    writer.add_calibration(start_ns, CAMERA)
    sent = []
    for i in range(700):  # 7 s at 100 Hz, an image every 10th
        t = start_ns + i * 10_000_000
        data = bytes([i % 256]) * 49
        writer.add_serial(t, data)
        sent.append(data)
        if i % 10 == 0:
            writer.add_image(t + 1, images[i // 10 % len(images)])
    writer.finish()
    paths = writer.paths
    assert [p.name for p in paths] == [
        "shift_20260101T000000Z.mcap",
        "shift_20260101T000002Z.mcap",
        "shift_20260101T000004Z.mcap",
        "shift_20260101T000006Z.mcap",
    ]
    assert sorted(tmp_path.iterdir()) == paths  # nothing else written, and sorted is time order
    serial = []
    for path in paths:
        index = open_index(path)
        session = read_session(path)
        assert index.complete and session.metadata["session"]["attachment"] == "breaker_hammer"
        assert session.intrinsics is not None  # each file plays on its own
        assert index.duration_s <= 2.0
        serial += [d for _, d in session.serial]
    assert serial == sent
    with (
        Replay(paths[2], tmp_path / "tty", speed=8.0) as replay,
        SerialReader(replay.serial_url, estimator),
    ):
        assert wait_for(lambda: replay.camera.health().state is SourceState.ENDED, 10.0)


def test_split_minutes_must_be_positive():
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "console",
            "record",
            "--serial",
            "/dev/null",
            "--camera",
            "0",
            "--out",
            "x.mcap",
            "--split-minutes",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 2 and "more than 0 minutes" in done.stderr


def test_info_says_what_a_recording_holds(short_session, tmp_path):
    def info(path: Path, *extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "console", "info", str(path), *extra],
            capture_output=True,
            text=True,
            timeout=30,
        )

    session = read_session(short_session)
    record = json.loads(info(short_session, "--json").stdout)
    topics = {t["topic"]: t for t in record["topics"]}
    assert record["complete"] and record["cut_off"] is None
    assert record["start_utc"] == "2026-01-01T00:00:00.000Z"
    assert record["duration_s"] == pytest.approx(SHORT.total_s, abs=0.1)
    assert record["robot"] == load_robot().name and record["attachment"] == "breaker_hammer"
    assert record["simulated"] is True and record["attachments"] == ["demolition_robot.urdf"]
    assert topics[schemas.IMAGE]["messages"] == len(session.images) == 40
    assert topics[schemas.IMAGE]["encoding"] == "protobuf"
    assert topics[schemas.SERIAL]["messages"] == len(session.serial)
    assert topics[schemas.JOINTS]["rate_hz"] == pytest.approx(100.0, rel=0.05)
    text = info(short_session).stdout
    assert "finished by the recorder" in text and "/camera/image" in text and "00:09" in text

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(short_session.read_bytes()[: short_session.stat().st_size // 2])
    record = json.loads(info(cut, "--json").stdout)
    assert not record["complete"] and 0 < record["cut_off"]["at_s"] < SHORT.total_s
    assert record["cut_off"]["file_bytes"] == cut.stat().st_size
    assert "CUT OFF at 00:0" in info(cut).stdout

    legacy = json.loads(info(LEGACY, "--json").stdout)
    assert {t["topic"]: t["encoding"] for t in legacy["topics"]}[schemas.IMAGE] == "json"
    for wrong in (Path(__file__), tmp_path / "missing.mcap"):
        done = info(wrong)
        assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr


def test_recordings_with_json_images_still_play(tmp_path, estimator):
    """The format written before (images JSON + base64) reads and replays as it did."""
    session = read_session(LEGACY)
    assert session.complete and len(session.images) == 20
    assert all(jpeg[:2] == b"\xff\xd8" for _, jpeg in session.images)
    with (
        Replay(LEGACY, tmp_path / "tty", speed=8.0) as replay,
        SerialReader(replay.serial_url, estimator) as reader,  # a pty is read, or it fills
    ):
        assert wait_for(lambda: replay.camera.health().state is SourceState.ENDED, 10.0)
        assert replay.camera.latest().jpeg == session.images[-1][1]
        assert wait_for(lambda: reader.health().counters.frames > 900, 5.0)


def test_a_late_cameras_images_replay_with_the_moment_they_were_taken(tmp_path, robot):
    """An image stamped before it was logged (the training camera's renders come some tenths
    of a second after the state they show) replays as taken that long before it is shown, so
    the console matches it with the joints of then, as it did live; at 2x, half as long."""
    import cv2

    from console.recording.session import SessionWriter

    ok, jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
    path = tmp_path / "late_camera.mcap"
    start = 1_767_225_600_000_000_000
    with SessionWriter(path, robot=robot.name, attachment="breaker_hammer") as writer:
        writer.add_image(start, jpeg.tobytes(), taken_ns=start - 400_000_000)  # 0.4 s late
        writer.add_image(start + 500_000_000, jpeg.tobytes())  # on time (older files)
    for speed, lag_s in ((1.0, 0.4), (2.0, 0.2)):
        with Replay(path, tmp_path / f"tty{speed}", speed=speed) as replay:
            assert wait_for(lambda: replay.camera.latest() is not None, 10.0)
            first = replay.camera.latest()
            assert first.received_s - first.taken_s == pytest.approx(lag_s, abs=1e-3)
            assert wait_for(lambda n=first.index: replay.camera.latest().index > n, 10.0)
            second = replay.camera.latest()
            assert second.taken_s == second.received_s
