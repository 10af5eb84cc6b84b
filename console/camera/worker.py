"""A camera pipeline in a process of its own, at a lower priority than the console's sensor tick.

The camera's work (console.pipeline: the estimate, then the docking solve)
is ~20 ms per frame, much of it Python holding the interpreter lock: in the
console's process it would hold up the 100 Hz sensor tick (SPEC 7: frame in
to scene update within 5 ms), and it could not use a second core. Here it
runs in a child process, one frame at a time. The worker is told what to run
by name (``module:Class``), and its priority is lowered as soon as it is
spawned; this module imports nothing heavy, so OpenCV and the planning core
load at that priority too: at start-up it leaves the cores to the browser
loading the page.

Once ready it runs at idle priority (SCHED_IDLE): on a shared core a niced
process still keeps the core for its time slice when the tick's thread
wakes (about 2 ms more in the tick's p99), an idle one gives it up at once.
An idle process gets no time while every core is busy, though, so a frame
that takes STARVED_S puts the camera side back to its nice level (a new
worker, where the system does not let a process leave idle priority): the
tag is never starved for long.
"""

from __future__ import annotations

import importlib
import logging
import multiprocessing
import os
import pickle
import signal
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

log = logging.getLogger(__name__)
# the camera side yields the core to the sensor tick (start-up, and where idle priority is not had)
WORKER_NICE = 10
# a frame this slow at idle priority (~25 ms of work): the cores are busy, idle priority starves it
STARVED_S = 0.5
# spawning and importing OpenCV at low priority on a busy machine can take a while
READY_TIMEOUT_S = 60.0
RESULT_TIMEOUT_S = 5.0  # a frame not worked out by then: the worker is stuck, and is replaced
RESTART_BACKOFF_S = (1.0, 30.0)  # between replacements of a worker that keeps failing


@dataclass(frozen=True)
class Ready:
    """The worker's answer to its setup: it runs."""


@dataclass(frozen=True)
class Failed:
    """The worker's answer when its setup, or one frame, could not be worked out."""

    message: str


def _load(target: str) -> Any:
    """The class ``module:Class`` names."""
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


