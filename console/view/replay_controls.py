"""The replay's controls in the panel, built from what the playback says it can do.

As a player's controls read the player's capabilities: the seek range is the
recording's length, the speeds are the ones the playback supports, and a
source that cannot be paused or sought gets no such control. The callbacks
only pass the operator's choices on; the playback checks them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import viser

if TYPE_CHECKING:
    from console.recording.replay import PlaybackCapabilities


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
    """Play/pause, speed and seek for a playback, in a "Replay" folder of the panel."""

    def __init__(self, gui: viser.GuiApi, playback: Playback) -> None:
        can = playback.capabilities
        self.playback = playback
        with gui.add_folder("Replay"):
            self.pause = gui.add_button("Play" if playback.paused else "Pause")
            self.speed = gui.add_slider(
                "Speed",
                min=can.min_speed,
                max=can.max_speed,
                step=can.speed_step,
                initial_value=float(playback.speed),
            )
            self.seek = gui.add_slider(
                "Seek (s)", min=0.0, max=float(round(can.duration_s)), step=1.0, initial_value=0.0
            )

        @self.pause.on_click
        def _(_event) -> None:
            if playback.paused:
                playback.resume()
            else:
                playback.pause()
            self.pause.label = "Play" if playback.paused else "Pause"

        @self.speed.on_update
        def _(_event) -> None:
            playback.set_speed(float(self.speed.value))

        @self.seek.on_update
        def _(_event) -> None:
            playback.seek(float(self.seek.value))
