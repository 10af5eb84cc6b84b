"""The guidance as an operator reads it at a glance (issue 16): the main move big, in the words of
the machine's controls, a light bar of the stage's main error (how far and which way; in
initialization a bullseye of the base's offset), the other moves smaller, each coloured by how
close it is; the numbers block, coloured the same way; the stage timeline; the legend of the 3D
scene.

HTML for viser's ``gui.add_html``, built from the planner's moves alone
(console.core.directions). Colour is never the only signal: every move also
says "on target" or "near" in words and with a mark, so it reads in grey and
for a colour-blind operator.
"""

from __future__ import annotations

import html
import math

from console.core.directions import Closeness, Move, StageError, closeness
from console.core.stages import TIMED_STAGES, Measures, Stage, Tolerances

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
# the numbers block's marks: the same signs, without the words (a dozen numbers on a line)
NUMBER_MARK = {Closeness.ON_TARGET: " ✔", Closeness.NEAR: " ●", Closeness.FAR: ""}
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
    + ".dg-error{font-size:1.05em;font-weight:600;margin-top:4px}"
    + ".dg-conv{font-size:11px;color:#aaa}"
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


def _kind(closeness_now: Closeness, live: bool) -> str:
    """The style class of a thing this close: its closeness's while live, grey when held."""
    return _CLASS[closeness_now] if live else "dg-stale"


def bar_fill(ratio: float, sign: float) -> float:
    """How much of the bar's half an error of ``ratio`` tolerances fills, 0 to 1, signed (+:
    towards its increasing word's end)."""
    return math.copysign(ratio / (ratio + BAR_KNEE), sign)


def light_bar_html(error: StageError, words: tuple[str, str], live: bool = True) -> str:
    """The stage's main error as a bar centred on the target, its green middle the tolerance,
    filled from the middle towards the way to move, chevrons in the fill, the error named and
    measured over it; its ends say which way is which (``words``: the decreasing and the
    increasing word of the control that closes it)."""
    kind = _kind(error.closeness, live)
    fill = bar_fill(error.ratio, error.sign)
    tolerance = 1.0 / (1.0 + BAR_KNEE)  # of the half-bar
    width_pct = abs(fill) * 50.0
    left_pct = 50.0 if fill >= 0 else 50.0 - width_pct
    chevron = "▶" if fill >= 0 else "◀"
    chevrons = chevron * max(1, min(3, int(abs(fill) * 4)))
    low, high = (html.escape(w) for w in words)
    return (
        _error_caption(error, live) + f'<div class="dg-bar {kind}">'
        f'<div class="dg-tol" style="left:{50 - tolerance * 50:.2f}%;'
        f'width:{tolerance * 100:.2f}%"></div>'
        f'<div class="dg-fill" style="left:{left_pct:.2f}%;width:{width_pct:.2f}%">'
        f'{chevrons}</div><div class="dg-mid"></div></div>'
        f'<div class="dg-ends"><span>◀ {low}</span><span>target</span><span>{high} ▶</span>'
        "</div>"
    )


def _error_caption(error: StageError, live: bool) -> str:
    kind = _kind(error.closeness, live)
    mark = MARK[error.closeness] if live else "held"
    note = f' <span class="dg-mark">{mark}</span>' if mark else ""
    return f'<div class="dg-error {kind}">{html.escape(error.text())}{note}</div>'


def _plane_point(forward_m: float, left_m: float, tolerance_m: float) -> tuple[float, float]:
    """Where the base stands on the bullseye, (right, down) in its half-size: the parking place
    at the centre, forward up, left to the left; the distance squeezed as the bar's is (the
    tolerance a fifth of the way out, far offsets still apart). ``forward_m``, ``left_m``: the
    parking place from the base (so the base is behind a parking place ahead of it; the small
    turn between the two frames is not drawn)."""
    r = math.hypot(forward_m, left_m)
    if r == 0.0:
        return 0.0, 0.0
    q = r / tolerance_m
    scale = (q / (q + BAR_KNEE)) / r
    # the base is where the parking place is not: {B*} ahead and to the left puts the base below
    # the centre and to its right
    return left_m * scale, forward_m * scale


