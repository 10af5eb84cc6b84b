"""The remote's levers on the operator's page in training: a "Remote" folder with a slider per
function (-100 % full one way .. 100 % full the other, named as on the machine's remote; the
tracks as drive and steer, console.training.levers.Steering) and "Stop all", and hotkeys through
viser's command palette: two keys per lever that move it a notch each way, and the space bar
that stops everything, always in reach.

Only the operator's page has them (console/view/pages.py builds them with the role's other
controls); every callback checks again, whoever sent it, that it comes from the operator.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import viser

from console.training.levers import NOTCH, LeverBoard, Steering, drive_and_steer, tracks_for
from console.training.machine import Function
from console.training.trainer import TIME_LIMIT_RANGE_S
from console.view import viser_private

log = logging.getLogger(__name__)

STOP_ALL_KEY = "space"
# viser's page sends its panel's changes through one sender throttled to 50 ms that keeps only the
# latest message (viser/client/src/WebsocketUtils.ts, makeThrottledMessageSender): a lever moved
# within 50 ms of another control loses its change on the way, and the page would go on showing
# a position the machine does not have. Every ECHO_EVERY_S, each slider left alone for QUIET_S is
# sent the machine's position again (not one being moved: that would fight the hand on it).
ECHO_EVERY_S = 1.0
QUIET_S = 1.0
# A lever the page moves while the console's echo (or a stop's) is on its way to it: the page
# shows the echo's value after its own change has left, and the machine has the page's change.
# A change that arrives within CROSSING_S of a value sent to its slider is sent back once, so the
# page ends showing the machine's lever (seen on a loaded host: the trainee read a slider at 0
# with the machine's drive at 20 %, sent no stop, and the base drove on for two seconds).
CROSSING_S = 2.0


@dataclass(frozen=True)
class LeverKeys:
    """A lever's two hotkeys: one notch the way its sign grows, one the other way."""

    increasing: str
    decreasing: str


PageLever = Function | Steering  # a slider of the page's remote

# Laid out as two hands on a keyboard: the arm on the left hand's rows, the slew on the arrows,
# drive and steer under the right hand (I/K, J/L as the arrows), the lock on P (pin) and O.
KEYS: dict[PageLever, LeverKeys] = {
    Function.BOOM: LeverKeys("Q", "A"),
    Function.ARM: LeverKeys("W", "S"),
    Function.FORE_ARM: LeverKeys("E", "D"),
    Function.TOOL: LeverKeys("R", "F"),
    Function.SLEW: LeverKeys("arrowleft", "arrowright"),
    Steering.DRIVE: LeverKeys("I", "K"),
    Steering.STEER: LeverKeys("J", "L"),
    Function.LOCK: LeverKeys("P", "O"),
}
# the guidance's axis whose words each page lever takes (assets/robot.toml [controls])
AXES: dict[PageLever, str] = {
    Function.SLEW: "theta1",
    Function.BOOM: "theta2",
    Function.ARM: "theta3",
    Function.FORE_ARM: "theta4",
    Function.TOOL: "theta5",
    Steering.DRIVE: "forward",
    Steering.STEER: "yaw",
}


def lever_labels(control_names: Mapping[str, str]) -> dict[PageLever, str]:
    """Each lever's name on the page: the joints' and the tracks' drive and steer as the robot's
    config calls them (the words of the guidance: "boom", "drive", "turn"), the lock as on any
    remote."""
    labels: dict[PageLever, str] = {
        lever: control_names.get(axis, axis) for lever, axis in AXES.items()
    }
    labels[Function.LOCK] = "hitch lock"
    return labels


def page_positions(positions: Mapping[Function, float]) -> dict[PageLever, float]:
    """The page's levers for the machine's: the joints' and the lock's as they are, the two
    tracks' as a drive and a steer (given both)."""
    page: dict[PageLever, float] = {
        f: v for f, v in positions.items() if f not in (Function.TRACK_LEFT, Function.TRACK_RIGHT)
    }
    if Function.TRACK_LEFT in positions and Function.TRACK_RIGHT in positions:
        drive, steer = drive_and_steer(
            positions[Function.TRACK_LEFT], positions[Function.TRACK_RIGHT]
        )
        page[Steering.DRIVE], page[Steering.STEER] = drive, steer
    return page


