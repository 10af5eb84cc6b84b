"""Build the robot description (``urdf/``, ``meshes/``) from the config, and check it is current.

``python -m console.description`` writes the files; ``--check`` says which
committed files differ from what the config makes now.
"""

from __future__ import annotations

import io
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from console.config import attachment_names, load_attachment, load_robot
from console.core.compensation import frame_in_link
from console.core.model import LINK_NAMES, Attachment, RobotModel
from console.description import meshes
from console.description.shapes import (
    RobotShape,
    load_attachment_density_kg_m3,
    load_attachment_shape,
    load_robot_shape,
)
from console.description.urdf import (
    CAMERA_OPTICAL_LINK,
    REFERENCE_TAG_LINK,
    Body,
    Visual,
    attachment_urdf,
    robot_urdf,
)

# The description is a ROS package (package.xml at the repository's root): its meshes are
# package:// URIs, which RViz and Foxglove resolve with the package installed, and yourdfpy here.
PACKAGE = "demolition_robot_description"
ROBOT_URDF = Path("urdf/demolition_robot.urdf")
MESH_DIR = Path("meshes")
CYLINDER_MESH_DIR = MESH_DIR / "cylinders"


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def package_path(uri: str, root: Path | None = None) -> Path:
    """The file a ``package://demolition_robot_description/...`` URI names, in this repository
    (the package's root); ValueError for any other URI."""
    prefix = f"package://{PACKAGE}/"
    if not uri.startswith(prefix):
        raise ValueError(f"not a {PACKAGE} URI: {uri}")
    return (root or repo_root()) / uri[len(prefix) :]


def stl_bytes(mesh: trimesh.Trimesh) -> bytes:
    buffer = io.BytesIO()
    mesh.export(buffer, file_type="stl")
    return buffer.getvalue()


@dataclass
class _Drawing:
    """Meshes gathered per link and material, then written one STL each."""

    mesh_folder: Path
    urdf_folder: Path
    parts: dict[tuple[str, str], list[trimesh.Trimesh]]

    def add(self, link: str, material: str, mesh: trimesh.Trimesh) -> None:
        self.parts[(link, material)].append(mesh)

    def files_and_visuals(
        self, prefix: str = ""
    ) -> tuple[dict[Path, bytes], dict[str, list[Visual]]]:
        files: dict[Path, bytes] = {}
        visuals: dict[str, list[Visual]] = defaultdict(list)
        for (link, material), pieces in sorted(self.parts.items()):
            path = self.mesh_folder / f"{prefix}{link}_{material}.stl"
            files[path] = stl_bytes(trimesh.util.concatenate(pieces))
            uri = f"package://{PACKAGE}/{path.as_posix()}"
            visuals[link].append(Visual(f"{link}_{material}", uri, material))
        return files, visuals

    def link_mesh(self, link: str) -> trimesh.Trimesh | None:
        pieces = [m for (name, _), meshes_ in self.parts.items() if name == link for m in meshes_]
        return trimesh.util.concatenate(pieces) if pieces else None


def body(mesh: trimesh.Trimesh, density_kg_m3: float) -> Body:
    """Mass and inertia of a link's meshes, solid at ``density_kg_m3`` (the primitives are
    closed: their volumes add), and its bounding box as the collision shape."""
    solid = mesh.copy()
    solid.density = density_kg_m3
    low, high = solid.bounds
    return Body(
        float(solid.mass),
        tuple(float(v) for v in solid.center_mass),
        tuple(tuple(float(v) for v in row) for row in solid.moment_inertia),
        tuple(float(v) for v in (low + high) / 2),
        tuple(float(v) for v in high - low),
    )


def _robot_files(robot: RobotModel, shape: RobotShape) -> dict[Path, bytes]:
    drawing = _Drawing(MESH_DIR / "robot", ROBOT_URDF.parent, defaultdict(list))
    for link, parts in shape.links.items():
        length = meshes.link_length_m(robot.arm, link)
        for part in parts:
            drawing.add(link, part.material, meshes.part_mesh(part, length))
    for cylinder in robot.cylinders:
        for link, point in (
            (cylinder.barrel_link, cylinder.barrel_pivot_m),
            (cylinder.rod_link, cylinder.rod_pivot_m),
        ):
            normal = meshes.arm_plane_normal(link)
            radius = 0.5 * cylinder.rod_diameter_m
            anchor = meshes.pivot_anchor(robot.arm, link, point)
            drawing.add(
                link,
                shape.pin_material,
                meshes.pin(point, normal, 0.8 * radius, cylinder.barrel_diameter_m + 0.05),
            )
            drawing.add(
                link,
                shape.lug_material,
                meshes.lug(anchor, np.array(point), normal, 1.6 * radius, shape.lug_thickness_m),
            )
    seats, lock_pin = meshes.shaft_seats(
        robot.arm,
        robot.hitch.lower_seat_m,
        shape.seat_inner_radius_m,
        shape.seat_radius_m,
        shape.seat_length_m,
    )
    drawing.add("quick_hitch", shape.seat_material, seats)
    drawing.add("quick_hitch", shape.lock_pin_material, lock_pin)
    white, black = meshes.tag_plate(robot.reference_tag)
    drawing.add(REFERENCE_TAG_LINK, "tag_white", white)
    drawing.add(REFERENCE_TAG_LINK, "tag_black", black)
    for plate in robot.reference_extra_tags:  # the rest of the quick-hitch's bundle, on its link
        for material, mesh in zip(("tag_white", "tag_black"), meshes.tag_plate(plate)):
            drawing.add(
                plate.frame.link, material, mesh.apply_transform(frame_in_link(plate.frame))
            )
    drawing.add(CAMERA_OPTICAL_LINK, "camera", meshes.camera_housing())  # drawn in {C}

    files, visuals = drawing.files_and_visuals()
    bodies = {}
    for link in LINK_NAMES:  # base_link (its collision box only) and the moving links
        mesh = drawing.link_mesh(link)
        if mesh is not None:
            bodies[link] = body(mesh, shape.density_kg_m3)
    files[ROBOT_URDF] = robot_urdf(robot, visuals, shape.materials, bodies).encode()
    for cylinder in robot.cylinders:
        files[CYLINDER_MESH_DIR / f"{cylinder.name}_barrel.stl"] = stl_bytes(
            meshes.barrel(cylinder, shape.cylinder_sections)
        )
        files[CYLINDER_MESH_DIR / f"{cylinder.name}_rod.stl"] = stl_bytes(
            meshes.rod(cylinder, shape.cylinder_sections)
        )
    return files


