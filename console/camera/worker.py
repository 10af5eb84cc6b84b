"""The camera's side in a process of its own, at a lower priority than the console's sensor tick.

The camera side (console.camera.side) is ~20 ms of work per frame, much of
it Python holding the interpreter lock: in the console's process it would
hold up the 100 Hz sensor tick (SPEC 7: frame in to scene update within
5 ms), and it could not use a second core. Here it runs in a child process,
one frame at a time. Its priority is lowered as soon as it is spawned, and
this module imports nothing heavy, so OpenCV and the planning core load at
that priority too: at start-up it leaves the cores to the browser loading
the page.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from console.camera.side import CameraJob, CameraResult

log = logging.getLogger(__name__)
WORKER_NICE = 10  # the camera side yields the core to the sensor tick
RESULT_TIMEOUT_S = 5.0  # a frame not worked out by then: the worker is stuck, and is restarted


def _serve(connection) -> None:
    """The worker process: its setup first, then jobs in and results out, until the pipe closes or None comes."""
    from console.camera.side import CameraSide  # here: the heavy imports at the lower priority (see start)

    try:
        side = CameraSide(*connection.recv())
    except (EOFError, OSError, TypeError):
        return
    while True:
        try:
            job = connection.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        try:
            connection.send(side.process(job))
        except Exception as exc:  # one bad frame must not end the camera side: say what failed instead
            connection.send(f"{type(exc).__name__}: {exc}")


class CameraWorker:
    """A CameraSide in a child process (spawned: the console's threads are not copied into it).

    ``start`` spawns the process at once, so that its imports overlap the
    console's own start-up; ``setup`` then hands it the robot, attachments,
    intrinsics and tracking settings.
    """

    def __init__(self) -> None:
        self._context = multiprocessing.get_context("spawn")
        self._connection = None
        self._process = None
        self._args: tuple | None = None

    def start(self) -> CameraWorker:
        ours, theirs = self._context.Pipe()
        self._process = self._context.Process(target=_serve, args=(theirs,), name="console camera side", daemon=True)
        self._process.start()
        try:  # from the start, its interpreter's own start-up included
            os.setpriority(os.PRIO_PROCESS, self._process.pid, WORKER_NICE)
        except (AttributeError, OSError):
            pass
        theirs.close()
        self._connection = ours
        if self._args is not None:
            self._connection.send(self._args)
        return self

    def setup(self, robot, attachments, intrinsics, tracking) -> CameraWorker:
        """The camera side's arguments (console.camera.side.CameraSide's)."""
        self._args = (robot, attachments, intrinsics, tracking)
        if self._connection is None:
            return self.start()
        self._connection.send(self._args)
        return self

    def process(self, job: CameraJob) -> CameraResult:
        """Work out one frame; raises RuntimeError (after restarting the worker) when it cannot."""
        try:
            self._connection.send(job)
            if not self._connection.poll(RESULT_TIMEOUT_S):
                raise TimeoutError(f"no result within {RESULT_TIMEOUT_S:.0f} s")
            result = self._connection.recv()
        except (EOFError, OSError, TimeoutError) as exc:
            log.error("camera side stopped (%s): restarting it", exc)
            self.stop()
            self.start()
            raise RuntimeError(f"camera side restarted: {exc}") from None
        if isinstance(result, str):
            raise RuntimeError(result)
        return result

    def stop(self) -> None:
        if self._connection is not None:
            try:
                self._connection.send(None)
            except (OSError, ValueError):
                pass
            self._connection.close()
            self._connection = None
        if self._process is not None:
            self._process.join(2.0)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(1.0)
            self._process = None
