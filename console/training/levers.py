"""The remote's levers as the console holds them in training: one speed per function, from -1
(full one way) to 1 (full the other), set by the operator's page (sliders, hotkeys) and read
by the simulated robot at every step.

The signs are the machine's (console.training.machine.Function): +1 moves the joint the way its
angle grows (assets/robot.toml [controls]: slew left, boom up, arm out, fore arm out, tool tilt
up), a track forward, the lock closed.
"""

from __future__ import annotations

import threading

from console.training.machine import Function

NOTCH = 0.25  # a hotkey's step: four notches from stop to full, as a lever's detents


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