def attachment_urdf_path(name: str) -> Path:
    return ROBOT_URDF.parent / f"{name}.urdf"


def _attachment_files(attachment: Attachment, shape: RobotShape) -> dict[Path, bytes]:
    drawing = _Drawing(MESH_DIR / attachment.name, ROBOT_URDF.parent, defaultdict(list))
    T_tee_rest = meshes.rest_in_tee(attachment)
    for part in load_attachment_shape(attachment.name, shape.materials):
        drawing.add("tee", part.material, meshes.part_mesh(part).apply_transform(T_tee_rest))
    drawing.add("tee", shape.pin_material, meshes.shafts(attachment))
    drawing.add(
        "quick_coupling",
        shape.rod_material,
        meshes.quick_coupling(attachment).apply_translation(
            (-attachment.coupling_centre_m[0], -attachment.coupling_centre_m[1], 0.0)
        ),
    )
    white, black = meshes.tag_plate(attachment.tag)
    drawing.add("tag", "tag_white", white)
    drawing.add("tag", "tag_black", black)
    for plate in attachment.extra_tags:  # the rest of the bundle, drawn on {T} where it sits
        for material, mesh in zip(("tag_white", "tag_black"), meshes.tag_plate(plate)):
            drawing.add("tee", material, mesh.apply_transform(frame_in_link(plate.frame)))
    files, visuals = drawing.files_and_visuals()
    # the whole attachment is one rigid body, its root {T}: mass, inertia and a collision box
    whole = body(drawing.link_mesh("tee"), load_attachment_density_kg_m3(attachment.name))
    files[attachment_urdf_path(attachment.name)] = attachment_urdf(
        attachment, visuals, shape.materials, whole
    ).encode()
    return files


def description_files() -> dict[Path, bytes]:
    """Every file of the description, by path relative to the repository root."""
    robot, shape = load_robot(), load_robot_shape()
    files = _robot_files(robot, shape)
    for name in attachment_names():
        files.update(_attachment_files(load_attachment(name), shape))
    return files


def _same_mesh(a: bytes, b: bytes) -> bool:
    """STL files match when their triangles do to a micrometre (byte layout may differ between
    trimesh versions)."""
    mesh_a = trimesh.load(io.BytesIO(a), file_type="stl")
    mesh_b = trimesh.load(io.BytesIO(b), file_type="stl")
    return mesh_a.triangles.shape == mesh_b.triangles.shape and np.allclose(
        mesh_a.triangles, mesh_b.triangles, atol=1e-6
    )


def stale_files(root: Path | None = None) -> list[Path]:
    """Description files that are missing, differ from what the config makes, or are no longer
    made."""
    root = root or repo_root()
    wanted = description_files()
    stale = []
    for path, content in wanted.items():
        target = root / path
        if not target.is_file():
            stale.append(path)
        elif path.suffix == ".stl":
            if not _same_mesh(target.read_bytes(), content):
                stale.append(path)
        elif target.read_bytes() != content:
            stale.append(path)
    made = {root / p for p in wanted}
    for folder in (root / ROBOT_URDF.parent, root / MESH_DIR):
        for existing in folder.rglob("*") if folder.is_dir() else []:
            if existing.is_file() and existing not in made:
                stale.append(existing.relative_to(root))
    return sorted(stale)


def write_description(root: Path | None = None) -> list[Path]:
    """Write every description file and remove ones the config no longer makes; returns what was
    written."""
    root = root or repo_root()
    files = description_files()
    for folder in (root / ROBOT_URDF.parent, root / MESH_DIR):
        for existing in folder.rglob("*") if folder.is_dir() else []:
            if existing.is_file() and existing.relative_to(root) not in files:
                existing.unlink()
    for path, content in files.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_bytes(content)
    return sorted(files)
