"""The console's reading of a recording, offline: what it would have shown at each sensor frame.

A recording's raw data (the serial bytes and the camera images) go through
the same steps as in the console, in log-time order: the wire-format parser
and the joint estimator for each sensor frame, the camera's pipeline
(estimate, track, docking solve) for each image, and the planner's tick
(console.pipeline.plan_tick) at each sensor frame. Nothing here waits for a
clock: a recording is read as fast as the steps run. ``export`` writes what
this yields as Foxglove's and ROS's messages; replaying a file in the
console never reads them.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from console.camera.estimator import CameraJob
from console.camera.intrinsics import CameraIntrinsics
from console.config import ConsoleConfigs
from console.core.compensation import frame_in_link
from console.core.cylinders import link_frames
from console.core.model import LINK_NAMES, RobotModel
from console.core.placement import tee_at_rest_in_world
from console.core.planner import ConsoleState, Planner
from console.core.sensing import JointState
from console.core.transforms import inverse_transform, rpy_matrix
from console.description.urdf import (
    CAMERA_LINK,
    CAMERA_OPTICAL_LINK,
    HITCH_LINK,
    OPTICAL_RPY_RAD,
    REFERENCE_TAG_LINK,
    attachment_frames,
    camera_body_in_link,
)
from console.pipeline import CameraPipeline, CameraUpdate, plan_tick
from console.recording import encoding, schemas
from console.recording.index import Item, RecordingIndex, messages
from console.recording.session import recording_intrinsics
from console.sensors.source import SensorReading
from console.sensors.wire import FrameParser
from console.view.guidance_geometry import (
    GuidanceGeometry,
    HeldGuidance,
    guidance_geometry,
    in_force,
)

log = logging.getLogger(__name__)
# the console ticks at least this often without sensor frames (console.app.TICK_S), so that data
# turns stale on the page
TICK_NS = 50_000_000
# how far back an image's stamp may be from its log time and still be a camera's lag (the sensor
# frames are kept this long for it); more is a stamp on another clock
HISTORY_S = 2.0


@dataclass(frozen=True)
class DerivedTick:
    """The console's state at one sensor frame of a recording, and where things were."""

    time_ns: int  # the frame's log time
    joints: JointState  # as decoded from this frame
    state: ConsoleState
    # the world as the console's view anchors it: the floor under the attachment at rest, so the
    # attachment stays still while the base drives up (the base at the origin until it is seen)
    T_world_base: np.ndarray
    # (6, 4, 4): base_link .. quick_hitch at this frame's joints (the last valid ones where a
    # joint is invalid)
    T_base_links: np.ndarray
    T_base_camera: np.ndarray | None  # {C} through the reference tag, from a recent image
    # a new sensor frame at this tick (False: a tick through a gap in the link, as the console
    # ticks at least every TICK_NS, its reading aged)
    fresh: bool = True


class _ReadingClock:
    """The latest decoded sensor frame, aged at each tick, and those of the last HISTORY_S for
    an image taken a moment before it came (the sensor source's job live)."""

    def __init__(self) -> None:
        self.joints: JointState | None = None
        self.received_s = 0.0
        self._history: deque[tuple[float, JointState]] = deque()

    def received(self, joints: JointState, at_s: float) -> None:
        self.joints, self.received_s = joints, at_s
        self._history.append((at_s, joints))
        while self._history and self._history[0][0] < at_s - HISTORY_S:
            self._history.popleft()

    def reading(self, now_s: float) -> SensorReading | None:
        if self.joints is None:
            return None
        return SensorReading(self.joints, self.received_s, now_s - self.received_s)

    def reading_at(self, time_s: float) -> SensorReading | None:
        """The frame received nearest ``time_s`` (as the live reader's reading_at)."""
        if not self._history:
            return None
        at_s, joints = min(self._history, key=lambda entry: abs(entry[0] - time_s))
        return SensorReading(joints, at_s, time_s - at_s)


