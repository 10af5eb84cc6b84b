"""The station's game controller as the remote's levers in training (issue 19), read with
python-evdev from the Linux input layer.

Optional: without evdev, or with no controller plugged in, training runs on the page's remote
alone, and the panel and the log say so. The controller is the station's, in front of the
operator: it drives as the operator's page does. Which stick works which function is
``assets/training.toml`` [gamepad]: the sticks' axes are levers from full one way to full the
other, centred, with a dead zone (a stick at rest reads a few per cent off centre); the triggers
are one-way levers (the tracks: forward, or back while the button beside each is held); three
buttons close and open the lock and stop everything. A controller unplugged stops every lever it
held (a machine must not run on from a lever nobody holds) and is looked for again.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from console.config import TomlTable
from console.training.levers import LeverBoard
from console.training.machine import Function, training_root

log = logging.getLogger(__name__)

RETRY_S = 2.0  # how often an absent or unplugged controller is looked for
EV_KEY, EV_ABS = 1, 3  # the Linux input layer's event types (linux/input-event-codes.h)


@dataclass(frozen=True)
class StickBinding:
    """A centred axis as a two-way lever: ``sign`` -1 where the axis's growing value is the
    function's negative way (evdev's sticks grow downward and to the right)."""

    code: str  # evdev's name for it, "ABS_X"
    sign: float


@dataclass(frozen=True)
class TriggerBinding:
    """A one-way axis (a trigger at rest at its minimum) as a lever forward; back while
    ``reverse`` (a button) is held."""

    code: str
    reverse: str


@dataclass(frozen=True)
class GamepadConfig:
    sticks: Mapping[Function, StickBinding]
    triggers: Mapping[Function, TriggerBinding]
    lock_close: str  # buttons
    lock_open: str
    stop_all: str
    dead_zone: float  # a share of a stick's half travel read as stop


def load_gamepad_config(path: Path | None = None) -> GamepadConfig:
    """assets/training.toml [gamepad] (or ``path``'s); ConfigError names the file and key."""
    table = training_root(path).table("gamepad")
    dead_zone = table.number("dead_zone", positive=True)
    if dead_zone >= 1.0:
        raise table.fail("dead_zone", f"must be under 1 (of the stick's travel), got {dead_zone}")
    sticks: dict[Function, StickBinding] = {}
    stick_table = table.table("sticks")
    for key in stick_table.keys():
        entry = stick_table.table(key)
        sign = entry.integer("sign", minimum=-1, maximum=1)
        if sign == 0:
            raise entry.fail("sign", "must be 1 or -1")
        sticks[_function(stick_table, key)] = StickBinding(entry.text("axis"), float(sign))
        entry.done()
    triggers: dict[Function, TriggerBinding] = {}
    trigger_table = table.table("triggers")
    for key in trigger_table.keys():
        entry = trigger_table.table(key)
        triggers[_function(trigger_table, key)] = TriggerBinding(
            entry.text("axis"), entry.text("reverse")
        )
        entry.done()
    both = set(sticks) & set(triggers)
    if both:
        raise table.fail("triggers", f"{', '.join(sorted(both))} also has a stick")
    config = GamepadConfig(
        sticks,
        triggers,
        table.text("lock_close"),
        table.text("lock_open"),
        table.text("stop_all"),
        dead_zone,
    )
    table.done()
    return config


def _function(table: TomlTable, key: str) -> Function:
    try:
        function = Function(key)
    except ValueError:
        names = ", ".join(f.value for f in Function if f is not Function.LOCK)
        raise table.fail(key, f"is not a lever: one of {names}") from None
    if function is Function.LOCK:
        raise table.fail(key, "the lock is worked by lock_close and lock_open, not an axis")
    return function


def stick_lever(value: int, minimum: int, maximum: int, dead_zone: float) -> float:
    """A centred axis's raw reading as -1..1: the middle of its range is stop, the dead zone
    around it too, and from the dead zone's edge the lever grows to full at the axis's end (no
    jump at the edge)."""
    half = (maximum - minimum) / 2.0
    if half <= 0:
        return 0.0
    x = max(-1.0, min(1.0, (value - (minimum + half)) / half))
    if abs(x) <= dead_zone:
        return 0.0
    return (abs(x) - dead_zone) / (1.0 - dead_zone) * (1.0 if x > 0 else -1.0)


def trigger_lever(value: int, minimum: int, maximum: int, dead_zone: float) -> float:
    """A one-way axis's raw reading as 0..1 (at rest at its minimum), with the same dead zone."""
    span = maximum - minimum
    if span <= 0:
        return 0.0
    x = max(0.0, min(1.0, (value - minimum) / span))
    return 0.0 if x <= dead_zone else (x - dead_zone) / (1.0 - dead_zone)


class GamepadLevers:
    """One controller's events as the board's levers; pure bookkeeping, fed event by event.

    ``ranges``: each axis's (minimum, maximum) as the device reports it; ``codes``: evdev's
    numbers for the names (``evdev.ecodes.ecodes``).
    """

    def __init__(
        self,
        board: LeverBoard,
        config: GamepadConfig,
        ranges: Mapping[str, tuple[int, int]],
        codes: Mapping[str, int],
    ) -> None:
        self.board, self.config, self._ranges = board, config, dict(ranges)
        number = {name: codes[name] for name in self._names() if name in codes}
        missing = sorted(set(self._names()) - set(number))
        if missing:
            raise ValueError(f"unknown event codes in [gamepad]: {', '.join(missing)}")
        self._by_number = {n: name for name, n in number.items()}
        self._axes: dict[str, int] = {}  # latest raw value per axis
        self._held: set[str] = set()  # buttons held
        self.moved: set[Function] = set()  # levers this controller has set

    def _names(self) -> list[str]:
        c = self.config
        names = [b.code for b in c.sticks.values()]
        names += [t.code for t in c.triggers.values()] + [t.reverse for t in c.triggers.values()]
        return names + [c.lock_close, c.lock_open, c.stop_all]

    def handle(self, event_type: int, code: int, value: int) -> None:
        """One input event (type, code, value as the kernel gives them)."""
        name = self._by_number.get(code)
        if name is None or event_type not in (EV_KEY, EV_ABS):
            return
        c = self.config
        if event_type == EV_KEY:
            if value:
                self._held.add(name)
            else:
                self._held.discard(name)
            if name == c.stop_all and value:
                self.board.stop_all()
                log.info("game controller: stop all")
                return
            if name in (c.lock_close, c.lock_open):
                closing, opening = c.lock_close in self._held, c.lock_open in self._held
                self._set(Function.LOCK, float(closing) - float(opening))
                return
        else:
            self._axes[name] = value
        for function, stick in c.sticks.items():
            if stick.code == name and name in self._axes:
                low, high = self._ranges.get(name, (-32768, 32767))
                lever = stick_lever(self._axes[name], low, high, c.dead_zone)
                self._set(function, stick.sign * lever)
        for function, trigger in c.triggers.items():
            if name in (trigger.code, trigger.reverse):
                low, high = self._ranges.get(trigger.code, (0, 255))
                raw = self._axes.get(trigger.code, low)
                lever = trigger_lever(raw, low, high, c.dead_zone)
                self._set(function, -lever if trigger.reverse in self._held else lever)

    def _set(self, function: Function, value: float) -> None:
        self.board.set(function, value)
        self.moved.add(function)

    def let_go(self) -> None:
        """The controller is gone: every lever it set back to stop."""
        for function in self.moved:
            self.board.set(function, 0.0)
        self.moved.clear()


class GamepadReader:
    """The controller's thread: looks for one (``find()``: devices to try, evdev's InputDevice
    or alike: ``name``, ``path``, ``capabilities(absinfo=True)``, ``read_loop()``), feeds its
    events to :class:`GamepadLevers`, and when it is unplugged stops its levers and looks again
    every RETRY_S. ``state`` says what the panel shows."""

    def __init__(
        self,
        board: LeverBoard,
        config: GamepadConfig,
        find: Callable[[], Iterable],
        codes: Mapping[str, int],
    ) -> None:
        self.board, self.config, self._find, self._codes = board, config, find, codes
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.state = "game controller: looking for one"

    def start(self) -> GamepadReader:
        self._thread = threading.Thread(target=self._run, name="game controller", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(RETRY_S + 1.0)

    def _controller(self):
        """The first device with every stick axis the config names."""
        wanted = {self._codes[b.code] for b in self.config.sticks.values()}
        for device in self._find():
            axes = dict(device.capabilities(absinfo=True).get(EV_ABS, []))
            if wanted <= set(axes):
                return device, axes
        return None, {}

    def _run(self) -> None:
        said_none = False
        while not self._stop.is_set():
            try:
                device, axes = self._controller()
            except OSError as exc:
                device, axes = None, {}
                log.warning("game controller: could not list input devices: %s", exc)
            if device is None:
                if not said_none:
                    log.info("game controller: none plugged in (the page's remote drives)")
                    said_none = True
                self.state = "game controller: none plugged in"
                self._stop.wait(RETRY_S)
                continue
            said_none = False
            names = {n: name for name, n in self._codes.items()}
            ranges = {
                names[code]: (info.min, info.max) for code, info in axes.items() if code in names
            }
            levers = GamepadLevers(self.board, self.config, ranges, self._codes)
            self.state = f"game controller: {device.name}"
            log.info("game controller: %s (%s) drives", device.name, device.path)
            try:
                for event in device.read_loop():
                    if self._stop.is_set():
                        break
                    levers.handle(event.type, event.code, event.value)
            except OSError as exc:  # unplugged
                log.warning("game controller %s gone (%s): its levers stopped", device.name, exc)
            finally:
                levers.let_go()
                self.state = f"game controller: {device.name} gone, looking again"


def open_gamepad(
    board: LeverBoard, config: GamepadConfig, find: Callable[[], list] | None = None
) -> GamepadReader | None:
    """The reader of the station's controller, started; None (said in the log) where evdev is
    not installed. ``find`` lists the input devices to choose from (default: evdev's, every
    /dev/input/event* this user may read)."""
    try:
        import evdev
    except ImportError:
        log.info("game controller: python-evdev is not installed: the page's remote only")
        return None

    if find is None:

        def find():
            return [evdev.InputDevice(path) for path in evdev.list_devices()]

    return GamepadReader(board, config, find, evdev.ecodes.ecodes).start()
