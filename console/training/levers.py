"""The remote's levers as the console holds them in training: one speed per function, from -1
(full one way) to 1 (full the other), set by the operator's page (sliders, hotkeys) and read
by the simulated robot at every step.

The signs are the machine's (console.training.machine.Function): +1 moves the joint the way its
angle grows (assets/robot.toml [controls]: slew left, boom up, arm out, fore arm out, tool tilt
up), a track forward, the lock closed.

The page drives the tracks as drive and steer (:class:`Steering`): with a mouse one slider moves
at a time, and two track sliders moved one after the other turn the base between the two (a
straight drive is then one slider). The machine's two track levers are worked out from them,
both at once.
"""

from __future__ import annotations

import threading
from enum import StrEnum

from console.training.machine import Function

NOTCH = 0.25  # a hotkey's step: four notches from stop to full, as a lever's detents


class Steering(StrEnum):
    """The page's two levers for the tracks: drive (+1 full forward) and steer (+1 full left,
    counter-clockwise seen from above, as the guidance's "turn left")."""

    DRIVE = "drive"
    STEER = "steer"


def tracks_for(drive: float, steer: float) -> tuple[float, float]:
    """The (left, right) track levers for a drive and a steer, each -1..1: their sum kept within
    a lever's travel, the ratio kept (a skid-steer machine turns by one side slower)."""
    scale = max(1.0, abs(drive) + abs(steer))
    return (drive - steer) / scale, (drive + steer) / scale


def drive_and_steer(left: float, right: float) -> tuple[float, float]:
    """The drive and steer of two track levers (:func:`tracks_for`'s inverse where it did not
    have to scale)."""
    return (left + right) / 2.0, (right - left) / 2.0


def clipped(value: float) -> float:
    """A lever's position: within -1..1; anything not a number is stop (0)."""
    value = float(value)
    if value != value:  # NaN
        return 0.0
    return max(-1.0, min(1.0, value))


class LeverBoard:
    """The levers' positions, shared between the page's callbacks (viser's threads) and the link
    to the simulated robot. ``generation`` counts the changes, so a reader sends only news."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._positions = dict.fromkeys(Function, 0.0)
        self.generation = 0

    def set(self, function: Function, value: float) -> float:
        """Move one lever to ``value`` (clipped); its new position."""
        value = clipped(value)
        with self._lock:
            if self._positions[function] != value:
                self._positions[function] = value
                self.generation += 1
        return value

    def set_tracks(self, left: float, right: float) -> None:
        """Both track levers at once (the simulated robot never sees one without the other)."""
        left, right = clipped(left), clipped(right)
        with self._lock:
            now = (self._positions[Function.TRACK_LEFT], self._positions[Function.TRACK_RIGHT])
            if now != (left, right):
                self._positions[Function.TRACK_LEFT] = left
                self._positions[Function.TRACK_RIGHT] = right
                self.generation += 1

    def nudge(self, function: Function, notches: int) -> float:
        """Move one lever by whole notches (a hotkey), from where it is."""
        with self._lock:
            current = self._positions[function]
        return self.set(function, round((current + notches * NOTCH) / NOTCH) * NOTCH)

    def stop_all(self) -> None:
        """Every lever to stop at once."""
        with self._lock:
            if any(self._positions.values()):
                self._positions = dict.fromkeys(Function, 0.0)
                self.generation += 1

    def positions(self) -> dict[Function, float]:
        with self._lock:
            return dict(self._positions)
