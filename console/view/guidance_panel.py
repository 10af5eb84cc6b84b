"""The guidance as an operator reads it at a glance (issue 16): the main move big, in the words of
the machine's controls, a light bar of how far and which way, the other moves smaller, each
coloured by how close it is; the stage timeline; the legend of the 3D scene.

HTML for viser's ``gui.add_html``, built from the planner's moves alone
(console.core.directions). Colour is never the only signal: every move also
says "on target" or "near" in words and with a mark, so it reads in grey and
for a colour-blind operator.
"""

from __future__ import annotations

import html
import math

from console.core.directions import Closeness, Move
from console.core.stages import TIMED_STAGES, Stage

# text per closeness on the panel's dark theme: green on target, amber near, near-white far
CLOSENESS_RGB = {
    Closeness.ON_TARGET: (60, 205, 110),
    Closeness.NEAR: (245, 175, 30),
    Closeness.FAR: (235, 235, 235),
}
STALE_RGB = (140, 140, 150)
PAD = "padding:0 12px"  # where the panel's markdown sits
CSS_CLASS = "demolition-guidance"  # what a page's large type enlarges (console/view/pages.py)
MARK = {Closeness.ON_TARGET: "✔ on target", Closeness.NEAR: "● near", Closeness.FAR: ""}
# the light bar's scale: a move of r tolerances fills r / (r + BAR_KNEE) of its half: the
# tolerance is a fifth of it, and far moves still differ
BAR_KNEE = 4.0
STAGE_RGB = {
    Stage.INITIALIZATION: (90, 140, 220),
    Stage.PREPARATION: (160, 60, 220),
    Stage.RANGE_ALIGNMENT: (60, 200, 255),
    Stage.ANGLE_ALIGNMENT: (255, 200, 40),
}


def _css(rgb: tuple[int, int, int]) -> str:
    return f"rgb({rgb[0]},{rgb[1]},{rgb[2]})"


# What every update shares, sent once (STYLE_SHEET, in an element of its own): each update then
# carries only what changes, its classes and numbers (it goes to every page ten times a second).
_CLASS = {Closeness.ON_TARGET: "dg-on", Closeness.NEAR: "dg-near", Closeness.FAR: "dg-far"}
STYLE_SHEET = (
    "<style>"
    + "".join(f".{_CLASS[c]}{{color:{_css(rgb)}}}" for c, rgb in CLOSENESS_RGB.items())
    + f".dg-stale{{color:{_css(STALE_RGB)}}}"
    + ".dg-stale .dg-fill{background:"
    + _css(STALE_RGB)
    + "}"
    + "".join(
        f".{_CLASS[c]} .dg-fill{{background:{_css(rgb)}}}" for c, rgb in CLOSENESS_RGB.items()
    )
    + ".dg-main{font-size:1.9em;font-weight:700;line-height:1.25}"
    + ".dg-move{font-size:1.05em;font-weight:500;line-height:1.25}"
    + ".dg-mark{font-size:0.6em;font-weight:500}"
    + ".dg-bar{position:relative;height:22px;border-radius:4px;background:#3a3a3e;"
    "margin-top:4px}"
    + ".dg-tol{position:absolute;top:0;bottom:0;background:rgba(60,205,110,0.45)}"
    + ".dg-fill{position:absolute;top:3px;bottom:3px;border-radius:3px;color:#111;"
    "font-size:12px;line-height:16px;text-align:center;overflow:hidden}"
    + ".dg-mid{position:absolute;left:50%;top:0;bottom:0;width:2px;margin-left:-1px;"
    "background:#eee}"
    + ".dg-ends{display:flex;justify-content:space-between;font-size:11px;color:#aaa;"
    "margin-bottom:6px}" + "</style>"
)


def bar_fill(move: Move) -> float:
    """How much of the bar's half the move fills, 0 to 1 (signed: + towards its increasing
    word's end)."""
    r = move.ratio
    return math.copysign(r / (r + BAR_KNEE), move.signed)