def bullseye_html(
    error: StageError, yaw_rad: float, near_factor: float, live: bool = True, size_px: int = 150
) -> str:
    """Initialization's light bar in two dimensions: the parking place at the centre, its
    tolerance a green circle and the near one amber, the base a dot with a tick the way it faces,
    forward up and left to the left. Drive the dot into the green circle."""
    assert error.plane_m is not None
    kind = _kind(error.closeness, live)
    rgb = CLOSENESS_RGB[error.closeness] if live else STALE_RGB
    forward, left = error.plane_m
    right, down = _plane_point(forward, left, error.tolerance)
    half = size_px / 2.0
    cx, cy = half + right * (half - 6), half + down * (half - 6)
    circles = "".join(
        f'<circle cx="{half:.1f}" cy="{half:.1f}" r="{(q / (q + BAR_KNEE)) * (half - 6):.1f}" '
        f'fill="{fill}" stroke="{stroke}" stroke-width="1.5"/>'
        for q, fill, stroke in (
            (near_factor, "rgba(245,175,30,0.12)", _css(CLOSENESS_RGB[Closeness.NEAR])),
            (1.0, "rgba(60,205,110,0.45)", _css(CLOSENESS_RGB[Closeness.ON_TARGET])),
        )
    )
    # the base faces its own forward, turned from the parking place's by -yaw (yaw: {B*} from {B})
    heading = -yaw_rad
    tick = 16.0
    tx, ty = cx - tick * math.sin(heading), cy - tick * math.cos(heading)
    cross = (
        f'<line x1="{half:.1f}" y1="4" x2="{half:.1f}" y2="{size_px - 4}" stroke="#777"/>'
        f'<line x1="4" y1="{half:.1f}" x2="{size_px - 4}" y2="{half:.1f}" stroke="#777"/>'
    )
    dot = (
        f'<line x1="{cx:.1f}" y1="{cy:.1f}" x2="{tx:.1f}" y2="{ty:.1f}" stroke="{_css(rgb)}" '
        f'stroke-width="3"/><circle cx="{cx:.1f}" cy="{cy:.1f}" r="7" fill="{_css(rgb)}" '
        'stroke="#111" stroke-width="1.5"/>'
    )
    return (
        _error_caption(error, live)
        + f'<div class="dg-eye {kind}"><div style="text-align:center;font-size:11px;'
        'color:#aaa">▲ forward</div><div style="display:flex;align-items:center;'
        'justify-content:center;gap:6px;font-size:11px;color:#aaa"><span>left</span>'
        f'<svg width="{size_px}" height="{size_px}" viewBox="0 0 {size_px} {size_px}" '
        f'role="img" aria-label="base {html.escape(error.text())}">{cross}{circles}{dot}</svg>'
        "<span>right</span></div>"
        '<div style="text-align:center;font-size:11px;color:#aaa">back ▼ · the dot is the base, '
        "the centre its parking place</div></div>"
    )


def _move_line(move: Move, live: bool, main: bool) -> str:
    kind = _kind(move.closeness, live)
    mark = MARK[move.closeness] if live else "stale"
    note = f' <span class="dg-mark">{mark}</span>' if mark else ""
    size = "dg-main" if main else "dg-move"
    return f'<div class="{size} {kind}">{html.escape(move.text())}{note}</div>'


