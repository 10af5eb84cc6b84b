"""The robot and its attachments drawn in a viser scene from the URDFs and meshes.

The URDF poses the links; the hydraulic cylinders (a closed chain a URDF
cannot hold) are stretched between their pins every update, since their
length is a sensor reading.
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from console.core.cylinders import cylinder_poses, link_frames, segment_frames
from console.core.model import Attachment, RobotModel
from console.description import meshes
from console.description.build import ROBOT_URDF, attachment_urdf_path, repo_root
from console.description.shapes import RobotShape
from console.view import viser_private


def load_urdf(path: Path) -> yourdfpy.URDF:
    """A URDF with its meshes; yourdfpy calls the handler with ``fname=``."""
    return yourdfpy.URDF.load(
        path, filename_handler=partial(yourdfpy.filename_handler_magic, dir=path.parent)
    )


def quaternion_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method).

    Written out because viser.transforms.SO3.from_matrix costs ~80 us a call,
    and the console poses a dozen nodes on every 100 Hz sensor tick; a test
    holds it to scipy's ``Rotation.as_quat``. The one quaternion conversion of
    the console (recordings use scipy's).
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (
        tuple(map(float, row)) for row in r[:3, :3]
    )
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    norm = math.sqrt(sum(v * v for v in q)) * (1.0 if q[0] >= 0.0 else -1.0)
    return q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm


def set_pose(handle: viser.SceneNodeHandle, T_parent_node: np.ndarray) -> None:
    """Pose a node, setting only what changed (viser's own check, np.allclose, costs ~30 us)."""
    wxyz = quaternion_wxyz(T_parent_node)
    if wxyz != tuple(handle.wxyz):
        viser_private.set_orientation(handle, wxyz)
    position = tuple(map(float, T_parent_node[:3, 3]))
    if position != tuple(handle.position):
        viser_private.set_position(handle, position)


class JointPoser:
    """Poses a ViserUrdf's movable joints only, from each joint's origin and axis.

    ViserUrdf.update_cfg runs yourdfpy's scene-graph update and re-sets every
    joint frame, fixed ones included: ~2 ms a call, too slow for 100 Hz. The
    fixed joints never move, so they keep the pose ViserUrdf gave them. This
    reads ViserUrdf's joint frames (not public API): where they are missing
    (another viser version), it falls back to update_cfg, and a test holds
    both to the same poses.
    """

    def __init__(self, urdf: ViserUrdf) -> None:
        self._urdf = urdf
        joints = viser_private.joint_frames(urdf)
        names = list(urdf.get_actuated_joint_names())
        urdf.update_cfg(np.zeros(len(names)))  # every joint frame once, the fixed ones for good
        self._movable = None
        if joints is not None:
            # a revolute joint's child frame sits at its origin's translation whatever the angle
            # (set once, above); only its rotation, origin x axis(angle), changes: one quaternion
            # product per joint
            self._movable = []
            for joint, frame in joints:
                if joint.type in ("revolute", "continuous") and joint.name in names:
                    origin = np.eye(4) if joint.origin is None else joint.origin
                    axis = np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
                    self._movable.append(
                        (
                            names.index(joint.name),
                            quaternion_wxyz(origin),
                            tuple(map(float, axis)),
                            frame,
                        )
                    )

    def update(self, joints_rad: np.ndarray) -> None:
        if self._movable is None:
            self._urdf.update_cfg(joints_rad)
            return
        for index, (w1, x1, y1, z1), (ax, ay, az), frame in self._movable:
            half = 0.5 * float(joints_rad[index])
            c, s = math.cos(half), math.sin(half)
            w2, x2, y2, z2 = c, s * ax, s * ay, s * az
            wxyz = (
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            )
            if wxyz != tuple(frame.wxyz):
                viser_private.set_orientation(frame, wxyz)


STALE_RGBA = (
    0.43,
    0.43,
    0.43,
    0.55,
)  # the robot at its last known pose while the sensor data is stale
STALE_CYLINDER_RGB = tuple(round(255 * c) for c in STALE_RGBA[:3])


class RobotDrawing:
    """The robot under scene node ``root``: links from the URDF, cylinders between their pins.

    While the sensor data is stale (``stale``) the robot stays at the last pose measured, drawn grey
    and translucent: a frozen pose in the robot's own colours would look live.
    """

    def __init__(
        self,
        scene_target: viser.ViserServer,
        robot: RobotModel,
        shape: RobotShape,
        root: str = "/robot",
    ) -> None:
        self._robot = robot
        self._last = np.zeros(5)
        self._drawn = False
        self.root = scene_target.scene.add_frame(root, show_axes=False)
        # one description for the live robot and its stale copy
        urdf = load_urdf(repo_root() / ROBOT_URDF)
        self.urdf = ViserUrdf(scene_target, urdf, root_node_name=root)
        self._poser = JointPoser(self.urdf)
        self._stale_root = scene_target.scene.add_frame(
            f"{root}/stale", show_axes=False, visible=False
        )
        self._stale_urdf = ViserUrdf(
            scene_target, urdf, root_node_name=f"{root}/stale", mesh_color_override=STALE_RGBA
        )
        self._stale_poser = JointPoser(self._stale_urdf)
        self._stale = False
        # Every barrel and rod as one batched mesh of a unit cylinder scaled to each: a tick sends
        # two arrays (the instances' orientations and positions), not a pose per part.
        unit = meshes.unit_cylinder_x(shape.cylinder_sections)
        n = len(robot.cylinders)
        colours = [
            tuple(round(255 * c) for c in shape.materials[material][:3])
            for material in (shape.barrel_material, shape.rod_material)
        ]
        self._cylinders = scene_target.scene.add_batched_meshes_simple(
            f"{root}/cylinders",
            unit.vertices,
            unit.faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (2 * n, 1)),
            batched_positions=np.zeros((2 * n, 3)),
            batched_scales=np.array(
                [meshes.barrel_scale(c) for c in robot.cylinders]
                + [meshes.rod_scale(c) for c in robot.cylinders]
            ),
            batched_colors=np.array([colours[0]] * n + [colours[1]] * n, np.uint8),
            lod="off",
        )
        self._cylinder_colours = self._cylinders.batched_colors.copy()

    def link_node(self, link: str) -> str | None:
        """The scene node name of a URDF link's frame (to hang things on it that move with it), or
        None."""
        for joint, frame in viser_private.joint_frames(self.urdf) or ():
            if joint.child == link:
                return frame.name
        return None

    def update(self, joints_rad: np.ndarray) -> None:
        """Pose the links and stretch every cylinder for joint angles theta1..theta5 (radians).

        A NaN angle (a joint the sensors cannot give now) keeps the last one
        drawn, or 0 at first: the panel, not the drawing, says it is unknown.
        """
        q = np.asarray(joints_rad, dtype=float)
        q = np.where(np.isnan(q), self._last, q)
        if self._drawn and np.array_equal(q, self._last):
            return  # the robot stands still: nothing to send
        self._last, self._drawn = q, True
        self._poser.update(q)
        links = link_frames(self._robot.arm, q)
        normal = links[2, :3, 2]  # {2}'s Z: the arm-plane normal
        poses = cylinder_poses(self._robot, q, links)
        barrels, rods = segment_frames(
            np.array([p.barrel_pin_m for p in poses]),
            np.array([p.rod_pin_m for p in poses]),
            normal,
        )
        frames = np.concatenate([barrels, rods])  # the instances' order: barrels, then rods
        self._cylinders.batched_wxyzs = np.array([quaternion_wxyz(frame) for frame in frames])
        self._cylinders.batched_positions = frames[:, :3, 3]

    def set_base_pose(self, T_world_base: np.ndarray) -> None:
        set_pose(self.root, T_world_base)

    @property
    def stale(self) -> bool:
        return self._stale

    @stale.setter
    def stale(self, stale: bool) -> None:
        """Grey the robot at its last pose (True) or show it live (False); sent only on a change."""
        if stale == self._stale:
            return
        self._stale = stale
        if stale:
            self._stale_poser.update(self._last)
        self._stale_root.visible = stale
        # the live meshes one by one (ViserUrdf's list of them, not public API), not its visual
        # root: the frames {W} and {R} hang on the live links and stay, at the last pose;
        # show_visual where it is missing
        live_meshes = viser_private.mesh_nodes(self.urdf)
        if live_meshes:
            for mesh in live_meshes:
                mesh.visible = not stale
        else:
            self.urdf.show_visual = not stale
        self._cylinders.batched_colors = (
            np.tile(np.array(STALE_CYLINDER_RGB, np.uint8), (len(self._cylinder_colours), 1))
            if stale
            else self._cylinder_colours
        )

    @property
    def last_joints_rad(self) -> np.ndarray:
        """The angles drawn last (the pose still on screen while the sensor data is stale)."""
        return self._last.copy()


class AttachmentDrawing:
    """An attachment under scene node ``root``, placed by its {T} frame."""

    def __init__(
        self, scene_target: viser.ViserServer, attachment: Attachment, root: str = "/attachment"
    ) -> None:
        self.attachment = attachment
        self.root = scene_target.scene.add_frame(root, show_axes=False)
        self.urdf = ViserUrdf(
            scene_target,
            load_urdf(repo_root() / attachment_urdf_path(attachment.name)),
            root_node_name=root,
        )

    def set_pose(self, T_parent_tee: np.ndarray) -> None:
        set_pose(self.root, T_parent_tee)

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = value
