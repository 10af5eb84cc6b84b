"""The simulated robot of the training mode, live: a process that steps the machine and docking
models at the link's 100 Hz from the remote's levers and writes each sensor frame in the robot's
wire format to a pseudo-terminal (the console's SerialReader opens it as the robot's port, as
live), and a process that renders the robot's camera at its rate from the machine's newest state
(JPEG, sent to the console's camera source).

The console and the simulated robot share nothing but those paths: the levers go in through a
pipe (the newest positions win), the sensor frames through the pty, the images and the robot's
status through pipes into ``SimulatedCamera`` (a camera source like a capture device's); the
machine hands the camera its state through shared memory (the newest wins). What the console
shows is therefore what its live pipeline makes of them: the parser, the estimator, the tag
detection.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from console.camera.sources import SourceState, ThreadedSource

log = logging.getLogger(__name__)

LINK_HZ = 100.0  # the real link's rate (SPEC 3)
CAMERA_FPS = 10.0  # the rendered camera's (issue 19: at least 10 frames/s)
JPEG_QUALITY = 85
CAMERA_NICE = 5  # the camera's process below the machine's (its frames are at the link's rate)
NOISE_M = 2e-4  # the cylinder sensors' noise, sigma (as `simulate`'s)
NOISE_RAD = 2e-4  # the slew encoder's


@dataclass(frozen=True)
class Scenario:
    """Where an attempt starts: the attachment at rest, the base and the arm."""

    name: str
    attachment: str
    # {T} on the floor: x, y (m), its heading about the world's Z (rad), RZ_T (rad)
    tee_xy_yaw_rz: tuple[float, float, float, float]
    base_xy_yaw: tuple[float, float, float] = (-4.5, 0.0, 0.0)
    # the arm stowed (console.recording.simulate.STOWED: 0, 130, -105, -95, 50 deg)
    joints_rad: tuple[float, ...] = (0.0, 2.2689, -1.8326, -1.6581, 0.8727)
    description: str = ""


@dataclass
class RobotStatus:
    """What the simulated robot says about the attempt (not what the console measures)."""

    time_s: float = 0.0
    engaged: bool = False
    locked: bool = False
    collisions: int = 0
    collision: str | None = None
    levers: dict = field(default_factory=dict)
    angle_left_rad: float = float("nan")  # {W}'s X axis to {T}'s, the truth (hooked only)
    lock_refused: bool = False  # the pin closed but not through the shaft: open, align, close
    dropped: int = 0  # times the hook lost the shaft (the attachment fell back)
    resets: int = 0  # the resets (attempts) the robot had done when it said this


def scenario_tee(attachment, x_m: float, y_m: float, yaw_rad: float, rz_rad: float) -> np.ndarray:
    """T_world_tee: the attachment lying as ``tee_at_rest_in_world`` lays it, but with its own
    RZ_T, turned ``yaw`` about the world's Z and moved to (x, y) on the floor."""
    import math

    T = np.eye(4)
    T[:3, :3] = [
        [math.cos(rz_rad), -math.sin(rz_rad), 0.0],
        [0.0, 0.0, -1.0],
        [math.sin(rz_rad), math.cos(rz_rad), 0.0],
    ]
    T[:3, 3] = (0.0, 0.0, attachment.support_drop_m)
    turn = np.eye(4)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    turn[:2, :2] = [[c, -s], [s, c]]
    turn[:2, 3] = (x_m, y_m)
    return turn @ T


# the newest scene the physics wrote for the camera (shared memory, doubles): a counter of writes,
# the moment of the state (time.monotonic), the joints' count, the joints, T_world_base and
# T_world_tee row by row
MAX_JOINTS = 8
SCENE_LENGTH = 3 + MAX_JOINTS + 16 + 16


def write_scene(scene, taken_s: float, joints_rad, T_world_base, T_world_tee) -> None:
    """The physics' newest state into ``scene`` (a multiprocessing Array of SCENE_LENGTH
    doubles), whole, under its lock."""
    joints = np.asarray(joints_rad, dtype=float)
    values = np.zeros(SCENE_LENGTH)
    values[1], values[2] = taken_s, len(joints)
    values[3 : 3 + len(joints)] = joints
    values[3 + MAX_JOINTS : 19 + MAX_JOINTS] = np.asarray(T_world_base).ravel()
    values[19 + MAX_JOINTS :] = np.asarray(T_world_tee).ravel()
    with scene.get_lock():
        values[0] = scene[0] + 1.0
        scene[:] = values.tolist()


