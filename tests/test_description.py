"""The robot description (SPEC 2.1, 2.3, 2.4, 5): the URDFs and meshes agree with the model."""

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from console.config import ConfigError, attachment_names, load_attachment
from console.core.cylinders import cylinder_poses, link_frames
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import JOINT_NAMES, LINK_NAMES, hitch_vector
from console.description import meshes
from console.description.build import (
    PACKAGE,
    ROBOT_URDF,
    attachment_urdf_path,
    description_files,
    package_path,
    repo_root,
    stale_files,
)
from console.description.shapes import load_attachment_shape, load_robot_shape
from console.description.urdf import (
    CAMERA_LINK,
    CAMERA_OPTICAL_LINK,
    HITCH_LINK,
    REFERENCE_TAG_LINK,
    attachment_frames,
)
from console.view.robot_drawing import load_urdf

ROOT = repo_root()
URDFS = [ROOT / ROBOT_URDF] + [ROOT / attachment_urdf_path(n) for n in attachment_names()]


def _rpy_matrix(roll, pitch, yaw):
    return trimesh.transformations.euler_matrix(roll, pitch, yaw, "sxyz")


@pytest.fixture(scope="module")
def urdf():
    return load_urdf(ROOT / ROBOT_URDF)


def test_committed_description_is_what_the_config_makes():
    assert stale_files() == [], "run `python -m console.description` and commit the result"


def test_urdf_frames_are_the_equations_frames(robot, urdf):
    """yourdfpy's FK of the URDF equals the core's FK of eq. (1)-(2) for random configurations."""
    rng = np.random.default_rng(5)
    links = [*LINK_NAMES[1:], HITCH_LINK]
    for _ in range(50):
        q = np.array([rng.uniform(j.lower_rad, j.upper_rad) for j in robot.joint_ranges])
        urdf.update_cfg(q)
        frames = forward_kinematics(robot.arm, q)
        for i, link in enumerate(links):
            assert FRAME_NAMES[i] == ("W" if link == HITCH_LINK else str(i + 1))
            np.testing.assert_allclose(urdf.get_transform(link, "base_link"), frames[i], atol=1e-9)
        # the fixed frames {R} and {C} sit where the config puts them on their links
        for link, mount in (
            (REFERENCE_TAG_LINK, robot.reference_tag.frame),
            (CAMERA_OPTICAL_LINK, robot.camera_mount),
        ):
            parent = link_frames(robot.arm, q)[LINK_NAMES.index(mount.link)]
            local = _rpy_matrix(*mount.rpy_rad)
            local[:3, 3] = mount.position_m
            np.testing.assert_allclose(
                urdf.get_transform(link, "base_link"), parent @ local, atol=1e-9
            )


def test_joint_limits_are_the_configs(robot, urdf):
    assert urdf.actuated_joint_names == list(JOINT_NAMES)
    for name, joint_range in zip(JOINT_NAMES, robot.joint_ranges):
        limit = urdf.joint_map[name].limit
        assert (limit.lower, limit.upper) == pytest.approx(
            (joint_range.lower_rad, joint_range.upper_rad), abs=1e-11
        )


