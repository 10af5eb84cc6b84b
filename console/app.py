"""The console's tick (SPEC 4): the latest sensor reading and camera update in, one immutable
snapshot out, drawn by the view.

The same loop serves the live robot (``serve``) and a recording (``demo``):
it reads a sensor source and a camera stage and cannot tell which is behind
them. A tick runs on each new sensor reading (the scene follows a 100 Hz
link with no backlog: a slow tick skips to the latest reading) and at least
every TICK_S, so stale data is shown as stale. The camera's work runs in
its own stage (console.pipeline), so a camera frame never holds up a sensor
frame. Nothing is ever sent to the robot.
"""

from __future__ import annotations

import collections
import gc
import logging
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

from console.config import ConsoleConfigs
from console.core.planner import ConsoleState, Planner
from console.core.stages import Stage
from console.pipeline import CameraStage, plan_tick
from console.reports import write_timing_report
from console.sensors.source import SensorReading, SensorSource
from console.snapshot import ConsoleSnapshot, PanelImage
from console.view.console_view import ConsoleView

log = logging.getLogger(__name__)
TICK_S = 0.05  # at least 20 Hz without sensor frames: ages and "stale" stay current
# at most 125 Hz: every frame of a 100 Hz link, not every frame of a 4x replay
MIN_TICK_S = 0.008
# a draw the web server's loop has not run by then is given up (the loop is stuck or stopping)
DRAW_TIMEOUT_S = 1.0
TICK_LOG_LENGTH = 4096  # frames a TickLog keeps


def tune_process_for_ticks() -> None:
    """Process settings for a 100 Hz tick (SPEC 7 latency).

    A thread waiting for the GIL waits up to the switch interval (5 ms by
    default) while another runs Python code (the web server's, the serial
    reader's): 1 ms keeps a sensor frame's update within the budget. What
    was built at start-up (meshes, the scene) is moved out of the garbage
    collector's sight, so its collections stay short while the console runs.
    """
    sys.setswitchinterval(0.001)
    gc.collect()
    gc.freeze()


class SessionClock(Protocol):
    """The session's time: the robot's live, the recording's in a replay."""

    def now_s(self) -> float: ...

    @property
    def epoch(self) -> int:
        """Changes when the session's time jumps (a replay's seek or loop): a new change."""

    @property
    def paused(self) -> bool:
        """The session's time stands still (a paused replay): the console shows it as it was."""

    def running_s(self) -> float:
        """The clock the session's data is stamped with and the ticks age it by: time.monotonic
        live; a replay's stands still while paused, so nothing goes stale in a pause."""


class LiveClock:
    """The live robot's session: the monotonic clock, which never jumps or pauses."""

    epoch = 0
    paused = False

    def now_s(self) -> float:
        return time.monotonic()

    def running_s(self) -> float:
        return time.monotonic()


class TickObserver(Protocol):
    """Told about every tick (the latency benchmark's, and tests'): a metrics collector."""

    def tick_done(self, arrivals_s: Sequence[float], drawn_s: float | None, ended_s: float) -> None:
        """``arrivals_s``: when each sensor frame this tick took in arrived, the ones a slow tick
        skipped too (on the sensors' clock: a replay's running clock, time.monotonic until its
        first pause); ``drawn_s``: when its update was complete (None: the draw failed or timed
        out); ``drawn_s`` and ``ended_s`` time.monotonic seconds."""


class TickPublisher(Protocol):
    """Something that sends each tick on, besides the page (console.foxglove_bridge)."""

    def publish(self, snapshot: ConsoleSnapshot, reading: SensorReading | None) -> None: ...


class Publishers:
    """Several publishers as one (the Foxglove bridge, a trainer): each told of every tick, in
    order; one's fault is logged and does not keep the tick from the others."""

    def __init__(self, *publishers: TickPublisher | None) -> None:
        self.publishers = [p for p in publishers if p is not None]

    def publish(self, snapshot: ConsoleSnapshot, reading: SensorReading | None) -> None:
        for publisher in self.publishers:
            try:
                publisher.publish(snapshot, reading)
            except Exception:
                log.exception("publishing the tick to %s failed", type(publisher).__name__)


