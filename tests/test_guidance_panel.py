"""The panel's guidance read as an operator reads it (issue 16 items 2, 3 and 8): the light bar is
the stage's main error and fills the way to move, initialization's bullseye puts the base where
it is, every number is coloured and marked by its tolerance, and the convergence plot follows
each stage's main error, greyed and said when the data is held.

The HTML is parsed, not matched as text; the console's own panel is read from the demo stepped
as the screenshot tests step it.
"""

from __future__ import annotations

import math
import re
import time
from html.parser import HTMLParser

import numpy as np
import pytest
from test_console_screenshots import stepped_console

from console.core.directions import StageError, Unit
from console.core.stages import Stage, Tolerances
from console.view.console_view import CONVERGENCE_EVERY_S
from console.view.guidance_panel import (
    BAR_KNEE,
    bullseye_html,
    light_bar_html,
    numbers_html,
)


class _Elements(HTMLParser):
    """Every element's tag, attributes and own text, in document order."""

    VOID = {"br", "circle", "line"}  # no text of their own

    def __init__(self, text: str) -> None:
        super().__init__()
        self.found: list[tuple[str, dict[str, str], str]] = []
        self._open: list[int] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.found.append((tag, dict(attrs), ""))
        if tag not in self.VOID:
            self._open.append(len(self.found) - 1)

    def handle_startendtag(self, tag, attrs):
        self.found.append((tag, dict(attrs), ""))

    def handle_endtag(self, tag):
        if self._open and tag not in self.VOID:
            self._open.pop()

    def handle_data(self, data):
        if self._open:
            i = self._open[-1]
            tag, attrs, text = self.found[i]
            self.found[i] = (tag, attrs, text + data)

    def of_class(self, name: str):
        return [e for e in self.found if name in e[1].get("class", "").split()]

    def styled(self, element) -> dict[str, float]:
        """An element's percentages: {"left": 50.0, "width": 12.5}."""
        style = element[1].get("style", "")
        return {k: float(v) for k, v in re.findall(r"([a-z]+):([-\d.]+)%", style)}


def _error(amount, sign, tolerance=0.02, unit=Unit.METRE, plane=None, name="{W}-{T} distance"):
    from console.core.directions import closeness

    return StageError(
        name=name,
        amount=amount,
        unit=unit,
        tolerance=tolerance,
        axis="theta4",
        sign=sign,
        closeness=closeness(amount, tolerance, 3.0),
        plane_m=plane,
    )


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_light_bar_fills_from_the_target_the_way_to_move(sign):
    words = ("clockwise", "counter-clockwise")
    far = _Elements(light_bar_html(_error(0.2, sign), words))
    (fill,) = far.of_class("dg-fill")
    box = far.styled(fill)
    # ten tolerances: 10 / (10 + knee) of the half-bar, from the middle towards the sign's end
    assert box["width"] == pytest.approx(50.0 * 10 / (10 + BAR_KNEE), abs=0.01)
    assert box["left"] == pytest.approx(50.0 if sign > 0 else 50.0 - box["width"], abs=0.01)
    assert fill[2].strip() == ("▶▶" if sign > 0 else "◀◀")
    (caption,) = far.of_class("dg-error")
    assert caption[2].startswith("{W}-{T} distance 200 mm")
    assert far.of_class("dg-bar")[0][1]["class"].split()[1] == "dg-far"
    ends = far.of_class("dg-ends")
    assert ends and "◀ clockwise" in light_bar_html(_error(0.2, sign), words)
    # within the tolerance: the fill stays inside the green middle, marked in words
    on = _Elements(light_bar_html(_error(0.015, sign), words))
    (fill,) = on.of_class("dg-fill")
    (tolerance,) = on.of_class("dg-tol")
    assert on.styled(fill)["width"] <= on.styled(tolerance)["width"] / 2 + 1e-9
    assert "on target" in light_bar_html(_error(0.015, sign), words).split("dg-bar")[0]
    assert on.of_class("dg-bar")[0][1]["class"].split()[1] == "dg-on"
    # held: grey, and said
    held = light_bar_html(_error(0.015, sign), words, live=False)
    assert "dg-stale" in held and "held" in held and "dg-on" not in held


