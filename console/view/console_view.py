"""The operator's page: the robot live, the attachment where the camera sees it, and the guidance.

A thin view: ``draw`` takes one immutable ConsoleState (and the link and
camera health) per tick and sets scene nodes and panel texts from it; it
computes nothing the planner does not. The world frame is the floor under
the attachment, so the attachment stays still while the robot drives up.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from console.camera.sources import CameraFrame, SourceHealth
from console.core.compensation import inverse_transform
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import Attachment, RobotModel
from console.core.planner import ConsoleState
from console.core.stages import STAGES
from console.description.shapes import RobotShape
from console.sensors.reader import LinkHealth
from console.view.robot_drawing import AttachmentDrawing, RobotDrawing, _set_pose
from console.view.scene import configure_scene

WIREFRAME_RGB = (255, 255, 255)  # the paper's white assistance wireframe
SPHERE_RGB = (160, 60, 220)  # the paper's purple spheres
SPHERE_RADIUS_M = 0.07
PATH_RGB = {"hitch": (60, 200, 255), "lift": (255, 220, 60), "edge": (255, 140, 40), "ellipse": (255, 60, 60)}
GREY_RGB = (110, 110, 110)  # guidance drawn greyed out when the data is not live
NA = "N/A"


def _segments(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """A polyline (N, 3) as line segments (N - 1 or N, 2, 3)."""
    ends = np.roll(points, -1, axis=0) if closed else points[1:]
    starts = points if closed else points[:-1]
    return np.stack([starts, ends], axis=1).astype(np.float32)


def _arm_plane(points_xz: np.ndarray) -> np.ndarray:
    """(x, z) of an arm plane as 3D points of its base frame."""
    return np.c_[points_xz[:, 0], np.zeros(len(points_xz)), points_xz[:, 1]]


class _Polyline:
    """A guidance line drawn twice, in its colour and greyed: a tick switches which shows, and sends the
    points only when they change (per-tick traffic: changed transforms and texts, SPEC 7)."""

    def __init__(self, scene, name: str, rgb: tuple[int, int, int], thickness: float) -> None:
        empty = np.zeros((1, 2, 3), np.float32)
        self._live = scene.add_line_segments(f"{name}/live", empty, rgb, thickness=thickness, visible=False)
        self._grey = scene.add_line_segments(f"{name}/grey", empty, GREY_RGB, thickness=thickness, visible=False)
        self._points: np.ndarray | None = None

    def draw(self, segments: np.ndarray | None, live: bool) -> None:
        if segments is not None and (self._points is None or not np.array_equal(segments, self._points)):
            self._points = segments
            self._live.points = segments
            self._grey.points = segments
        shown = segments is not None
        self._live.visible, self._grey.visible = shown and live, shown and not live


def _transform(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ t[:3, :3].T + t[:3, 3]


def _fmt(value: float | None, unit: str, scale: float = 1.0, digits: int = 1) -> str:
    return NA if value is None or not math.isfinite(value) else f"{value * scale:.{digits}f} {unit}"


class ConsoleView:
    def __init__(self, server: viser.ViserServer, robot: RobotModel, shape: RobotShape,
                 attachments: dict[str, Attachment]) -> None:
        self.server, self.robot = server, robot
        configure_scene(server)
        self.world_from_base = np.eye(4)
        self.robot_drawing = RobotDrawing(server, robot, shape, root="/world/robot")
        self.attachments = {name: AttachmentDrawing(server, a, root=f"/world/attachment_{name}")
                            for name, a in attachments.items()}
        for drawing in self.attachments.values():
            drawing.visible = False
        frames = server.scene
        self.frame_nodes = {name: frames.add_frame(f"/world/frames/{name}", axes_length=0.25, axes_radius=0.01)
                            for name in ("B", "W", "T", "R", "C")}
        self.wireframe = _Polyline(frames, "/world/guidance/wireframe", WIREFRAME_RGB, thickness=0.04)
        self.spheres = [frames.add_icosphere(f"/world/guidance/joint{j}", radius=SPHERE_RADIUS_M, color=SPHERE_RGB,
                                             opacity=0.8) for j in (3, 4)]
        self.paths = {name: _Polyline(frames, f"/world/guidance/{name}", rgb, thickness=0.012)
                      for name, rgb in PATH_RGB.items()}
        gui = server.gui
        self.stage_list = gui.add_markdown("")
        self.instruction = gui.add_markdown("")
        self.numbers = gui.add_markdown("")
        self.link = gui.add_markdown("")
        self.show_frames = gui.add_checkbox("Show frames {B} {W} {T} {R} {C}", initial_value=True)
        self.camera_image = gui.add_image(np.zeros((90, 160, 3), np.uint8), label="camera")

        @self.show_frames.on_update
        def _(_event) -> None:
            for node in self.frame_nodes.values():
                node.visible = self.show_frames.value

    def draw(self, state: ConsoleState, link: LinkHealth | None, camera: SourceHealth | None,
             frame: CameraFrame | None, camera_pose_age_s: float | None) -> None:
        with self.server.atomic():
            self._draw_scene(state)
            self._draw_panel(state, link, camera, camera_pose_age_s)
            if frame is not None:
                small = frame.image[::2, ::2, ::-1]  # BGR -> RGB, half size: enough for a panel
                self.camera_image.image = np.ascontiguousarray(small)

    def _draw_scene(self, state: ConsoleState) -> None:
        if state.joints_rad is not None:
            self.robot_drawing.update(state.joints_rad)
        if state.tee_in_base is not None and state.attachment in self.attachments:
            drawing = self.attachments[state.attachment]
            world_tee = _rest_pose(drawing.attachment)
            self.world_from_base = world_tee @ inverse_transform(state.tee_in_base)
            for name, other in self.attachments.items():
                other.visible = name == state.attachment
            drawing.set_pose(world_tee)
        self.robot_drawing.set_base_pose(self.world_from_base)
        live = state.guidance.live
        base = self.world_from_base
        joints = state.joints_rad if state.joints_rad is not None else np.zeros(5)
        fk = forward_kinematics(self.robot.arm, joints)
        _set_pose(self.frame_nodes["B"], base)
        _set_pose(self.frame_nodes["W"], base @ fk[FRAME_NAMES.index("W")])
        if state.tee_in_base is not None:
            _set_pose(self.frame_nodes["T"], base @ state.tee_in_base)
        target = state.base_target
        show = target is not None and target.reachable
        aligning = state.guidance.stage in ("range alignment", "angle alignment")
        self.wireframe.draw(_segments(_transform(base, target.footprint_m), closed=True) if show else None, live)
        paths = {name: None for name in self.paths}
        if show:
            target_base = base @ target.target_in_base
            if state.target is not None and state.target.reachable:
                goal = forward_kinematics(self.robot.arm, np.array(state.target.joints_rad))
                for sphere, frame_name in zip(self.spheres, ("3", "4")):
                    sphere.position = _transform(target_base, goal[FRAME_NAMES.index(frame_name), :3, 3][None, :])[0]
                    sphere.visible = True
            if state.plan is not None and aligning:
                for name, xz in (("hitch", state.plan.hitch_path_m), ("lift", state.plan.lift_path_m),
                                 ("edge", state.plan.edge_arc_m), ("ellipse", state.plan.collision_ellipse_m)):
                    paths[name] = _segments(_transform(target_base, _arm_plane(xz)), closed=name == "ellipse")
        for name, segments in paths.items():
            self.paths[name].draw(segments, live)
        for sphere in self.spheres:
            sphere.visible = show and state.guidance.stage == "preparation"

    def _draw_panel(self, state: ConsoleState, link: LinkHealth | None, camera: SourceHealth | None,
                    camera_pose_age_s: float | None) -> None:
        g = state.guidance
        rows = []
        for stage in STAGES[:-1]:
            seconds = g.stage_times_s.get(stage, 0.0)
            mark = "**▶ " + stage + "**" if stage == g.stage else stage
            rows.append(f"| {mark} | {seconds:.0f} s |")
        done = "**✔ attachment change complete**" if g.stage == "done" else ""
        self.stage_list.content = "| stage | time |\n|---|---|\n" + "\n".join(rows) + f"\n\n{done}"
        status = "" if g.live else f"\n\n⚠ **guidance paused: {g.why_not_live}**"
        self.instruction.content = f"### {g.instruction}{status}"
        forward, sideways, yaw = g.base_offsets if g.base_offsets else (None, None, None)
        deltas = g.joint_deltas_rad or (None,) * 5
        spheres = g.sphere_errors_m or (None, None)
        self.numbers.content = "\n\n".join([
            f"**Base** forward {_fmt(forward, 'mm', 1000, 0)}, sideways {_fmt(sideways, 'mm', 1000, 0)}, "
            f"yaw {_fmt(yaw, '°', 180 / math.pi)}",
            "**Joints to go** " + ", ".join(f"θ{i + 1} {_fmt(d, '°', 180 / math.pi)}" for i, d in enumerate(deltas)),
            f"**Spheres** joint 3 {_fmt(spheres[0], 'mm', 1000, 0)}, joint 4 {_fmt(spheres[1], 'mm', 1000, 0)}",
            f"**{{W}}–{{T}}** {_fmt(g.hitch_to_tee_m, 'mm', 1000, 0)}, angle {_fmt(g.angle_left_rad, '°', 180 / math.pi)}",
        ])
        if link is None:
            link_text = f"**Sensor link** {NA}"
        else:
            age = _fmt(link.last_frame_age_s, "s", 1.0, 2)
            link_text = (f"**Sensor link** {link.state}: {link.rate_hz:.0f} Hz, age {age}, "
                         f"corrupt {link.counters.corrupt}, dropped {link.counters.dropped}")
        camera_text = f"**Camera** {NA}" if camera is None else f"**Camera** {camera.state}"
        tag_text = f"tag age {_fmt(camera_pose_age_s, 's', 1.0, 2)}"
        self.link.content = f"{link_text}\n\n{camera_text}, {tag_text}"


def _rest_pose(attachment: Attachment) -> np.ndarray:
    """The attachment lying at rest on the world's floor: {T} over the origin, facing a robot behind -X."""
    rz = attachment.rest_rz_rad
    pose = np.eye(4)
    pose[:3, :3] = [[math.cos(rz), -math.sin(rz), 0], [0, 0, -1], [math.sin(rz), math.cos(rz), 0]]
    pose[:3, 3] = (0.0, 0.0, attachment.support_drop_m)
    return pose