class NoObserver:
    def tick_done(self, arrivals_s: Sequence[float], drawn_s: float | None, ended_s: float) -> None:
        pass


class TickLog:
    """(sensor frame in, update complete, tick ended) of the last TICK_LOG_LENGTH frames."""

    def __init__(self) -> None:
        self.entries: collections.deque[tuple[float, float | None, float]] = collections.deque(
            maxlen=TICK_LOG_LENGTH
        )

    def tick_done(self, arrivals_s: Sequence[float], drawn_s: float | None, ended_s: float) -> None:
        self.entries.extend((arrived, drawn_s, ended_s) for arrived in arrivals_s)


class ConsoleApp:
    """The tick: sensors and the camera stage in, the planner, one snapshot to the view.

    ``step`` runs one tick on the caller's thread, the camera's work and the
    drawing included (the stepped tests); ``start`` runs the tick and the
    camera stage on threads of their own, each tick drawn on the web
    server's event loop.
    """

    def __init__(
        self,
        configs: ConsoleConfigs,
        sensors: SensorSource,
        camera: CameraStage,
        view: ConsoleView,
        clock: SessionClock,
        *,
        report_dir: Path | None = None,
        report_source: str = "the live robot",
        observer: TickObserver | None = None,
        publisher: TickPublisher | None = None,
    ) -> None:
        self.configs, self.sensors, self.camera = configs, sensors, camera
        self.publisher = publisher
        self.view, self.clock = view, clock
        self.report_dir, self.report_source = report_dir, report_source
        self.observer = observer or NoObserver()
        self.report_path: Path | None = None
        self.state: ConsoleState | None = None
        self.reading: SensorReading | None = None  # the last tick's sensor reading
        self.drawn_s: float | None = None  # the last tick's update complete (time.monotonic)
        self.planner = self._planner()
        self._epoch = clock.epoch
        self.changes = 0  # how many new changes the ticks have begun (a trainer's attempts)
        self._reset_requested = threading.Event()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._tick_loop, name="console tick", daemon=True),
            threading.Thread(
                target=camera.run, args=(self._stop,), name="console camera", daemon=True
            ),
        ]
        view.pages.on_new_change(self.request_new_change)

    def _planner(self) -> Planner:
        return Planner(self.configs.robot, self.configs.attachments, self.configs.tolerances)

    def request_new_change(self) -> None:
        """Start the stages afresh at the next tick (the tick thread resets, between two ticks)."""
        self._reset_requested.set()

    def _start_change_if_due(self) -> None:
        """The operator asked for a new change, or the session's time jumped (a replay's seek or
        loop): a fresh stage machine and track."""
        epoch = self.clock.epoch
        if not self._reset_requested.is_set() and epoch == self._epoch:
            return
        self._reset_requested.clear()
        jumped, self._epoch = epoch != self._epoch, epoch
        if jumped:  # the link's counts are the current play's: a seek or a loop starts them afresh
            self.sensors.restart_counts()
        self.planner = self._planner()
        self.camera.new_change()
        self.state = None
        self.changes += 1
        log.info("new attachment change%s", " (the replay jumped)" if jumped else "")

    def stage(self) -> Stage | None:
        """The change's stage as the last tick left it (None before the first): read by the
        camera's thread for the guidance it draws on the image."""
        state = self.state
        return None if state is None else state.guidance.stage

    def tick(self, now_s: float) -> ConsoleSnapshot:
        """One planning step at ``now_s`` (the session's running clock: time.monotonic live)."""
        self._start_change_if_due()
        reading = self.reading = self.sensors.latest()
        update = self.camera.latest()
        planned = plan_tick(
            self.planner,
            self.clock.now_s(),
            now_s,
            reading,
            update,
            self.configs.tracking.lost_after_s,
        )
        state, tracked, image_recent = planned.state, planned.tracked, planned.image_recent
        estimate = None if update is None else update.estimate
        camera_recent = image_recent and estimate.T_base_camera is not None
        snapshot = ConsoleSnapshot(
            state,
            self.sensors.health(),
            self.camera.camera.health(),
            tracked.age_s,
            estimate.T_base_camera if camera_recent else None,
            None if update is None else PanelImage(estimate.index, update.panel_jpeg),
            self.clock.paused,
            reading is None or reading.age_s > self.configs.tolerances.stale_after_s,
        )
        if state.guidance.stage is Stage.DONE and (
            self.state is None or self.state.guidance.stage is not Stage.DONE
        ):
            self._report(state)
        self.state = state
        return snapshot

    def step(self, now_s: float) -> ConsoleSnapshot:
        """One tick on the caller's thread: the camera source's new frame (if any) worked out,
        planned and drawn, all before this returns."""
        self._start_change_if_due()
        self.camera.step(now_s)
        snapshot = self.tick(now_s)
        self.view.draw(snapshot)
        self.drawn_s = self.view.drawn_s
        self._publish(snapshot)
        return snapshot

    def _publish(self, snapshot: ConsoleSnapshot) -> None:
        """The tick to the publisher (the Foxglove bridge), after its page update is sent: its
        work never delays what the page shows."""
        if self.publisher is None:
            return
        try:
            self.publisher.publish(snapshot, self.reading)
        except Exception:  # a bridge's fault must not stop the console
            log.exception("publishing the tick failed")

    def _draw_on_loop(self, snapshot: ConsoleSnapshot) -> None:
        """Draw the snapshot on the web server's event-loop thread, and wait for it.

        Every viser setter queues a message, and closing the update block and
        flushing it wake the event loop. From the tick's thread each wake-up
        is a thread switch, and the loop then takes the interpreter lock in
        the middle of the tick (~0.6 ms a tick on one core, and more in the
        p99). Drawn on the loop's own thread, the update is built and sent in
        one go, with no switch in between (SPEC 7). The tick waits for it, so
        there is one snapshot in flight at most.
        """
        done = threading.Event()

        def draw() -> None:
            try:
                self.view.draw(snapshot)
            except Exception:  # logged here: the loop would log it without the tick's name on it
                log.exception("console draw failed")
            finally:
                done.set()

        loop = self.view.server.get_event_loop()
        if not loop.is_running():  # the server has stopped: nothing to draw on
            return
        try:
            loop.call_soon_threadsafe(draw)
        except RuntimeError:  # closed meanwhile
            return
        if done.wait(DRAW_TIMEOUT_S):
            self.drawn_s = self.view.drawn_s
        elif not self._stop.is_set():
            log.warning("the web server did not draw a tick within %.1f s", DRAW_TIMEOUT_S)

    def _report(self, state: ConsoleState) -> None:
        if self.report_dir is None:
            return
        try:
            self.report_path = write_timing_report(
                self.report_dir,
                state.guidance.stage_times_s,
                self.configs.paper_times_s,
                state.attachment,
                source=self.report_source,
            )
            log.info("attachment change complete: timing report %s", self.report_path)
        except OSError as exc:  # the console goes on; the panel keeps the table
            log.error("cannot write the timing report in %s: %s", self.report_dir, exc)

    def _tick_loop(self) -> None:
        count, last = 0, 0.0
        while not self._stop.is_set():
            rest = MIN_TICK_S - (time.monotonic() - last)
            if rest > 0.0 and self._stop.wait(rest):
                return
            newer = self.sensors.wait_for_reading(count, TICK_S)
            last = time.monotonic()
            self.drawn_s = None
            try:
                # the session's running clock: the one its sensor and camera data carry
                snapshot = self.tick(self.clock.running_s())
                self._draw_on_loop(snapshot)
                self._publish(snapshot)
            except Exception:  # the page must keep running and say so, not freeze
                log.exception("console tick failed")
            ended = time.monotonic()
            # every frame this tick took in, those a slow tick skipped too (they waited longest);
            # not those that came while it ran: the next tick shows them
            arrivals = self.sensors.arrivals_after(count, newer) if newer > count else []
            self.observer.tick_done(arrivals, self.drawn_s, ended)
            count = newer

    def start(self) -> ConsoleApp:
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.camera.processor.stop()  # first: a camera thread waiting on a worker is let go at once
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)
