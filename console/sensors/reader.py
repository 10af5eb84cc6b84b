"""The serial link to the robot: read the sensor stream off the caller's thread, reconnect, report
health.

Built on pyserial's ``serial_for_url``: a device path, ``socket://`` (a
serial server's raw TCP port), ``hwgrep://`` (a device found by its name) and
``loop://`` (tests) work. The reader only ever reads: nothing is written to
the port. ``rfc2217://`` is refused: the protocol itself sends telnet option
negotiation (the port settings) to the terminal server, towards the robot's
side, and the console sends nothing there; ``spy://`` and ``alt://`` wrap
the above and add nothing a station needs. The latest joint state and the link's health are
published as immutable snapshots that any thread may take at any time.
"""

from __future__ import annotations

import bisect
import collections
import logging
import os
import select
import stat
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import serial

from console.core.sensing import JointEstimator, JointState
from console.sensors.source import LinkHealth, LinkState, SensorReading
from console.sensors.wire import DELIMITER, FrameParser, LinkCounters

log = logging.getLogger(__name__)

RATE_WINDOW_S = 2.0  # the frame rate shown is over this much recent time
BACKOFF_S = (0.1, 2.0)  # first and longest wait between reconnection attempts
READ_TIMEOUT_S = 0.05
# after restart_counts, the first break in the stream within this many frames is its new start
REBASE_FRAMES = 50
READ_BLOCK_BYTES = 65536  # at most per read: far more than a 100 Hz link delivers in a tick
# how long a read that ends inside a frame waits for the rest of it (read_chunk): five frames'
# transmission time at 115200 baud, well under the 0.5 s after which data is stale
FRAME_GATHER_S = 0.02
# arrivals kept for arrivals_after: well over the readings of one slow tick at 100 Hz
PUBLISHED_KEPT = 64
# the readings kept for reading_at: the camera's latency at most (a frame is worked out with the
# joints of its moment), 3 s of the link at 100 Hz
HISTORY_KEPT = 300


class PortError(ValueError):
    """A serial URL that can never work (unknown protocol, malformed)."""


# pyserial URL schemes the console opens: none of them sends a byte when only read
READ_ONLY_SCHEMES = ("socket", "hwgrep", "loop")


def _check_device_path(path: str) -> None:
    """A path that is there but cannot be a serial port is a wrong argument, refused at once (a
    device not there yet may be retried: the robot may be switched on later): a regular file or
    a folder, or a character device that Linux files under another class than tty (/dev/null is
    'mem'). A device Linux does not list (a pseudo-terminal) is let through."""
    try:
        st = os.stat(path)
    except OSError:
        return  # not there (yet): the reader retries and says so
    if not stat.S_ISCHR(st.st_mode):
        kind = "folder" if stat.S_ISDIR(st.st_mode) else "file, not a device"
        raise PortError(f"not a serial port: {path!r} is a {kind}")
    subsystem = Path(f"/sys/dev/char/{os.major(st.st_rdev)}:{os.minor(st.st_rdev)}/subsystem")
    if subsystem.exists():
        name = subsystem.resolve().name
        if name != "tty":
            raise PortError(f"not a serial port: {path!r} is a {name} device, not a tty")


def check_url(url: str) -> None:
    """Raise :class:`PortError` with a clear message for a URL that can never work, or one
    whose protocol would send bytes towards the robot."""
    scheme = url.split("://", 1)[0].lower() if "://" in url else None
    if scheme == "rfc2217":
        raise PortError(
            f"not opened: {url!r}: RFC 2217 negotiates the port's settings with the terminal "
            "server, sending bytes towards the robot, and this console sends nothing there; "
            "use the server's raw TCP port: socket://host:port"
        )
    if scheme is None:
        _check_device_path(url)
    if scheme is not None and scheme not in READ_ONLY_SCHEMES:
        opens = ", ".join(s + "://" for s in READ_ONLY_SCHEMES)
        raise PortError(
            f"not a serial port or URL: {url!r} (this console opens a device path, or {opens})"
        )
    try:
        port = serial.serial_for_url(url, do_not_open=True)
        # do_not_open skips the protocol's own URL parsing (socket://host:port etc.): run it now
        if "://" in url and hasattr(port, "from_url"):
            port.from_url(url)
    except Exception as exc:  # pyserial's URL parsers raise ValueError, TypeError, even KeyError
        hint = " (expected socket://host:port)" if url.startswith("socket://") else f" ({exc})"
        raise PortError(f"not a serial port or URL: {url!r}{hint}") from None


def open_port(url: str, baudrate: int) -> serial.SerialBase:
    """Open for reading; raises serial.SerialException with the OS's reason.

    A socket is opened non-blocking: its ``in_waiting`` says only 0 or 1, so
    ``read_chunk`` waits for it with select and then takes all that is there.
    """
    timeout = 0 if url.lower().startswith("socket://") else READ_TIMEOUT_S
    return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)