@dataclass(frozen=True)
class TrainingHooks:
    """The trainer's controls: the next attempt's settings and starting it."""

    next_settings: Callable[[], tuple[str, bool, float]]  # (trainee, guidance on, limit s)
    start_attempt: Callable[[str, bool, float], None]


@dataclass(frozen=True)
class Remote:
    """What the operator's page needs to build its remote (and, in training, the attempts')."""

    board: LeverBoard
    labels: Mapping[PageLever, str]
    words: Mapping[PageLever, tuple[str, str]]  # what -1 and +1 do: ("down", "up")
    training: TrainingHooks | None = None


class TrainingControls:
    """The operator page's "Training" folder: the trainee's name, guidance on or off, and "Start
    attempt" (the robot back at the scenario's start, the stages afresh). The settings apply from
    the attempt they start: guidance cannot be switched within an attempt."""

    def __init__(
        self,
        gui: viser.GuiApi,
        hooks: TrainingHooks,
        allowed: Callable[[int, str], bool],
        order: float,
    ) -> None:
        trainee, guidance, limit_s = hooks.next_settings()
        self.folder = gui.add_folder("Training", order=order)
        with self.folder:
            self.trainee = gui.add_text("Trainee", initial_value=trainee)
            self.guidance = gui.add_checkbox(
                "Guidance",
                initial_value=guidance,
                hint="Targets and numbers (off: as without the planning)",
            )
            low_s, high_s = TIME_LIMIT_RANGE_S
            self.time_limit = gui.add_number(
                "Time limit (s)",
                initial_value=round(min(max(limit_s, low_s), high_s)),
                min=round(low_s),
                max=round(high_s),
                step=1,
            )
            self.start = gui.add_button(
                "Start attempt",
                hint="The robot back at the scenario's start; stage times from zero",
            )

        @self.start.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.client_id is not None and allowed(event.client_id, "a training attempt"):
                hooks.start_attempt(
                    str(self.trainee.value).strip() or "trainee",
                    bool(self.guidance.value),
                    float(self.time_limit.value),
                )

    @property
    def handles(self) -> list:
        return [self.folder]


def remote_for(
    controls: Mapping[str, object], board: LeverBoard, training: TrainingHooks | None = None
) -> Remote:
    """The remote with the robot config's words (RobotModel.controls: name, increasing,
    decreasing per axis); ``training``: the attempts' controls too."""
    names = {axis: getattr(words, "name", axis) for axis, words in controls.items()}
    labels = lever_labels(names)
    words: dict[PageLever, tuple[str, str]] = {
        lever: (controls[axis].decreasing, controls[axis].increasing)
        for lever, axis in AXES.items()
        if axis in controls
    }
    words[Function.LOCK] = ("open", "close")
    return Remote(board, labels, words, training)