def _dot(svg_html: str) -> tuple[float, float, float]:
    """The base's dot on the bullseye: (x, y, half the size)."""
    circles = [e for e in _Elements(svg_html).found if e[0] == "circle"]
    dot = [c for c in circles if c[1].get("r") == "7"]
    (svg,) = [e for e in _Elements(svg_html).found if e[0] == "svg"]
    assert len(dot) == 1
    return float(dot[0][1]["cx"]), float(dot[0][1]["cy"]), float(svg[1]["width"]) / 2


def test_the_bullseye_puts_the_base_where_it_stands_from_its_parking_place():
    """The parking place 0.4 m ahead and 0.2 m to the left: the base is behind it and to its
    right, so its dot is below the centre and right of it; driving forward (the parking place
    coming nearer) brings it up towards the centre; on target it is inside the green circle."""
    tolerance = Tolerances().base_m

    def dot(forward, left):
        error = _error(math.hypot(forward, left), 1.0, tolerance, plane=(forward, left))
        return _dot(bullseye_html(error, 0.0, 3.0))

    x, y, half = dot(0.4, 0.2)
    assert x > half and y > half and (y - half) > (x - half)
    x2, y2, _ = dot(0.2, 0.2)
    assert math.hypot(x2 - half, y2 - half) < math.hypot(x - half, y - half)
    x3, y3, _ = dot(0.02, -0.01)
    green_r = (1 / (1 + BAR_KNEE)) * (half - 6)
    assert math.hypot(x3 - half, y3 - half) < green_r
    assert x3 < half  # the parking place to the right: the base to its left


def _number_spans(text: str) -> list[tuple[str, str]]:
    return [
        (e[1].get("class", ""), e[2])
        for e in _Elements(text).found
        if e[0] == "span" or "dg-conv" in e[1].get("class", "")
    ]


def test_every_number_is_signed_coloured_and_marked_by_its_tolerance():
    from console.core.stages import Measures

    tol = Tolerances()
    m = Measures(
        base_offsets=(0.034, -0.2, math.radians(-1.0)),  # on target, far, on target
        joint_deltas_rad=tuple(math.radians(d) for d in (0.1, -4.0, 2.0, 0.0, 9.0)),
        sphere_errors_m=(0.01, 0.07),  # on target, near
        hitch_angle_rad=math.radians(9.0),
        hitch_tee_distance_m=0.3,
        angle_left_rad=math.radians(3.0),  # near
        lock_engaged=None,
        joint_tolerances_rad=(math.radians(1.0),) * 5,
    )
    spans = _number_spans(numbers_html(m, tol, True, 0.538))
    numbers = [(cls, text) for cls, text in spans if "dg-conv" not in cls]
    texts = [t for _, t in numbers]
    assert texts[:3] == ["+34 mm ✔", "−200 mm", "−1.0 ° ✔"]
    assert [c for c, _ in numbers[:3]] == ["dg-on", "dg-far", "dg-on"]
    assert ("dg-near", "+2.0 ° ●") in numbers  # theta3: two tolerances
    assert ("dg-on", "10 mm ✔") in numbers and ("dg-near", "70 mm ●") in numbers
    assert ("dg-near", "+3.0 ° ●") in numbers  # the angle left
    assert ("", "538 mm") in numbers  # the collision margin: no tolerance, no colour
    conventions = " ".join(t for c, t in spans if "dg-conv" in c)
    assert "+ forward, + left, + counter-clockwise" in conventions
    assert "target − present" in conventions
    # from range alignment on, the joints' lines go; nothing known reads N/A, uncoloured
    later = _number_spans(numbers_html(None, tol, False, None))
    assert "Joints" not in numbers_html(None, tol, False, None)
    assert all(text == "N/A" for cls, text in later if "dg-conv" not in cls)


def _plot(view):
    data = view.convergence.data
    return view.convergence.visible, view.convergence.title, [np.asarray(d) for d in data]


