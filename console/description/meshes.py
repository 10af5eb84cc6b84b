"""Meshes of the robot and the attachments, built from trimesh primitives.

Every function returns a ``trimesh.Trimesh`` in the frame of the link it is
drawn on. Nothing here is posed: the URDF places the links, and the view
stretches the cylinders between their pins.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from console.core.model import LINK_NAMES, ArmGeometry, Attachment, Cylinder, TagPlate
from console.description.shapes import Part

SECTIONS = 24  # facets around a round part: smooth enough, few triangles

# The axis that maps a Z-aligned trimesh primitive onto each axis.
_AXIS_ROTATION = {
    "x": trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]),
    "y": trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0]),
    "z": np.eye(4),
}


def _placed(centre: tuple[float, float, float], rotation: np.ndarray | None = None) -> np.ndarray:
    transform = np.eye(4) if rotation is None else rotation.copy()
    transform[:3, 3] = centre
    return transform


def link_length_m(arm: ArmGeometry, link: str) -> float:
    """Distance along X from a link's joint to the next joint (0 where there is none)."""
    return {
        "turret": arm.l2_m,
        "upper_arm": arm.l3_m,
        "middle_arm": arm.l4_m,
        "fore_arm": arm.l5_m,
    }.get(link, 0.0)


def arm_plane_normal(link: str) -> str:
    """The axis of a link's frame that is normal to the arm plane: Y for {B} and {1}, Z for
    {2}..{5}."""
    return "y" if LINK_NAMES.index(link) < 2 else "z"


def beam(length_m: float, part: Part) -> trimesh.Trimesh:
    """A tapered box section along X from -overhang[0] to length + overhang[1]."""
    (back, front), (h0, w0), (h1, w1) = part.overhang_m, part.start_section_m, part.end_section_m
    corners = []
    for x, h, w in ((-back, h0, w0), (length_m + front, h1, w1)):
        corners += [(x, sy * h / 2, sz * w / 2) for sy in (-1, 1) for sz in (-1, 1)]
    return trimesh.convex.convex_hull(np.array(corners))


def part_mesh(part: Part, length_m: float = 0.0, sections: int = SECTIONS) -> trimesh.Trimesh:
    if part.kind == "beam":
        return beam(length_m, part)
    if part.kind == "box":
        spin = trimesh.transformations.rotation_matrix(math.radians(part.rotation_deg), [0, 0, 1])
        return trimesh.creation.box(extents=part.size_m, transform=_placed(part.centre_m, spin))
    transform = _placed(part.centre_m, _AXIS_ROTATION[part.axis])
    if part.kind == "cylinder":
        return trimesh.creation.cylinder(
            part.radius_m, part.length_m, sections=sections, transform=transform
        )
    annulus = trimesh.creation.annulus(
        part.inner_radius_m, part.radius_m, part.length_m, sections=sections
    )
    return annulus.apply_transform(transform)


def pin(
    point_m: tuple[float, float, float], normal: str, radius_m: float, length_m: float
) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(
        radius_m, length_m, sections=SECTIONS, transform=_placed(point_m, _AXIS_ROTATION[normal])
    )


def lug(
    anchor_m: np.ndarray, point_m: np.ndarray, normal: str, radius_m: float, thickness_m: float
) -> trimesh.Trimesh:
    """A plate joining a pin to its link: the hull of two discs in the arm plane."""
    axis = "xyz".index(normal)
    in_plane = [i for i in range(3) if i != axis]
    angles = np.linspace(0, 2 * math.pi, 16, endpoint=False)
    points = []
    for centre, r in ((anchor_m, 1.3 * radius_m), (point_m, radius_m)):
        for side in (-thickness_m / 2, thickness_m / 2):
            ring = np.tile(np.asarray(centre, dtype=float), (angles.size, 1))
            ring[:, in_plane[0]] += r * np.cos(angles)
            ring[:, in_plane[1]] += r * np.sin(angles)
            ring[:, axis] = centre[axis] + side
            points.append(ring)
    return trimesh.convex.convex_hull(np.vstack(points))


def pivot_anchor(arm: ArmGeometry, link: str, point_m: tuple[float, float, float]) -> np.ndarray:
    """Where a pivot's lug meets its link: the nearest point of the link's axis (its X from 0 to the
    next joint)."""
    return np.array([min(max(point_m[0], 0.0), link_length_m(arm, link)), 0.0, 0.0])


def barrel_length_m(cylinder: Cylinder) -> float:
    """The barrel fits between the pins fully retracted, with room for the rod's eye."""
    return cylinder.stroke_m[0] - 0.04


def rod_length_m(cylinder: Cylinder) -> float:
    """The rod overlaps the barrel by 5 cm fully extended, and fits inside it retracted."""
    return min(cylinder.stroke_m[1] - barrel_length_m(cylinder) + 0.05, cylinder.stroke_m[0] - 0.01)


