"""The station's game controller in training (console/training/gamepad.py): sticks and triggers
as levers (centred, with a dead zone, no jump at its edge), the layout of assets/training.toml
([gamepad]), the lock and stop-all buttons, and a controller unplugged stopping every lever it
held. The events are the kernel's (type, code, value) with python-evdev's codes; the device is a
stand-in (this machine has no /dev/input), as evdev's InputDevice is read."""

import threading
import time

import pytest
from evdev import AbsInfo, InputEvent, ecodes
from waiting import wait_for

from console.config import ConfigError
from console.training.gamepad import (
    GamepadLevers,
    GamepadReader,
    load_gamepad_config,
    open_gamepad,
    stick_lever,
    trigger_lever,
)
from console.training.levers import LeverBoard
from console.training.machine import Function

STICK = (-32768, 32767)  # xpad's sticks
TRIGGER = (0, 1023)  # its triggers


def test_a_stick_is_stop_in_its_dead_zone_and_full_at_its_ends():
    low, high = STICK
    assert stick_lever(0, low, high, 0.08) == 0.0
    assert stick_lever(int(0.07 * high), low, high, 0.08) == 0.0  # at rest, a few % off centre
    assert stick_lever(high, low, high, 0.08) == pytest.approx(1.0, abs=1e-4)
    assert stick_lever(low, low, high, 0.08) == pytest.approx(-1.0, abs=1e-4)
    # from the dead zone's edge it grows from zero: no jump to 8 %
    edge = stick_lever(int(0.085 * high), low, high, 0.08)
    assert 0.0 < edge < 0.01
    half = stick_lever(int(0.54 * high), low, high, 0.08)
    assert half == pytest.approx(0.5, abs=0.01)
    assert trigger_lever(0, *TRIGGER, 0.08) == 0.0
    assert trigger_lever(1023, *TRIGGER, 0.08) == pytest.approx(1.0)
    assert stick_lever(5, 0, 0, 0.08) == 0.0  # a device that reports no range moves nothing


def _levers():
    board = LeverBoard()
    config = load_gamepad_config()
    ranges = {b.code: STICK for b in config.sticks.values()} | {
        t.code: TRIGGER for t in config.triggers.values()
    }
    ranges["ABS_HAT0Y"] = (-1, 1)
    return board, GamepadLevers(board, config, ranges, ecodes.ecodes)


def test_the_sticks_work_the_functions_the_config_gives_them():
    board, pad = _levers()
    pad.handle(ecodes.EV_ABS, ecodes.ABS_X, STICK[0])  # left stick full left: slew left
    pad.handle(ecodes.EV_ABS, ecodes.ABS_Y, STICK[0])  # ... and up: arm out
    pad.handle(ecodes.EV_ABS, ecodes.ABS_RY, STICK[0])  # right stick forward: boom down (ISO)
    pad.handle(ecodes.EV_ABS, ecodes.ABS_HAT0Y, -1)  # the cross up: tool tilt up
    levers = board.positions()
    assert levers[Function.SLEW] == pytest.approx(1.0, abs=1e-4)
    assert levers[Function.ARM] == pytest.approx(1.0, abs=1e-4)
    assert levers[Function.BOOM] == pytest.approx(-1.0, abs=1e-4)
    assert levers[Function.TOOL] == 1.0
    pad.handle(ecodes.EV_ABS, ecodes.ABS_X, 0)  # let go: back to stop
    assert board.positions()[Function.SLEW] == 0.0
    # the fore arm feathered on the right stick: a fifth of the way, about a seventh of its speed
    pad.handle(ecodes.EV_ABS, ecodes.ABS_RX, int(0.22 * STICK[1]))
    assert 0.1 < board.positions()[Function.FORE_ARM] < 0.2


def test_the_triggers_drive_the_tracks_forward_and_back_with_the_bumper_held():
    board, pad = _levers()
    pad.handle(ecodes.EV_ABS, ecodes.ABS_Z, 1023)
    pad.handle(ecodes.EV_ABS, ecodes.ABS_RZ, 512)
    levers = board.positions()
    assert levers[Function.TRACK_LEFT] == pytest.approx(1.0)
    assert levers[Function.TRACK_RIGHT] == pytest.approx((0.5 - 0.08) / 0.92, abs=0.01)
    pad.handle(ecodes.EV_KEY, ecodes.BTN_TL, 1)  # the left bumper: that track back
    assert board.positions()[Function.TRACK_LEFT] == pytest.approx(-1.0)
    pad.handle(ecodes.EV_KEY, ecodes.BTN_TL, 0)
    assert board.positions()[Function.TRACK_LEFT] == pytest.approx(1.0)


