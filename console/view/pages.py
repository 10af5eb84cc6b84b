"""Each browser's own part of the console's page (SPEC 9): its view, its frames, its role, and
for the operator the session's controls.

The session (the stages and their times, the numbers, the camera image, the
robot and the guidance) is drawn once for every page. What a person chooses
only for the screen in front of them is the page's own: the view preset, the
camera it moves, whether the frames {B} {W} {T} {R} {C} are drawn. The
session's controls ("Start a new change", a replay's play/pause, speed and
seek) exist only on the operator's page, and every control checks again,
whoever sends it, that it comes from the operator (console/station.py).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser

from console.core.stages import Stage
from console.station import Role, Station
from console.view import viser_private
from console.view.camera_presets import FOLLOW, PRESETS
from console.view.cues import player_html
from console.view.lever_controls import LeverControls, Remote, TrainingControls
from console.view.replay_controls import Playback, ReplayControls
from console.view.robot_drawing import set_pose

log = logging.getLogger(__name__)
FRAMES = ("B", "W", "T", "R", "C")
# Where each part stands in the panel (viser orders the page's and the session's parts together).
# Large type (a screen read from 2 m): the guidance's text half as large again, the panel wider
LARGE_TYPE_CSS = "<style>.demolition-guidance{font-size:150%}</style>"
PANEL_PX, LARGE_PANEL_PX = 320, 480  # viser's own width for the panel, and the large one
# The camera window's size on one page (issue 16 item 6): each page's own style sheet sizes the
# one camera window all pages share, as a share of that page's width, which no server command
# can (viser's placement is in pixels, and a page's pixels are not known here).
CAMERA_WINDOW, CAMERA_LARGE, CAMERA_MAIN = "window", "large", "main view"
CAMERA_SIZES = (CAMERA_WINDOW, CAMERA_LARGE, CAMERA_MAIN)
CAMERA_MARGIN_PX = 12
CAMERA_ASPECT = 16 / 9  # the camera's image, under the window's title (about 45 px)
CAMERA_TITLE_PX = 45
NARROW_PAGE_PX = 900  # a page narrower than this (a tablet upright) has the panel below the view
LABEL_ANCHOR = {"W": "bottom-left", "R": "top-right", "T": "top-left", "C": "bottom-right"}
ORDER = {
    "role": 1.0,
    "training": 1.5,
    "training controls": 1.6,
    "stages": 2.0,
    "control": 3.0,
    "timeline": 2.5,
    "instruction": 4.0,
    "guidance": 4.5,
    "convergence": 4.7,
    "numbers": 5.0,
    "link": 6.0,
    "view": 7.0,
    "frames": 8.0,
    "camera": 9.0,
    "replay": 10.0,
    "remote": 3.5,
    "hand back": 11.0,
    "sound": 11.5,
    "legend": 12.0,
    "liveness": 100.0,
}
ROLE_TEXT = {
    Role.OPERATOR: "**You are the operator**: this page controls the change",
    Role.OBSERVER: "**Observer**: you watch the change; the operator's page controls it",
}


def camera_window_css(tab_id: str | None, size: str, panel_px: int) -> str:
    """The style sheet that sizes the camera window (the floating window holding the tab
    ``tab_id``) on one page: nothing for "window" (viser's own size, which the operator drags);
    "large", three fifths of the page's width; "main view", the page's width beside the panel,
    at the top left. Its height follows the image's 16:9 and never leaves the page; the image
    fills the window. On a narrow page (a tablet upright) the main view takes the page's whole
    width and the panel moves below it. A window the operator docked is not floating and keeps
    its dock's size."""
    if tab_id is None or size == CAMERA_WINDOW:
        return ""
    camera = f'[data-floating-window]:has([data-dock-tab="{tab_id}"])'
    panel = f'[data-floating-window]:not(:has([data-dock-tab="{tab_id}"]))'
    margin, title = CAMERA_MARGIN_PX, CAMERA_TITLE_PX
    tall = f"calc((100vh - {2 * margin + title}px) * {CAMERA_ASPECT:.4f})"
    full = f"calc(100vw - {2 * margin}px)"
    wide = "60vw" if size == CAMERA_LARGE else f"calc(100vw - {panel_px + 3 * margin}px)"
    place = f"left:{margin}px !important;top:{margin}px !important;"
    image = (
        f"{camera} img{{width:100% !important;height:auto !important;max-width:none !important}}"
    )
    narrow = f"{camera}{{width:min({full}, {tall}) !important}}"
    if size == CAMERA_MAIN:  # the panel below the camera's image
        below = f"calc({2 * margin + title}px + (100vw - {2 * margin}px) / {CAMERA_ASPECT:.4f})"
        narrow += f"{panel}{{top:{below} !important}}"
    return (
        f"<style>{camera}{{{place}width:min({wide}, {tall}) !important}}{image}"
        f"@media (max-width:{NARROW_PAGE_PX}px){{{narrow}}}</style>"
    )


@dataclass
class Page:
    """One browser's own handles and what was last drawn on it."""

    client: viser.ClientHandle
    role: Role
    preset: viser.GuiDropdownHandle
    show_frames: viser.GuiCheckboxHandle
    role_text: viser.GuiMarkdownHandle
    frame_nodes: dict[str, viser.FrameHandle]
    sound_on: viser.GuiCheckboxHandle  # this page's sound cues, on or off (console/view/cues.py)
    sound: viser.GuiHtmlHandle  # the player and its status line; a cue is a new content
    large_type: viser.GuiCheckboxHandle  # the guidance in large type, the panel wider
    style: viser.GuiHtmlHandle  # this page's own style sheet (large type)
    camera_size: viser.GuiDropdownHandle  # the camera window on this page: window, large, main
    camera_style: viser.GuiHtmlHandle  # its style sheet
    # the frames' visibility as last set (None: to be set by the next tick)
    frames_shown: dict[str, bool | None] = field(default_factory=lambda: dict.fromkeys(FRAMES))
    controls: list = field(default_factory=list)  # the role's controls, removed when it changes
    # the page's canvas shape (width / height) its view was last framed for (None: not known)
    framed_aspect: float | None = None
    replay: ReplayControls | None = None
    levers: LeverControls | None = None  # the remote, on the operator's page in training
    framed_on: tuple[Stage, np.ndarray | None] | None = None  # (stage, {B*}) last framed for


class Pages:
    """The pages connected: each built when its browser connects, rebuilt when its role changes.

    ``carried`` names the scene nodes the frames {B}, {W} and {R} hang on (they
    move with the robot at no cost per tick); ``on_view_change`` is told when a
    page's preset changes (the view points that page's camera).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        station: Station,
        carried: dict[str, str | None],
        playback: Playback | None,
        on_view_change: Callable[[Page], None],
        remote: Remote | None = None,
        camera_tab_id: str | None = None,
    ) -> None:
        """``remote``: the levers of a simulated robot (training), on the operator's page;
        ``camera_tab_id``: the camera window's tab (viser_private.pane_id), which each page's
        camera size setting styles."""
        self.camera_tab_id = camera_tab_id
        self.server, self.station, self.playback = server, station, playback
        self.remote = remote
        self._carried, self._on_view_change = carried, on_view_change
        self._new_change: list[Callable[[], None]] = []
        self._lock = threading.Lock()
        self._pages: dict[int, Page] = {}
        self._owner_of: dict[str, int] = {}  # a role control's uuid -> the page it was made for
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        viser_private.on_gui_update(server, self._check_sender)

    def _check_sender(self, client_id: int, uuid: str) -> None:
        """A page that sends an update for another page's control (only a hand-made client
        can): viser routes it to nothing; it is said in the log."""
        with self._lock:
            owner = self._owner_of.get(uuid)
        if owner is not None and owner != client_id:
            log.warning(
                "ignored a control message from page %d: that control is page %d's",
                client_id,
                owner,
            )

    def on_new_change(self, callback: Callable[[], None]) -> None:
        """``callback`` runs when the operator asks for a new change."""
        self._new_change.append(callback)

    def all(self) -> list[Page]:
        with self._lock:
            return list(self._pages.values())

    def page(self, client_id: int) -> Page | None:
        with self._lock:
            return self._pages.get(client_id)

    def _connect(self, client: viser.ClientHandle) -> None:
        address = viser_private.client_address(self.server, client.client_id)
        role = self.station.connected(client.client_id, address)
        gui, scene = client.gui, client.scene
        frame_nodes = {}
        for name in FRAMES:
            parent = self._carried.get(name) or "/world/frames"
            node = scene.add_frame(
                f"{parent}/frame_{name}_{client.client_id}",
                axes_length=0.25,
                axes_radius=0.01,
                visible=False,
            )
            # each frame's label in its own corner of its origin: {W}, {R} and {T} meet at the
            # hitch, and their labels would lie on each other
            scene.add_label(
                f"{node.name}/label",
                f"{{{name}}}",
                font_screen_scale=0.8,
                anchor=LABEL_ANCHOR.get(name, "bottom-left"),
            )
            frame_nodes[name] = node
        page = Page(
            client,
            role,
            preset=gui.add_dropdown("View", PRESETS, initial_value=FOLLOW, order=ORDER["view"]),
            show_frames=gui.add_checkbox(
                "Show frames {B} {W} {T} {R} {C}", initial_value=True, order=ORDER["frames"]
            ),
            role_text=gui.add_markdown(ROLE_TEXT[role], order=ORDER["role"]),
            frame_nodes=frame_nodes,
            sound_on=gui.add_checkbox(
                "Sound cues",
                initial_value=True,
                hint="A tone when a stage completes and when the hitch locks; a buzz when the "
                "guidance stops being live",
                order=ORDER["sound"],
            ),
            sound=gui.add_html(player_html(True), order=ORDER["sound"] + 0.1),
            large_type=gui.add_checkbox(
                "Large type",
                initial_value=False,
                hint="The guidance in large type and the panel wider: a screen read from a "
                "distance",
                order=ORDER["sound"] + 0.2,
            ),
            style=gui.add_html("", order=ORDER["sound"] + 0.3),
            camera_size=gui.add_dropdown(
                "Camera",
                CAMERA_SIZES,
                initial_value=CAMERA_WINDOW,
                hint="The camera window on this page: a window you move and resize, large, or "
                "the main view (over the 3D scene, beside the panel)",
                order=ORDER["view"] + 0.5,
            ),
            camera_style=gui.add_html("", order=ORDER["sound"] + 0.4),
        )

        def restyle_camera() -> None:
            panel_px = LARGE_PANEL_PX if page.large_type.value else PANEL_PX
            page.camera_style.content = camera_window_css(
                self.camera_tab_id, str(page.camera_size.value), panel_px
            )

        @page.camera_size.on_update
        def _(_event) -> None:
            restyle_camera()

        @page.large_type.on_update
        def _(_event) -> None:
            large = bool(page.large_type.value)
            page.style.content = LARGE_TYPE_CSS if large else ""
            client.gui.main_panel.set_width(LARGE_PANEL_PX if large else PANEL_PX)
            restyle_camera()  # the main view fills what the panel leaves

        @page.sound_on.on_update
        def _(_event) -> None:
            page.sound.content = player_html(bool(page.sound_on.value))

        @page.preset.on_update
        def _(_event) -> None:
            self._on_view_change(page)

        @page.show_frames.on_update
        def _(_event) -> None:
            # the next tick sets each frame's visibility: only it knows which are known now
            page.frames_shown = dict.fromkeys(FRAMES)

        self._build_controls(page)
        with self._lock:
            self._pages[client.client_id] = page
        self._on_view_change(page)  # a page starts with the view of the moment

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            page = self._pages.pop(client.client_id, None)
            if page is not None:
                self._forget(page)
        self.station.disconnected(client.client_id)

    def _forget(self, page: Page) -> None:
        """Its role controls' uuids, no longer owned (under the lock)."""
        for uuid in [u for u, owner in self._owner_of.items() if owner == page.client.client_id]:
            del self._owner_of[uuid]

    def _set_role(self, page: Page, role: Role) -> None:
        with self._lock:
            self._forget(page)
        for handle in page.controls:
            handle.remove()
        page.controls, page.replay, page.role = [], None, role
        page.role_text.content = ROLE_TEXT[role]
        self._build_controls(page)

    def _build_controls(self, page: Page) -> None:
        self._make_controls(page)
        owned = list(page.controls) + ([] if page.replay is None else list(page.replay.handles))
        with self._lock:
            for handle in owned:
                self._owner_of[viser_private.gui_uuid(handle)] = page.client.client_id

    def _make_controls(self, page: Page) -> None:
        gui, station = page.client.gui, self.station
        page.levers = None
        if page.role is Role.OPERATOR:
            new_change = gui.add_button(
                "Start a new change",
                hint="Stage times from zero, from initialization",
                order=ORDER["control"],
            )
            hand_back = gui.add_button(
                "Hand control back", hint="This page becomes an observer", order=ORDER["hand back"]
            )
            page.controls = [new_change, hand_back]
            if self.remote is not None:
                levers = LeverControls(
                    gui,
                    self.remote.board,
                    self.remote.labels,
                    self.remote.words,
                    allowed=station.allows,
                    order=ORDER["remote"],
                )
                page.controls += levers.handles
                page.levers = levers
                if self.remote.training is not None:
                    training = TrainingControls(
                        gui,
                        self.remote.training,
                        allowed=station.allows,
                        order=ORDER["training controls"],
                    )
                    page.controls += training.handles

            @new_change.on_click
            def _(event: viser.GuiEvent) -> None:
                if station.allows(event.client_id, "a new change"):
                    for callback in self._new_change:
                        callback()

            @hand_back.on_click
            def _(event: viser.GuiEvent) -> None:
                if station.hand_back(event.client_id):
                    self._set_role(page, Role.OBSERVER)

            if self.playback is not None:
                page.replay = ReplayControls(
                    gui,
                    self.playback,
                    allowed=lambda event, what: station.allows(event.client_id, what),
                    order=ORDER["replay"],
                )
                page.controls.append(page.replay.folder)
            return
        if self.playback is not None:  # where the replay is, without its controls
            page.replay = ReplayControls(gui, self.playback, order=ORDER["replay"], controls=False)
            page.controls.append(page.replay.folder)
        code = gui.add_text("Operator code", initial_value="", order=ORDER["control"])
        take = gui.add_button(
            "Take control", hint="With the code the console printed", order=ORDER["control"] + 0.1
        )
        page.controls += [code, take]

        @take.on_click
        def _(event: viser.GuiEvent) -> None:
            try:
                previous = station.take_control(event.client_id, str(code.value))
            except PermissionError as exc:
                page.role_text.content = f"{ROLE_TEXT[Role.OBSERVER]}\n\n⚠ {exc}"
                return
            self._set_role(page, Role.OPERATOR)
            other = None if previous is None else self.page(previous)
            if other is not None:
                self._set_role(other, Role.OBSERVER)

    def echo_levers(self) -> None:
        """Each remote's sliders put back where the machine's levers are, now and then
        (LeverControls.echo): what a page shows is what the machine has."""
        for page in self.all():
            if page.levers is not None:
                page.levers.echo()

    def follow_playback(self) -> None:
        """Each page's replay position up to date (about once a second)."""
        for page in self.all():
            if page.replay is not None:
                page.replay.follow()

    def draw_frames(self, poses: dict[str, np.ndarray | None]) -> None:
        """Pose and show each page's frames: ``poses`` holds each frame in the world (None:
        unknown now); a frame hung on a robot node moves with it and takes no pose."""
        for page in self.all():
            wanted = bool(page.show_frames.value)
            for name, node in page.frame_nodes.items():
                carried = self._carried.get(name) is not None
                pose = poses.get(name)
                known = carried or pose is not None
                if pose is not None and not carried:
                    set_pose(node, pose)
                shown = known and wanted
                if shown != page.frames_shown[name]:
                    node.visible = shown
                    page.frames_shown[name] = shown