def _serve(connection: Connection, target: str) -> None:
    """The worker process: setup, Ready, then jobs in and results out, until the pipe closes or
    None comes."""
    # Ctrl-C is the console's to handle: it stops this worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        # here: the heavy imports at the lower priority (see start)
        factory = _load(target)
        args = connection.recv()
        if args is None:
            return
        processor = factory(*args)
        connection.send(Ready())
    except (EOFError, OSError):
        return
    except Exception as exc:  # a setup that cannot work: say why, once
        connection.send(Failed(f"setup failed: {type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            job = connection.recv()
        except (EOFError, OSError, pickle.UnpicklingError):
            # the console gone, or a message it could not finish (it was stopped mid-send)
            return
        if job is None:
            return
        try:
            result = processor.process(job)
        except Exception as exc:  # one bad frame must not end the worker: say what failed instead
            result = Failed(f"{type(exc).__name__}: {exc}")
        try:
            connection.send(result)
        except (EOFError, OSError):
            return


def _threads_of(pid: int) -> list[int]:
    """The process's thread ids: a scheduling policy is a thread's (OpenCV's own threads run beside
    the main one)."""
    try:
        return [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    except (OSError, ValueError):
        return [pid]


def _set_policy(pid: int, policy: int) -> None:
    """``policy`` (os.SCHED_*) for every thread of the process; raises OSError where refused."""
    for tid in _threads_of(pid):
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(0))
        except ProcessLookupError:  # a thread that ended meanwhile
            pass


def _set_idle_priority(pid: int) -> bool:
    """Put the process at SCHED_IDLE (threads it starts later inherit it); False where not had."""
    try:
        _set_policy(pid, os.SCHED_IDLE)
        return True
    except (AttributeError, OSError):  # not Linux, or not allowed: it stays at its nice level
        return False


class CameraWorker:
    """A processor (``target``, as ``module:Class``, with ``process(job)``) in a child process,
    spawned: the console's threads are not copied into it.

    ``start`` spawns the process at once, so that its imports overlap the
    console's own start-up; ``setup`` then hands it the arguments of
    ``target``. A worker that dies or hangs is replaced, with a growing pause
    between replacements; once ``stop`` has begun, none is.
    """

    def __init__(self, target: str) -> None:
        self.target = target
        self._context = multiprocessing.get_context("spawn")
        self._connection: Connection | None = None
        self._process = None
        self._args: tuple | None = None
        self._ready = False
        self._idle = False  # the process runs at idle priority now
        self._idle_allowed = True  # until idle priority starved it once
        self._stopping = False
        # one message at a time on the pipe: stop() on another thread must not write its None
        # into the middle of a frame the camera thread is sending (the worker read garbage)
        self._send_lock = threading.Lock()
        self._backoff_s = RESTART_BACKOFF_S[0]
        self._next_start_s = 0.0

    def start(self) -> CameraWorker:
        ours, theirs = self._context.Pipe()
        self._process = self._context.Process(
            target=_serve, args=(theirs, self.target), name="console camera side", daemon=True
        )
        self._process.start()
        try:  # from the start, its interpreter's own start-up included
            os.setpriority(os.PRIO_PROCESS, self._process.pid, WORKER_NICE)
        except (AttributeError, OSError):
            pass
        theirs.close()
        self._connection, self._ready, self._idle = ours, False, False
        if self._args is not None:
            with self._send_lock:
                self._connection.send(self._args)
        return self

    def setup(self, *args: Any) -> CameraWorker:
        """The target's arguments (picklable: they go to the worker process)."""
        self._args = args
        if self._connection is None:
            return self.start()
        with self._send_lock:
            self._connection.send(self._args)
        return self

    def _await_ready(self, connection: Connection | None = None) -> None:
        connection = connection or self._connection
        if not connection.poll(READY_TIMEOUT_S):
            raise TimeoutError(f"not ready within {READY_TIMEOUT_S:.0f} s")
        answer = connection.recv()
        if not isinstance(answer, Ready):
            raise RuntimeError(answer.message if isinstance(answer, Failed) else repr(answer))
        self._ready = True
        if self._idle_allowed:
            self._idle = _set_idle_priority(self._process.pid)

    def _leave_idle_priority(self, took_s: float) -> None:
        """Idle priority starved a frame: nice from now on (a new worker, where the process may not
        leave it)."""
        self._idle_allowed = self._idle = False
        try:
            _set_policy(self._process.pid, os.SCHED_OTHER)
            log.warning(
                "camera side: a frame took %.1f s at idle priority; it runs at nice %d from now on",
                took_s,
                WORKER_NICE,
            )
        except OSError as exc:
            # unprivileged: leaving SCHED_IDLE needs a nice limit most systems do not give
            log.warning(
                "camera side: a frame took %.1f s at idle priority, which it cannot leave (%s); "
                "replacing it with a worker at nice %d",
                took_s,
                exc,
                WORKER_NICE,
            )
            self._kill()
            self._next_start_s = 0.0

    def process(self, job: Any) -> Any:
        """Work out one frame; RuntimeError when it cannot (a dead worker is then replaced)."""
        if self._stopping:
            raise RuntimeError("the camera side is stopping")
        if self._connection is None:  # replaced after a failure: not before the pause is over
            if time.monotonic() < self._next_start_s:
                raise RuntimeError("the camera side is restarting")
            self.start()
        # stop() on another thread may close and drop the connection meanwhile: this frame keeps
        # its own reference, and a closed one fails as OSError (the worker is stopping)
        connection = self._connection
        try:
            if connection is None:
                raise RuntimeError("the camera side is stopping")
            if not self._ready:
                self._await_ready(connection)
            sent_s = time.monotonic()
            with self._send_lock:
                connection.send(job)
            if not connection.poll(RESULT_TIMEOUT_S):
                raise TimeoutError(f"no result within {RESULT_TIMEOUT_S:.0f} s")
            result = connection.recv()
        except (EOFError, OSError, TimeoutError, RuntimeError) as exc:
            if self._stopping:
                raise RuntimeError("the camera side is stopping") from None
            if self._idle and isinstance(exc, TimeoutError):
                # starved outright: the next one runs niced
                self._idle_allowed = False
                log.warning(
                    "camera side: no result at idle priority in %.0f s; "
                    "the next worker runs at nice %d",
                    RESULT_TIMEOUT_S,
                    WORKER_NICE,
                )
            log.error("camera side failed (%s): replacing it in %.0f s", exc, self._backoff_s)
            self._kill()
            self._next_start_s = time.monotonic() + self._backoff_s
            self._backoff_s = min(2 * self._backoff_s, RESTART_BACKOFF_S[1])
            raise RuntimeError(f"camera side restarted: {exc}") from None
        self._backoff_s = RESTART_BACKOFF_S[0]
        took_s = time.monotonic() - sent_s
        if self._idle and took_s > STARVED_S:
            self._leave_idle_priority(took_s)
        if isinstance(result, Failed):
            raise RuntimeError(result.message)
        return result

    def _kill(self) -> None:
        if self._connection is not None:
            self._connection.close()
            self._connection = None
        if self._process is not None:
            self._process.join(0.5)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(1.0)
            self._process = None

    def stop(self) -> None:
        """End the worker: asked to, then killed if it does not go (never blocks on a full pipe)."""
        self._stopping = True
        if self._connection is not None and self._process is not None and self._process.is_alive():
            # a frame being sent finishes first (never waiting long on a full pipe)
            if self._send_lock.acquire(timeout=0.5):
                try:
                    self._connection.send(None)
                except (OSError, ValueError, AttributeError):
                    pass
                finally:
                    self._send_lock.release()
        if self._process is not None:
            self._process.join(2.0)
        self._kill()
