"""A training session's attempts (issue 19): each starts the simulated robot at its scenario with
guidance on or off, is timed by the console's own stages, ends completed, timed out or
abandoned, and leaves a report (console/training/report.py) and, with a folder for them, a
recording (console/training/attempt.py).

The trainer is told of every console tick (it is one of the app's publishers) and reads the
stage and its times from the snapshot, the lock and the collisions from the simulated robot's
status; it never reaches into the planner. What it changes is what the trainer chose: the
robot's reset, the levers stopped, a new change on the console, the guidance shown or hidden.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from console.core.stages import TIMED_STAGES, Stage
from console.sensors.source import SensorReading
from console.snapshot import ConsoleSnapshot
from console.training.report import (
    AttemptReport,
    Outcome,
    utc_stamp,
    write_attempt_report,
)

log = logging.getLogger(__name__)

# how long an attempt runs on after the console says done, for the trainee to close the lock (the
# pin's cylinder strokes in 1 s, assets/training.toml; a person takes a moment to reach the lever)
LOCK_GRACE_S = 10.0
# an attempt's time limit, on the command line and on the page's Training folder alike
TIME_LIMIT_RANGE_S = (10.0, 3600.0)


@dataclass(frozen=True)
class AttemptSettings:
    """What the trainer sets for the next attempt."""

    trainee: str
    guidance: bool
    time_limit_s: float  # the attempt is over, timed out, after this long


@dataclass(frozen=True)
class AttemptStatus:
    """The attempt as the page shows it."""

    number: int
    settings: AttemptSettings
    elapsed_s: float
    time_limit_s: float
    stage: Stage | None
    collisions: int
    collision: str | None  # what the quick-hitch touches now
    locked: bool
    lock_refused: bool
    ended: Outcome | None
    report: Path | None
    drops: int = 0  # the attachment fell from the hook

    def text(self) -> str:
        """Markdown for the panel."""
        who = f"**Attempt {self.number}**: {self.settings.trainee}, guidance "
        who += "**on**" if self.settings.guidance else "**off** (no targets, no numbers)"
        clock = f"{self.elapsed_s:.0f} s of {self.time_limit_s:.0f} s"
        lines = [who]
        if self.ended is None:
            lines.append(f"{clock}; collisions {self.collisions}")
        else:
            lines.append(
                f"**{self.ended}** after {self.elapsed_s:.0f} s; collisions {self.collisions}"
            )
            if self.report is not None:
                lines.append(f"report: `{self.report.name}`")
        if self.collision is not None:
            lines.append(f"⚠ **collision: the quick-hitch hits {self.collision}**")
        if self.drops:
            lines.append(f"⚠ the attachment fell from the hook ({self.drops}x)")
        if self.locked:
            lines.append("✔ lock closed")
        elif self.lock_refused:
            lines.append("⚠ lock pin refused: not aligned (open it, align, close again)")
        return "\n\n".join(lines)


class Trainer:
    """The attempts of one session.

    ``robot``: the SimulatedRobot (``reset``, ``status``); ``stop_levers``: every lever to
    stop; ``new_change``: the console's stages afresh, ``changes()`` how many it has begun;
    ``show_guidance(on)``: the page's
    guidance shown or hidden; ``recorder(settings, number)``: the attempt's recording started
    (None: not recorded); ``report_dir``: where the reports go.
    """

    def __init__(
        self,
        robot,
        *,
        scenario: str,
        seed: int,
        settings: AttemptSettings,
        report_dir: Path,
        paper_times_s: dict[str, dict[str, float]],
        stop_levers: Callable[[], None],
        new_change: Callable[[], None],
        changes: Callable[[], int],
        show_guidance: Callable[[bool], None],
        recorder: Callable[[AttemptSettings, int], object | None] = lambda s, n: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.robot, self.scenario, self.seed = robot, scenario, seed
        self.next_settings = settings
        self.report_dir = report_dir
        self.paper_times_s = paper_times_s
        self._stop_levers, self._new_change, self._changes = stop_levers, new_change, changes
        self._show_guidance, self._recorder, self._clock = show_guidance, recorder, clock
        self._lock = threading.RLock()
        self.number = 0
        self.settings = settings
        self._started_s = self._started_wall = 0.0
        self._stage: Stage | None = None
        self._times: dict[str, float] = {}
        self._collisions_at_start = self._drops_at_start = 0
        self._ended: Outcome | None = None
        self._ended_s = 0.0
        self._done_s: float | None = None  # when the console first said done
        self._report: Path | None = None
        self._recording = None
        self._first_change = 0  # the console's change count from which ticks are this attempt's
        self.reports: list[Path] = []

    # -- the trainer's orders -------------------------------------------------------------

    def start_attempt(self, settings: AttemptSettings | None = None) -> None:
        """End the attempt under way (abandoned), then start the next from the scenario's start."""
        with self._lock:
            if self.number and self._ended is None:
                self._finish(Outcome.ABANDONED)
            settings = settings or self.next_settings
            self.next_settings = settings
            self._stop_levers()
            self.robot.reset()
            # counted before it is asked for: the tick thread may begin the change before the
            # count is read again (seen on a loaded host: the attempt then never timed out)
            self._first_change = self._changes() + 1
            self._new_change()
            self._show_guidance(settings.guidance)
            self.number += 1
            self.settings = settings
            self._started_s, self._started_wall = self._clock(), time.time()
            self._stage, self._times, self._ended, self._report = None, {}, None, None
            self._done_s = None
            self._collisions_at_start = self.robot.status.collisions
            self._drops_at_start = self.robot.status.dropped
            self._recording = self._recorder(settings, self.number)
            log.info(
                "training attempt %d: %s, scenario %s, guidance %s",
                self.number,
                settings.trainee,
                self.scenario,
                "on" if settings.guidance else "off",
            )

    def stop(self) -> None:
        """The session ends: the attempt under way is abandoned (its report written)."""
        with self._lock:
            if self.number and self._ended is None:
                self._finish(Outcome.ABANDONED)

    # -- told of each tick ----------------------------------------------------------------

    def publish(self, snapshot: ConsoleSnapshot, reading: SensorReading | None) -> None:
        g = snapshot.state.guidance
        with self._lock:
            if self.number == 0 or self._ended is not None:
                return
            if self._changes() < self._first_change:
                return  # still the change before the reset (it happens at the start of a tick)
            self._stage = g.stage
            self._times = {str(s): float(g.stage_times_s.get(s, 0.0)) for s in TIMED_STAGES}
            if g.stage is Stage.DONE:
                # the console says done once the axes are aligned; the change is made when the
                # lock pin is in: the attempt runs on for that, LOCK_GRACE_S at most
                now_s = self._clock()
                self._done_s = now_s if self._done_s is None else self._done_s
                if self.robot.status.locked or now_s - self._done_s >= LOCK_GRACE_S:
                    self._finish(Outcome.COMPLETED)
            elif self._clock() - self._started_s >= self.settings.time_limit_s:
                self._stop_levers()  # the attempt is over: the machine stops where it is
                self._finish(Outcome.TIMED_OUT)

    def _finish(self, outcome: Outcome) -> None:
        self._ended, self._ended_s = outcome, self._clock()
        recording, self._recording = self._recording, None
        path = None
        if recording is not None:
            try:
                recording.stop()
                path = recording.path.name
            except OSError as exc:
                log.error("the attempt's recording did not close: %s", exc)
        status = self.robot.status
        report = AttemptReport(
            trainee=self.settings.trainee,
            scenario=self.scenario,
            guidance=self.settings.guidance,
            seed=self.seed,
            started_utc=utc_stamp(self._started_wall),
            outcome=outcome,
            duration_s=round(self._ended_s - self._started_s, 3),
            time_limit_s=self.settings.time_limit_s,
            stage_times_s={k: round(v, 3) for k, v in self._times.items()},
            reached=str(self._stage or Stage.INITIALIZATION),
            collisions=status.collisions - self._collisions_at_start,
            drops=status.dropped - self._drops_at_start,
            locked=bool(status.locked),
            recording=path,
            attempt=self.number,
        )
        try:
            self._report = write_attempt_report(self.report_dir, report, self.paper_times_s)
            self.reports.append(self._report)
            log.info("training attempt %d %s: report %s", self.number, outcome, self._report)
        except OSError as exc:
            log.error("cannot write the attempt's report in %s: %s", self.report_dir, exc)

    # -- what the page shows --------------------------------------------------------------

    def status(self) -> AttemptStatus | None:
        with self._lock:
            if self.number == 0:
                return None
            robot = self.robot.status
            end = self._ended_s if self._ended is not None else self._clock()
            return AttemptStatus(
                number=self.number,
                settings=self.settings,
                elapsed_s=end - self._started_s,
                time_limit_s=self.settings.time_limit_s,
                stage=self._stage,
                collisions=robot.collisions - self._collisions_at_start,
                collision=robot.collision,
                locked=bool(robot.locked),
                lock_refused=bool(getattr(robot, "lock_refused", False)),
                ended=self._ended,
                report=self._report,
                drops=robot.dropped - self._drops_at_start,
            )