@pytest.mark.parametrize("path", URDFS, ids=lambda p: p.name)
def test_urdf_passes_check_urdf(path):
    tool = shutil.which("check_urdf")
    assert tool, "check_urdf missing: scripts/install.sh installs Debian's liburdfdom-tools"
    done = subprocess.run([tool, str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Successfully Parsed XML" in done.stdout


@pytest.mark.parametrize("path", URDFS, ids=lambda p: p.name)
def test_urdf_loads_with_every_mesh(path):
    model = load_urdf(path)
    visuals = [v for link in model.robot.links for v in link.visuals]
    assert visuals and len(model.scene.geometry) == len(visuals)
    for visual in visuals:
        assert package_path(visual.geometry.mesh.filename).is_file()
        assert visual.material is not None and visual.material.name in {
            m.name for m in model.robot.materials
        }


def test_meshes_are_modest_and_every_robot_link_is_drawn(urdf):
    triangles = {name: len(mesh.faces) for name, mesh in urdf.scene.geometry.items()}
    assert max(triangles.values()) < 2000 and sum(triangles.values()) < 10000
    drawn = {link.name for link in urdf.robot.links if link.visuals}
    assert set(LINK_NAMES) | {REFERENCE_TAG_LINK, CAMERA_OPTICAL_LINK} <= drawn
    # the machine's size: tracks about 2 m long, the turret on top, nothing below the floor
    urdf.update_cfg(np.radians([0, 130, -105, -95, 50]))
    bounds = urdf.scene.bounds
    assert bounds[0][2] == pytest.approx(0.0, abs=1e-6)
    assert 1.9 < bounds[1][0] - bounds[0][0] < 4.0 and 1.2 < bounds[1][1] - bounds[0][1] < 2.0


def test_cylinder_meshes_fit_their_stroke(robot):
    files = description_files()
    for cylinder in robot.cylinders:
        barrel, rod = meshes.barrel_length_m(cylinder), meshes.rod_length_m(cylinder)
        # retracted, nothing pokes through a pin
        assert barrel < cylinder.stroke_m[0] and rod < cylinder.stroke_m[0]
        # extended, the rod is still in the barrel
        assert barrel + rod > cylinder.stroke_m[1] + 0.01
        for part, length in (("barrel", barrel), ("rod", rod)):
            mesh = trimesh.load(
                trimesh.util.wrap_as_stream(
                    files[Path(f"meshes/cylinders/{cylinder.name}_{part}.stl")]
                ),
                file_type="stl",
            )
            assert mesh.bounds[0][0] == pytest.approx(0.0, abs=1e-9) and mesh.bounds[1][
                0
            ] == pytest.approx(length)


def test_cylinder_length_and_joint_angle_map_one_to_one_inside_the_stroke(robot):
    """Over each joint's whole range the pin-to-pin length is strictly monotonic and within the
    stroke."""
    rest = np.radians([0.0, 90.0, -60.0, -40.0, 100.0])
    for cylinder in robot.cylinders:
        index = JOINT_NAMES.index(cylinder.joint)
        joint = robot.joint_ranges[index]
        q = np.tile(rest, (400, 1))
        q[:, index] = np.linspace(joint.lower_rad, joint.upper_rad, 400)
        (pose,) = [p for p in cylinder_poses(robot, q) if p.cylinder.name == cylinder.name]
        steps = np.diff(pose.length_m)
        assert (steps > 0).all() or (steps < 0).all(), cylinder.name
        assert (
            cylinder.stroke_m[0] <= pose.length_m.min()
            and pose.length_m.max() <= cylinder.stroke_m[1]
        )
        # the other joints do not change it: a cylinder spans only its own joint
        other = q.copy()
        other[:, [i for i in range(1, 5) if i != index]] += 0.2
        (moved,) = [p for p in cylinder_poses(robot, other) if p.cylinder.name == cylinder.name]
        np.testing.assert_allclose(moved.length_m, pose.length_m, atol=1e-12)


def test_lower_seat_is_the_quick_hitch_edge(robot):
    """SPEC 2.3: the edge is r_b = 1.185 m from joint 4; the lower seat sits there."""
    hv = hitch_vector(robot.arm, robot.hitch.docking_angle_rad)
    q = np.array([0.0, 1.3, -1.4, -0.7, robot.hitch.docking_angle_rad])
    frames = forward_kinematics(robot.arm, q)
    hitch = frames[FRAME_NAMES.index("W")]
    seat = hitch @ np.array([*robot.hitch.lower_seat_m, 0.0, 1.0])
    assert np.linalg.norm(seat[:3] - frames[3, :3, 3]) == pytest.approx(
        robot.hitch.edge_radius_m, abs=1e-3
    )
    assert np.linalg.norm(hitch[:3, 3] - frames[3, :3, 3]) == pytest.approx(hv.radius_m)


@pytest.mark.parametrize("name", attachment_names())
def test_attachment_frames_and_shape(robot, name):
    attachment = load_attachment(name)
    model = load_urdf(ROOT / attachment_urdf_path(name))
    links = attachment_frames(name)
    tee = links["tee"]
    assert model.base_link == tee

    def at(key):
        return model.get_transform(links[key], tee)

    np.testing.assert_allclose(at("upper_shaft"), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(at("lower_shaft")[:2, 3], attachment.lower_shaft_m, atol=1e-12)
    np.testing.assert_allclose(
        at("quick_coupling")[:2, 3], attachment.coupling_centre_m, atol=1e-12
    )
    # the support point is A_R from {T}, A_Z below it when lying at RZ_T0
    support = at("support_point")[:2, 3]
    c, s = math.cos(attachment.rest_rz_rad), math.sin(attachment.rest_rz_rad)
    in_world = np.array([c * support[0] - s * support[1], s * support[0] + c * support[1]])
    np.testing.assert_allclose(
        in_world, [attachment.support_run_m, -attachment.support_drop_m], atol=1e-12
    )
    assert np.linalg.norm(support) == pytest.approx(attachment.support_radius_m)
    # it fits the quick-hitch: the lower shaft sits in the lower seat
    assert attachment.lower_shaft_m == robot.hitch.lower_seat_m
    # lying at rest it stands on the floor, on its support point at the front
    lying = np.eye(4)
    lying[:3, :3] = trimesh.transformations.rotation_matrix(attachment.rest_rz_rad, [0, 0, 1])[
        :3, :3
    ]
    points = np.vstack(
        [
            trimesh.transform_points(m.vertices, lying @ model.scene.graph.get(n)[0])
            for n in model.scene.graph.nodes_geometry
            for m in [model.scene.geometry[model.scene.graph.get(n)[1]]]
        ]
    )
    assert points[:, 1].min() == pytest.approx(-attachment.support_drop_m, abs=0.01)
    assert points[:, 0].max() == pytest.approx(attachment.support_run_m, abs=0.01)


def test_tag_ids_say_which_part_it_is(robot):
    ids = [robot.reference_tag.tag_id] + [load_attachment(n).tag.tag_id for n in attachment_names()]
    assert len(ids) == len(set(ids)) and len(attachment_names()) >= 2


def test_bad_shape_values_are_named(tmp_path):
    path = tmp_path / "robot.toml"
    text = (ROOT / "assets/shapes/robot.toml").read_text()
    path.write_text(text.replace('material = "track"', 'material = "chrome"', 1))
    with pytest.raises(ConfigError, match=r"links.base_link.parts\[0\].material: must be one of"):
        load_robot_shape(path)
    path.write_text(text.replace('kind = "box"', 'kind = "sphere"', 1))
    with pytest.raises(
        ConfigError, match=r"parts\[0\].kind: must be one of box, cylinder, annulus, beam"
    ):
        load_robot_shape(path)
    with pytest.raises(ConfigError, match="no shape file"):
        load_attachment_shape("anvil", load_robot_shape().materials)


def test_the_description_is_a_ros_package_with_physics(urdf):
    """ROS conventions: package:// mesh URIs of the package that package.xml names (ROS tools
    resolve them with the package installed), every moving link with an <inertial> (mass and
    inertia from its meshes at the configured density) and a <collision> box, and the base with
    its collision box."""
    import xml.etree.ElementTree as ET

    package = ET.parse(repo_root() / "package.xml").getroot()
    assert package.findtext("name") == PACKAGE
    assert "DESTINATION share/${PROJECT_NAME}" in (repo_root() / "CMakeLists.txt").read_text()
    for path in URDFS:
        for mesh in ET.parse(path).getroot().iter("mesh"):
            uri = mesh.get("filename")
            assert uri.startswith(f"package://{PACKAGE}/meshes/"), uri
            assert package_path(uri).is_file()
    moving = [link for link in urdf.robot.links if link.name in LINK_NAMES[1:]]
    assert len(moving) == 5
    total = 0.0
    for link in moving:
        inertial = link.inertial
        assert inertial is not None and inertial.mass > 1.0, link.name
        inertia = np.asarray(inertial.inertia)
        values = np.linalg.eigvalsh(inertia)
        assert np.allclose(inertia, inertia.T) and (values > 0).all(), link.name
        a, b, c = values  # a physical body: each principal moment at most the sum of the others
        assert c <= a + b + 1e-9, link.name
        (collision,) = link.collisions
        assert collision.geometry.box is not None and min(collision.geometry.box.size) > 0
        total += inertial.mass
    assert 200 < total < 5000  # kg: a demolition robot's arm and turret, not grams or tons
    # the base: its chassis and tracks as a collision box; no inertial (KDL refuses a root's)
    base = urdf.robot.links[[link.name for link in urdf.robot.links].index(LINK_NAMES[0])]
    (collision,) = base.collisions
    length, width, height = collision.geometry.box.size
    assert base.inertial is None and length > 1.0 and width > 0.8 and height > 0.2
    assert collision.origin[2, 3] == pytest.approx(height / 2, abs=0.05)  # standing on the floor
    for name in attachment_names():  # each attachment one rigid body on its root {T}
        part = load_urdf(ROOT / attachment_urdf_path(name))
        root = part.link_map[part.base_link]
        assert root.inertial is not None and 300 < root.inertial.mass < 700, name  # kg
        values = np.linalg.eigvalsh(np.asarray(root.inertial.inertia))
        assert (values > 0).all() and values[2] <= values[0] + values[1] + 1e-9, name
        (collision,) = root.collisions
        assert min(collision.geometry.box.size) > 0.1, name  # m: the body, not a tag plate


def test_the_camera_has_rep103s_body_and_optical_frames(robot, urdf):
    """REP-103: ``camera`` is the camera's body (X forward along the view, Y left, Z up) and
    ``camera_optical`` its optical frame, {C}, in which the images are (Z along the view, X
    right, Y down): the optical Z is the body's X, its X the body's -Y, its Y the body's -Z."""
    urdf.update_cfg(np.zeros(len(robot.joint_ranges)))
    T_body_optical = urdf.get_transform(CAMERA_OPTICAL_LINK, CAMERA_LINK)
    np.testing.assert_allclose(T_body_optical[:3, 3], 0.0, atol=1e-9)
    x, y, z = T_body_optical[:3, :3].T  # the optical axes in the body frame
    np.testing.assert_allclose(z, [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(x, [0.0, -1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(y, [0.0, 0.0, -1.0], atol=1e-9)
    assert urdf.joint_map[f"{CAMERA_LINK}_mount"].parent == robot.camera_mount.link