class WorldAnchor:
    """Where the console's view puts things: the world anchored on the floor under the attachment
    at rest (the base at the origin until it is seen), the arm's links from the last valid joints.
    Shared by the offline reading and the live Foxglove bridge."""

    def __init__(self, configs: ConsoleConfigs) -> None:
        self.configs = configs
        self.T_world_base = np.eye(4)
        self.T_base_links = link_frames(
            configs.robot.arm, np.zeros(len(configs.robot.joint_ranges))
        )

    def place(self, state: ConsoleState, joints_rad, fresh: bool) -> tuple[np.ndarray, np.ndarray]:
        """(T_world_base, T_base_links) after this tick."""
        attachments = self.configs.attachments
        if state.T_base_tee is not None and state.attachment in attachments:
            T_world_tee = tee_at_rest_in_world(attachments[state.attachment])
            self.T_world_base = T_world_tee @ inverse_transform(state.T_base_tee)
        joints = np.asarray(joints_rad, dtype=float)
        if fresh and np.isfinite(joints).all():  # an invalid joint: the arm where it last was
            self.T_base_links = link_frames(self.configs.robot.arm, joints)
        return self.T_world_base, self.T_base_links


class OfflineConsole:
    """The console's steps fed a recording's messages one at a time, in log-time order."""

    def __init__(
        self, configs: ConsoleConfigs, intrinsics: CameraIntrinsics, start_ns: int
    ) -> None:
        self.configs, self.start_ns = configs, start_ns
        self._pipeline = CameraPipeline(
            configs.robot, configs.attachments, intrinsics, configs.tracking
        )
        self._planner = Planner(configs.robot, configs.attachments, configs.tolerances)
        self._parser = FrameParser()
        self._latest = _ReadingClock()
        self._update: CameraUpdate | None = None
        self._state: ConsoleState | None = None
        self._anchor = WorldAnchor(configs)
        self._images = 0
        self._last_tick_ns: int | None = None  # none before the first sensor frame

    def feed(self, item: Item) -> list[DerivedTick]:
        """A message in (log-time order): the ticks up to and at it. A serial message gives a
        tick per sensor frame it completes; an image is worked out for the ticks after it;
        through a gap the console ticks every TICK_NS, so the data turns stale as live. A frame
        or an image that cannot be read is skipped with a log line, as live."""
        ticks = self._ticks_through_gap(item.log_time_ns)
        now_s = (item.log_time_ns - self.start_ns) / 1e9
        configs = self.configs
        if item.topic == schemas.IMAGE:
            # the joints of the moment it was taken (its stamp), as live: a training camera's
            # renders come some tenths of a second after the state they show
            try:
                taken_ns = encoding.image_taken_ns(item.encoding, item.data)
            except ValueError:
                taken_ns = None  # unreadable: skipped below, with its log line
            taken_s = now_s if taken_ns is None else (taken_ns - self.start_ns) / 1e9
            if not 0.0 <= now_s - taken_s <= HISTORY_S:
                taken_s = now_s  # a stamp on another clock (a bag's sim time, say): not a lag
            reading = self._latest.reading_at(taken_s)
            fresh = reading is not None and abs(reading.age_s) <= configs.tolerances.stale_after_s
            try:
                job = CameraJob(
                    self._images,
                    now_s,
                    None,
                    encoding.image_jpeg(item.encoding, item.data),
                    np.array(reading.joints.joints_rad) if fresh else None,
                    0,
                    None if self._state is None else self._state.guidance.stage,
                )
                self._update = self._pipeline.process(job)
            except (ValueError, RuntimeError) as exc:  # a bad frame: the track ages, as live
                log.warning("camera frame %d at %.3f s skipped: %s", self._images, now_s, exc)
            self._images += 1
            return ticks
        if item.topic != schemas.SERIAL:
            return ticks
        try:
            frames = self._parser.feed(encoding.serial_bytes(item.encoding, item.data), now_s)
        except ValueError as exc:
            log.warning("serial message at %.3f s skipped: %s", now_s, exc)
            return ticks
        for frame in frames:
            try:
                joints = configs.estimator.estimate(frame)
            except Exception as exc:  # one odd frame must not end the export (the reader's rule)
                log.warning("sensor frame at %.3f s skipped: %s", now_s, exc)
                continue
            self._latest.received(joints, now_s)
            ticks.append(self._tick(item.log_time_ns, fresh=True))
        return ticks

    def _ticks_through_gap(self, until_ns: int) -> list[DerivedTick]:
        """The console's ticks between the last one and ``until_ns`` (not at it), TICK_NS apart."""
        ticks = []
        while self._last_tick_ns is not None and until_ns - self._last_tick_ns > TICK_NS:
            ticks.append(self._tick(self._last_tick_ns + TICK_NS, fresh=False))
        return ticks

    def _tick(self, time_ns: int, fresh: bool) -> DerivedTick:
        configs = self.configs
        now_s = (time_ns - self.start_ns) / 1e9
        planned = plan_tick(
            self._planner,
            now_s,
            now_s,
            self._latest.reading(now_s),
            self._update,
            configs.tracking.lost_after_s,
        )
        state = self._state = planned.state
        T_world_base, T_base_links = self._anchor.place(
            state, self._latest.joints.joints_rad, fresh
        )
        estimate = None if self._update is None else self._update.estimate
        camera_recent = planned.image_recent and estimate.T_base_camera is not None
        self._last_tick_ns = time_ns
        return DerivedTick(
            time_ns,
            self._latest.joints,
            state,
            T_world_base,
            T_base_links,
            estimate.T_base_camera if camera_recent else None,
            fresh,
        )