def read_chunk(port: serial.SerialBase) -> bytes:
    """What the port holds now, gathered to the end of the frame it is in where the stream
    gives it within FRAME_GATHER_S (b"" after READ_TIMEOUT_S with nothing): a device says how
    much waits; a socket (opened non-blocking) is waited for, then read up to READ_BLOCK_BYTES.

    One read is one recorded message: a device's first byte of a frame arrives alone (a pty
    gave reads of 1, 47, 1, 47 ... bytes) and a serial server may send a frame in pieces (8-byte
    segments gave six messages a frame), so a read that ends inside a frame waits for the rest
    of it, which a live link delivers within a frame's transmission time (4 ms at 115200 baud)
    and which the frame's parsing waits for anyway. A read that ends with a frame's delimiter
    is given at once: nothing waits on the next frame. A port that fails after part of a frame
    still gives that part; the next read says the port is gone.
    """
    if port.timeout == 0:
        ready, _, _ = select.select([port], [], [], READ_TIMEOUT_S)
        if not ready:
            return b""
        # select said readable: a read with nothing is the far end gone (pyserial raises)
        data = port.read(READ_BLOCK_BYTES)
        deadline = time.monotonic() + FRAME_GATHER_S
        while not data.endswith(DELIMITER):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([port], [], [], left)[0]:
                break
            try:
                data += port.read(READ_BLOCK_BYTES)
            except (serial.SerialException, OSError):
                break
        return data
    data = port.read(max(1, port.in_waiting))
    deadline = time.monotonic() + FRAME_GATHER_S
    try:
        while data and not data.endswith(DELIMITER) and time.monotonic() < deadline:
            # pyserial's read waits for the next byte (at most the port's READ_TIMEOUT_S), then
            # whatever has come behind it
            more = port.read(max(1, port.in_waiting))
            if not more:
                break
            data += more
    except (serial.SerialException, OSError):
        pass
    return data