def read_scene(scene):
    """(writes so far, taken_s, joints_rad, T_world_base, T_world_tee) as last written; None
    before the first write."""
    with scene.get_lock():
        values = np.array(scene[:])
    if values[0] == 0.0:
        return None
    count = int(values[2])
    return (
        int(values[0]),
        float(values[1]),
        values[3 : 3 + count].copy(),
        values[3 + MAX_JOINTS : 19 + MAX_JOINTS].reshape(4, 4),
        values[19 + MAX_JOINTS :].reshape(4, 4),
    )


def robot_process(
    link: str,
    scenario: Scenario,
    seed: int,
    commands,  # multiprocessing Connection: the console's levers and orders
    statuses,  # multiprocessing Connection: the robot's status, to the console
    scene,  # multiprocessing Array: the newest state, for the camera's process
    ready,  # multiprocessing Event: the pty is there
) -> None:
    """The simulated machine's process (``spawn``ed): steps the machine and the docking at the
    link's rate and writes each sensor frame, until the console says stop or goes.

    The camera renders in a process of its own (:func:`camera_process`): OpenGL's frame holds
    this interpreter's lock for tens of milliseconds under a software renderer, and here it
    held the link's frames back, which then went out in bursts of five (gaps of 60 ms, then
    five frames within 2 ms). A real link's frames come every 10 ms.
    """
    from console.config import load_attachment, load_calibration, load_robot
    from console.core.sensing import JointEstimator
    from console.sensors.pty import PtySink
    from console.sensors.simulator import Trajectory, frames_for
    from console.sensors.wire import encode_frame
    from console.training.docking import DockingSim, load_docking_tolerances
    from console.training.machine import initial_state, load_machine_config, step

    robot, attachment = load_robot(), load_attachment(scenario.attachment)
    estimator = JointEstimator(robot, load_calibration(robot))
    machine_config = load_machine_config(robot)
    T_world_tee_rest = scenario_tee(attachment, *scenario.tee_xy_yaw_rz)
    docking = DockingSim(robot, attachment, T_world_tee_rest, load_docking_tolerances())
    state = initial_state(machine_config, scenario.base_xy_yaw, scenario.joints_rad)
    sink = PtySink(Path(link))
    parent = os.getppid()
    ready.set()
    levers: Mapping = {}
    dt = 1.0 / LINK_HZ
    next_s = time.monotonic()
    sequence = 0
    resets = 0  # "reset" commands done: each status says it
    try:
        while True:
            while commands.poll():
                kind, value = commands.recv()
                if kind == "levers":
                    levers = value
                elif kind == "reset":  # a new attempt: the scenario's start, the link goes on
                    levers = {}
                    resets += 1
                    docking = DockingSim(
                        robot, attachment, T_world_tee_rest, load_docking_tolerances()
                    )
                    state = initial_state(
                        machine_config,
                        scenario.base_xy_yaw,
                        scenario.joints_rad,
                        time_s=state.time_s,
                    )
                elif kind == "stop":
                    return
            state = step(state, levers, dt, machine_config)
            dock = docking.step(state)
            trajectory = Trajectory(
                np.array([state.time_s]),
                state.joints_rad[None, :],
                np.array([dock.engaged]),
                np.array([dock.locked]),
                np.array([state.pitch_rad]),
                np.array([state.roll_rad]),
            )
            (frame,) = frames_for(
                estimator,
                trajectory,
                noise_m=NOISE_M,
                noise_rad=NOISE_RAD,
                seed=seed * 1_000_003 + sequence,
                first_sequence=sequence,
            )
            # nobody reading (the console was killed): the pty fills; this process then goes too
            if not sink.write(encode_frame(frame), gone=lambda: os.getppid() != parent):
                return
            # the moment of the state: its sensor frame goes out now too (one clock,
            # time.monotonic, in every process)
            write_scene(
                scene, time.monotonic(), state.joints_rad, state.T_world_base, dock.T_world_tee
            )
            sequence += 1
            if sequence % 10 == 0:
                status = RobotStatus(
                    state.time_s,
                    dock.engaged,
                    dock.locked,
                    dock.collisions,
                    dock.collision,
                    angle_left_rad=dock.angle_left_rad,
                    lock_refused=dock.lock_refused,
                    dropped=dock.drops,
                    resets=resets,
                )
                statuses.send(("status", time.monotonic(), status))
            next_s += dt
            rest = next_s - time.monotonic()
            if rest > 0:
                time.sleep(rest)
            elif rest < -0.5:  # far behind (the machine was suspended): no burst of frames
                next_s = time.monotonic()
    except (EOFError, BrokenPipeError, OSError, KeyboardInterrupt):
        return
    finally:
        sink.close()