# the console's panel refreshes its numbers 10 times a second (console_view.PANEL_REFRESH_S)
GUIDANCE_EVERY_NS = 100_000_000


@dataclass(frozen=True)
class ShownTick:
    """A tick as a writer takes it: what the console's page showed then."""

    tick: DerivedTick
    # the attachment drawn: the one last tracked (None before any is, when the console draws
    # none)
    attachment: str | None
    said_changed: bool  # the stage, live or not, or why not, changed at this tick
    # the guidance's shapes in the world, at the panel's 10 Hz (None between)
    guidance: GuidanceGeometry | None


class PageShowing:
    """What the console's page showed at each tick: the attachment drawn, the guidance held
    greyed while the data is lost (console/view/guidance_geometry.py, as the view does), the
    shapes at the panel's rate, the moments the stage's words change. Shared by the offline
    reading and the live Foxglove bridge."""

    def __init__(self, configs: ConsoleConfigs, start_ns: int) -> None:
        self.configs = configs
        self.attachment: str | None = None
        self._held: HeldGuidance | None = None
        self._said: tuple | None = None
        self._due_ns = start_ns
        arm = configs.robot.arm
        self._T_link_hitch = np.eye(4)
        self._T_link_hitch[:3, 3] = (arm.wx_m, -arm.wy_m, 0.0)  # {W} on the quick-hitch link

    def say_again(self) -> None:
        """The next tick says the stage's words as if they had changed (a new live viewer)."""
        self._said = None

    def show(self, tick: DerivedTick) -> ShownTick:
        state, guidance = tick.state, tick.state.guidance
        if state.attachment in self.configs.attachments:
            self.attachment = state.attachment
        self._held, solution, T_base_tee = in_force(
            self._held, guidance.stage, guidance.live, state.solution, state.T_base_tee
        )
        said = (guidance.stage, guidance.live, guidance.why_not_live)
        changed, self._said = said != self._said, said
        geometry = None
        if tick.time_ns >= self._due_ns:
            self._due_ns = tick.time_ns + GUIDANCE_EVERY_NS
            T_world_base = tick.T_world_base
            geometry = guidance_geometry(
                self.configs.robot,
                self.configs.tolerances,
                guidance.stage,
                guidance.live,
                guidance.measures,
                solution,
                T_world_base,
                T_world_base @ tick.T_base_links[5] @ self._T_link_hitch,
                None if T_base_tee is None else (T_world_base @ T_base_tee)[:3, 3],
            )
        return ShownTick(tick, self.attachment, changed, geometry)


