"""The replay's controls in the panel, built from what the playback says it can do.

As a player's controls read the player's capabilities: the seek range is the
recording's length, the speeds are the ones the playback supports, and a
source that cannot be paused or sought gets no such control. The callbacks
only pass the operator's choices on, range-checked again here whoever sent
them. The position follows the playback (``follow``, about once a second),
in session time (mm:ss) of the recording's length; a time typed into "Go to"
seeks there, the one shown too (a slider left where it is sends nothing).
An observer's page gets the position only, without controls.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import viser

from console.view.session_time import clock_text, parse_clock_text

if TYPE_CHECKING:
    from console.recording.replay import PlaybackCapabilities

log = logging.getLogger(__name__)
FOLLOW_S = 1.0  # how often the position is brought up to date on the page: a second is its unit
# after the operator moves the seek slider, it stops following for this long (no tug of war)
HANDS_OFF_S = 2.0
SEEK_MARKS = 1  # labelled marks along the seek slider besides its ends (mm:ss; more crowd it)


class Playback(Protocol):
    """A recording being played (console.recording.replay.Replay)."""

    @property
    def capabilities(self) -> PlaybackCapabilities: ...

    @property
    def paused(self) -> bool: ...

    @property
    def speed(self) -> float: ...

    def position_s(self) -> float: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def set_speed(self, speed: float) -> None: ...

    def seek(self, position_s: float) -> None: ...


def position_text(position_s: float, duration_s: float, paused: bool, speed: float) -> str:
    """The playback as one line: where it is of how long, and how it plays."""
    how = "paused" if paused else f"playing at {speed:g}×"
    return f"**{clock_text(position_s)}** of {clock_text(duration_s)}, {how}"


class ReplayControls:
    """Play/pause, speed, seek and "Go to" for a playback, in a "Replay" folder of one page's
    panel (with ``controls=False``, an observer's: the position only).

    ``allowed(event, what)`` says whether the page that sent an event may change the playback
    (the operator's only); a refused or out-of-range value is logged and the control put back.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        playback: Playback,
        allowed: Callable[[viser.GuiEvent, str], bool] = lambda _event, _what: True,
        order: float | None = None,
        controls: bool = True,
    ) -> None:
        can = playback.capabilities
        self.playback, self.capabilities, self._allowed = playback, can, allowed
        self._followed_s = -math.inf  # time.monotonic of the last follow
        self._touched_s = -math.inf  # time.monotonic of the operator's last seek
        self.folder = gui.add_folder("Replay", order=order)
        with self.folder:
            self.position = gui.add_markdown(self._position_line())
            # a file the recorder never finished: said to every page, the observers' too
            self.cut_note = (
                None
                if can.cut_off_at_s is None
                else gui.add_markdown(
                    f"⚠ **Cut off** at {clock_text(can.cut_off_at_s)}: the recorder never "
                    "finished this file; it plays up to there"
                )
            )
            if not controls:
                self.handles: tuple = ()
                return
            self.pause = gui.add_button("Play" if playback.paused else "Pause")
            self.speed = gui.add_slider(
                "Speed",
                min=can.min_speed,
                max=can.max_speed,
                step=can.speed_step,
                initial_value=min(max(float(playback.speed), can.min_speed), can.max_speed),
            )
            # whole seconds within the recording: every value the slider offers is one to go to
            duration = float(math.floor(can.duration_s))
            at = [round(duration * i / (SEEK_MARKS + 1)) for i in range(SEEK_MARKS + 2)]
            marks = tuple((float(t), clock_text(t)) for t in at)
            self.seek = gui.add_slider(
                "Seek (s)",
                min=0.0,
                max=duration,
                step=1.0,
                initial_value=self._slider_value(),
                marks=marks,
                hint="Drag to a moment of the recording; it follows the playback",
            )
            self.go_to = gui.add_text(
                "Go to (mm:ss)", initial_value="", hint="A session time: mm:ss, h:mm:ss or seconds"
            )
            self.go = gui.add_button("Go", hint="Seek to the time typed above")
            self.go_note = gui.add_markdown("")
        self.handles = (self.pause, self.speed, self.seek, self.go_to, self.go)

        # Coroutines, run on the server's loop as each message comes: the value a callback reads is
        # the one its message set (viser's thread pool would read whatever came later, or what the
        # position's following put there meanwhile).
        @self.pause.on_click
        async def _(event: viser.GuiEvent) -> None:
            if not allowed(event, "play/pause"):
                return
            if playback.paused:
                playback.resume()
            else:
                playback.pause()
            self.pause.label = "Play" if playback.paused else "Pause"
            self.follow(force=True)

        @self.speed.on_update
        async def _(event: viser.GuiEvent) -> None:
            if event.client_id is None:  # the console's own assignment (viser calls back for it)
                return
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
                self.follow(force=True)

        @self.seek.on_update
        async def _(event: viser.GuiEvent) -> None:
            if event.client_id is None:  # the slider following the playback
                return
            self._touched_s = time.monotonic()
            self._seek(event, float(self.seek.value))

        @self.go.on_click
        async def _(event: viser.GuiEvent) -> None:
            try:
                position = parse_clock_text(str(self.go_to.value))
            except ValueError as exc:
                self.go_note.content = f"⚠ {exc}"
                return
            if self._seek(event, position):
                self.go_note.content = ""
                self.seek.value = self._slider_value()
            else:
                self.go_note.content = (
                    f"⚠ the recording is {clock_text(can.duration_s)} long: "
                    f"{clock_text(position)} is not in it"
                )

    def _seek(self, event: viser.GuiEvent, position_s: float) -> bool:
        """Seek if the page may and the time is in the recording; False (logged) if not."""
        can = self.capabilities
        if not self._allowed(event, f"a seek to {position_s} s"):
            return False
        if not (math.isfinite(position_s) and 0.0 <= position_s <= can.duration_s):
            log.warning(
                "ignored a seek to %r s from page %s: the recording is %.0f s long",
                position_s,
                event.client_id,
                can.duration_s,
            )
            return False
        self.playback.seek(position_s)
        self.follow(force=True)
        return True

    def _position_line(self) -> str:
        playback = self.playback
        return position_text(
            playback.position_s(), self.capabilities.duration_s, playback.paused, playback.speed
        )

    def _slider_value(self) -> float:
        end = math.floor(self.capabilities.duration_s)
        return float(min(math.floor(self.playback.position_s()), end))  # as the text reads it

    def follow(self, force: bool = False) -> None:
        """Bring the position (text and slider) up to date, at most every FOLLOW_S unless
        ``force``; the slider not while the operator is moving it. Sends only what changed."""
        now_s = time.monotonic()
        if not force and now_s - self._followed_s < FOLLOW_S:
            return
        self._followed_s = now_s
        line = self._position_line()
        if line != self.position.content:
            self.position.content = line
        if not self.handles:
            return
        label = "Play" if self.playback.paused else "Pause"
        if label != self.pause.label:  # paused elsewhere (another page's hand-over, say)
            self.pause.label = label
        if now_s - self._touched_s >= HANDS_OFF_S:
            value = self._slider_value()
            if value != self.seek.value:
                self.seek.value = value
