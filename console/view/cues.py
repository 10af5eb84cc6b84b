"""Sound cues (issue 16): a tone when a stage completes and when the quick-hitch locks, another
when the guidance stops being live or the link is lost, switchable per page.

viser has no sound. Its HTML element inserts the markup as it is, and a
browser runs an element's inline event handlers: an ``<img>`` whose source
cannot load calls its ``onerror``. The page's sound element first installs a
small player (WebAudio tones, no files), then each cue is a new image whose
handler plays it. Browsers allow sound only after the page has had a click
or a key: until then the player's line on the page says that sound is
blocked and to click the page, and it unlocks on the first click. Tested in
headless Chromium through what the player records (``played``), since a test
cannot listen.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from console.core.stages import STAGES, Stage
from console.sensors.source import LinkState


class Cue(StrEnum):
    STAGE_DONE = "stage"  # a stage completed: two rising tones
    LOCKED = "locked"  # the quick-hitch locked: three rising tones
    WARNING = "warning"  # the guidance stopped being live, or the link was lost: a low buzz


@dataclass(frozen=True)
class CueState:
    """What the cues are judged on, from one snapshot."""

    stage: Stage
    live: bool
    locked: bool
    link_up: bool


def cue_state(
    stage: Stage, live: bool, lock_engaged: bool | None, link: LinkState | None
) -> CueState:
    return CueState(stage, live, lock_engaged is True, link is LinkState.CONNECTED)


def cues(before: CueState | None, now: CueState) -> list[Cue]:
    """The cues for the change from ``before`` to ``now`` (none for the first snapshot, nor for
    a stage stepped back, nor for a new change starting over)."""
    if before is None:
        return []
    found = []
    if STAGES.index(now.stage) > STAGES.index(before.stage):
        found.append(Cue.STAGE_DONE)
    if now.locked and not before.locked:
        found.append(Cue.LOCKED)
    if (before.live and not now.live) or (before.link_up and not now.link_up):
        found.append(Cue.WARNING)
    return found


# the player, installed once per page; its status line says whether sound can play
PLAYER_JS = (
    "if(!window.demolitionCues){window.demolitionCues={ctx:null,played:[],"
    "tones:{stage:[[660,0,.15],[880,.18,.2]],locked:[[523,0,.12],[659,.14,.12],[784,.28,.25]],"
    "warning:[[220,0,.35],[165,.38,.45]]},"
    "unlock:function(){var c=this;if(!c.ctx){try{c.ctx=new(window.AudioContext||"
    "window.webkitAudioContext)()}catch(e){return}}if(c.ctx.state!=='running'){c.ctx.resume()}},"
    # a cue plays once: its element is drawn again when the page rebuilds its panel (a reconnect,
    # an element added beside it), and its handler runs again; a new console run starts afresh
    "heard:{run:null,serial:0},"
    "cue:function(kind,run,serial){var h=this.heard;if(h.run===run&&serial<=h.serial){return}"
    "h.run=run;h.serial=serial;this.play(kind)},"
    "play:function(kind){this.played.push(kind);this.unlock();var c=this.ctx;"
    "if(!c||c.state!=='running'){return}var t0=c.currentTime;"
    "(this.tones[kind]||[]).forEach(function(n){var o=c.createOscillator(),g=c.createGain();"
    "o.frequency.value=n[0];o.type=kind==='warning'?'square':'sine';"
    "g.gain.setValueAtTime(.0001,t0+n[1]);g.gain.exponentialRampToValueAtTime(.25,t0+n[1]+.02);"
    "g.gain.exponentialRampToValueAtTime(.0001,t0+n[1]+n[2]);o.connect(g);g.connect(c.destination);"
    "o.start(t0+n[1]);o.stop(t0+n[1]+n[2]+.05)})},"
    "status:function(){var c=this.ctx;return c&&c.state==='running'?'sound on':"
    "'sound blocked by the browser: click anywhere on this page to allow it'}};"
    "var d=window.demolitionCues;['pointerdown','keydown'].forEach(function(k){"
    "document.addEventListener(k,function(){d.unlock()},true)});d.unlock();"
    "setInterval(function(){document.querySelectorAll('.demolition-sound-status')"
    ".forEach(function(e){e.textContent=d.status()})},500)}"
)


def player_html(enabled: bool) -> str:
    """The page's sound element at rest: the player installed, and its status line."""
    if not enabled:
        return '<div style="padding:0 12px;font-size:12px;color:#aaa">sound cues off</div>'
    return (
        f'<img src="data:," alt="" style="display:none" onerror="{PLAYER_JS}">'
        '<div class="demolition-sound-status" style="padding:0 12px;font-size:12px;color:#aaa">'
        "sound blocked by the browser: click anywhere on this page to allow it</div>"
    )


def cue_html(cue: Cue, serial: int, run: str = "") -> str:
    """The sound element playing ``cue``: a new image each time (``serial``, counting up within
    the console's ``run``), so its handler runs again, then the status line as at rest. The
    player plays each (run, serial) once, however often the page draws the element again."""
    call = f"window.demolitionCues&&window.demolitionCues.cue('{cue.value}','{run}',{serial})"
    return (
        f'<img src="data:,{serial}" alt="" style="display:none" onerror="{PLAYER_JS};{call}">'
        '<div class="demolition-sound-status" style="padding:0 12px;font-size:12px;color:#aaa">'
        f"cue: {cue.value}</div>"
    )
