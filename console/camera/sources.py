"""Camera sources behind one interface: OpenCV capture (device, video file, RTSP URL), and the
threaded base any source builds on (a recording's frames, console.recording.replay).

Each runs on a thread of its own, so a camera that takes seconds to open or
stops delivering never blocks the caller; ``latest()`` and ``health()`` are
snapshots any thread may take. A source says what is wrong in ``health()``:
opening, streaming, stalled (no new frame for a while), failed (with the
reason; live sources retry with backoff) or ended (a file played out), as a
:class:`SourceState` and, where there is one, the reason apart.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

log = logging.getLogger(__name__)

STALL_AFTER_S = 1.0  # no new frame for this long: stalled
FIRST_FRAME_S = 10.0  # opened, but no first frame for this long: failed
BACKOFF_S = (0.5, 5.0)


@dataclass(frozen=True)
class CameraFrame:
    # BGR; None when only ``jpeg`` holds it (decoded on first use of ``image``)
    pixels: np.ndarray | None
    received_s: float  # the source's clock (time.monotonic) when it arrived
    index: int  # 0, 1, 2, ... per source
    # the compressed image as it came, where it came compressed (a recording)
    jpeg: bytes | None = None
    # when it was taken (the same clock), where the source knows it (the simulated robot's
    # camera); else it is taken to be when it arrived
    captured_s: float | None = None

    @property
    def taken_s(self) -> float:
        return self.received_s if self.captured_s is None else self.captured_s

    @functools.cached_property
    def image(self) -> np.ndarray:
        """BGR. A recording's frame is decoded only here: the console's camera side takes the JPEG
        as it is."""
        if self.pixels is not None:
            return self.pixels
        image = cv2.imdecode(np.frombuffer(self.jpeg, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"frame {self.index} is not a readable JPEG")
        return image


class SourceState(StrEnum):
    OPENING = "opening"
    STREAMING = "streaming"
    STALLED = "stalled"  # no new frame for STALL_AFTER_S
    FAILED = "failed"  # with the reason; a live source retries with backoff
    ENDED = "ended"  # a file or recording played out


@dataclass(frozen=True)
class SourceHealth:
    name: str
    state: SourceState
    frames: int
    last_frame_age_s: float | None
    reason: str | None = None  # why it failed

    def __str__(self) -> str:
        """As the panel and the log say it: "failed: <why>", "streaming", ..."""
        return self.state if self.reason is None else f"{self.state}: {self.reason}"


class CameraSource(Protocol):
    name: str

    def start(self) -> CameraSource: ...
    def stop(self) -> None: ...
    def latest(self) -> CameraFrame | None: ...
    def health(self) -> SourceHealth: ...


def new_frames(source: CameraSource, stop: threading.Event, poll_s: float) -> Iterator[CameraFrame]:
    """Each frame the source publishes, once, until ``stop`` is set (a consumer slower than the
    camera gets the newest frame when it comes back, never a queue of old ones)."""
    last = -1
    while not stop.wait(poll_s):
        frame = source.latest()
        if frame is not None and frame.index != last:
            last = frame.index
            yield frame


class ThreadedSource:
    """What every source shares: its own thread (``_run``), the latest frame and the state."""

    def __init__(self, name: str, clock: Callable[[], float]) -> None:
        self.name = name
        self._clock = clock
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: CameraFrame | None = None
        self._frames = 0
        self._state, self._reason = SourceState.OPENING, None
        self._started_s = clock()

    def start(self):
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError(
                f"camera {self.name} is still running (a read that does not return?)"
            )
        # each run its own: a thread left blocked cannot be revived by a restart
        self._stop = threading.Event()
        self._started_s = self._clock()
        self._thread = threading.Thread(
            target=self._guarded, args=(self._stop,), name=f"camera {self.name}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def __enter__(self):
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def latest(self) -> CameraFrame | None:
        with self._lock:
            return self._latest

    def health(self) -> SourceHealth:
        now = self._clock()
        with self._lock:
            age = None if self._latest is None else now - self._latest.received_s
            state, reason = self._state, self._reason
        if state is SourceState.STREAMING and age is not None and age > STALL_AFTER_S:
            state = SourceState.STALLED
        elif state is SourceState.OPENING and now - self._started_s > FIRST_FRAME_S:
            state, reason = SourceState.FAILED, f"no frame within {FIRST_FRAME_S:.0f} s of opening"
        return SourceHealth(self.name, state, self._frames, age, reason)

    def _publish(
        self, image: np.ndarray | None, jpeg: bytes | None = None, captured_s: float | None = None
    ) -> None:
        with self._lock:
            self._latest = CameraFrame(image, self._clock(), self._frames, jpeg, captured_s)
            self._frames += 1
            self._state, self._reason = SourceState.STREAMING, None

    def _set_state(self, state: SourceState, reason: str | None = None) -> None:
        with self._lock:
            changed = (state, reason) != (self._state, self._reason)
            self._state, self._reason = state, reason
        if changed:
            said = state if reason is None else f"{state}: {reason}"
            healthy = state in (SourceState.STREAMING, SourceState.ENDED)
            (log.info if healthy else log.warning)("camera %s: %s", self.name, said)

    def _guarded(self, stop: threading.Event) -> None:
        try:
            self._run(stop)
        except Exception as exc:  # a bug shows as a failed camera, never as a frozen one
            log.exception("camera %s stopped", self.name)
            self._set_state(SourceState.FAILED, f"{type(exc).__name__}: {exc}")

    def _run(self, stop: threading.Event) -> None:
        raise NotImplementedError


class CaptureSource(ThreadedSource):
    """cv2.VideoCapture on a device index (int), a video file, or a stream URL (rtsp://, http://).

    A file plays at its own frame rate and ends; a device or URL that fails
    or stops delivering is reopened with backoff.
    """

    def __init__(self, spec: int | str, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(str(spec), clock)
        self._spec = spec
        # a path, but not a device node (/dev/video0 is a camera that may come back)
        self._is_file = isinstance(spec, str) and "://" not in spec and not spec.startswith("/dev/")

    def _run(self, stop: threading.Event) -> None:
        wait = BACKOFF_S[0]
        while not stop.is_set():
            if self._is_file and not Path(self._spec).is_file():
                self._set_state(SourceState.FAILED, f"no such video file {self._spec}")
                return
            capture = cv2.VideoCapture(self._spec)
            if not capture.isOpened():
                capture.release()
                self._set_state(SourceState.FAILED, f"cannot open camera {self._spec}")
                if self._is_file:
                    return
                stop.wait(wait)
                wait = min(2 * wait, BACKOFF_S[1])
                continue
            period = (
                1.0 / capture.get(cv2.CAP_PROP_FPS)
                if self._is_file and capture.get(cv2.CAP_PROP_FPS) > 0
                else 0.0
            )
            got_any = False
            while not stop.is_set():
                started = self._clock()
                ok, image = capture.read()
                if not ok or image is None:
                    break
                got_any = True
                self._publish(image)
                if period:
                    stop.wait(max(0.0, period - (self._clock() - started)))
            capture.release()
            if self._is_file:
                if not stop.is_set():
                    if got_any:
                        self._set_state(SourceState.ENDED)
                    else:
                        self._set_state(SourceState.FAILED, f"{self._spec} holds no readable frame")
                return
            self._set_state(SourceState.FAILED, f"camera {self._spec} stopped delivering frames")
            if got_any:
                wait = BACKOFF_S[0]
            stop.wait(wait)
            wait = min(2 * wait, BACKOFF_S[1])