def unit_cylinder_x(sections: int) -> trimesh.Trimesh:
    """A cylinder of diameter 1 along +X from 0 to 1: scaled by (length, diameter, diameter), any
    barrel or rod."""
    return trimesh.creation.cylinder(
        0.5, 1.0, sections=sections, transform=_placed((0.5, 0, 0), _AXIS_ROTATION["x"])
    )


def barrel_scale(cylinder: Cylinder) -> tuple[float, float, float]:
    """The unit cylinder's scale that makes it this cylinder's barrel."""
    return barrel_length_m(cylinder), cylinder.barrel_diameter_m, cylinder.barrel_diameter_m


def rod_scale(cylinder: Cylinder) -> tuple[float, float, float]:
    return rod_length_m(cylinder), cylinder.rod_diameter_m, cylinder.rod_diameter_m


def barrel(cylinder: Cylinder, sections: int) -> trimesh.Trimesh:
    """The barrel along +X from its pin at the origin."""
    length = barrel_length_m(cylinder)
    transform = _placed((length / 2, 0, 0), _AXIS_ROTATION["x"])
    return trimesh.creation.cylinder(
        cylinder.barrel_diameter_m / 2, length, sections=sections, transform=transform
    )


def rod(cylinder: Cylinder, sections: int) -> trimesh.Trimesh:
    """The piston rod along +X from its pin at the origin (the view points it at the barrel)."""
    length = rod_length_m(cylinder)
    transform = _placed((length / 2, 0, 0), _AXIS_ROTATION["x"])
    return trimesh.creation.cylinder(
        cylinder.rod_diameter_m / 2, length, sections=sections, transform=transform
    )


def shaft_seats(
    arm: ArmGeometry,
    lower_seat_m: tuple[float, float],
    inner_radius_m: float,
    radius_m: float,
    length_m: float,
) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """(seats, lock pin) in {5}: rings at {W} and at the lower seat, the pin just below the lower
    one."""
    hitch = np.array([arm.wx_m, -arm.wy_m])  # {W} in {5}; same orientation
    lower = hitch + np.asarray(lower_seat_m)
    rings = [
        trimesh.creation.annulus(
            inner_radius_m, radius_m, length_m, sections=SECTIONS
        ).apply_translation((*c, 0.0))
        for c in (hitch, lower)
    ]
    lock_pin = trimesh.creation.cylinder(
        0.6 * inner_radius_m,
        length_m + 0.04,
        sections=SECTIONS,
        transform=_placed((lower[0], lower[1] - (inner_radius_m + radius_m), 0.0)),
    )
    return trimesh.util.concatenate(rings), lock_pin


def tag_plate(tag: TagPlate) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """(white plate, black tag square) in the tag's own frame, face at z = 0, Z out of the face.

    The white border is the quiet zone a detector needs around the tag.
    """
    border = tag.size_m * 0.2  # console.camera.tag_drawing.QUIET_ZONE
    white = trimesh.creation.box(
        extents=(tag.size_m + 2 * border, tag.size_m + 2 * border, 0.004),
        transform=_placed((0, 0, -0.002)),
    )
    black = trimesh.creation.box(
        extents=(tag.size_m, tag.size_m, 0.001), transform=_placed((0, 0, 0.0005))
    )
    return white, black


def camera_housing() -> trimesh.Trimesh:
    """An industrial camera in OpenCV's optical frame: the lens along +Z."""
    body = trimesh.creation.box(extents=(0.10, 0.08, 0.12), transform=_placed((0, 0, -0.06)))
    lens = trimesh.creation.cylinder(0.03, 0.04, sections=SECTIONS, transform=_placed((0, 0, 0.02)))
    return trimesh.util.concatenate([body, lens])


def shafts(attachment: Attachment) -> trimesh.Trimesh:
    """Upper shaft on {T}'s Z axis and lower shaft, both along Z."""
    r, length = attachment.shaft_diameter_m / 2, attachment.shaft_length_m
    upper = trimesh.creation.cylinder(r, length, sections=SECTIONS)
    lower = trimesh.creation.cylinder(
        r, length, sections=SECTIONS, transform=_placed((*attachment.lower_shaft_m, 0))
    )
    return trimesh.util.concatenate([upper, lower])


def quick_coupling(attachment: Attachment, length_m: float = 0.12) -> trimesh.Trimesh:
    """The male hydraulic quick coupling: the collision ellipse as a block along {T}'s Z."""
    a, b = attachment.coupling_semi_axes_m
    block = trimesh.creation.cylinder(1.0, length_m, sections=32)
    block.apply_scale((a, b, 1.0))
    return block.apply_translation((*attachment.coupling_centre_m, 0.0))


def rest_in_tee(attachment: Attachment) -> np.ndarray:
    """T_tee_rest: the shape file's rest frame (X along the floor, Y up) in {T}, a turn by -RZ_T0
    about Z."""
    return trimesh.transformations.rotation_matrix(-attachment.rest_rz_rad, [0, 0, 1])
