"""The operator's page: the robot live, the attachment where the camera sees it, and the guidance.

A thin view: ``draw`` takes one immutable ConsoleSnapshot per tick and sets
scene nodes and panel texts from it; it computes nothing the planner does
not, beyond placing the planner's numbers in the world. The world frame is
the floor under the attachment, so the attachment stays still while the
robot drives up.
"""

from __future__ import annotations

import math
import secrets
import time
from collections.abc import Callable

import numpy as np
import viser

from console.core.compensation import reference_in_hitch
from console.core.directions import Closeness, Move, StageError, Unit
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import Attachment, RobotModel
from console.core.placement import tee_at_rest_in_world
from console.core.stages import (
    FROM_RANGE_ALIGNMENT,
    STAGES,
    TIMED_STAGES,
    Stage,
    Tolerances,
)
from console.core.transforms import inverse_transform
from console.description.shapes import RobotShape
from console.description.urdf import HITCH_LINK, REFERENCE_TAG_LINK
from console.reports import markdown_table, timing_table
from console.sensors.source import LinkState
from console.snapshot import ConsoleSnapshot
from console.station import Station
from console.view import liveness, viser_private
from console.view.camera_presets import (
    FOLLOW,
    FOV_RAD,
    UP,
    Viewpoint,
    fit_to_page,
    viewpoint,
)
from console.view.cues import Cue, CueState, cue_html, cue_state, cues
from console.view.guidance_drawing import FloorBand, GhostRobot, Polyline, TeeMarker
from console.view.guidance_geometry import (
    GREY_RGB,
    PATH_RGB,
    SPHERE_RADIUS_M,
    SPHERE_RGB,
    TARGET_RGB,
    TURN_RGB,
    WIREFRAME_RGB,
    HeldGuidance,
    guidance_geometry,
    in_force,
)
from console.view.guidance_panel import (
    STYLE_SHEET,
    legend_html,
    moves_html,
    numbers_html,
    timeline_html,
)
from console.view.lever_controls import Remote
from console.view.pages import CAMERA_MARGIN_PX, ORDER, Page, Pages
from console.view.replay_controls import Playback
from console.view.robot_drawing import AttachmentDrawing, RobotDrawing
from console.view.scene import configure_scene
from console.view.session_time import clock_text

CAMERA_PX = 420  # the camera window to start with (16:9 under its title)
CUE_PRIORITY = (Cue.WARNING, Cue.LOCKED, Cue.STAGE_DONE)  # the one played when several come
CONVERGENCE_S = 30.0  # the convergence plot's span
CONVERGENCE_EVERY_S = 0.5  # how often it is sent (its points come at the panel's 10 Hz)
# the parking place moving this far re-frames a following view (not every tracker wobble)
REFRAME_M = 0.3
# the turn label at least this far from {W}'s and {T}'s origins as the views see them (m), or
# it would lie on their labels
TURN_LABEL_CLEAR_M = 0.15
NA = "N/A"
# The panel's numbers refresh 10 times a second: digits changing at the sensor's 100 Hz cannot be
# read, and each text set costs the sensor tick. Whatever changes what the operator must do or trust
# (the stage, live or stale, the instruction, the link's state and counts, a number becoming N/A)
# shows on the tick it happens.
PANEL_REFRESH_S = 0.1


def _fmt(value: float | None, unit: str, scale: float = 1.0, digits: int = 1) -> str:
    return NA if value is None or not math.isfinite(value) else f"{value * scale:.{digits}f} {unit}"


