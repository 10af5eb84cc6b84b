"""Camera sources: a video file through OpenCV's capture, a source's stall, and the states when
they fail."""

import time

import cv2
import numpy as np
import pytest
from waiting import wait_for

from console.camera import sources
from console.camera.sources import STALL_AFTER_S, CaptureSource, SourceState, ThreadedSource


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (320, 240))
    assert writer.isOpened(), "OpenCV cannot write MJPG here"
    for i in range(20):
        writer.write(np.full((240, 320, 3), 10 * i, np.uint8))
    writer.release()
    return path


def test_video_file_plays_at_its_rate_then_ends(video):
    with CaptureSource(str(video)) as source:
        assert wait_for(lambda: source.health().state is SourceState.STREAMING)
        frame = source.latest()
        assert frame.image.shape == (240, 320, 3) and frame.index >= 0
        time.sleep(0.2)
        assert 2 <= source.health().frames < 20  # 25 frames/s, not as fast as it can decode
        assert wait_for(lambda: source.health().state is SourceState.ENDED, timeout_s=3.0)
        assert source.health().frames == 20 and source.health().reason is None


def test_a_camera_that_cannot_open_says_so_and_does_not_hang():
    started = time.monotonic()
    with CaptureSource("/no/such/video.avi") as missing, CaptureSource(99) as device:
        assert wait_for(
            lambda: str(missing.health()) == "failed: no such video file /no/such/video.avi"
        )
        assert wait_for(lambda: device.health().reason == "cannot open camera 99")
        assert device.health().state is SourceState.FAILED
        assert missing.latest() is None and device.health().last_frame_age_s is None
    assert time.monotonic() - started < 5.0


class Scheduled(ThreadedSource):
    """Frames at given times after the start (a gap in them is a stall), then the end."""

    def __init__(self, frames):
        super().__init__("scheduled", time.monotonic)
        self._scheduled = frames

    def _run(self, stop):
        start = time.monotonic()
        for at_s, image in self._scheduled:
            if stop.wait(max(0.0, start + at_s - time.monotonic())):
                return
            self._publish(image)
        self._set_state(SourceState.ENDED)


def test_a_source_that_stalls_says_so_and_keeps_its_last_frame():
    frames = [
        (0.0, np.zeros((10, 10, 3), np.uint8)),
        (0.05, np.ones((10, 10, 3), np.uint8)),
        (0.05 + STALL_AFTER_S + 0.5, np.full((10, 10, 3), 2, np.uint8)),
    ]
    with Scheduled(frames) as source:
        assert wait_for(lambda: source.health().frames == 2)
        assert wait_for(lambda: source.health().state is SourceState.STALLED, timeout_s=3.0)
        # the old frame is still the latest: its age says how old
        assert source.latest().image[0, 0, 0] == 1
        assert source.health().last_frame_age_s > STALL_AFTER_S
        assert wait_for(lambda: source.health().state is SourceState.ENDED, timeout_s=3.0)
        assert source.latest().image[0, 0, 0] == 2


def test_a_device_path_is_retried_and_a_silent_source_fails(monkeypatch):
    # a device node, not a file: it may be plugged in later
    with CaptureSource("/dev/video9") as device:
        assert wait_for(lambda: str(device.health()) == "failed: cannot open camera /dev/video9")
        with pytest.raises(RuntimeError, match="still running"):
            device.start()

    class Silent(ThreadedSource):
        def _run(self, stop):
            stop.wait(10.0)  # opened, but never a frame (a stream that does not start)

    monkeypatch.setattr(sources, "FIRST_FRAME_S", 0.2)
    with Silent("rtsp://nowhere", time.monotonic) as silent:
        assert silent.health().state is SourceState.OPENING
        assert wait_for(lambda: silent.health().state is SourceState.FAILED)
        assert silent.health().reason.startswith("no frame within")
