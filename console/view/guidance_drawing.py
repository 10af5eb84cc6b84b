"""Scene pieces of the guidance: lines that grey out, the Figure 7 band, the {T} marker, the ghost
arm.

Each piece is made once and then only moved, recoloured or switched on and
off per tick, so a tick sends transforms and small properties, never meshes
or unchanged points (SPEC 7).
"""

from __future__ import annotations

import numpy as np
import viser

from console.description.build import ROBOT_URDF, repo_root
from console.view.guidance_geometry import GREY_RGB, TEE_MARKER_RGB, segments, tee_marker
from console.view.robot_drawing import JointPoser, load_urdf, set_pose

BAND_RGB = (80, 235, 140)  # the Figure 7 band: where {T} must lie ahead of the base
BAND_OPACITY = 0.5
# visual only: wide enough to show on both sides of an attachment lying in it
BAND_HALF_WIDTH_M = 0.9
GHOST_RGBA = (
    0.80,
    0.88,
    1.0,
    0.25,
)  # translucent pale blue: apart from the purple spheres and the blue arm


class Polyline:
    """A guidance line drawn twice, in its colour and greyed: a tick switches which shows, and
    sends the points only when they change."""

    def __init__(
        self, scene: viser.SceneApi, name: str, rgb: tuple[int, int, int], thickness: float
    ) -> None:
        empty = np.zeros((1, 2, 3), np.float32)
        self._live = scene.add_line_segments(
            f"{name}/live", empty, rgb, thickness=thickness, visible=False
        )
        self._grey = scene.add_line_segments(
            f"{name}/grey", empty, GREY_RGB, thickness=thickness, visible=False
        )
        self._points: np.ndarray | None = None

    def draw(self, line_segments: np.ndarray | None, live: bool) -> None:
        if line_segments is not None and (
            self._points is None or not np.array_equal(line_segments, self._points)
        ):
            self._points = line_segments
            self._live.points = line_segments
            self._grey.points = line_segments
        shown = line_segments is not None
        self._live.visible, self._grey.visible = shown and live, shown and not live


class FloorBand:
    """The Figure 7 band on the floor: X_T from ``band_x_m[0]`` to ``[1]`` ahead of the base,
    along the heading the base must take, so the operator drives until the {T} marker sits in it."""

    def __init__(self, scene: viser.SceneApi, name: str) -> None:
        # a unit strip from x = 0 to 1, y = -1/2 to 1/2, just above the floor grid; scaled and posed
        # per tick
        vertices = np.array(
            [[0, -0.5, 0.004], [1, -0.5, 0.004], [1, 0.5, 0.004], [0, 0.5, 0.004]], np.float32
        )
        faces = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
        self.mesh = scene.add_mesh_simple(
            f"{name}/fill",
            vertices,
            faces,
            color=BAND_RGB,
            opacity=BAND_OPACITY,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
            visible=False,
        )
        self.middle = Polyline(scene, f"{name}/middle", BAND_RGB, thickness=0.015)
        self._shown: tuple | None = None

    def draw(
        self, T_world_strip: np.ndarray | None, band_x_m: tuple[float, float] | None, live: bool
    ) -> None:
        """``T_world_strip``: a floor frame at the live base's origin, X along the target
        heading."""
        if T_world_strip is None or band_x_m is None:
            self.mesh.visible = False
            self.middle.draw(None, live)
            return
        near, far = band_x_m
        start = T_world_strip.copy()
        start[:3, 3] += near * T_world_strip[:3, 0]
        set_pose(self.mesh, start)
        shown = (round(far - near, 6), live)
        if shown != self._shown:  # only what changed goes to the browsers
            self.mesh.scale = (far - near, 2 * BAND_HALF_WIDTH_M, 1.0)
            self.mesh.color = BAND_RGB if live else GREY_RGB
            self._shown = shown
        self.mesh.visible = True
        mid = 0.5 * (near + far)
        ends = (
            np.array([[mid, -BAND_HALF_WIDTH_M, 0.006, 1], [mid, BAND_HALF_WIDTH_M, 0.006, 1]])
            @ T_world_strip.T
        )
        self.middle.draw(segments(ends[:, :3]), live)


class TeeMarker:
    """{T} dropped onto the floor: a ring and a post, to read against the band.

    Both are drawn once about a frame that a tick moves under {T}: the ring never changes, and
    the post's points go again only when its height changes by a millimetre. Drawn in the world
    on every tick, the ring's 48 segments were most of a tick's bytes whenever {T} moved by the
    camera's noise, and every page rebuilt the line from them 100 times a second.
    """

    def __init__(self, scene: viser.SceneApi, name: str) -> None:
        self.frame = scene.add_frame(name, show_axes=False)
        self.ring = Polyline(scene, f"{name}/ring", TEE_MARKER_RGB, thickness=0.02)
        self.post = Polyline(scene, f"{name}/post", TEE_MARKER_RGB, thickness=0.01)
        self._ring, _ = tee_marker(np.zeros(3))  # about the frame's origin, on the floor
        self._post_top_mm: int | None = None
        self._post: np.ndarray | None = None

    def draw(self, tee_world_m: np.ndarray | None, live: bool) -> None:
        if tee_world_m is None:
            self.ring.draw(None, live)
            self.post.draw(None, live)
            return
        under = np.array([tee_world_m[0], tee_world_m[1], 0.0])
        if not np.array_equal(under, self.frame.position):
            self.frame.position = under
        top_mm = round(1000.0 * float(tee_world_m[2]))
        if top_mm != self._post_top_mm:  # the post from the floor to above {T}
            self._post_top_mm = top_mm
            _, self._post = tee_marker(np.array([0.0, 0.0, top_mm / 1000.0]))
        self.ring.draw(self._ring, live)
        self.post.draw(self._post, live)


class GhostRobot:
    """The robot, translucent, at the target base pose and joint angles (no cylinders)."""

    def __init__(self, server: viser.ViserServer, root: str) -> None:
        from viser.extras import ViserUrdf

        self.root = server.scene.add_frame(root, show_axes=False, visible=False)
        self.urdf = ViserUrdf(
            server,
            load_urdf(repo_root() / ROBOT_URDF),
            root_node_name=root,
            mesh_color_override=GHOST_RGBA,
        )
        self._poser = JointPoser(self.urdf)
        self._joints: np.ndarray | None = None

    def draw(self, T_world_base: np.ndarray | None, joints_rad: np.ndarray | None) -> None:
        if T_world_base is None or joints_rad is None:
            self.root.visible = False
            return
        set_pose(self.root, T_world_base)
        if self._joints is None or not np.array_equal(joints_rad, self._joints):
            self._poser.update(np.asarray(joints_rad, dtype=float))
            self._joints = np.array(joints_rad)
        self.root.visible = True