class SerialReader:
    """The live :class:`~console.sensors.source.SensorSource`: reads frames on a thread of its
    own; ``latest()`` and ``health()`` are safe from any thread."""

    def __init__(
        self,
        url: str,
        estimator: JointEstimator,
        *,
        baudrate: int = 115200,
        clock: Callable[[], float] = time.monotonic,
        on_reading: Callable[[SensorReading], None] | None = None,
        on_bytes: Callable[[float, bytes], None] | None = None,
    ) -> None:
        check_url(url)
        self.url = url
        self._estimator = estimator
        self._baudrate = baudrate
        self._clock = clock
        self._on_reading = on_reading
        # every chunk as the port delivered it, with its arrival time (the recorder's)
        self._on_bytes = on_bytes
        self._parser = FrameParser()
        self._count_afresh = threading.Event()  # set by restart_counts, done on the reader's thread
        self._lock = threading.Lock()
        # a consumer can tick on each frame, not poll
        self._new_reading = threading.Condition(self._lock)
        self._published = 0  # readings published so far
        # (count, arrival) of the latest publishes: a consumer that skipped some can tell when each
        # came
        self._published_at: collections.deque[tuple[int, float]] = collections.deque(
            maxlen=PUBLISHED_KEPT
        )
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: tuple[JointState, float] | None = None
        self._history: collections.deque[tuple[float, JointState]] = collections.deque(
            maxlen=HISTORY_KEPT
        )
        self._arrivals: collections.deque[float] = collections.deque()
        self._state: LinkState = LinkState.CONNECTING
        self._reason: str | None = None
        self._reconnects = 0
        self._counters = LinkCounters()
        self._rate_since: float | None = None  # when frames began arriving on this connection
        self._crash: str | None = None

    def start(self) -> SerialReader:
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"serial {self.url}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> bool:
        """Stop reading; True once the thread has ended (False: it is still stuck in an open or
        read)."""
        self._stop.set()
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("sensor link %s: reader did not stop within %.1f s", self.url, timeout_s)
            return False
        return True

    def __enter__(self) -> SerialReader:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def latest(self) -> SensorReading | None:
        with self._lock:
            if self._latest is None:
                return None
            joints, received = self._latest
        return SensorReading(joints, received, self._clock() - received)

    def reading_at(self, time_s: float) -> SensorReading | None:
        with self._lock:
            history = list(self._history)
        if not history:
            return None
        times = [at for at, _ in history]
        i = bisect.bisect_left(times, time_s)
        # the nearer of the readings either side of time_s
        near = min(
            (j for j in (i - 1, i) if 0 <= j < len(history)),
            key=lambda j: abs(times[j] - time_s),
        )
        received, joints = history[near]
        return SensorReading(joints, received, time_s - received)

    def wait_for_reading(self, after: int, timeout_s: float) -> int:
        """Block until more than ``after`` readings have been published, or ``timeout_s`` passes.

        Returns the count now: pass it back as ``after`` to wait for the next.
        A consumer slower than the link skips to the latest reading (no backlog).
        """
        with self._new_reading:
            self._new_reading.wait_for(lambda: self._published > after, timeout_s)
            return self._published

    def restart_counts(self) -> None:
        """The stream starts afresh (a replay sought or looped): count its frames, the corrupt
        and the dropped ones from zero, and do not count the jump itself as frames dropped."""
        self._count_afresh.set()

    def arrivals_after(self, after: int, upto: int | None = None) -> list[float]:
        """When each reading published after the first ``after`` (and up to the first ``upto``)
        arrived (the reader's clock), oldest first; the latest PUBLISHED_KEPT at most. A consumer
        that skipped to the newest reading learns what it skipped."""
        with self._lock:
            return [
                at
                for count, at in self._published_at
                if count > after and (upto is None or count <= upto)
            ]

    def health(self) -> LinkHealth:
        now = self._clock()
        with self._lock:
            self._trim(now)
            # over the window, or over the time since frames began arriving if that is shorter
            span = (
                min(RATE_WINDOW_S, now - self._rate_since) if self._rate_since is not None else 0.0
            )
            rate = len(self._arrivals) / span if span > 0.2 else 0.0
            age = None if self._latest is None else now - self._latest[1]
            state, reason = self._state, self._reason
            if self._thread is not None and not self._thread.is_alive() and not self._stop.is_set():
                state, reason = LinkState.STOPPED, self._crash or "unknown error"
            return LinkHealth(
                self.url, state, reason, rate, age, replace(self._counters), self._reconnects
            )

    def _trim(self, now: float) -> None:
        while self._arrivals and self._arrivals[0] < now - RATE_WINDOW_S:
            self._arrivals.popleft()

    def _set_state(self, state: LinkState, reason: str | None = None, said: bool = False) -> None:
        """The link's state; logged when it changes (``said``: the caller logs it itself)."""
        with self._lock:
            changed = (state, reason) != (self._state, self._reason)
            self._state, self._reason = state, reason
        if changed and not said:
            said = state if reason is None else f"{state}: {reason}"
            level = log.info if state is LinkState.CONNECTED else log.warning
            level("sensor link %s: %s", self.url, said)

    def _run(self) -> None:
        try:
            self._connect_loop()
        except Exception as exc:
            # a bug must show as a stopped link, never as a live one going quiet
            self._crash = f"{type(exc).__name__}: {exc}"
            log.exception("sensor link %s: reader stopped", self.url)
            self._set_state(LinkState.STOPPED, self._crash)

    def _connect_loop(self) -> None:
        wait = BACKOFF_S[0]
        first = True
        while not self._stop.is_set():
            try:
                port = open_port(self.url, self._baudrate)
            except (serial.SerialException, OSError, ValueError) as exc:
                # a port not there yet (the robot switched on later) is retried, and each try
                # is said: a log that goes quiet reads as a link that is fine
                self._set_state(LinkState.DISCONNECTED, str(exc), said=True)
                log.warning(
                    "sensor link %s: cannot open: %s; trying again in %.1f s", self.url, exc, wait
                )
                self._stop.wait(wait)
                wait = min(2 * wait, BACKOFF_S[1])
                continue
            if not first:
                with self._lock:
                    self._reconnects += 1
            first = False
            self._parser.restart_stream()
            with self._lock:
                self._rate_since = None
                self._arrivals.clear()
            self._set_state(LinkState.CONNECTED)
            try:
                if self._read_until_stopped(port):
                    wait = BACKOFF_S[0]  # frames came: the next outage starts the backoff afresh
            except (serial.SerialException, OSError) as exc:
                self._set_state(LinkState.DISCONNECTED, str(exc))
            finally:
                port.close()
            # a port that opens and fails at once must not be reopened in a tight loop
            self._stop.wait(wait)
            wait = min(2 * wait, BACKOFF_S[1])

    def _read_until_stopped(self, port: serial.SerialBase) -> bool:
        """Read until stopped or the port fails (raises); True if any frame was accepted."""
        got_frames = False
        while not self._stop.is_set():
            data = read_chunk(port)
            if not data:
                continue
            now = self._clock()
            if self._on_bytes is not None:
                try:
                    self._on_bytes(now, data)
                except Exception:
                    log.exception("sensor link %s: on_bytes callback failed", self.url)
            if self._count_afresh.is_set():
                self._count_afresh.clear()
                # no sequence to continue, no counts, no buffer; the old stream's last bytes
                # may still come before the new one: that one break is no drop or restart
                self._parser = FrameParser(rebase_within=REBASE_FRAMES)
            frames = self._parser.feed(data, now)
            latest = None
            states = []
            for frame in frames:
                try:
                    latest = self._estimator.estimate(frame)
                    states.append(latest)
                except Exception:  # one odd frame must not end the link
                    log.exception(
                        "sensor link %s: frame %d could not be converted", self.url, frame.sequence
                    )
            with self._lock:
                self._counters = replace(self._parser.counters)
                if latest is not None:
                    self._latest = (latest, now)
                    self._history.append((now, latest))
                    self._published += 1
                    self._published_at.append((self._published, now))
                    self._new_reading.notify_all()
                    if self._rate_since is None:
                        self._rate_since = now
                    self._arrivals.extend([now] * len(frames))
                    self._trim(now)
            if latest is not None:
                got_frames = True
                for state in (
                    states if self._on_reading is not None else ()
                ):  # every frame: a recorder wants them all
                    try:
                        self._on_reading(SensorReading(state, now, 0.0))
                    except Exception:
                        log.exception("sensor link %s: on_reading callback failed", self.url)
        return got_frames