def moves_html(
    moves: tuple[Move, ...],
    error: StageError | None,
    words: dict[str, tuple[str, str]],
    live: bool,
    why_not_live: str | None = None,
    yaw_rad: float = 0.0,
    near_factor: float = 3.0,
) -> str:
    """The main move in large type, the stage's main error's light bar (initialization's a
    bullseye, with the base's ``yaw_rad``), then the other moves smaller. ``words``: per axis,
    its decreasing and increasing words (the bar's ends). Not live: the last moves and error
    greyed and the reason, or nothing to show."""
    if not moves:
        reason = html.escape(why_not_live or "nothing to move")
        return (
            f'<div style="{PAD};color:{_css(STALE_RGB)};font-size:1.1em">no numbers: {reason}</div>'
        )
    main, rest = moves[0], moves[1:]
    parts = [_move_line(main, live, True)]
    if error is not None and error.plane_m is not None:
        parts.append(bullseye_html(error, yaw_rad, near_factor, live))
    elif error is not None:
        parts.append(light_bar_html(error, words[error.axis], live))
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


def _number(value: float | None, tolerance: float | None, unit: str, scale: float, near: float,
            digits: int = 1, signed: bool = True) -> str:  # fmt: skip
    """One number of the numbers block: signed, coloured and marked by its closeness to
    ``tolerance`` (its own unit; None: no tolerance, plain), N/A when not known."""
    if value is None or not math.isfinite(value):
        return '<span class="dg-stale">N/A</span>'
    text = f"{value * scale:{'+' if signed else ''}.{digits}f} {unit}".replace("-", "−")
    if tolerance is None or not math.isfinite(tolerance):
        return f"<span>{text}</span>"
    kind = closeness(abs(value), tolerance, near)
    mark = NUMBER_MARK[kind]
    return f'<span class="{_CLASS[kind]}">{text}{mark}</span>'


def numbers_html(
    m: Measures | None,
    tolerances: Tolerances,
    joints_shown: bool,
    collision_margin_m: float | None,
) -> str:
    """The engineer's numbers under the guidance, each coloured and marked as the moves are (✔
    within its tolerance, ● near), with their sign conventions: the base's offsets are the
    parking place seen from the base (+ forward, + left, + counter-clockwise), a joint's "to go"
    is target minus present. ``joints_shown``: the joints' and spheres' lines (not from range
    alignment on, where joint 4 turns away from preparation's target by design)."""
    tol, near = tolerances, tolerances.near_factor
    mm, deg = 1000.0, 180.0 / math.pi
    forward, sideways, yaw = m.base_offsets if m else (None, None, None)
    rows = [
        f"<b>Base</b> forward {_number(forward, tol.base_m, 'mm', mm, near, 0)}, "
        f"sideways {_number(sideways, tol.base_m, 'mm', mm, near, 0)}, "
        f"yaw {_number(yaw, tol.base_yaw_rad, '°', deg, near)}"
        "<div class='dg-conv'>the parking place from the base: + forward, + left, "
        "+ counter-clockwise</div>"
    ]
    if joints_shown:
        deltas = m.joint_deltas_rad if m else (None,) * 5
        joint_tol = m.joint_tolerances_rad if m else (None,) * 5
        spheres = m.sphere_errors_m if m else (None, None)
        rows.append(
            "<b>Joints to go</b> "
            + ", ".join(
                f"θ{i + 1} {_number(d, t, '°', deg, near)}"
                for i, (d, t) in enumerate(zip(deltas, joint_tol))
            )
            + "<div class='dg-conv'>target − present</div>"
        )
        rows.append(
            f"<b>Spheres</b> joint 3 {_number(spheres[0], tol.sphere_m, 'mm', mm, near, 0, False)}"
            f", joint 4 {_number(spheres[1], tol.sphere_m, 'mm', mm, near, 0, False)}"
        )
    distance = m.hitch_tee_distance_m if m else None
    angle = m.angle_left_rad if m else None
    rows.append(
        f"<b>{{W}}–{{T}}</b> {_number(distance, tol.dock_m, 'mm', mm, near, 0, False)}, "
        f"angle left {_number(angle, tol.aligned_rad, '°', deg, near)}, "
        f"collision margin {_number(collision_margin_m, None, 'mm', mm, near, 0, False)}"
    )
    return (
        f'<div class="dg-numbers" style="{PAD};font-size:13px;line-height:1.45">'
        + "".join(f'<div style="margin-bottom:4px">{row}</div>' for row in rows)
        + "</div>"
    )
