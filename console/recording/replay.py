"""Play a recording back through the path live data takes: serial bytes into a pseudo-terminal that
a :class:`SerialReader` reads like the robot's port, camera frames through a camera source.

Nothing downstream can tell it from the robot. Speed, pause, seek and loop
act on one clock shared by both; a seek restarts the serial stream where it
lands, as a port reopened mid-stream would.
"""

from __future__ import annotations

import bisect
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from console.camera.sources import SourceState, ThreadedSource
from console.recording.session import Session, read_session
from console.sensors.pty import PtySink

SPEEDS = (0.25, 8.0, 0.25)  # slowest, fastest and the step between: what the controls offer


@dataclass(frozen=True)
class PlaybackCapabilities:
    """What a replay can do, for its controls (console.view.replay_controls)."""

    duration_s: float  # the recording's length: the seek range
    min_speed: float
    max_speed: float
    speed_step: float


class ReplayCamera(ThreadedSource):
    """The camera side of a replay: a camera source whose frames the replay publishes."""

    def _run(self, stop: threading.Event) -> None:
        stop.wait()  # frames come from the replay's thread

    def show(self, jpeg: bytes) -> None:
        # decoded by whoever needs the pixels (CameraFrame.image): the console's camera side decodes
        # in its own process, so the replay's thread does not take that time from the sensor tick
        self._publish(None, jpeg)

    def ended(self) -> None:
        self._set_state(SourceState.ENDED)


class Replay:
    """A recording playing in real time (times ``speed``): ``serial_url`` for a SerialReader,
    ``camera`` a source."""

    def __init__(
        self,
        path_or_session: Path | Session,
        link: Path,
        *,
        speed: float = 1.0,
        loop: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session = (
            path_or_session
            if isinstance(path_or_session, Session)
            else read_session(path_or_session)
        )
        start = self.session.start_ns
        self._serial = [((t - start) / 1e9, data) for t, data in self.session.serial]
        self._images = [((t - start) / 1e9, jpeg) for t, jpeg in self.session.images]
        self.duration_s = max(
            [0.0] + [t for t, _ in self._serial[-1:]] + [t for t, _ in self._images[-1:]]
        )
        self._sink = PtySink(link)
        self.serial_url = str(link)
        self._clock = clock
        self._lock = threading.Lock()
        self._speed, self._loop, self._paused = speed, loop, False
        # the running clock: ``clock`` less the time spent paused (see running_s)
        self._paused_total_s, self._paused_at = 0.0, 0.0
        self.camera = ReplayCamera("replay", self.running_s)
        # session time = origin_s + (wall - origin_wall) * speed
        self._origin_wall, self._origin_s = clock(), 0.0
        self._epoch = 0  # seeks and loops so far: each jump in session time starts a new change
        self._next_serial = self._next_image = 0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    # the controls, and the session clock (console.app.SessionClock)
    def position_s(self) -> float:
        with self._lock:
            return self._position_locked()

    def now_s(self) -> float:
        """The session's time: the position in the recording."""
        return self.position_s()

    @property
    def epoch(self) -> int:
        """Changes at every seek and loop: the session's time jumped."""
        return self._epoch

    def running_s(self) -> float:
        """The clock the replay's data is stamped and aged with: ``clock`` (time.monotonic), but
        standing still while paused.

        Its camera frames carry it, and the console's reader and ticks read
        it too (``SerialReader(clock=replay.running_s)``): a paused replay is
        the session frozen as it was, not a robot and a camera gone silent,
        and after the pause nothing is older than it was at the pause. Never
        paused, it is ``clock`` itself.
        """
        with self._lock:
            now = self._clock()
            held = self._paused_total_s + (now - self._paused_at if self._paused else 0.0)
            return now - held

    @property
    def capabilities(self) -> PlaybackCapabilities:
        return PlaybackCapabilities(self.duration_s, *SPEEDS)

    def _position_locked(self) -> float:
        if self._paused:
            return self._origin_s
        return self._origin_s + (self._clock() - self._origin_wall) * self._speed

    def _rebase(self, position_s: float) -> None:
        self._origin_s, self._origin_wall = position_s, self._clock()

    def pause(self) -> None:
        with self._lock:
            if self._paused:
                return
            self._rebase(self._position_locked())
            self._paused, self._paused_at = True, self._clock()

    def resume(self) -> None:
        with self._lock:
            if self._paused:
                self._paused_total_s += self._clock() - self._paused_at
            self._rebase(self._origin_s)
            self._paused = False
        self._wake.set()

    @property
    def paused(self) -> bool:
        return self._paused

    def set_speed(self, speed: float) -> None:
        low, high, _ = SPEEDS
        if not low <= speed <= high:  # NaN too
            raise ValueError(f"the replay plays {low:g} to {high:g} times real time, not {speed}")
        with self._lock:
            self._rebase(self._position_locked())
            self._speed = speed
        self._wake.set()

    @property
    def speed(self) -> float:
        return self._speed

    def seek(self, position_s: float) -> None:
        position_s = min(max(0.0, position_s), self.duration_s)
        with self._lock:
            self._rebase(position_s)
            self._epoch += 1
            # from the chunk before the position: the robot as it was there, also when paused
            after = bisect.bisect_left([t for t, _ in self._serial], position_s)
            self._next_serial = max(0, after - 1)
            self._next_image = max(
                0, bisect.bisect_right([t for t, _ in self._images], position_s) - 1
            )
        self._wake.set()

    # the thread
    def start(self) -> Replay:
        self.camera.start()
        with self._lock:
            self._rebase(self._origin_s)
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.camera.stop()
        self._sink.close()

    def __enter__(self) -> Replay:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                now = self._position_locked()
                serial, image = self._next_serial, self._next_image
                due = []
                while serial < len(self._serial) and self._serial[serial][0] <= now:
                    due.append(self._serial[serial][1])
                    serial += 1
                shown = None
                while image < len(self._images) and self._images[image][0] <= now:
                    shown = self._images[image][1]
                    image += 1
                self._next_serial, self._next_image = serial, image
                at_end = serial >= len(self._serial) and image >= len(self._images)
                upcoming = [self._serial[serial][0]] if serial < len(self._serial) else []
                upcoming += [self._images[image][0]] if image < len(self._images) else []
                paused, speed = self._paused, self._speed
            if due:
                self._sink.write(b"".join(due))
            if shown is not None:
                self.camera.show(shown)
            if at_end:
                if self._loop:
                    self.seek(0.0)
                    continue
                self.camera.ended()
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            wait = (
                0.05
                if paused or not upcoming
                else min(0.05, max(0.0, (min(upcoming) - now) / speed))
            )
            self._wake.wait(wait)
            self._wake.clear()