def test_the_buttons_close_and_open_the_lock_and_stop_everything():
    board, pad = _levers()
    pad.handle(ecodes.EV_KEY, ecodes.BTN_SOUTH, 1)
    assert board.positions()[Function.LOCK] == 1.0
    pad.handle(ecodes.EV_KEY, ecodes.BTN_SOUTH, 0)
    assert board.positions()[Function.LOCK] == 0.0
    pad.handle(ecodes.EV_KEY, ecodes.BTN_EAST, 1)
    assert board.positions()[Function.LOCK] == -1.0
    pad.handle(ecodes.EV_ABS, ecodes.ABS_Y, STICK[0])
    pad.handle(ecodes.EV_KEY, ecodes.BTN_START, 1)
    assert not any(board.positions().values())
    pad.handle(ecodes.EV_KEY, ecodes.BTN_WEST, 1)  # not in the layout: nothing
    assert not any(board.positions().values())


class _Pad:
    """A stand-in for evdev's InputDevice: its events, then unplugged (OSError, ENODEV)."""

    name, path = "Xbox Wireless Controller", "/dev/input/event7"

    def __init__(self, events, unplugged: threading.Event) -> None:
        self.events, self.unplugged = events, unplugged

    def capabilities(self, absinfo=True):
        axes = [ecodes.ABS_X, ecodes.ABS_Y, ecodes.ABS_RX, ecodes.ABS_RY, ecodes.ABS_HAT0Y]
        infos = [(code, AbsInfo(0, *STICK, 16, 128, 0)) for code in axes]
        infos[-1] = (ecodes.ABS_HAT0Y, AbsInfo(0, -1, 1, 0, 0, 0))
        return {ecodes.EV_ABS: infos + [(ecodes.ABS_Z, AbsInfo(0, *TRIGGER, 0, 0, 0))]}

    def read_loop(self):
        for event_type, code, value in self.events:
            yield InputEvent(0, 0, event_type, code, value)
        self.unplugged.wait(10.0)
        raise OSError(19, "No such device")


def test_an_unplugged_controller_stops_the_levers_it_held_and_is_looked_for_again():
    board = LeverBoard()
    board.set(Function.TOOL, 0.5)  # set on the page: not the controller's to stop
    unplugged = threading.Event()
    plugged = [_Pad([(ecodes.EV_ABS, ecodes.ABS_Y, STICK[0])], unplugged)]
    finds = []

    def find():
        finds.append(time.monotonic())
        return plugged

    reader = GamepadReader(board, load_gamepad_config(), find, ecodes.ecodes).start()
    try:
        assert wait_for(lambda: board.positions()[Function.ARM] > 0.99, 5.0)
        assert reader.state == "game controller: Xbox Wireless Controller"
        plugged.clear()
        unplugged.set()
        assert wait_for(lambda: board.positions()[Function.ARM] == 0.0, 5.0)
        assert board.positions()[Function.TOOL] == 0.5
        assert wait_for(lambda: reader.state == "game controller: none plugged in", 5.0)
        assert len(finds) >= 2  # looked for again
    finally:
        reader.stop()


def test_without_a_controller_training_says_so_and_the_page_drives():
    # no device plugged in, whatever this machine's /dev/input holds
    reader = open_gamepad(LeverBoard(), load_gamepad_config(), find=lambda: [])
    try:
        assert reader is not None
        assert wait_for(lambda: reader.state == "game controller: none plugged in", 5.0)
    finally:
        reader.stop()


@pytest.mark.parametrize(
    "change, message",
    [
        (("[gamepad.sticks.slew]", "[gamepad.sticks.swing]"), "sticks.swing: is not a lever"),
        (("[gamepad.sticks.slew]", "[gamepad.sticks.lock]"), "the lock is worked by"),
        (("sign = -1        # left: slew", "sign = 0        # left: slew"), "must be 1 or -1"),
        (("dead_zone = 0.08", "dead_zone = 1.5"), "dead_zone: must be under 1"),
        (("[gamepad.sticks.slew]", "[gamepad.sticks.track_left]"), "also has a stick"),
    ],
)
def test_a_wrong_layout_is_refused_naming_the_key(tmp_path, change, message):
    from console.config import assets_dir

    text = (assets_dir() / "training.toml").read_text()
    assert change[0] in text
    path = tmp_path / "training.toml"
    path.write_text(text.replace(change[0], change[1], 1))
    with pytest.raises(ConfigError, match=message):
        load_gamepad_config(path)


def test_unknown_event_names_are_refused():
    config = load_gamepad_config()
    with pytest.raises(ValueError, match="ABS_NOPE"):
        GamepadLevers(
            LeverBoard(),
            type(config)(**{**config.__dict__, "stop_all": "ABS_NOPE"}),
            {},
            ecodes.ecodes,
        )
