"""Recordings at a station's scale (issue 15); prints one JSON line.

Generates a recording of BENCHMARK_RECORDING_MINUTES (default 60) in a
temporary directory, as a station records it: the shipped demo's 100 Hz
serial stream, cycled, and a 30 Hz 1280x720 camera (the demo's images
scaled up with a camera's noise, JPEG quality 95: ~250 kB each), written by the console's own
SessionWriter; nothing of it is kept. On that file:

- ``demo`` start to the first frame with the robot drawn in headless
  Chromium, and the console process's peak memory then
  (scripts/console_startup.py);
- a replay's peak memory while it starts, plays at 8x and seeks to 10 points,
  in a process of its own (``replay_peak_rss_mb``), and each seek's time to
  the image at the new position;
- the recorder's CPU per second of recording, live 100 Hz serial through a
  pty and a 30 Hz 1280x720 camera that delivers pixels (as OpenCV's capture
  does: each frame JPEG-encoded by the recorder), in a process of its own
  pinned to one core, with the frames it missed;
- per image, JSON+base64 (how images were written before) against protobuf
  (foxglove.CompressedImage, written now): bytes in the file, CPU to write
  and to read back.

Baseline in the same run: today's design until this issue, the whole file
read into memory before the first frame (every record parsed and decoded, as
read_session did), on a file of BASELINE_MINUTES (2) since a long one would
not fit in memory; its time and peak memory per minute of recording say how
it grows.

    .venv/bin/python scripts/recording_scale.py
"""

from __future__ import annotations

import base64
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

MINUTES = float(os.environ.get("BENCHMARK_RECORDING_MINUTES", "60"))
BASELINE_MINUTES = 2.0
CAMERA_HZ = 30.0
SIZE = (1280, 720)
DISTINCT_IMAGES = 30  # images cycled through (each a different moment of the demo)
SEEKS = 10
RECORD_SECONDS = float(os.environ.get("BENCHMARK_RECORD_SECONDS", "20"))
TARGETS = {
    "first_frame_s": 3.0,
    "peak_rss_mb": 300.0,
    "seek_ms": 300.0,
    "record_cpu_fraction_of_one_core": 0.5,
}


