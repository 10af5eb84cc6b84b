"""Lines of sight from the robot's camera: which points the robot's own body or an attachment
hides from it, through the meshes of the URDFs that console.description writes.

The simulator uses it to leave out the tags the arm is in front of (a real camera does not see
through the quick-hitch), and scripts/tag_views.py to choose where tags go. The meshes are the
drawing's, posed at the joints by yourdfpy; trimesh casts the rays.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy
from trimesh.ray.ray_triangle import RayMeshIntersector

from console.camera.tag_drawing import QUIET_ZONE
from console.core.model import JOINT_NAMES

# A hit closer to its point than this is the point's own surface (a tag's black square stands
# 1 mm proud of its plate), not something in front of it.
_OWN_SURFACE_M = 0.005


def plate_outline(size_m: float, per_edge: int = 4) -> np.ndarray:
    """Points around a tag's white plate (its quiet zone is part of what the detector needs) and
    its centre, in the tag's frame, homogeneous (4, n): an occluder's corner can cover an edge
    between the plate's corners."""
    h = size_m * (0.5 + QUIET_ZONE)
    steps = np.linspace(-h, h, per_edge + 1)[:-1]
    edge = np.r_[
        np.c_[steps, np.full_like(steps, -h)],
        np.c_[np.full_like(steps, h), steps],
        np.c_[-steps, np.full_like(steps, h)],
        np.c_[np.full_like(steps, -h), -steps],
        [[0.0, 0.0]],
    ]
    return np.c_[edge, np.zeros(len(edge)), np.ones(len(edge))].T


class Sightlines:
    """The robot's and the attachments' meshes, for asking what the camera has a clear line to.

    The camera's own housing is left out (every ray starts inside it)."""

    def __init__(
        self, robot_urdf: Path, attachment_urdfs: Mapping[str, Path], camera_link: str
    ) -> None:
        self._robot = yourdfpy.URDF.load(str(robot_urdf))
        self._camera_link = camera_link
        self._attachments = {
            name: yourdfpy.URDF.load(str(path)).scene.to_mesh()  # in {T}, the URDF's root
            for name, path in attachment_urdfs.items()
        }

    def _robot_mesh(self, joints_rad: np.ndarray) -> trimesh.Trimesh:
        self._robot.update_cfg(dict(zip(JOINT_NAMES, np.asarray(joints_rad, dtype=float))))
        scene = self._robot.scene
        parts = []
        for node in scene.graph.nodes_geometry:
            T_base_node, geometry = scene.graph[node]
            if node.startswith(self._camera_link):
                continue
            parts.append(scene.geometry[geometry].copy().apply_transform(T_base_node))
        return trimesh.util.concatenate(parts)

    def hidden(
        self,
        joints_rad: np.ndarray,
        T_base_attachments: Mapping[str, np.ndarray],
        camera_m: np.ndarray,
        points_m: np.ndarray,
    ) -> np.ndarray:
        """For each point (n, 3, in {B}): whether a mesh is between it and the camera at
        ``camera_m`` (in {B}), with the robot at ``joints_rad`` and each named attachment at its
        T_base_tee."""
        meshes = [self._robot_mesh(joints_rad)]
        for name, T_base_tee in T_base_attachments.items():
            meshes.append(self._attachments[name].copy().apply_transform(T_base_tee))
        scene = trimesh.util.concatenate(meshes)
        points = np.atleast_2d(np.asarray(points_m, dtype=float))
        camera = np.asarray(camera_m, dtype=float)
        rays = points - camera
        distance = np.linalg.norm(rays, axis=1)
        origins = np.repeat(camera[None], len(points), axis=0)
        # trimesh's own caster in float64 (not Embree's float32 when embreex is installed): the
        # same answer, so the same simulated file, on every machine
        hits, ray_index, _ = RayMeshIntersector(scene).intersects_location(
            origins, rays / distance[:, None], multiple_hits=True
        )
        hidden = np.zeros(len(points), dtype=bool)
        if len(hits):
            along = np.linalg.norm(hits - origins[ray_index], axis=1)
            in_front = along < distance[ray_index] - _OWN_SURFACE_M
            hidden[ray_index[in_front]] = True
        return hidden
