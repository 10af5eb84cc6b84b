"""The page's own alarm for a lost console: it covers the whole page unless the console keeps
saying it is there.

The console sends a small style sheet every BEAT_S. It puts a full-page
"console lost" layer over everything (``body::after``, so no panel or canvas
can be above it), but only LOST_AFTER_S after the sheet arrived: a CSS
animation delay, which the browser runs by itself, with no script and no
server. Each beat switches between two animation names, which restarts the
delay; when the beats stop (the process died, the network went, the tick
froze), the layer shows within LOST_AFTER_S. When the page reconnects,
viser rebuilds its panel from the console's current state, so the layer goes
with the first fresh beat.
"""

from __future__ import annotations

BEAT_S = 0.5  # how often the console says it is there
LOST_AFTER_S = 1.5  # silence this long: the page says the console is lost (SPEC 9: within 2 s)
LOST_TEXT = "CONSOLE LOST\\A do not use this view: nothing on it is live"

_SHEET = """<style>
body::after {{
  content: "{text}";
  white-space: pre; position: fixed; inset: 0; z-index: 2147483647;
  display: flex; align-items: center; justify-content: center; text-align: center;
  background: rgba(110, 0, 0, 0.94); color: #fff; font: 700 44px/1.5 sans-serif;
  opacity: 0; pointer-events: none;
  animation: console-lost-{phase} 1ms linear {delay_s}s forwards;
}}
@keyframes console-lost-0 {{ to {{ opacity: 1; pointer-events: auto; }} }}
@keyframes console-lost-1 {{ to {{ opacity: 1; pointer-events: auto; }} }}
</style>"""


def beat_sheet(beat: int) -> str:
    """The style sheet of one beat (the counter alternates the animation's name)."""
    return _SHEET.format(text=LOST_TEXT, phase=beat % 2, delay_s=LOST_AFTER_S)