def test_the_convergence_plot_follows_each_stages_main_error_and_greys_when_held():
    """Through the demo: in each stage the plot shows that stage's main error (its name in the
    title, its values the guidance's, in mm or degrees) with the tolerance line; preparation's is
    not empty; while the link is silent the line is grey and the title says why; the light bar's
    caption is the same error."""
    from test_console_screenshots import LINK_SILENT_S, stepped_frames

    checks = {
        28.0: Stage.INITIALIZATION,
        45.0: Stage.PREPARATION,
        47.6: None,  # the link silent: held
        70.0: Stage.RANGE_ALIGNMENT,
        81.0: Stage.ANGLE_ALIGNMENT,
    }
    seen = {}
    with stepped_console() as (app, link, camera):
        view = app.view
        moments = sorted(checks)
        for at_s, state in stepped_frames(app, link, camera):
            if not moments:
                break
            if at_s < moments[0] - CONVERGENCE_EVERY_S - 0.2:
                continue
            time.sleep(CONVERGENCE_EVERY_S / 5)  # the plot is sent every CONVERGENCE_EVERY_S
            if at_s < moments[0]:
                continue
            key = moments.pop(0)
            stroke = view.convergence.series[1]["stroke"]
            seen[key] = (state.guidance, _plot(view), view.guidance.content, stroke)
    assert LINK_SILENT_S[0] < 47.6 < LINK_SILENT_S[1]
    for at_s, stage in checks.items():
        g, (visible, title, (x, y, tolerance)), panel, stroke = seen[at_s]
        assert visible, (at_s, title)
        assert len(x) >= 2 and np.all(np.diff(x) > 0) and x[-1] <= 0.0 and x[0] >= -30.0
        if stage is None:  # held
            assert not g.live
            assert ": held, sensor data is stale" in title
            assert stroke == "#8c8c96"  # grey
            continue
        assert g.live and g.stage is stage and g.error is not None
        assert title.startswith(g.error.name + ", ") and stroke != "#8c8c96"
        unit = 1000.0 if g.error.unit is Unit.METRE else 180.0 / math.pi
        assert tolerance == pytest.approx(g.error.tolerance * unit)
        # its latest point is the error as it was at most a send interval ago: the same order
        assert (
            0.2 * g.error.amount * unit <= y[-1] + 0.01 * tolerance[0] <= 5 * g.error.amount * unit
        )
        caption = _Elements(panel).of_class("dg-error")
        assert caption and caption[0][2].startswith(g.error.name), panel
        if stage is Stage.INITIALIZATION:
            assert "<svg" in panel
        else:
            assert _Elements(panel).of_class("dg-bar")
    # the stages' errors, as the issue names them
    names = {seen[s][0].stage: seen[s][0].error.name for s in checks if checks[s] is not None}
    assert names[Stage.INITIALIZATION] == "base offset"
    assert names[Stage.PREPARATION] in ("joint 3 sphere", "joint 4 sphere", "quick-hitch angle")
    assert names[Stage.RANGE_ALIGNMENT] == "{W}-{T} distance"
    assert names[Stage.ANGLE_ALIGNMENT] == "angle left"


def test_the_timeline_is_the_change_so_far_each_stage_its_share():
    """Issue 16 item 8: one bar, each stage's time a segment as wide as its share of the change
    so far, in the stage's colour, the present stage outlined, the seconds written under it; a
    stage not yet begun has no segment; before anything, no bar."""
    from console.view.guidance_panel import STAGE_RGB, timeline_html

    times = {
        Stage.INITIALIZATION: 30.0,
        Stage.PREPARATION: 10.0,
        Stage.RANGE_ALIGNMENT: 0.0,
        Stage.ANGLE_ALIGNMENT: 0.0,
    }
    text = timeline_html(times, Stage.PREPARATION)
    segments = [e for e in _Elements(text).found if e[1].get("title")]
    assert [e[1]["title"] for e in segments] == ["initialization", "preparation"]
    widths = [float(re.search(r"width:([\d.]+)%", e[1]["style"]).group(1)) for e in segments]
    assert widths == pytest.approx([75.0, 25.0])
    for element, stage in zip(segments, (Stage.INITIALIZATION, Stage.PREPARATION)):
        r, g, b = STAGE_RGB[stage]
        assert f"background:rgb({r},{g},{b})" in element[1]["style"]
    assert "outline" in segments[1][1]["style"] and "outline" not in segments[0][1]["style"]
    assert "initialization 30 s · preparation 10 s" in text
    assert timeline_html(dict.fromkeys(times, 0.0), Stage.INITIALIZATION) == ""