class ConsoleView:
    """The page: built once, then ``draw`` per snapshot. What every page shows is drawn once for
    all; each page's own view, frames and role are ``pages`` (console/view/pages.py); a
    replay's controls go to the operator's page."""

    def __init__(
        self,
        server: viser.ViserServer,
        robot: RobotModel,
        shape: RobotShape,
        attachments: dict[str, Attachment],
        paper_times_s: dict[str, dict[str, float]],
        station: Station,
        playback: Playback | None = None,
        tolerances: Tolerances | None = None,
        remote: Remote | None = None,
    ) -> None:
        viser_private.check_viser_version()
        self.server, self.robot, self.paper_times_s = server, robot, paper_times_s
        self.tolerances = tolerances or Tolerances()  # the stages' (assets/console.toml)
        # per axis, the words at the light bar's ends: (decreasing, increasing)
        self._bar_words = {
            axis: (words.decreasing, words.increasing) for axis, words in robot.controls.items()
        }
        self.T_hitch_reference = reference_in_hitch(robot)
        configure_scene(server)
        self.T_world_base = np.eye(4)
        self.robot_drawing = RobotDrawing(server, robot, shape, root="/world/robot")
        # every guidance node hangs on this frame: training without guidance hides them all at once
        self.guidance_root = server.scene.add_frame("/world/guidance", show_axes=False)
        self.guidance_shown = True
        self.training_status: Callable[[], str | None] | None = None
        self.ghost = GhostRobot(server, "/world/guidance/ghost")
        self.attachments = {
            name: AttachmentDrawing(server, a, root=f"/world/attachment_{name}")
            for name, a in attachments.items()
        }
        for drawing in self.attachments.values():
            drawing.visible = False
        scene = server.scene
        # {B}, {W} and {R} hang on the robot's own nodes and move with them at no cost per tick;
        # {T} and {C} are posed where the camera puts them
        carried = {
            "B": "/world/robot",
            "W": self.robot_drawing.link_node(HITCH_LINK),
            "R": self.robot_drawing.link_node(REFERENCE_TAG_LINK),
        }
        self.wireframe = Polyline(scene, "/world/guidance/wireframe", WIREFRAME_RGB, thickness=0.04)
        # the same, green, once the base stands in it within the stage's tolerance
        self.wireframe_on = Polyline(
            scene, "/world/guidance/wireframe_on", TARGET_RGB[Closeness.ON_TARGET], thickness=0.04
        )
        self.band = FloorBand(scene, "/world/guidance/band")
        self.tee_marker = TeeMarker(scene, "/world/guidance/tee_marker")
        # opaque: the translucent ghost arm encloses them (three.js draws opaque before translucent)
        self.spheres = [
            scene.add_icosphere(
                f"/world/guidance/joint{j}", radius=SPHERE_RADIUS_M, color=SPHERE_RGB, visible=False
            )
            for j in (3, 4)
        ]
        # a label (a child of its sphere) is drawn over everything: a sphere the arm hides shows
        self.sphere_labels = [
            scene.add_label(
                f"/world/guidance/joint{j}/label",
                f"joint {j} target",
                position=(0.0, 0.0, SPHERE_RADIUS_M),
                font_screen_scale=0.8,
                anchor="bottom-center",
            )
            for j in (3, 4)
        ]
        self.rings = [
            {
                kind: Polyline(scene, f"/world/guidance/ring{j}_{kind}", rgb, thickness=0.03)
                for kind, rgb in TARGET_RGB.items()
            }
            for j in (3, 4)
        ]
        self.paths = {
            name: Polyline(scene, f"/world/guidance/{name}", rgb, thickness=0.02)
            for name, rgb in PATH_RGB.items()
        }
        self.turn = Polyline(scene, "/world/guidance/turn", TURN_RGB, thickness=0.015)
        self.turn_label = scene.add_label(
            "/world/guidance/turn_label", "", font_screen_scale=0.9, visible=False
        )

        gui = server.gui
        self.training = gui.add_markdown("", order=ORDER["training"], visible=False)
        self.stage_list = gui.add_markdown("", order=ORDER["stages"])
        self.timeline = gui.add_html("", order=ORDER["timeline"])
        self.instruction = gui.add_markdown("", order=ORDER["instruction"])
        # the moves in the machine's words, the main one large with its light bar; their style
        # sheet sent once
        gui.add_html(STYLE_SHEET, order=ORDER["guidance"] - 0.01)
        self.guidance = gui.add_html("", order=ORDER["guidance"])
        self.convergence = self._convergence_plot("", _convergence_series(None, True), None)
        # (session s, the stage error's amount in the page's unit) over the last CONVERGENCE_S,
        # of the error named _trace_of; and what the plot was last sent as (title, live)
        self._trace: list[tuple[float, float]] = []
        self._trace_of: tuple[Stage, str] | None = None
        self._trace_look: tuple[str, bool] | None = None
        self._trace_sent_s = -math.inf
        self._last_moves: tuple[Move, ...] = ()  # the last live moves: shown greyed when not live
        self._last_error: StageError | None = None  # and the last live stage error
        self._last_yaw_rad = 0.0
        self._lock_seen: bool | None = None  # the lock switch as last said (the tag may be hidden)
        self._moves_stage: Stage | None = None  # the stage they and the trace are of
        with gui.add_folder("Legend", order=ORDER["legend"], expand_by_default=False):
            gui.add_html(
                legend_html(
                    [
                        ("where to park the base (white wireframe)", WIREFRAME_RGB),
                        ("joint 3 and 4 targets: far / near / on target", SPHERE_RGB),
                        ("... near", TARGET_RGB[Closeness.NEAR]),
                        ("... on target", TARGET_RGB[Closeness.ON_TARGET]),
                        ("{W}'s path to {T}", PATH_RGB["hitch"]),
                        ("{T}'s lift path", PATH_RGB["lift"]),
                        ("quick-hitch edge sweep", PATH_RGB["edge"]),
                        ("collision ellipse (hydraulic coupling)", PATH_RGB["ellipse"]),
                        ("joint 4 turn still to go", TURN_RGB),
                        ("guidance held, not live", GREY_RGB),
                    ]
                )
            )
        self.numbers = gui.add_html("", order=ORDER["numbers"])
        self.link = gui.add_markdown("", order=ORDER["link"])
        # the page's "console lost" alarm, held off by a beat from here (console/view/liveness.py)
        self._beat = 0
        self._beat_s = time.monotonic()
        self.liveness = gui.add_html(liveness.beat_sheet(self._beat), order=ORDER["liveness"])
        # The camera, with the guidance drawn on it, in a window of its own (viser's movable
        # panel): at the top left to start with, where the stages' views leave sky or far floor,
        # larger than the old panel thumbnail's 300 px; each operator moves, resizes, docks or
        # folds it on their page with its own handles. One image for every page: one broadcast
        # per camera frame (a window per page cost ten sends a frame with ten pages). The frames
        # arrive as JPEG and are sent as they are (viser_private.set_jpeg).
        self.camera_panel = gui.add_panel(order=ORDER["camera"])
        camera_tab = self.camera_panel.add_tab("Camera, with the guidance")
        with camera_tab:
            self.camera_image = gui.add_image(np.zeros((90, 160, 3), np.uint8), format="jpeg")
        self.camera_panel.float(x=CAMERA_MARGIN_PX, y=CAMERA_MARGIN_PX, width=float(CAMERA_PX))
        self._image_index = -1
        self.drawn_s: float | None = None  # time.monotonic when the last tick's update was complete
        self._stage: Stage | None = None
        self._p_world_tee: np.ndarray | None = None  # {T}'s origin in the world
        self._T_world_target: np.ndarray | None = None  # {B*}: what the views are framed on
        self._held: HeldGuidance | None = None
        self._sphere_rgb: list[tuple[int, int, int] | None] = [None, None]  # as last set, each
        # (shape, session s, monotonic s) of the panel as last drawn
        self._panel_drawn: tuple[tuple, float, float] | None = None
        # (stage, {B*}'s origin) the camera a new page starts with was last framed for
        self._initial_framed_on: tuple[Stage, np.ndarray | None] | None = None
        self.pages = Pages(
            server,
            station,
            carried,
            playback,
            self.apply_viewpoint,
            remote,
            camera_tab_id=viser_private.pane_id(camera_tab),
        )
        self._cue_state: CueState | None = None  # as the last tick left it
        self._cues_sent = 0  # each cue's image is new: its handler runs again
        self._cue_run = secrets.token_hex(4)  # this run's cues, told from a restarted console's

    def _convergence_plot(
        self,
        title: str,
        series: tuple[viser.uplot.Series, ...],
        data: tuple[np.ndarray, ...] | None,
    ) -> viser.GuiUplotHandle:
        """The convergence plot in its place on the panel, hidden until it has data."""
        return self.server.gui.add_uplot(
            data if data is not None else (np.zeros(2), np.zeros(2), np.zeros(2)),
            series,
            title=title,
            scales={"x": {"time": False}, "y": {"distr": 3}},  # log: closing from far to the tol.
            height=130,
            aspect=2.0,
            order=ORDER["convergence"],
            visible=data is not None,
        )

    def show_guidance(self, shown: bool) -> None:
        """Show the guidance, or hide it (training without the planning, as the paper's operators
        worked: the robot and the camera image only; no targets, no numbers, no attachment
        placed in the scene, no stages). The console still times the stages."""
        self.guidance_shown = shown
        with self.server.atomic():
            self.guidance_root.visible = shown
            for handle in (self.stage_list, self.timeline, self.guidance, self.numbers):
                handle.visible = shown
            if not shown:
                self.convergence.visible = False
                for drawing in self.attachments.values():
                    drawing.visible = False
                self.instruction.content = (
                    "### Guidance off\n\nWork from the camera image and the robot, "
                    "as without the planning"
                )
        self._panel_drawn = None  # the panel redrawn at the next tick

    def _viewpoint(self, preset: str) -> Viewpoint:
        anchor = self._T_world_target if self._T_world_target is not None else self.T_world_base
        return viewpoint(preset, self._stage or STAGES[0], anchor, self._p_world_tee)

    def apply_viewpoint(self, page: Page) -> None:
        """Point one page's camera at its preset (or the stage's, when it follows the stage)."""
        view = self._viewpoint(str(page.preset.value))
        aspect = viser_private.page_aspect(page.client)
        page.framed_aspect = aspect
        if aspect is not None:  # framed for the page's own shape, clear of the panel
            view = fit_to_page(view, aspect)
        target = self._T_world_target
        page.framed_on = (self._stage, None if target is None else target[:3, 3].copy())
        client = page.client
        with client.atomic():
            client.camera.fov = FOV_RAD
            client.camera.up_direction = UP
            client.camera.position = view.position
            client.camera.look_at = view.look_at

    def draw(self, snapshot: ConsoleSnapshot) -> None:
        state = snapshot.state
        with self.server.atomic():
            # Nobody watching, no scene to move: the core goes to the rest (a browser starting up,
            # say). The first tick after a browser connects brings the scene up to date (what
            # changed meanwhile).
            if self.server.get_clients():
                self._draw_scene(snapshot)
            if self._panel_due(snapshot):
                self._draw_panel(snapshot)
            self.beat()
            self._sound(snapshot)
            self.pages.follow_playback()
            self.pages.echo_levers()
            image = snapshot.camera_image
            if image is not None and image.index != self._image_index:  # once per camera frame
                self._image_index = image.index
                viser_private.set_jpeg(self.camera_image, image.jpeg)
            # the update is complete once the block closes: any window sent after this time holds it
            self.drawn_s = time.monotonic()
        # out now, not at the end of viser's 1/60 s message window: the scene follows the sensor
        # frame within milliseconds (SPEC 7)
        self.server.flush()
        self._stage = state.guidance.stage
        if self._needs_framing(self._initial_framed_on):  # a new page starts following the stage
            target = self._T_world_target
            self._initial_framed_on = (self._stage, None if target is None else target[:3, 3])
            view, initial = self._viewpoint(FOLLOW), self.server.initial_camera
            initial.position, initial.look_at = view.position, view.look_at
            initial.up, initial.fov = UP, FOV_RAD
        for page in self.pages.all():
            following = page.preset.value == FOLLOW and self._needs_framing(page.framed_on)
            # a page whose shape became known or changed (a window resized, a tablet turned)
            aspect = viser_private.page_aspect(page.client)
            resized = aspect is not None and (
                page.framed_aspect is None or abs(aspect - page.framed_aspect) > 0.02
            )
            if following or resized:
                self.apply_viewpoint(page)

    def _sound(self, snapshot: ConsoleSnapshot) -> None:
        """The cue of this tick's change, if any, to every page that has sound on (the most
        urgent, where several come at once). A paused replay plays none: nothing happens."""
        g, link = snapshot.state.guidance, snapshot.link
        lock = None if g.measures is None else g.measures.lock_engaged
        if lock is None and self._cue_state is not None:  # unknown a while: as it was
            lock = self._cue_state.locked
        now = cue_state(
            g.stage, g.live or snapshot.paused, lock, None if link is None else link.state
        )
        found = cues(self._cue_state, now)
        self._cue_state = now
        if not self.guidance_shown:  # a stage's end is guidance: without it, no such sound
            found = [cue for cue in found if cue is not Cue.STAGE_DONE]
        if not found or snapshot.paused:
            return
        cue = min(found, key=CUE_PRIORITY.index)
        self._cues_sent += 1
        for page in self.pages.all():
            if page.sound_on.value:
                page.sound.content = cue_html(cue, self._cues_sent, self._cue_run)

    def beat(self) -> None:
        """Tell the pages the console is here (they alarm when this stops): each tick's draw
        does, at most every liveness.BEAT_S."""
        now_s = time.monotonic()
        if now_s - self._beat_s >= liveness.BEAT_S:
            self._beat, self._beat_s = self._beat + 1, now_s
            self.liveness.content = liveness.beat_sheet(self._beat)

    def _panel_due(self, snapshot: ConsoleSnapshot) -> bool:
        """Redraw the panel: its shape changed, or PANEL_REFRESH_S passed on the session's clock
        (a stepped or fast replay) or on the wall clock (a paused replay, whose link ages on)."""
        now_s, session_s, shape = time.monotonic(), snapshot.state.time_s, _panel_shape(snapshot)
        drawn = self._panel_drawn
        if (
            drawn is not None
            and shape == drawn[0]
            and abs(session_s - drawn[1]) < PANEL_REFRESH_S
            and now_s - drawn[2] < PANEL_REFRESH_S
        ):
            return False
        self._panel_drawn = (shape, session_s, now_s)
        return True

    def _needs_framing(self, framed_on: tuple[Stage | None, np.ndarray | None] | None) -> bool:
        """A new stage, or the parking place first known or moved (the attachment was moved or
        re-found), since a view was framed ``framed_on``."""
        if framed_on is None or framed_on[0] != self._stage:
            return True
        target = self._T_world_target
        before, now = framed_on[1], None if target is None else target[:3, 3]
        if now is None:
            return False  # keep the view while the attachment is out of sight
        return before is None or float(np.linalg.norm(now - before)) > REFRAME_M

    def _draw_scene(self, snapshot: ConsoleSnapshot) -> None:
        state = snapshot.state
        if state.joints_rad is not None:
            self.robot_drawing.update(state.joints_rad)
        # no data yet, or stale: grey at the last pose
        self.robot_drawing.stale = state.joints_rad is None
        if state.T_base_tee is not None and state.attachment in self.attachments:
            drawing = self.attachments[state.attachment]
            T_world_tee = tee_at_rest_in_world(drawing.attachment)
            self.T_world_base = T_world_tee @ inverse_transform(state.T_base_tee)
            for name, other in self.attachments.items():
                other.visible = self.guidance_shown and name == state.attachment
            drawing.set_pose(T_world_tee)
        self.robot_drawing.set_base_pose(self.T_world_base)
        live, stage = state.guidance.live, state.guidance.stage
        T_world_base = self.T_world_base
        joints = (
            state.joints_rad if state.joints_rad is not None else self.robot_drawing.last_joints_rad
        )
        T_world_hitch = (
            T_world_base @ forward_kinematics(self.robot.arm, joints)[FRAME_NAMES.index("W")]
        )
        T_base_tee = state.T_base_tee
        self._p_world_tee = None if T_base_tee is None else (T_world_base @ T_base_tee)[:3, 3]
        T_base_camera = snapshot.T_base_camera
        self.pages.draw_frames(
            {
                "B": T_world_base,
                "W": T_world_hitch,
                "R": T_world_hitch @ self.T_hitch_reference,
                "T": None
                if T_base_tee is None or not self.guidance_shown
                else T_world_base @ T_base_tee,
                "C": None if T_base_camera is None else T_world_base @ T_base_camera,
            }
        )

        self._held, solution, held_tee = in_force(
            self._held, stage, live, state.solution, T_base_tee
        )
        if held_tee is not T_base_tee:
            self._p_world_tee = None if held_tee is None else (T_world_base @ held_tee)[:3, 3]
        g = guidance_geometry(
            self.robot,
            self.tolerances,
            stage,
            live,
            state.guidance.measures,
            solution,
            T_world_base,
            T_world_hitch,
            self._p_world_tee,
        )
        if g.T_world_target is not None:
            self._T_world_target = g.T_world_target
        self.wireframe.draw(None if g.parked and live else g.wireframe, live)
        self.wireframe_on.draw(g.wireframe if g.parked and live else None, live)
        self.band.draw(g.T_world_band, g.band_x_m, live)
        self.tee_marker.draw(g.tee_m, live)
        preparing = g.spheres_m is not None
        if preparing:
            for sphere, centre in zip(self.spheres, g.spheres_m):
                # viser's own check costs the tick ~20 us
                if not np.array_equal(centre, sphere.position):
                    sphere.position = centre
        for k, (sphere, label, rings) in enumerate(
            zip(self.spheres, self.sphere_labels, self.rings)
        ):
            sphere.visible = label.visible = preparing
            near = g.sphere_closeness[k]
            colour = g.sphere_rgb(k)
            if colour != self._sphere_rgb[k]:
                sphere.color = colour
                self._sphere_rgb[k] = colour
                label.text = f"joint {k + 3} target" + (
                    f" ({near})" if live and near is not Closeness.FAR else ""
                )
            for kind, polyline in rings.items():  # held: the one ring, greyed
                polyline.draw(g.rings[k] if kind is near else None, live)
        # a target, not a fact: live only
        self.ghost.draw(g.T_world_target if preparing and live else None, g.goal_joints_rad)
        for name, line_segments in g.paths.items():
            self.paths[name].draw(line_segments, live)
        turning = g.turn is not None
        self.turn.draw(g.turn, live)
        # The turn's label just outside the middle of its arc (at its end it lay on {T}'s), or
        # the first other place round the arc clear of {W}'s and {T}'s labels; with none, it is
        # left out (the panel's bar and numbers say the angle).
        labelled = False
        if turning:
            across = None if g.T_world_target is None else g.T_world_target[:3, 1]
            others = [T_world_hitch[:3, 3]] + (
                [] if self._p_world_tee is None else [self._p_world_tee]
            )
            for along, out in TURN_LABEL_PLACES:  # the first place clear of the frames' labels
                at = _turn_label_position(g.turn, along, out)
                labelled = all(
                    _apart_on_page_m(at, other, across) >= TURN_LABEL_CLEAR_M for other in others
                )
                if labelled:
                    break
            if labelled:
                self.turn_label.position = at
                self.turn_label.text = f"turn joint 4: {math.degrees(g.angle_left_rad):.1f}°"
        self.turn_label.visible = labelled

    def _draw_guidance(self, snapshot: ConsoleSnapshot) -> None:
        """The moves in the machine's words and the stage's main error (the last live ones
        greyed while the data is lost, in the same stage), the stage timeline, and the main
        error's convergence."""
        g = snapshot.state.guidance
        if g.stage is not self._moves_stage:
            self._moves_stage, self._last_moves, self._last_error = g.stage, (), None
        if g.live:
            self._last_moves, self._last_error = g.moves, g.error
            self._last_yaw_rad = g.measures.base_offsets[2]
        if g.lock_engaged is not None:
            self._lock_seen = g.lock_engaged  # the last the switch said (stale: as it was)
        if g.stage is Stage.DONE:
            # done comes with the axes aligned as measured, or the lock switch: "locked" only
            # where the switch says so (a pin refused leaves it open)
            if self._lock_seen is True:
                guidance = (
                    '<div style="padding:0 12px;font-size:1.9em;font-weight:700;'
                    'color:rgb(60,205,110)">✔ docked and locked</div>'
                )
            else:
                guidance = (
                    '<div style="padding:0 12px;font-size:1.6em;font-weight:700;'
                    'color:rgb(235,170,40)">✔ aligned: close the lock</div>'
                    '<div style="padding:0 12px">the lock switch is '
                    f"{'open' if self._lock_seen is False else 'not known'}"
                    "</div>"
                )
        else:
            guidance = moves_html(
                g.moves if g.live else self._last_moves,
                g.error if g.live else self._last_error,
                self._bar_words,
                g.live,
                g.why_not_live,
                yaw_rad=self._last_yaw_rad,
                near_factor=self.tolerances.near_factor,
            )
        # sent only when they change: each is a message to every page (the timeline's seconds
        # change once a second, the moves' digits as the robot moves)
        _set_content(self.guidance, guidance)
        _set_content(self.timeline, timeline_html(g.stage_times_s, g.stage))
        self._draw_convergence(snapshot)

    def _draw_convergence(self, snapshot: ConsoleSnapshot) -> None:
        """The stage's main error over the last CONVERGENCE_S, in millimetres or degrees, with
        its tolerance: is it still closing? A new stage, or a new error within it (preparation's
        joint 3 sphere in, its joint 4 sphere next), starts it afresh; while the data is not live
        it stops, greyed, and says so."""
        g, now_s = snapshot.state.guidance, snapshot.state.time_s
        error = self._last_error
        named = None if error is None else (g.stage, error.name)
        if named != self._trace_of:
            self._trace_of = named
            self._trace.clear()
            self._trace_sent_s = -math.inf  # the plot of the error left goes at once
        if g.live and g.error is not None:
            point = (now_s, _in_page_unit(g.error.amount, g.error.unit))
            if self._trace and self._trace[-1][0] >= now_s:  # the same moment again: its latest
                self._trace[-1] = point
            else:
                self._trace.append(point)
        while self._trace and self._trace[0][0] < now_s - CONVERGENCE_S:
            self._trace.pop(0)
        wall_s = time.monotonic()
        live = g.live or snapshot.paused
        shown = len(self._trace) >= 2 and error is not None and g.stage is not Stage.DONE
        # sent every CONVERGENCE_EVERY_S, but at once when it appears, goes or is held
        if (
            wall_s - self._trace_sent_s < CONVERGENCE_EVERY_S
            and shown == self.convergence.visible
            and (self._trace_look is None or self._trace_look[1] == live)
        ):
            return
        self._trace_sent_s = wall_s
        if shown:
            unit = "mm" if error.unit is Unit.METRE else "°"
            title = f"{error.name}, {unit}, last {CONVERGENCE_S:.0f} s"
            if not live:
                title += f": held, {g.why_not_live or 'not live'}"
            trace = np.array(self._trace)
            # a log axis: an error of zero drawn at a hundredth of the tolerance
            tolerance = _in_page_unit(error.tolerance, error.unit)
            data = (
                trace[:, 0] - now_s,
                np.maximum(trace[:, 1], 0.01 * tolerance),
                np.full(len(trace), tolerance),
            )
            if (title, live) != self._trace_look:
                # A new plot for a new look: viser's page rebuilds a plot whose title or lines
                # change and keeps the old one's x range as a share of the new data's, which
                # left the line off the plot (seen: an empty plot once the data was held).
                self._trace_look = (title, live)
                self.convergence.remove()
                self.convergence = self._convergence_plot(
                    title, _convergence_series(error.name, live), data
                )
            else:
                self.convergence.data = data
        if self.convergence.visible != shown:
            self.convergence.visible = shown

    def _draw_panel(self, snapshot: ConsoleSnapshot) -> None:
        state = snapshot.state
        g = state.guidance
        if self.training_status is not None:
            text = self.training_status()
            if text is not None:
                _set_content(self.training, text)
            if self.training.visible != (text is not None):
                self.training.visible = text is not None
        if not self.guidance_shown:
            self._draw_link(snapshot)
            return
        if g.stage is Stage.DONE:
            table = markdown_table(timing_table(g.stage_times_s, self.paper_times_s))
            self.stage_list.content = f"**✔ attachment change complete**\n\n{table}"
        else:
            rows = []
            for stage in TIMED_STAGES:
                seconds = g.stage_times_s.get(stage, 0.0)
                mark = "**▶ " + stage + "**" if stage is g.stage else stage
                rows.append(f"| {mark} | {seconds:.0f} s |")
            self.stage_list.content = "| stage | time |\n|---|---|\n" + "\n".join(rows)
        if snapshot.paused:  # the session as it was: neither live nor stale
            # no pause glyph: the station's fonts may not have it (a box in headless Chromium)
            status = f"\n\n**Replay paused at {clock_text(state.time_s)}**"
        elif not g.live and g.stage is not Stage.DONE:  # done: nothing is left to guide
            status = f"\n\n⚠ **guidance paused: {g.why_not_live}**"
        elif g.estimated and g.stage is not Stage.DONE:
            status = f"\n\n**{g.estimated}**"
        else:
            status = ""
        self.instruction.content = f"### {g.instruction}{status}"
        self._draw_guidance(snapshot)
        # From range alignment on, joint 4 turns away from the preparation target by design: its
        # "to go" would grow as the operator does right, so the joints' and spheres' lines go.
        _set_content(
            self.numbers,
            numbers_html(
                g.measures,
                self.tolerances,
                g.stage not in FROM_RANGE_ALIGNMENT,
                state.collision_margin_m,
            ),
        )
        self._draw_link(snapshot)

    def _draw_link(self, snapshot: ConsoleSnapshot) -> None:
        link, camera = snapshot.link, snapshot.camera
        if link is None:
            link_text = f"**Sensor link** {NA}"
        elif snapshot.paused:
            counters = link.counters
            link_text = (
                f"**Sensor link** replay paused, corrupt {counters.corrupt}, "
                f"dropped {counters.dropped}"
            )
        else:
            age = _fmt(link.last_frame_age_s, "s", 1.0, 2)
            counts = f"corrupt {link.counters.corrupt}, dropped {link.counters.dropped}"
            if not snapshot.sensors_stale:
                link_text = f"**Sensor link** {link}: {link.rate_hz:.0f} Hz, age {age}, {counts}"
            elif link.state is LinkState.CONNECTED:  # open, but silent: the data is stale
                link_text = f"**Sensor link** connected, **stale**: no frame for {age}, {counts}"
            else:  # down: the rate of frames that no longer come is not shown
                link_text = f"**Sensor link** {link}: last frame {age} ago, {counts}"
        if camera is None:
            camera_text = f"**Camera** {NA}"
        elif snapshot.paused:  # no new frames because none are played, not a stalled camera
            camera_text = "**Camera** replay paused"
        else:
            camera_text = f"**Camera** {camera}"
        tag_text = f"tag age {_fmt(snapshot.tag_age_s, 's', 1.0, 2)}"
        self.link.content = f"{link_text}\n\n{camera_text}, {tag_text}"