def camera_images(count: int = DISTINCT_IMAGES, size: tuple[int, int] = SIZE) -> list[bytes]:
    """``count`` JPEGs of ``size``: the demo's images at even steps through it, scaled."""
    from console.recording.session import read_session
    from console.recording.simulate import demo_path

    images = read_session(demo_path()).images
    chosen = [images[i * len(images) // count][1] for i in range(count)]
    out = []
    for jpeg in chosen:
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        image = cv2.resize(image, size, interpolation=cv2.INTER_CUBIC)
        # a real camera's sensor noise: JPEG sizes as a camera's, not as a clean render's
        noise = np.random.default_rng(len(out)).normal(0, 3.0, image.shape)
        image = np.clip(image + noise, 0, 255).astype(np.uint8)
        out.append(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
    return out


def demo_serial() -> tuple[float, list[tuple[float, bytes]]]:
    """The shipped demo's serial chunks, (seconds from its start, bytes), and its length."""
    from console.recording.session import read_session
    from console.recording.simulate import demo_path

    session = read_session(demo_path())
    start = session.start_ns
    chunks = [((t - start) / 1e9, data) for t, data in session.serial]
    return chunks[-1][0] + 0.01, chunks


def write_long_recording(
    path: Path,
    seconds: float,
    images: list[bytes],
    camera_hz: float = CAMERA_HZ,
    start_ns: int = 1_767_225_600_000_000_000,
) -> dict:
    """A recording of ``seconds``: the demo's serial stream cycled, ``images`` cycled at
    ``camera_hz``, and the demo's camera calibration scaled to the images' size."""
    from console.config import load_robot
    from console.recording.session import SessionWriter
    from console.recording.simulate import CAMERA

    period_s, chunks = demo_serial()
    height, width = cv2.imdecode(np.frombuffer(images[0], np.uint8), cv2.IMREAD_GRAYSCALE).shape
    scale = width / CAMERA.width_px
    camera = type(CAMERA)(
        width,
        height,
        CAMERA.fx_px * scale,
        CAMERA.fy_px * scale,
        CAMERA.cx_px * scale,
        CAMERA.cy_px * scale,
        CAMERA.distortion_coefficients,
    )
    began = time.monotonic()
    image_count = serial_count = 0
    with SessionWriter(path, robot=load_robot().name, attachment="breaker_hammer") as writer:
        writer.add_calibration(start_ns, camera)
        frame_s = 1.0 / camera_hz
        cycle, k = 0, 0
        for i in range(int(seconds * camera_hz)):
            at_s = i * frame_s
            # the serial chunks up to this image
            while True:
                t = cycle * period_s + chunks[k][0]
                if t > at_s:
                    break
                writer.add_serial(start_ns + int(t * 1e9), chunks[k][1])
                serial_count += 1
                k += 1
                if k == len(chunks):
                    cycle, k = cycle + 1, 0
            writer.add_image(start_ns + int(at_s * 1e9) + 1, images[i % len(images)])
            image_count += 1
    return {
        "seconds": seconds,
        "bytes": path.stat().st_size,
        "images": image_count,
        "serial_messages": serial_count,
        "write_s": round(time.monotonic() - began, 1),
    }


def peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


# --- probes, each run in a process of its own (its peak memory its own) ------------------------


def probe_replay(path: Path) -> dict:
    """Start a replay of ``path`` with a reader on its link, play at 8x, seek to SEEKS points:
    the time to the first image and to each seek's image, and the peak memory."""
    from console.config import load_console_configs
    from console.recording.replay import SPEEDS, Replay
    from console.sensors.reader import SerialReader

    configs = load_console_configs()
    began = time.monotonic()
    with tempfile.TemporaryDirectory() as folder:
        replay = Replay(path, Path(folder) / "tty", speed=1.0).start()
        reader = SerialReader(replay.serial_url, configs.estimator, clock=replay.running_s).start()
        try:
            first_image_s = _wait(lambda: replay.camera.latest() is not None, began, 30.0)
            first_reading_s = _wait(lambda: reader.latest() is not None, began, 30.0)
            replay.set_speed(SPEEDS[1])
            time.sleep(3.0)
            seeks_ms = []
            rng = np.random.default_rng(3)
            for position in rng.uniform(0.02, 0.98, SEEKS) * replay.duration_s:
                shown = replay.camera.latest().index
                asked = time.monotonic()
                replay.seek(float(position))
                _wait(lambda s=shown: replay.camera.latest().index > s, asked, 30.0)
                seeks_ms.append((time.monotonic() - asked) * 1e3)
                time.sleep(0.3)
            return {
                "open_to_first_image_s": round(first_image_s, 3),
                "open_to_first_sensor_reading_s": round(first_reading_s, 3),
                "seek_ms": [round(s, 1) for s in seeks_ms],
                "read_ahead_bytes_at_end": replay.read_ahead_bytes,
                "peak_rss_mb": round(peak_rss_mb(), 1),
            }
        finally:
            reader.stop()
            replay.stop()


def _wait(condition, since: float, timeout_s: float) -> float:
    while not condition():
        if time.monotonic() - since > timeout_s:
            raise TimeoutError("the replay did not deliver in time")
        time.sleep(0.002)
    return time.monotonic() - since


def probe_baseline(path: Path) -> dict:
    """Today's design until this issue: every record of the file read, parsed and decoded into
    memory before the first frame (read_session as it was)."""
    from mcap.stream_reader import StreamReader

    from console.recording import encoding

    began = time.monotonic()
    messages: dict[int, list] = {}
    channels = {}
    with path.open("rb") as f:
        for record in StreamReader(f, skip_magic=False).records:
            kind = type(record).__name__
            if kind == "Channel":
                channels[record.id] = record
            elif kind == "Message":
                channel = channels[record.channel_id]
                if channel.message_encoding == encoding.PROTOBUF:
                    data = encoding.image_jpeg(channel.message_encoding, record.data)
                else:
                    message = json.loads(record.data)
                    data = base64.b64decode(message["data"]) if "data" in message else message
                messages.setdefault(record.channel_id, []).append((record.log_time, data))
    return {"load_s": round(time.monotonic() - began, 2), "peak_rss_mb": round(peak_rss_mb(), 1)}


def probe_recorder(seconds: float) -> dict:
    """``record`` as a station runs it, for ``seconds``: the demo's serial stream at its own pace
    through a pty, a camera delivering 1280x720 pixels at 30 Hz; the process's CPU per second."""
    from console.camera.sources import ThreadedSource
    from console.config import (
        attachment_names,
        load_attachment,
        load_calibration,
        load_robot,
        load_tracking,
    )
    from console.core.sensing import JointEstimator
    from console.recording.index import open_index
    from console.recording.recorder import Recorder
    from console.recording.session import SessionWriter
    from console.recording.simulate import CAMERA
    from console.sensors.pty import PtySink

    # on one core, as issue 15 asks: the process and every thread it starts (the recorder's, and
    # the simulated board's and camera's, which cost it a little more than a real station)
    core = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    pixels = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR) for j in camera_images(8)]

    class Camera(ThreadedSource):
        """A camera of pixels at 30 Hz (what OpenCV's capture publishes)."""

        def _run(self, stop: threading.Event) -> None:
            i, next_s = 0, time.monotonic()
            while not stop.is_set():
                self._publish(pixels[i % len(pixels)])
                i += 1
                next_s += 1.0 / CAMERA_HZ
                stop.wait(max(0.0, next_s - time.monotonic()))

    _, chunks = demo_serial()
    robot = load_robot()
    with tempfile.TemporaryDirectory() as folder:
        sink = PtySink(Path(folder) / "ttyROBOT")
        camera = Camera("camera", time.monotonic)
        out = Path(folder) / "live.mcap"
        recorder = Recorder(
            SessionWriter(out, robot=robot.name, attachment=""),
            str(sink.link),
            camera,
            robot=robot,
            estimator=JointEstimator(robot, load_calibration(robot)),
            attachments=[load_attachment(n) for n in attachment_names()],
            intrinsics=CAMERA,
            tracking=load_tracking(),
        ).start()
        stop = threading.Event()

        def board() -> None:
            began = time.monotonic()
            for at_s, data in chunks:
                if stop.wait(max(0.0, began + at_s - time.monotonic())):
                    return
                sink.write(data)

        feeder = threading.Thread(target=board, daemon=True)
        time.sleep(1.0)  # the reader has the port open
        camera.start()
        feeder.start()
        time.sleep(1.0)  # settled
        cpu0, wall0, images0 = time.process_time(), time.monotonic(), recorder.images
        time.sleep(seconds)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        images = recorder.images - images0
        stop.set()
        camera.stop()
        recorder.stop()
        sink.close()
        index = open_index(out)
        return {
            "pinned_to_core": core,
            "cpu_fraction_of_one_core": round(cpu / wall, 3),
            "images_per_s": round(images / wall, 1),
            "images_missed": recorder.images_missed,
            "attachment_poses": recorder.poses,
            "sensor_frames": recorder.reader.health().counters.frames,
            "file_complete": index.complete,
            "file_mb_per_s": round(index.size_bytes / 1e6 / (wall + 1.0), 2),
        }


def encoding_figures(images: list[bytes]) -> dict:
    """Per image: JSON+base64 in a zstd chunk (before) against protobuf (now)."""
    import zstandard

    from console.recording import encoding

    def timed(fn, repeats: int = 40) -> float:
        fn()
        began = time.perf_counter()
        for _ in range(repeats):
            fn()
        return (time.perf_counter() - began) / repeats * 1e3

    jpeg = images[0]

    def as_json() -> bytes:
        message = {
            "timestamp": {"sec": 1, "nsec": 2},
            "frame_id": "camera",
            "data": base64.b64encode(jpeg).decode(),
            "format": "jpeg",
        }
        return zstandard.compress(json.dumps(message).encode())

    def as_protobuf() -> bytes:
        return zstandard.compress(encoding.encode_image(1_000_000_002, jpeg, "camera"))

    stored_json, stored_protobuf = as_json(), as_protobuf()
    return {
        "jpeg_bytes": len(jpeg),
        "json_base64_bytes": len(json.dumps({"data": base64.b64encode(jpeg).decode()})),
        "json_base64_zstd_bytes": len(stored_json),
        "protobuf_bytes": len(encoding.encode_image(1, jpeg, "camera")),
        "protobuf_zstd_bytes": len(stored_protobuf),
        "json_base64_write_ms": round(timed(as_json), 3),
        "protobuf_write_ms": round(timed(as_protobuf), 3),
        "json_base64_read_ms": round(
            timed(
                lambda: encoding.image_jpeg(encoding.JSON, zstandard.decompress(stored_json, 2**24))
            ),
            3,
        ),
        "protobuf_read_ms": round(
            timed(
                lambda: encoding.image_jpeg(
                    encoding.PROTOBUF, zstandard.decompress(stored_protobuf, 2**24)
                )
            ),
            3,
        ),
    }


def _probe(kind: str, *args: str) -> dict:
    done = subprocess.run(
        [sys.executable, __file__, "--probe", kind, *args],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the {kind} probe failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure() -> dict:
    import console_startup

    images = camera_images()
    with tempfile.TemporaryDirectory() as folder:
        long_file = Path(folder) / "shift.mcap"
        written = write_long_recording(long_file, MINUTES * 60.0, images)
        short_file = Path(folder) / "short.mcap"
        baseline_minutes = min(BASELINE_MINUTES, MINUTES)
        short = write_long_recording(short_file, baseline_minutes * 60.0, images)
        os.sync()  # the writing's dirty pages on the disk first: they would slow what follows
        startup = console_startup.demo_start_to_first_frame_s(recording=long_file)
        # the same on the short file and on the shipped demo (8 MB, 640x360 images at 4 Hz), in
        # the same run: what length changes, and what "at once" is for the console here
        startup_short = console_startup.demo_start_to_first_frame_s(recording=short_file)
        shipped = console_startup.demo_start_to_first_frame_s()
        replay = _probe("replay", str(long_file))
        long_file.unlink()
        baseline = _probe("baseline", str(short_file))
        streamed_short = _probe("replay", str(short_file))
    recorder = _probe("recorder", str(RECORD_SECONDS))
    seek_ms = replay["seek_ms"]
    figures = {
        "minutes": MINUTES,
        "file_gb": round(written["bytes"] / 1e9, 2),
        "images": written["images"],
        "write_s": written["write_s"],
        "demo_start_to_first_frame_s": startup["demo_start_to_first_frame_s"],
        "demo_start_to_url_s": startup["demo_start_to_url_s"],
        "demo_peak_rss_mb": round(startup.get("demo_peak_rss_mb", float("nan")), 1),
        "short_file_demo_start_to_first_frame_s": startup_short["demo_start_to_first_frame_s"],
        "shipped_demo_start_to_first_frame_s": shipped["demo_start_to_first_frame_s"],
        "shipped_demo_peak_rss_mb": round(shipped.get("demo_peak_rss_mb", float("nan")), 1),
        "replay_open_to_first_image_s": replay["open_to_first_image_s"],
        "replay_peak_rss_mb": replay["peak_rss_mb"],
        "seek_median_ms": round(statistics.median(seek_ms), 1),
        "seek_max_ms": max(seek_ms),
        "seek_each_ms": seek_ms,
        "record_cpu_fraction_of_one_core": recorder["cpu_fraction_of_one_core"],
        "recorder": recorder,
        "encoding_per_image": encoding_figures(images),
        "baseline_minutes": baseline_minutes,
        "baseline_file_gb": round(short["bytes"] / 1e9, 3),
        "baseline_load_s": baseline["load_s"],
        "baseline_peak_rss_mb": baseline["peak_rss_mb"],
        "baseline_load_s_per_minute": round(baseline["load_s"] / baseline_minutes, 2),
        "streamed_short_peak_rss_mb": streamed_short["peak_rss_mb"],
        "streamed_short_open_to_first_image_s": streamed_short["open_to_first_image_s"],
    }
    figures["meets_issue15"] = {
        "first_frame_s": figures["demo_start_to_first_frame_s"] <= TARGETS["first_frame_s"],
        "peak_rss_mb": max(figures["demo_peak_rss_mb"], figures["replay_peak_rss_mb"])
        <= TARGETS["peak_rss_mb"],
        "seek_ms": figures["seek_max_ms"] <= TARGETS["seek_ms"],
        "record_cpu_fraction_of_one_core": figures["record_cpu_fraction_of_one_core"]
        <= TARGETS["record_cpu_fraction_of_one_core"],
        "recorder_missed_no_frame": recorder["images_missed"] == 0,
    }
    return figures


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--probe":
        kind, args = sys.argv[2], sys.argv[3:]
        probes = {
            "replay": lambda: probe_replay(Path(args[0])),
            "baseline": lambda: probe_baseline(Path(args[0])),
            "recorder": lambda: probe_recorder(float(args[0])),
        }
        print(json.dumps(probes[kind]()))
        return
    import contextlib

    with contextlib.redirect_stdout(sys.stderr):
        line = measure()
    print(json.dumps(line))


if __name__ == "__main__":
    main()