def _paced(rate_hz: float, stop):
    """Yields at ``rate_hz`` until ``stop`` (an Event) is set; one that comes late is followed by
    the next a whole period later, never by a burst."""
    period = 1.0 / rate_hz
    due = time.monotonic()
    while not stop.is_set():
        yield
        due += period
        rest = due - time.monotonic()
        if rest > 0:
            stop.wait(rest)
        else:
            due = time.monotonic()


def camera_process(
    scenario: Scenario,
    scene,  # multiprocessing Array: the newest state, written by the machine's process
    images,  # multiprocessing Connection: the camera's JPEGs, to the console
    stop,  # multiprocessing Event: the console is done with the robot
) -> None:
    """The simulated camera's process (``spawn``ed): renders the newest scene at the camera's
    rate and sends each frame as a JPEG stamped with the moment of the state it shows, until
    told to stop or the console goes."""
    from console.config import load_attachment, load_robot
    from console.core.compensation import frame_in_link
    from console.core.cylinders import link_frames
    from console.core.model import LINK_NAMES

    try:  # the link's frames come first: a late camera frame is a lower rate, a late link's is
        os.nice(CAMERA_NICE)  # a gap that a real link does not have
    except OSError:
        pass
    robot, attachment = load_robot(), load_attachment(scenario.attachment)
    render = _renderer(robot, attachment)
    T_link_camera = frame_in_link(robot.camera_mount)
    camera_index = LINK_NAMES.index(robot.camera_mount.link)
    index, last_write = 0, 0
    parent = os.getppid()
    try:
        for _ in _paced(CAMERA_FPS, stop):
            if os.getppid() != parent:  # the console went without a word (killed): so does this
                return
            state = read_scene(scene)
            if state is None or state[0] == last_write:  # nothing new to show (not yet)
                continue
            last_write, taken_s, joints, T_world_base, T_world_tee = state
            T_world_camera = T_world_base @ link_frames(robot.arm, joints)[camera_index]
            image = render(joints, T_world_base, T_world_tee, T_world_camera @ T_link_camera, index)
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if ok:
                images.send(("image", taken_s, jpeg.tobytes()))
            index += 1
    except (EOFError, BrokenPipeError, OSError, KeyboardInterrupt):
        return


def _renderer(robot, attachment):
    """render(joints, T_world_base, T_world_tee, T_world_camera, index) -> BGR image: the robot,
    the attachment and the floor as the camera sees them (console.camera.rendered: OpenGL,
    headless), through the intrinsics the console is given (:func:`training_intrinsics`), so the
    console's calibration is the camera's."""
    from console.camera.rendered import SceneRenderer
    from console.description.build import ROBOT_URDF, attachment_urdf_path, repo_root

    root = repo_root()
    renderer = SceneRenderer(
        training_intrinsics(),
        root / ROBOT_URDF,
        {attachment.name: root / attachment_urdf_path(attachment.name)},
        robot=robot,
        attachments={attachment.name: attachment},
    )

    def draw(joints, T_world_base, T_world_tee, T_world_camera, index):
        return renderer.render(joints, T_world_base, {attachment.name: T_world_tee}, T_world_camera)

    return draw


def training_intrinsics():
    """The rendered camera's intrinsics: assets/camera.toml's lens at assets/training.toml
    [camera] scale (the console is given the same)."""
    from console.camera.intrinsics import load_intrinsics, scaled_intrinsics
    from console.training.machine import load_camera_scale

    return scaled_intrinsics(load_intrinsics(), load_camera_scale())


