"""Play a recording back through the path live data takes: serial bytes into a pseudo-terminal that
a :class:`SerialReader` reads like the robot's port, camera frames through a camera source.

Nothing downstream can tell it from the robot. Speed, pause, seek and loop
act on one clock shared by both; a seek restarts the serial stream where it
lands, as a port reopened mid-stream would.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from console.camera.sources import SourceState, ThreadedSource
from console.recording import encoding, schemas
from console.recording.index import Item, RecordingIndex, messages, open_index
from console.sensors.pty import PtySink

log = logging.getLogger(__name__)

SPEEDS = (0.25, 8.0, 0.25)  # slowest, fastest and the step between: what the controls offer
# Read-ahead: at most this many bytes of decoded payloads wait to be played (about 4 s of a
# 30 Hz 1280x720 camera at 1x, half a second at 8x): what bounds memory, whatever the length.
READ_AHEAD_BYTES = 32 * 1024 * 1024
# A seek reads from this much before its position: the serial chunk and the image current
# there are played at once (the robot and the camera as they were, also when paused).
SEEK_LOOKBACK_S = 1.0
PLAYED = (schemas.SERIAL, schemas.IMAGE)
# an image's stamp up to this far before its log time is its camera's lag (derive.HISTORY_S)
MAX_TAKEN_LAG_S = 2.0


@dataclass(frozen=True)
class PlaybackCapabilities:
    """What a replay can do, for its controls (console.view.replay_controls)."""

    duration_s: float  # the recording's length: the seek range
    min_speed: float
    max_speed: float
    speed_step: float
    # where a file the recorder never finished ends (None: finished): it plays up to there
    cut_off_at_s: float | None = None


@dataclass(frozen=True)
class _Entry:
    at_s: float  # session time: since the recording's first message
    is_image: bool
    payload: bytes  # serial bytes, or a JPEG
    # an image's lag: taken this long (session s) before it was logged (its stamp), 0 unknown
    taken_lag_s: float = 0.0


class _ReadAhead:
    """The played topics from ``position_s`` on, read and decoded on a thread of its own, at most
    READ_AHEAD_BYTES ahead of what was taken. It opens with the serial chunk before the position
    and the image at or before it (SEEK_LOOKBACK_S back at most): what a seek shows at once."""

    def __init__(
        self,
        index: RecordingIndex,
        position_s: float,
        wake: Callable[[], None],
        limit_bytes: int = READ_AHEAD_BYTES,
    ) -> None:
        self._index, self._position_s, self._wake = index, position_s, wake
        self._limit_bytes = limit_bytes
        self._entries: collections.deque[_Entry] = collections.deque()
        self._bytes = 0
        self._room = threading.Condition()
        self._cancelled = self._done = False
        self.skipped = 0  # messages that could not be decoded (each logged)
        self._thread = threading.Thread(target=self._run, name="replay read-ahead", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        start_ns = self._index.start_ns
        from_ns = start_ns + int(max(0.0, self._position_s - SEEK_LOOKBACK_S) * 1e9)
        before: dict[bool, _Entry] = {}  # the last serial chunk, and image, before the position
        primed = False
        try:
            with self._index.path.open("rb") as f:
                for item in messages(f, self._index, PLAYED, from_ns):
                    entry = self._decode(item, start_ns)
                    if entry is None:
                        continue
                    if not primed:
                        if entry.at_s < self._position_s or (
                            entry.is_image and entry.at_s <= self._position_s
                        ):
                            before[entry.is_image] = entry
                            continue
                        primed = True
                        if not self._put_all(before):
                            return
                    if not self._put(entry):
                        return
                if not primed:
                    self._put_all(before)
        except (OSError, ValueError, EOFError) as exc:  # the file went or changed under the replay
            log.error("replay of %s: cannot read on: %s", self._index.path, exc)
        finally:
            with self._room:
                self._done = True
            self._wake()

    def _decode(self, item: Item, start_ns: int) -> _Entry | None:
        is_image = item.topic == schemas.IMAGE
        try:
            payload = (
                encoding.image_jpeg(item.encoding, item.data)
                if is_image
                else encoding.serial_bytes(item.encoding, item.data)
            )
        except ValueError as exc:
            self.skipped += 1
            log.warning(
                "replay: the %s message at %d ns is unreadable: %s",
                item.topic,
                item.log_time_ns,
                exc,
            )
            return None
        lag_s = 0.0
        if is_image:
            try:
                taken_ns = encoding.image_taken_ns(item.encoding, item.data)
            except ValueError:
                taken_ns = None
            if taken_ns is not None:
                lag_s = (item.log_time_ns - taken_ns) / 1e9
                # a stamp on another clock (a bag's sim time, say) is not a camera's lag
                lag_s = lag_s if 0.0 <= lag_s <= MAX_TAKEN_LAG_S else 0.0
        return _Entry((item.log_time_ns - start_ns) / 1e9, is_image, payload, lag_s)

    def _put_all(self, held: dict[bool, _Entry]) -> bool:
        return all(self._put(e) for e in sorted(held.values(), key=lambda e: e.at_s))

    def _put(self, entry: _Entry) -> bool:
        """False: cancelled (a seek or a stop came)."""
        with self._room:
            while self._bytes > self._limit_bytes and not self._cancelled:
                self._room.wait(0.5)
            if self._cancelled:
                return False
            was_empty = not self._entries
            self._entries.append(entry)
            self._bytes += len(entry.payload)
        if was_empty:
            self._wake()
        return True

    def peek(self) -> _Entry | None:
        """The next entry, where it is read already (never waits)."""
        with self._room:
            return self._entries[0] if self._entries else None

    def pop(self) -> _Entry:
        with self._room:
            entry = self._entries.popleft()
            self._bytes -= len(entry.payload)
            self._room.notify()
            return entry

    @property
    def exhausted(self) -> bool:
        """Read to the end, and all of it taken."""
        with self._room:
            return self._done and not self._entries

    @property
    def buffered_bytes(self) -> int:
        return self._bytes

    def cancel(self) -> None:
        with self._room:
            self._cancelled = True
            self._entries.clear()
            self._bytes = 0
            self._room.notify_all()


class ReplayCamera(ThreadedSource):
    """The camera side of a replay: a camera source whose frames the replay publishes."""

    def _run(self, stop: threading.Event) -> None:
        stop.wait()  # frames come from the replay's thread

    def show(self, jpeg: bytes, taken_lag_s: float = 0.0) -> None:
        """An image, taken ``taken_lag_s`` (s of the console's clock) before now: the console
        works it out with the joints of then, as it did live."""
        # decoded by whoever needs the pixels (CameraFrame.image): the console's camera side decodes
        # in its own process, so the replay's thread does not take that time from the sensor tick
        captured_s = self._clock() - taken_lag_s if taken_lag_s > 0.0 else None
        self._publish(None, jpeg, captured_s=captured_s)

    def ended(self) -> None:
        self._set_state(SourceState.ENDED)


class Replay:
    """A recording playing in real time (times ``speed``) from its file: ``serial_url`` for a
    SerialReader, ``camera`` a source.

    It reads only the chunks it plays, a bounded read-ahead at a time
    (:class:`_ReadAhead`), so it starts at once and its memory does not grow
    with the file; a seek starts a new read-ahead through the file's index.
    ``index`` may be given where the caller opened it already (RecordingError,
    OSError: console.recording.index.open_index).
    """

    def __init__(
        self,
        path: Path,
        link: Path,
        *,
        speed: float = 1.0,
        loop: bool = False,
        clock: Callable[[], float] = time.monotonic,
        index: RecordingIndex | None = None,
        read_ahead_bytes: int = READ_AHEAD_BYTES,
    ) -> None:
        self.index = index if index is not None else open_index(path)
        self._read_ahead_bytes = read_ahead_bytes
        self.duration_s = max(0.0, self.index.duration_s)
        cut = self.index.cut
        self.cut_off_at_s = (
            None
            if cut is None
            else max(
                0.0, ((cut.last_message_ns or self.index.start_ns) - self.index.start_ns) / 1e9
            )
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
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._feed: _ReadAhead | None = None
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
        return PlaybackCapabilities(self.duration_s, *SPEEDS, cut_off_at_s=self.cut_off_at_s)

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
            self._restart_feed(position_s)
        self._wake.set()

    def _restart_feed(self, position_s: float) -> None:
        if self._feed is not None:
            self._feed.cancel()
        self._feed = _ReadAhead(self.index, position_s, self._wake.set, self._read_ahead_bytes)

    @property
    def read_ahead_bytes(self) -> int:
        """What the read-ahead holds now (bounded by ``read_ahead_bytes``, plus one message)."""
        feed = self._feed
        return 0 if feed is None else feed.buffered_bytes

    # the thread
    def start(self) -> Replay:
        self.camera.start()
        with self._lock:
            self._rebase(self._origin_s)
            if self._feed is None:
                self._restart_feed(self._origin_s)
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._feed is not None:
            self._feed.cancel()
        self.camera.stop()
        self._sink.close()

    def __enter__(self) -> Replay:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def _run(self) -> None:
        played = False  # anything played since the last loop: a file with nothing does not spin
        while not self._stop.is_set():
            with self._lock:
                now = self._position_locked()
                feed = self._feed
                due, shown = [], None
                while (entry := feed.peek()) is not None and entry.at_s <= now:
                    feed.pop()
                    if entry.is_image:
                        shown = entry
                    else:
                        due.append(entry.payload)
                upcoming = entry.at_s if entry is not None else None
                at_end = entry is None and feed.exhausted
                paused, speed = self._paused, self._speed
            if due:
                self._sink.write(b"".join(due))
            if shown is not None:
                self.camera.show(shown.payload, shown.taken_lag_s / speed)
            played = played or bool(due) or shown is not None
            if at_end:
                if self._loop and played:
                    self.seek(0.0)
                    played = False
                    continue
                self.camera.ended()
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            wait = (
                0.05
                if paused or upcoming is None  # paused, or the read-ahead is still reading
                else min(0.05, max(0.0, (upcoming - now) / speed))
            )
            self._wake.wait(wait)
            self._wake.clear()