class LeverControls:
    """One operator page's remote. ``allowed(client_id, what)`` is the station's rule."""

    def __init__(
        self,
        gui: viser.GuiApi,
        board: LeverBoard,
        labels: Mapping[PageLever, str],
        words: Mapping[PageLever, tuple[str, str]],
        allowed: Callable[[int, str], bool],
        order: float,
    ) -> None:
        """``words[lever]``: what -1 and +1 do, in the operator's words (("down", "up"))."""
        self.board, self._allowed = board, allowed
        self._touched_s: dict[PageLever, float] = {}  # when the page last moved each slider
        self._sent_s: dict[PageLever, float] = {}  # when the console last sent each its value
        self._echoed_s = time.monotonic()
        self.folder = gui.add_folder("Remote", order=order)
        self.sliders: dict[PageLever, viser.GuiSliderHandle] = {}
        self.commands: list = []
        with self.folder:
            stop = gui.add_button(
                "Stop all",
                color="red",
                hint=f"Every lever to stop (key: {STOP_ALL_KEY})",
            )
            for lever, keys in KEYS.items():
                down, up = words.get(lever, ("-", "+"))
                slider = gui.add_slider(
                    labels[lever],
                    min=-100,
                    max=100,
                    step=5,
                    initial_value=0,
                    marks=((-100, down), (0, "0"), (100, up)),
                    hint=f"% of full speed: {up} +, {down} − (keys {keys.increasing} / "
                    f"{keys.decreasing}: a notch each)",
                )
                self.sliders[lever] = slider
                self._on_slider(lever, slider)
        self.stop = stop

        @stop.on_click
        def _(event: viser.GuiEvent) -> None:
            self._stop_all(event.client_id)

        stop_key = gui.add_command(
            "Stop all levers", description="Every lever to stop", hotkey=STOP_ALL_KEY
        )
        self.commands.append(stop_key)

        @stop_key.on_trigger
        def _(event) -> None:
            self._stop_all(event.client_id)

        for lever, keys in KEYS.items():
            for key, notches in ((keys.increasing, 1), (keys.decreasing, -1)):
                self.commands.append(self._hotkey(gui, lever, labels[lever], key, notches))

    @property
    def handles(self) -> list:
        """What to remove when the page stops being the operator's."""
        return [self.folder, *self.commands]

    def _on_slider(self, lever: PageLever, slider: viser.GuiSliderHandle) -> None:
        @slider.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client_id is None or not self._allowed(event.client_id, "the remote"):
                self.show(self.board.positions())  # put back: the page is not the operator's
                return
            now_s = time.monotonic()
            self._touched_s[lever] = now_s
            self._set(lever, float(slider.value) / 100.0)
            if now_s - self._sent_s.pop(lever, -math.inf) < CROSSING_S:
                viser_private.resend_value(slider)  # the page may show what crossed this

    def _set(self, lever: PageLever, value: float) -> None:
        """One page lever to ``value``; drive and steer set both tracks together."""
        if isinstance(lever, Function):
            self.board.set(lever, value)
            return
        page = page_positions(self.board.positions())
        page[lever] = max(-1.0, min(1.0, value))
        self.board.set_tracks(*tracks_for(page[Steering.DRIVE], page[Steering.STEER]))

    def _hotkey(self, gui: viser.GuiApi, lever: PageLever, label: str, key: str, notches: int):
        command = gui.add_command(
            f"{label} {'+' if notches > 0 else '−'}",
            description=f"The {label} lever a notch {'up' if notches > 0 else 'down'}",
            hotkey=key,  # type: ignore[arg-type]
        )

        @command.on_trigger
        def _(event) -> None:
            if self._allowed(event.client_id, "the remote"):
                if isinstance(lever, Function):
                    self.board.nudge(lever, notches)
                else:
                    now = page_positions(self.board.positions())[lever]
                    self._set(lever, round((now + notches * NOTCH) / NOTCH) * NOTCH)
                self.show(self.board.positions())

        return command

    def _stop_all(self, client_id: int) -> None:
        # stop is never refused to the operator's page; from any other it is logged, and the
        # operator's levers stay as they are (an observer must not take the machine's hands)
        if not self._allowed(client_id, "stop all"):
            return
        self.board.stop_all()
        self.show(self.board.positions())
        log.info("remote: stop all")

    def echo(self, now_s: float | None = None) -> None:
        """Every ECHO_EVERY_S: each slider not moved on the page for QUIET_S shows the machine's
        lever again, sent even where the server's copy agrees (a change lost on the way left
        the page alone with another)."""
        now_s = time.monotonic() if now_s is None else now_s
        if now_s - self._echoed_s < ECHO_EVERY_S:
            return
        self._echoed_s = now_s
        positions = page_positions(self.board.positions())
        for lever, slider in self.sliders.items():
            if now_s - self._touched_s.get(lever, -math.inf) < QUIET_S:
                continue
            percent = round(positions[lever] * 100)
            if round(slider.value) != percent:
                slider.value = percent
            else:
                viser_private.resend_value(slider)
            self._sent_s[lever] = now_s

    def show(self, positions: Mapping[Function, float]) -> None:
        """The sliders where the machine's levers are (after a hotkey or a stop)."""
        for lever, value in page_positions(positions).items():
            slider = self.sliders.get(lever)
            if slider is not None and round(slider.value) != round(value * 100):
                slider.value = round(value * 100)
                self._sent_s[lever] = time.monotonic()