class SimulatedCamera(ThreadedSource):
    """The simulated robot's camera as a camera source: its JPEGs published as they come (and the
    robot's status, which comes on a pipe of its own, handed to ``on_status``)."""

    def __init__(self, images, statuses, on_status) -> None:
        super().__init__("simulated camera", time.monotonic)
        self._images, self._statuses, self._on_status = images, statuses, on_status
        self.closing = threading.Event()  # the robot is being stopped: its pipes' end is no fault

    def _run(self, stop: threading.Event) -> None:
        pipes = [self._images, self._statuses]
        while not stop.is_set():
            try:
                ready = multiprocessing.connection.wait(pipes, 0.2)
                messages = [pipe.recv() for pipe in ready]
            except (EOFError, OSError):
                if not self.closing.is_set():
                    self._set_state(SourceState.FAILED, "the simulated robot stopped")
                return
            for kind, at_s, payload in messages:
                if kind == "image":
                    if self._frames == 0:
                        self._set_state(SourceState.STREAMING)  # said once, in the log
                    self._publish(None, payload, captured_s=at_s)  # the state it shows
                elif kind == "status":
                    self._on_status(payload)


class SimulatedRobot:
    """The console's side of the simulated robot: its two processes (the machine at the link's
    rate, the camera at its own), the pty's path the reader opens, the camera source, the levers
    sent on each change."""

    def __init__(self, scenario: Scenario, link: Path, seed: int = 0) -> None:
        self.scenario, self.link, self.seed = scenario, link, seed
        context = multiprocessing.get_context("spawn")
        self._commands, theirs = context.Pipe()
        statuses, their_statuses = context.Pipe(duplex=False)
        images, their_images = context.Pipe(duplex=False)
        # kept here: the children rebuild its lock from its name, gone once the last owner is
        self._scene = scene = context.Array("d", SCENE_LENGTH)
        self._ready = context.Event()
        self._camera_stop = context.Event()
        self._process = context.Process(
            target=robot_process,
            args=(str(link), scenario, seed, theirs, their_statuses, scene, self._ready),
            name="simulated robot",
            daemon=True,
        )
        self._camera_process = context.Process(
            target=camera_process,
            args=(scenario, scene, their_images, self._camera_stop),
            name="simulated camera",
            daemon=True,
        )
        self.status = RobotStatus()
        self._resets = 0  # resets asked for
        self.camera = SimulatedCamera(images, statuses, self._status)
        self._sent_generation = -1
        self._following = threading.Event()  # set: stop sending the levers

    def _status(self, status: RobotStatus) -> None:
        # one said before the last reset reached the robot is the attempt before's: its
        # collisions and lock are not this one's
        if status.resets >= self._resets:
            self.status = status

    @property
    def pids(self) -> tuple[int, ...]:
        """The simulated robot's processes, the machine's and the camera's (the benchmark puts
        them on a core of their own)."""
        return tuple(p.pid for p in (self._process, self._camera_process) if p.pid is not None)

    def start(self, timeout_s: float = 30.0) -> SimulatedRobot:
        self._process.start()
        self._camera_process.start()
        if not self._ready.wait(timeout_s):
            self.stop()
            raise RuntimeError("the simulated robot did not start")
        self.camera.start()
        return self

    def follow(self, board) -> None:
        """Send ``board``'s levers (console.training.levers.LeverBoard) whenever they change,
        checked at the link's rate, until stopped."""

        def run() -> None:
            while not self._following.wait(1.0 / LINK_HZ):
                self.send_levers(board.positions(), board.generation)

        threading.Thread(target=run, name="simulated robot levers", daemon=True).start()

    def send_levers(self, positions: Mapping, generation: int) -> None:
        """The levers to the robot, when they changed."""
        if generation == self._sent_generation:
            return
        self._sent_generation = generation
        try:
            self._commands.send(("levers", dict(positions)))
        except (BrokenPipeError, OSError):
            log.warning("the simulated robot is gone: levers not sent")

    def reset(self) -> None:
        """Put the machine and the attachment back where the scenario starts them (a new
        attempt); the levers are stopped there."""
        self._resets += 1
        self.status = RobotStatus(resets=self._resets)  # this attempt's, from zero
        try:
            self._commands.send(("reset", None))
        except (BrokenPipeError, OSError):
            log.warning("the simulated robot is gone: not reset")
        self._sent_generation = -1  # the board's levers are sent afresh after the reset

    def stop(self) -> None:
        self._following.set()
        self.camera.closing.set()
        self._camera_stop.set()
        try:
            self._commands.send(("stop", None))
        except (BrokenPipeError, OSError):
            pass
        # the processes first, while the camera source still reads: a JPEG half sent into a pipe
        # nobody reads would hold the camera's process in its send
        for process in (self._process, self._camera_process):
            if process.pid is None:  # never started
                continue
            process.join(3.0)  # the camera not mid-frame at exit: the renderer's threads end
            if process.is_alive():
                process.kill()
        self.camera.stop()