def _turn_label_position(turn: np.ndarray, along: float = 0.5, out: float = 1.2) -> np.ndarray:
    """A place for the turn's label: ``out`` times the radius from the arc's centre, ``along``
    its way (0 its start, 1 its end), the arc given as segments (N, 2, 3)."""
    start, middle, end = turn[0, 0], turn[len(turn) // 2, 0], turn[-1, 1]
    # the circle through the three points (circumcentre of the triangle)
    a, b = start - end, middle - end
    normal = np.cross(a, b)
    if float(normal @ normal) < 1e-12:  # too short to tell a centre: on the arc
        return turn[min(len(turn) - 1, int(along * len(turn))), 0]
    centre = end + np.cross(float(a @ a) * b - float(b @ b) * a, normal) / (
        2.0 * float(normal @ normal)
    )
    points = np.r_[turn[:, 0], turn[-1:, 1]]
    on_arc = points[min(len(points) - 1, int(round(along * (len(points) - 1))))]
    return centre + out * (on_arc - centre)


# where the turn's label may go, in order: (along its arc, times its radius)
TURN_LABEL_PLACES = ((0.5, 1.2), (0.3, 1.2), (0.7, 1.2), (0.5, 1.6), (0.2, 1.6))


def _apart_on_page_m(a: np.ndarray, b: np.ndarray, across: np.ndarray | None) -> float:
    """How far apart two points look in the stage views, which look at the arm's plane from the
    side (console/view/camera_presets.py): their distance without its part ``across`` that plane
    (its unit normal; None: the whole distance)."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if across is not None:
        d = d - across * float(across @ d)
    return float(np.linalg.norm(d))


def _in_page_unit(value: float, unit: Unit) -> float:
    """Metres as millimetres, radians as degrees: the plot's units."""
    return value * 1000.0 if unit is Unit.METRE else math.degrees(value)


def _convergence_series(name: str | None, live: bool) -> tuple[viser.uplot.Series, ...]:
    """The convergence plot's lines: the error, green-blue while live and grey when held, and
    its tolerance, dashed green."""
    return (
        viser.uplot.Series(label="s"),
        viser.uplot.Series(
            label=name or "stage error", stroke="#3aa0ff" if live else "#8c8c96", width=2
        ),
        viser.uplot.Series(
            label="tolerance", stroke="#3ccd6e", width=1, dash=(6, 4), points={"show": False}
        ),
    )


def _set_content(handle: viser.GuiHtmlHandle, content: str) -> None:
    if handle.content != content:
        handle.content = content


def _main_move_shape(snapshot: ConsoleSnapshot) -> tuple | None:
    moves = snapshot.state.guidance.moves
    return None if not moves else (moves[0].axis, moves[0].direction, moves[0].closeness)


def _panel_shape(snapshot: ConsoleSnapshot) -> tuple:
    """What the panel must show on the tick it changes: stage, live or not and why, the
    instruction, the link's state and counts, the camera's state, and which numbers are known
    (the rest read N/A)."""
    state, link, camera = snapshot.state, snapshot.link, snapshot.camera
    g = state.guidance
    known = (g.live, state.collision_margin_m is not None, snapshot.tag_age_s is not None)
    link_shape = None
    if link is not None:
        counters = link.counters
        age_known = link.last_frame_age_s is not None
        link_shape = (
            link.state,
            link.reason,
            counters.corrupt,
            counters.dropped,
            age_known,
            snapshot.sensors_stale,
        )
    camera_shape = None if camera is None else (camera.state, camera.reason)
    return (
        g.stage,
        g.why_not_live,
        g.instruction,
        known,
        link_shape,
        camera_shape,
        snapshot.paused,
        _main_move_shape(snapshot),  # the main move's axis, way or closeness: on its tick
    )