def light_bar_html(move: Move, words: tuple[str, str], live: bool = True) -> str:
    """A bar centred on the target, its green middle the tolerance, filled from the middle
    towards the way to move, chevrons in the fill; its ends say which way is which
    (``words``: the decreasing and the increasing word)."""
    kind = _CLASS[move.closeness] if live else "dg-stale"
    fill = bar_fill(move)
    tolerance = 1.0 / (1.0 + BAR_KNEE)  # of the half-bar
    width_pct = abs(fill) * 50.0
    left_pct = 50.0 if fill >= 0 else 50.0 - width_pct
    chevron = "▶" if fill >= 0 else "◀"
    chevrons = chevron * max(1, min(3, int(abs(fill) * 4)))
    low, high = (html.escape(w) for w in words)
    return (
        f'<div class="dg-bar {kind}">'
        f'<div class="dg-tol" style="left:{50 - tolerance * 50:.2f}%;'
        f'width:{tolerance * 100:.2f}%"></div>'
        f'<div class="dg-fill" style="left:{left_pct:.2f}%;width:{width_pct:.2f}%">'
        f'{chevrons}</div><div class="dg-mid"></div></div>'
        f'<div class="dg-ends"><span>◀ {low}</span><span>target</span><span>{high} ▶</span>'
        "</div>"
    )


def _move_line(move: Move, live: bool, main: bool) -> str:
    kind = _CLASS[move.closeness] if live else "dg-stale"
    mark = MARK[move.closeness] if live else "stale"
    note = f' <span class="dg-mark">{mark}</span>' if mark else ""
    size = "dg-main" if main else "dg-move"
    return f'<div class="{size} {kind}">{html.escape(move.text())}{note}</div>'


def moves_html(
    moves: tuple[Move, ...],
    words: dict[str, tuple[str, str]],
    live: bool,
    why_not_live: str | None = None,
) -> str:
    """The main move in large type with its light bar, then the others smaller. ``words``: per
    axis, its decreasing and increasing words (the bar's ends). Not live: the last moves greyed
    and the reason, or nothing to show."""
    if not moves:
        reason = html.escape(why_not_live or "nothing to move")
        return (
            f'<div style="{PAD};color:{_css(STALE_RGB)};font-size:1.1em">no numbers: {reason}</div>'
        )
    main, rest = moves[0], moves[1:]
    parts = [_move_line(main, live, True), light_bar_html(main, words[main.axis], live)]
    parts += [_move_line(m, live, False) for m in rest]
    if not live:
        parts.append(
            f'<div class="dg-stale">numbers held: {html.escape(why_not_live or "not live")}</div>'
        )
    return f'<div class="{CSS_CLASS}" style="{PAD}">{"".join(parts)}</div>'


def timeline_html(stage_times_s: dict[Stage, float], stage: Stage) -> str:
    """The change so far as one bar: each stage's time a segment in its colour, the present one
    outlined, with the seconds under it."""
    total = sum(stage_times_s.get(s, 0.0) for s in TIMED_STAGES)
    if total <= 0:
        return ""
    segments, labels = [], []
    for s in TIMED_STAGES:
        seconds = stage_times_s.get(s, 0.0)
        if seconds <= 0:
            continue
        pct = 100.0 * seconds / total
        outline = "outline:2px solid #eee;outline-offset:-2px;" if s is stage else ""
        segments.append(
            f'<div title="{html.escape(s)}" style="width:{pct:.2f}%;{outline}'
            f'background:{_css(STAGE_RGB[s])}"></div>'
        )
        labels.append(f"{html.escape(s)} {seconds:.0f} s")
    return (
        f'<div style="{PAD}"><div style="display:flex;height:10px;border-radius:3px;'
        f'overflow:hidden;margin-top:2px">{"".join(segments)}</div>'
        f'<div style="font-size:11px;color:#aaa">{" · ".join(labels)}</div></div>'
    )


def legend_html(items: list[tuple[str, tuple[int, int, int]]]) -> str:
    """What each colour in the scene is: (what, colour) each, a swatch beside the words."""
    rows = "".join(
        f'<div><span style="display:inline-block;width:14px;height:10px;margin-right:6px;'
        f'background:{_css(rgb)};border:1px solid #888"></span>{html.escape(what)}</div>'
        for what, rgb in items
    )
    return f'<div style="{PAD};font-size:12px;line-height:1.5">{rows}</div>'
