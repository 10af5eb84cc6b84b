"""The robot and its attachments drawn in a viser scene from the URDFs and meshes.

The URDF poses the links; the hydraulic cylinders (a closed chain a URDF
cannot hold) are stretched between their pins every update, since their
length is a sensor reading.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import trimesh
import viser
import viser.transforms as vtf
import yourdfpy
from viser.extras import ViserUrdf

from console.core.cylinders import cylinder_poses, link_frames, segment_frames
from console.core.model import Attachment, RobotModel
from console.description.build import CYLINDER_MESH_DIR, ROBOT_URDF, attachment_urdf_path, repo_root
from console.description.shapes import RobotShape


def load_urdf(path: Path) -> yourdfpy.URDF:
    """A URDF with its meshes; yourdfpy calls the handler with ``fname=``."""
    return yourdfpy.URDF.load(path, filename_handler=partial(yourdfpy.filename_handler_magic, dir=path.parent))


def _set_pose(handle: viser.SceneNodeHandle, transform: np.ndarray) -> None:
    handle.wxyz = vtf.SO3.from_matrix(transform[:3, :3]).wxyz
    handle.position = transform[:3, 3]


def _coloured(path: Path, rgba: tuple[float, ...]) -> trimesh.Trimesh:
    mesh = trimesh.load(path, file_type="stl", force="mesh")
    mesh.visual.face_colors = np.array([round(255 * c) for c in rgba], dtype=np.uint8)
    return mesh


class RobotDrawing:
    """The robot under scene node ``root``: links from the URDF, cylinders between their pins."""

    def __init__(self, scene_target: viser.ViserServer, robot: RobotModel, shape: RobotShape, root: str = "/robot") -> None:
        self._robot = robot
        self._last = np.zeros(5)
        self.root = scene_target.scene.add_frame(root, show_axes=False)
        self.urdf = ViserUrdf(scene_target, load_urdf(repo_root() / ROBOT_URDF), root_node_name=root)
        folder = repo_root() / CYLINDER_MESH_DIR
        self._cylinders = []
        for cylinder in robot.cylinders:
            barrel = scene_target.scene.add_mesh_trimesh(
                f"{root}/cylinders/{cylinder.name}/barrel",
                _coloured(folder / f"{cylinder.name}_barrel.stl", shape.materials[shape.barrel_material]),
            )
            rod = scene_target.scene.add_mesh_trimesh(
                f"{root}/cylinders/{cylinder.name}/rod",
                _coloured(folder / f"{cylinder.name}_rod.stl", shape.materials[shape.rod_material]),
            )
            self._cylinders.append((barrel, rod))

    def update(self, joints_rad: np.ndarray) -> None:
        """Pose the links and stretch every cylinder for joint angles theta1..theta5 (radians).

        A NaN angle (a joint the sensors cannot give now) keeps the last one
        drawn, or 0 at first: the panel, not the drawing, says it is unknown.
        """
        q = np.asarray(joints_rad, dtype=float)
        q = np.where(np.isnan(q), self._last, q)
        self._last = q
        self.urdf.update_cfg(q)
        normal = link_frames(self._robot.arm, q)[2, :3, 2]  # {2}'s Z: the arm-plane normal
        for pose, (barrel, rod) in zip(cylinder_poses(self._robot, q), self._cylinders):
            barrel_frame, rod_frame = segment_frames(pose.barrel_pin_m, pose.rod_pin_m, normal)
            _set_pose(barrel, barrel_frame)
            _set_pose(rod, rod_frame)

    def set_base_pose(self, world_from_base: np.ndarray) -> None:
        _set_pose(self.root, world_from_base)

    @property
    def last_joints_rad(self) -> np.ndarray:
        """The angles drawn last (the pose still on screen while the sensor data is stale)."""
        return self._last.copy()


class AttachmentDrawing:
    """An attachment under scene node ``root``, placed by its {T} frame."""

    def __init__(self, scene_target: viser.ViserServer, attachment: Attachment, root: str = "/attachment") -> None:
        self.attachment = attachment
        self.root = scene_target.scene.add_frame(root, show_axes=False)
        self.urdf = ViserUrdf(scene_target, load_urdf(repo_root() / attachment_urdf_path(attachment.name)), root_node_name=root)

    def set_pose(self, parent_from_tee: np.ndarray) -> None:
        _set_pose(self.root, parent_from_tee)

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = value