class ConsoleReading:
    """An OfflineConsole's ticks with what the page showed (PageShowing)."""

    def __init__(self, index: RecordingIndex, configs: ConsoleConfigs) -> None:
        self.configs = configs
        self.console = OfflineConsole(configs, camera_of(index), index.start_ns)
        self.showing = PageShowing(configs, index.start_ns)

    def feed(self, item: Item) -> list[ShownTick]:
        return [self.showing.show(tick) for tick in self.console.feed(item)]


WORLD = "world"  # the console's world: the floor under the attachment at rest
# {C} through the reference tag (the mount's may be knocked): an optical frame, as {C} is
MEASURED_CAMERA = "camera_measured_optical"
_T_BODY_OPTICAL = np.eye(4)
_T_BODY_OPTICAL[:3, :3] = rpy_matrix(*OPTICAL_RPY_RAD)

Frame = tuple[str, str, np.ndarray]  # (parent frame, child frame, T_parent_child)


def fixed_frames(robot: RobotModel) -> list[Frame]:
    """The frames fixed on the robot, by the URDF's names: {W}, {R} and {C} (as mounted)."""
    T_link_hitch = np.eye(4)
    T_link_hitch[:3, 3] = (robot.arm.wx_m, -robot.arm.wy_m, 0.0)
    reference, mount = robot.reference_tag.frame, robot.camera_mount
    return [
        (LINK_NAMES[5], HITCH_LINK, T_link_hitch),
        (reference.link, REFERENCE_TAG_LINK, frame_in_link(reference)),
        (mount.link, CAMERA_LINK, camera_body_in_link(mount)),
        (CAMERA_LINK, CAMERA_OPTICAL_LINK, _T_BODY_OPTICAL),
    ]


def moving_frames(tick: DerivedTick, attachments: dict, shown: str | None) -> list[Frame]:
    """The frames that move, at this tick: world -> base_link (the base driving up) and the arm's
    links from the joints; the camera where the reference tag puts it (``camera_measured``, from
    a recent image, as the console draws {C}); the attachment the console draws (``shown``'s
    {T}, once it has been seen) at rest in the world, where the console's world puts it."""
    links = tick.T_base_links
    frames = [(WORLD, LINK_NAMES[0], tick.T_world_base)]
    for k in range(1, len(LINK_NAMES)):
        frames.append((LINK_NAMES[k - 1], LINK_NAMES[k], np.linalg.inv(links[k - 1]) @ links[k]))
    if tick.T_base_camera is not None:
        frames.append((LINK_NAMES[0], MEASURED_CAMERA, tick.T_base_camera))
    if shown is not None:
        tee = attachment_frames(shown)["tee"]
        frames.append((WORLD, tee, tee_at_rest_in_world(attachments[shown])))
    return frames


def console_ticks(
    index: RecordingIndex,
    configs: ConsoleConfigs,
    intrinsics: CameraIntrinsics | None = None,
) -> Iterator[DerivedTick]:
    """Each sensor frame of the recording with the console's state after it. The camera's
    intrinsics are the recording's own calibration (or ``intrinsics``)."""
    console = OfflineConsole(configs, camera_of(index, intrinsics), index.start_ns)
    with index.path.open("rb") as f:
        for item in messages(f, index, [schemas.SERIAL, schemas.IMAGE]):
            yield from console.feed(item)


def camera_of(
    index: RecordingIndex, intrinsics: CameraIntrinsics | None = None
) -> CameraIntrinsics:
    """``intrinsics``, or the recording's own calibration; ValueError where it has none."""
    intrinsics = intrinsics or recording_intrinsics(index)
    if intrinsics is None:
        raise ValueError(f"{index.path}: no camera calibration in the recording")
    return intrinsics
