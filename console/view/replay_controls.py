"""The replay's controls in the panel, built from what the playback says it can do.

As a player's controls read the player's capabilities: the seek range is the
recording's length, the speeds are the ones the playback supports, and a
source that cannot be paused or sought gets no such control. The callbacks
only pass the operator's choices on; the playback checks them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import viser

if TYPE_CHECKING:
    from console.recording.replay import PlaybackCapabilities

log = logging.getLogger(__name__)


class Playback(Protocol):
    """A recording being played (console.recording.replay.Replay)."""

    @property
    def capabilities(self) -> PlaybackCapabilities: ...

    @property
    def paused(self) -> bool: ...

    @property
    def speed(self) -> float: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def set_speed(self, speed: float) -> None: ...

    def seek(self, position_s: float) -> None: ...


class ReplayControls:
    """Play/pause, speed and seek for a playback, in a "Replay" folder of one page's panel.

    ``allowed(event, what)`` says whether the page that sent an event may change the playback
    (the operator's only); a refused or out-of-range value is logged and the control put back.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        playback: Playback,
        allowed: Callable[[viser.GuiEvent, str], bool] = lambda _event, _what: True,
        order: float | None = None,
    ) -> None:
        can = playback.capabilities
        self.playback = playback
        self.folder = gui.add_folder("Replay", order=order)
        with self.folder:
            self.pause = gui.add_button("Play" if playback.paused else "Pause")
            self.speed = gui.add_slider(
                "Speed",
                min=can.min_speed,
                max=can.max_speed,
                step=can.speed_step,
                initial_value=min(max(float(playback.speed), can.min_speed), can.max_speed),
            )
            self.seek = gui.add_slider(
                "Seek (s)", min=0.0, max=float(round(can.duration_s)), step=1.0, initial_value=0.0
            )
        self.handles = (self.pause, self.speed, self.seek)

        @self.pause.on_click
        def _(event: viser.GuiEvent) -> None:
            if not allowed(event, "play/pause"):
                return
            if playback.paused:
                playback.resume()
            else:
                playback.pause()
            self.pause.label = "Play" if playback.paused else "Pause"

        @self.speed.on_update
        def _(event: viser.GuiEvent) -> None:
            speed = float(self.speed.value)
            if not allowed(event, f"speed {speed}"):
                self.speed.value = float(playback.speed)
            elif not (math.isfinite(speed) and can.min_speed <= speed <= can.max_speed):
                log.warning(
                    "ignored speed %r from page %s: the replay plays %g to %g times",
                    speed,
                    event.client_id,
                    can.min_speed,
                    can.max_speed,
                )
                self.speed.value = float(playback.speed)
            else:
                playback.set_speed(speed)

        @self.seek.on_update
        def _(event: viser.GuiEvent) -> None:
            position = float(self.seek.value)
            if not allowed(event, f"a seek to {position} s"):
                return
            if not (math.isfinite(position) and 0.0 <= position <= can.duration_s):
                log.warning(
                    "ignored a seek to %r s from page %s: the recording is %.0f s long",
                    position,
                    event.client_id,
                    can.duration_s,
                )
                return
            playback.seek(position)
