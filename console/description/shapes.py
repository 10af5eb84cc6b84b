"""Read the drawing config (``assets/shapes/*.toml``): materials and the parts of each link."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from console.config import ConfigError, TomlTable, assets_dir, read_config_file
from console.core.model import LINK_NAMES

PART_KINDS = ("box", "cylinder", "annulus", "beam")
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Part:
    """One primitive of a link's visual, in the link's frame (metres, degrees)."""

    kind: str
    material: str
    centre_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    size_m: tuple[float, float, float] | None = None  # box
    rotation_deg: float = 0.0  # box, about the frame's Z
    radius_m: float | None = None  # cylinder, annulus
    inner_radius_m: float | None = None  # annulus
    length_m: float | None = None  # cylinder, annulus
    axis: str = "z"  # cylinder, annulus
    overhang_m: tuple[float, float] | None = None  # beam
    start_section_m: tuple[float, float] | None = None  # beam
    end_section_m: tuple[float, float] | None = None  # beam


@dataclass(frozen=True)
class RobotShape:
    materials: dict[str, tuple[float, float, float, float]]  # name -> RGBA in [0, 1]
    pin_material: str
    lug_material: str
    lug_thickness_m: float
    barrel_material: str
    rod_material: str
    cylinder_sections: int
    seat_material: str
    lock_pin_material: str
    seat_inner_radius_m: float
    seat_radius_m: float
    seat_length_m: float
    links: dict[str, tuple[Part, ...]]
    density_kg_m3: float  # the meshes' mass per volume, for the URDF's <inertial>


def _colour(table: TomlTable, key: str) -> tuple[float, float, float, float]:
    text = table.text(key)
    if len(text) != 7 or text[0] != "#":
        raise table.fail(key, f"must be a colour like #2b5fa6, got {text!r}")
    try:
        r, g, b = (int(text[i : i + 2], 16) / 255 for i in (1, 3, 5))
    except ValueError:
        raise table.fail(key, f"must be a colour like #2b5fa6, got {text!r}") from None
    return (r, g, b, 1.0)


def _part(table: TomlTable, materials: dict[str, tuple[float, ...]]) -> Part:
    kind = table.choice("kind", PART_KINDS)
    material = table.choice("material", tuple(materials))
    if kind == "beam":
        part = Part(
            kind,
            material,
            overhang_m=table.pair("overhang_m"),
            start_section_m=table.pair("start_section_m", positive=True),
            end_section_m=table.pair("end_section_m", positive=True),
        )
    elif kind == "box":
        size = table.triple("size_m")
        if min(size) <= 0:
            raise table.fail("size_m", f"must be positive, got {list(size)}")
        rotation = table.number("rotation_deg") if table.has("rotation_deg") else 0.0
        part = Part(
            kind, material, centre_m=table.triple("centre_m"), size_m=size, rotation_deg=rotation
        )
    else:
        part = Part(
            kind,
            material,
            centre_m=table.triple("centre_m"),
            radius_m=table.number("radius_m", positive=True),
            inner_radius_m=table.number("inner_radius_m", positive=True)
            if kind == "annulus"
            else None,
            length_m=table.number("length_m", positive=True),
            axis=table.choice("axis", AXES),
        )
        if part.inner_radius_m is not None and part.inner_radius_m >= part.radius_m:
            raise table.fail("inner_radius_m", "must be smaller than radius_m")
    table.done()
    return part


def load_robot_shape(path: Path | None = None) -> RobotShape:
    root = read_config_file(path or assets_dir() / "shapes" / "robot.toml")
    material_table = root.table("materials")
    materials = {key: _colour(material_table, key) for key in material_table.keys()}
    material_table.done()
    names = tuple(materials)

    pins = root.table("pins")
    pin_material, lug_material = pins.choice("material", names), pins.choice("lug_material", names)
    lug_thickness = pins.number("lug_thickness_m", positive=True)
    pins.done()
    cylinders = root.table("cylinders")
    barrel, rod = (
        cylinders.choice("barrel_material", names),
        cylinders.choice("rod_material", names),
    )
    sections = cylinders.integer("sections", minimum=6)
    cylinders.done()
    seats = root.table("seats")
    seat_material, lock_pin_material = (
        seats.choice("material", names),
        seats.choice("lock_pin_material", names),
    )
    seat_inner, seat_outer = (
        seats.number("inner_radius_m", positive=True),
        seats.number("radius_m", positive=True),
    )
    if seat_inner >= seat_outer:
        raise seats.fail("inner_radius_m", "must be smaller than radius_m")
    seat_length = seats.number("length_m", positive=True)
    seats.done()
    mass = root.table("mass")
    density = mass.number("density_kg_m3", positive=True)
    mass.done()

    links_table = root.table("links")
    links: dict[str, tuple[Part, ...]] = {}
    for link in links_table.keys():
        if link not in LINK_NAMES:
            raise links_table.fail(link, f"is not a link of the robot ({', '.join(LINK_NAMES)})")
        table = links_table.table(link)
        links[link] = tuple(_part(p, materials) for p in table.table_list("parts"))
        table.done()
    links_table.done()
    root.done()
    return RobotShape(
        materials,
        pin_material,
        lug_material,
        lug_thickness,
        barrel,
        rod,
        sections,
        seat_material,
        lock_pin_material,
        seat_inner,
        seat_outer,
        seat_length,
        links,
        density,
    )


def _attachment_shape_file(name: str, assets: Path | None):
    path = (assets or assets_dir()) / "shapes" / f"{name}.toml"
    if not path.is_file():
        raise ConfigError(f"{path}: no shape file for attachment {name!r}")
    return read_config_file(path)


def _attachment_density(root) -> float:
    mass = root.table("mass")
    density = mass.number("density_kg_m3", positive=True)
    mass.done()
    return density


def load_attachment_shape(
    name: str, materials: dict[str, tuple[float, ...]], assets: Path | None = None
) -> tuple[Part, ...]:
    """The parts of an attachment, in its rest frame (see assets/shapes/<name>.toml)."""
    root = _attachment_shape_file(name, assets)
    parts = tuple(_part(p, materials) for p in root.table_list("parts"))
    if any(p.kind == "beam" for p in parts):
        raise root.fail("parts", "an attachment has no link to span: use box, cylinder or annulus")
    _attachment_density(root)
    root.done()
    return parts


def load_attachment_density_kg_m3(name: str, assets: Path | None = None) -> float:
    """The density at which an attachment's meshes weigh what it does (its shape file's
    [mass]), for the URDF's <inertial>."""
    return _attachment_density(_attachment_shape_file(name, assets))
