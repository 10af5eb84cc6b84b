"""Viewpoints for each stage (issue 7): where the operator's 3D camera goes, from where the robot
must be.

Pure geometry on world-frame poses; the view applies the result to the
browsers. Each view is framed on the target base pose {B*} and {T}, which
stand still while the robot drives up, so a view does not chase the robot.
Initialization wants the parking place and the attachment together from
above; preparation the whole arm from its side; the two alignment stages a
side view square to the arm plane, close to {T}, where the quick-hitch's
turn about joint 4 is seen without foreshortening. All but the top view look
from the robot's right (-Y of {B*}), where the screen's right is the robot's
forward. The distances are chosen to frame this robot (about 4 m long, arm
up to 3 m high) on a 1400 x 850 page at FOV_RAD, left of the panel;
:func:`fit_to_page` moves them back and aside for a page of another shape
(a portrait tablet, a small screen), so that what they frame stays clear of
the panel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.core.stages import Stage

FOLLOW = "Follow the stage"
OVERVIEW, ARM, SIDE, TOP = "Overview", "Arm from the side", "Side of the arm plane", "Top"
PRESETS = (FOLLOW, OVERVIEW, ARM, SIDE, TOP)
STAGE_PRESET: dict[Stage, str] = {
    Stage.INITIALIZATION: OVERVIEW,
    Stage.PREPARATION: ARM,
    Stage.RANGE_ALIGNMENT: SIDE,
    Stage.ANGLE_ALIGNMENT: SIDE,
    Stage.DONE: ARM,
}
UP = np.array([0.0, 0.0, 1.0])
# vertical; narrower than viser's 75 degrees, which bends a 4 m robot at the page's edges
FOV_RAD = 0.9
FLOOR = np.array([1.0, 1.0, 0.0])


@dataclass(frozen=True)
class Viewpoint:
    position: np.ndarray  # metres, world frame
    look_at: np.ndarray


def viewpoint(
    preset: str, stage: Stage, T_world_base: np.ndarray, p_world_tee: np.ndarray | None
) -> Viewpoint:
    """The camera for ``preset`` (FOLLOW: the stage's own), for a base pose (best {B*}) and {T}."""
    if preset == FOLLOW:
        preset = STAGE_PRESET[stage]
    base, forward, left = T_world_base[:3, 3], T_world_base[:3, 0], T_world_base[:3, 1]
    tee = (
        base + 2.8 * forward + 0.5 * UP
        if p_world_tee is None
        else np.asarray(p_world_tee, dtype=float)
    )
    right = -left
    # the panel covers the right of the page: each view looks a little ahead of its subject's
    # middle, which moves the subject left, into the part of the page that shows
    middle = 0.5 * (base + tee) * FLOOR + (base @ UP) * UP
    if preset == OVERVIEW:
        centre = middle + 0.9 * forward + 0.5 * UP
        return Viewpoint(centre - 1.0 * forward + 5.2 * right + 3.6 * UP, centre)
    if preset == ARM:
        centre = middle + 0.9 * forward + 1.1 * UP
        return Viewpoint(centre - 0.5 * forward + 5.8 * right + 1.6 * UP, centre)
    if preset == SIDE:
        # square to the arm plane ({B*}'s X-Z plane), on {T} and the quick-hitch coming down on it
        focus = tee + 0.35 * UP + 0.55 * forward
        return Viewpoint(focus + 3.0 * right + 0.4 * UP, focus)
    if preset == TOP:
        centre = middle + 0.8 * right  # the screen's right is the robot's right from above
        return Viewpoint(centre + 8.0 * UP - 1.5 * forward, centre)
    raise ValueError(f"unknown camera preset {preset!r}; one of {', '.join(PRESETS)}")


# The page the presets are framed for, and the panel's width over it (viser's, with its margin),
# CSS px. The server knows a page's canvas only by its shape: viser reports its drawing buffer,
# which the device's pixel ratio and viser's own resolution scaling multiply. A station's page is
# taken to be PAGE_HEIGHT_PX tall (720 to 1080 on the screens tried) to put the panel's width in
# proportion.
DESIGN_PAGE_PX = (1400, 850)
PANEL_PX = 340
PAGE_HEIGHT_PX = 900


def panel_share(aspect: float) -> float:
    """The share of a canvas of this shape (width / height) the panel covers."""
    return min(0.6, PANEL_PX / (aspect * PAGE_HEIGHT_PX))


DESIGN_ASPECT = DESIGN_PAGE_PX[0] / DESIGN_PAGE_PX[1]
DESIGN_SHARE = panel_share(DESIGN_ASPECT)  # as the presets were framed


def fit_to_page(view: Viewpoint, aspect: float, fov_rad: float = FOV_RAD) -> Viewpoint:
    """``view`` for a canvas of ``aspect`` (width / height): moved back along its line of sight
    by as much as the part the panel leaves is narrower than on the design page (never closer),
    and aside, so that its subject stays centred in that part."""
    share = panel_share(aspect)
    design = DESIGN_ASPECT * (1 - DESIGN_SHARE)
    back = max(1.0, design / (aspect * (1 - share)))
    sight = view.look_at - view.position
    distance = float(np.linalg.norm(sight))
    position = view.look_at - back * sight
    right = np.cross(sight / distance, UP)
    norm = float(np.linalg.norm(right))
    if norm < 1e-6:  # looking straight down: no sideways to turn to
        return Viewpoint(position, view.look_at)
    right /= norm
    # the view turns aside by as much as the panel's edge is further in than on the design page
    half_width_m = back * distance * np.tan(fov_rad / 2) * aspect
    aside = (share - DESIGN_SHARE) * half_width_m * right
    return Viewpoint(position + aside, view.look_at + aside)
