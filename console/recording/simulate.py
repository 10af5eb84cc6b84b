"""A simulated guided attachment change, written as a session recording (no robot needed).

The operator drives the robot to the change area (overshooting and backing
off), prepares the arm to the planned joint angles (overshoot, correction),
then turns joint 4 alone through range and angle alignment, lifting the
hammer about its support point until the contact switch closes. The sensor
module's stream comes from the sensor simulator (noise, a few corrupt frames,
a gap), the camera's images from the rendered camera (console.camera.rendered:
the robot's and the hammer's meshes with their tags, the floor and the light,
from the turret camera's pose, with a sensor's noise; a loose hose swings in
front of the lens for a moment and hides the hammer's tags). The decoded joint
states and attachment poses are those the console's own pipeline makes of
them. Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from console.camera.intrinsics import CameraIntrinsics
from console.camera.locator import AttachmentLocator
from console.camera.rendered import Light, Occluder, SceneRenderer
from console.camera.sightlines import Sightlines, plate_outline
from console.camera.synthetic import SceneTag
from console.camera.tag_drawing import QUIET_ZONE
from console.config import assets_dir, load_attachment, load_calibration, load_robot, load_tracking
from console.core.compensation import frame_in_link
from console.core.cylinders import link_frames
from console.core.docking import (  # noqa: F401  (lifted_tee: simulate's API too)
    ArmPlanePose,
    docking_geometry,
    lifted_tee,
    solve_docking_point,
)
from console.core.kinematics import inverse_kinematics
from console.core.model import LINK_NAMES
from console.core.placement import base_target, tee_at_rest_in_world
from console.core.sensing import JointEstimator
from console.core.transforms import inverse_transform
from console.description.build import ROBOT_URDF, attachment_urdf_path, repo_root
from console.recording.session import SessionWriter
from console.sensors.simulator import Fault, FaultKind, Trajectory, frames_for, stream
from console.sensors.wire import FrameParser

# 2026-01-01T00:00:00Z: fixed, so a seed always gives the same file
START_NS = 1_767_225_600_000_000_000
STOWED = np.radians([0.0, 130.0, -105.0, -95.0, 50.0])
# The simulated camera, on the robot where assets/robot.toml [camera_mount] puts it: 960 x 540
# across 65 degrees. From the turret the tags are 2.5-3.5 m away: at 640 x 360 the quick-hitch's
# wedge tag had 2.2 pixels per cell in angle alignment and was not decoded (the hammer's, at 2.6,
# was; scripts/tag_views.py MIN_CELL_PX); 1280 x 720 would make the demo's images 4 times the
# bytes of 640 x 360 (sensor noise does not compress), this 2.2 times.
CAMERA = CameraIntrinsics(960, 540, 750.0, 750.0, 480.0, 270.0, (0.0,) * 5)
# the demo ships in the repository (<= 10 MB, tests/test_recording.py): at 960 x 540 quality 80 was
# 37 kB an image, 60 is 22 kB; the detector measured at quality 60: 0.5 mm (README, camera)
JPEG_QUALITY = 60
SENSOR_NOISE = 2.0  # grey levels, sigma: the camera sensor's noise in the images


@dataclass(frozen=True)
class Timeline:
    """Stage boundaries in seconds (the paper's Table 3 with guidance: 60, 65, 5 and 5 s,
    shortened)."""

    drive_s: float = 40.0
    prepare_s: float = 35.0
    range_s: float = 5.0
    angle_s: float = 5.0
    settle_s: float = 3.0
    # the hose in front of the lens: while the base drives (in preparation the console holds
    # the plan made when the attachment was last seen, and the loss would not show)
    tag_hidden_s: tuple[float, float] = (31.0, 33.0)

    @property
    def total_s(self) -> float:
        return self.drive_s + self.prepare_s + self.range_s + self.angle_s + self.settle_s


def _smooth(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _waypoints(t: np.ndarray, times: list[float], values: np.ndarray) -> np.ndarray:
    """Eased motion through waypoints (an operator's stop-and-go), values (n, k)."""
    out = np.empty((len(t), values.shape[1]))
    for i in range(len(times) - 1):
        inside = (t >= times[i]) & (t <= times[i + 1])
        u = _smooth((t[inside] - times[i]) / (times[i + 1] - times[i]))[:, None]
        out[inside] = values[i] + u * (values[i + 1] - values[i])
    out[t > times[-1]] = values[-1]
    return out


def base_pose(x: float, y: float, yaw: float) -> np.ndarray:
    """A base pose on the floor: at (x, y), turned ``yaw`` about Z."""
    T_world_base = np.eye(4)
    T_world_base[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T_world_base[:2, 3] = (x, y)
    return T_world_base


@dataclass(frozen=True)
class ChangeMotion:
    """How the simulated change moves, sampled at the sensor rate: the base in the world, the
    joints, the hammer's lift about its support point, the switches and the inclinometer."""

    t: np.ndarray  # s
    base_xyyaw: np.ndarray  # (N, 3): x, y (m), yaw (rad) of {B} in the world
    joints_rad: np.ndarray  # (N, 5)
    lift_rad: np.ndarray
    contact: np.ndarray
    lock: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    T_world_tee: np.ndarray  # the hammer at rest, before it is lifted
    stage_starts_s: tuple[float, float, float, float]  # initialization .. angle alignment


def change_motion(
    robot, hammer, timeline: Timeline, serial_hz: float, rng: np.random.Generator
) -> ChangeMotion:
    """The operator's change as the simulator plays it (the random draws in simulate's order)."""
    # The attachment lies still in the world; the world's X is where the robot will face.
    rz = hammer.rest_rz_rad
    T_world_tee = tee_at_rest_in_world(hammer)
    parked = base_target(robot, hammer, T_world_tee)  # seen from a base at the world origin ...
    x_park = parked.tee_target.x_m  # ... the base must stand x_park behind {T}

    t = np.arange(0.0, timeline.total_s, 1.0 / serial_hz)
    d = timeline.drive_s
    start = np.array([-x_park - 2.2, 0.9, math.radians(22.0)])
    drive = np.array(
        [
            start,
            [-x_park - 0.7, 0.35, math.radians(9.0)],
            [-x_park + 0.09, 0.06, math.radians(-2.5)],  # overshoot
            [-x_park - 0.02, -0.01, math.radians(0.6)],
            [-x_park, 0.0, 0.0],
        ]
    )
    base_xyyaw = _waypoints(t, [0.0, 0.45 * d, 0.75 * d, 0.9 * d, d], drive)

    # The plan for where the base really ends, then the operator's preparation and joint-4 turn.
    T_base_tee = inverse_transform(base_pose(*base_xyyaw[-1])) @ T_world_tee
    plan = solve_docking_point(
        robot, hammer, ArmPlanePose(float(T_base_tee[0, 3]), float(T_base_tee[2, 3]), rz)
    )
    target = np.array(
        inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad).joints_rad
    )
    p0 = timeline.drive_s
    p1 = p0 + timeline.prepare_s
    overshoot = target + np.radians([0.0, 3.5, -2.5, 4.0, 0.0])
    correction = target + np.radians([0.0, -0.8, 0.6, -0.5, 0.0])
    joints = _waypoints(
        t,
        [0.0, p0, p0 + 0.55 * timeline.prepare_s, p0 + 0.8 * timeline.prepare_s, p1],
        np.array([STOWED, STOWED, overshoot, correction, target]),
    )
    r1 = p1 + timeline.range_s
    a1 = r1 + timeline.angle_s
    turn = np.where(
        t <= p1,
        0.0,
        np.where(
            t <= r1,
            _smooth((t - p1) / timeline.range_s) * robot.hitch.reserve_angle_rad,
            robot.hitch.reserve_angle_rad
            - plan.lift_end_rad * _smooth((t - r1) / timeline.angle_s),
        ),
    )
    joints[:, 3] += turn
    lift = np.where(t <= r1, 0.0, plan.lift_end_rad * _smooth((t - r1) / timeline.angle_s))
    contact = t >= a1
    lock = t >= a1 + 0.5
    pitch = np.full(t.size, math.radians(0.4)) + rng.normal(0, 2e-4, t.size)
    roll = np.full(t.size, math.radians(-0.3)) + rng.normal(0, 2e-4, t.size)

    return ChangeMotion(
        t,
        base_xyyaw,
        joints,
        lift,
        contact,
        lock,
        pitch,
        roll,
        T_world_tee,
        (0.0, p0, p1, r1),
    )


def simulate(
    out: Path,
    seed: int = 1,
    timeline: Timeline = Timeline(),
    camera_fps: float = 4.0,
    serial_hz: float = 100.0,
) -> dict:
    """Write a simulated session to ``out``; returns a summary (durations, frame counts)."""
    rng = np.random.default_rng(seed)
    robot, hammer = load_robot(), load_attachment("breaker_hammer")
    estimator = JointEstimator(robot, load_calibration(robot))
    motion = change_motion(robot, hammer, timeline, serial_hz, rng)
    t, joints, base_xyyaw, lift = motion.t, motion.joints_rad, motion.base_xyyaw, motion.lift_rad
    contact, lock, pitch, roll = motion.contact, motion.lock, motion.pitch_rad, motion.roll_rad
    rz, T_world_tee = hammer.rest_rz_rad, motion.T_world_tee

    # The sensor stream, with faults, as the port would deliver it.
    frames = frames_for(
        estimator, Trajectory(t, joints, contact, lock, pitch, roll), noise_m=2e-4, seed=seed
    )
    total = timeline.total_s
    faults = [
        Fault(FaultKind.CORRUPT, float(rng.uniform(0.05, 0.95) * total), count=3) for _ in range(3)
    ]
    faults.append(Fault(FaultKind.GAP, float(rng.uniform(0.1, 0.4) * total), count=4))
    chunks = [c for c in stream(frames, faults, seed=seed) if c.data]

    # The hammer's pose in the world as it is lifted about its support point.
    geometry = docking_geometry(robot, hammer, rz)
    T_world_base = [base_pose(*row) for row in base_xyyaw]
    T_link_camera = frame_in_link(robot.camera_mount)
    camera_link = LINK_NAMES.index(robot.camera_mount.link)
    root = repo_root()
    # the camera's images: the robot's and the hammer's meshes, the floor and the light rendered
    # from the camera's pose (the training camera's renderer); what the arm hides, it hides
    renderer = SceneRenderer(
        CAMERA,
        root / ROBOT_URDF,
        {hammer.name: root / attachment_urdf_path(hammer.name)},
        robot=robot,
        attachments={hammer.name: hammer},
    )
    locator = AttachmentLocator(
        robot, [hammer, load_attachment("grabber")], CAMERA, load_tracking()
    )
    parser = FrameParser()
    urdf = (repo_root() / ROBOT_URDF).read_bytes()
    image_count = pose_count = 0
    with SessionWriter(
        out,
        robot=robot.name,
        attachment=hammer.name,
        urdf=urdf,
        extra_metadata={
            "simulated": "true",
            "seed": str(seed),
            "stages_s": ",".join(
                f"{v:g}"
                for v in (timeline.drive_s, timeline.prepare_s, timeline.range_s, timeline.angle_s)
            ),
        },
    ) as writer:
        writer.add_calibration(START_NS, CAMERA)
        camera_times = np.arange(0.0, timeline.total_s, 1.0 / camera_fps)
        events = [(c.at_s + 0.002, "serial", c.data) for c in chunks] + [
            (ct, "camera", None) for ct in camera_times
        ]
        events.sort(key=lambda e: e[0])
        for at_s, kind, data in events:
            time_ns = START_NS + int(round(at_s * 1e9))
            if kind == "serial":
                writer.add_serial(time_ns, data)
                for frame in parser.feed(data):
                    writer.add_joint_state(time_ns, estimator.estimate(frame))
                continue
            i = min(int(round(at_s * serial_hz)), t.size - 1)
            frames_now = link_frames(robot.arm, joints[i])
            T_world_camera = T_world_base[i] @ frames_now[camera_link] @ T_link_camera
            T_world_hammer = lifted_tee(T_world_tee, geometry, float(lift[i]))
            hidden = timeline.tag_hidden_s[0] <= at_s <= timeline.tag_hidden_s[1]
            image = renderer.render(
                joints[i],
                T_world_base[i],
                {hammer.name: T_world_hammer},
                T_world_camera,
                Light().dimmed(float(rng.uniform(0.92, 1.05))),
                [hose_in_front(hammer, T_world_hammer, T_world_camera)] if hidden else [],
            )
            image = sensor_noise(image, SENSOR_NOISE, seed * 100_000 + image_count)
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            writer.add_image(time_ns, jpeg.tobytes())
            image_count += 1
            sighting = locator.look(image).sighting
            if sighting.T_hitch_tee is not None:
                writer.add_attachment_pose(time_ns, sighting.T_hitch_tee)
                pose_count += 1
            writer.add_transforms(
                time_ns,
                [
                    (
                        LINK_NAMES[k - 1],
                        LINK_NAMES[k],
                        inverse_transform(frames_now[k - 1]) @ frames_now[k],
                    )
                    for k in range(1, len(LINK_NAMES))
                ],
            )
    return {
        "seconds": timeline.total_s,
        "serial_frames": len(frames),
        "images": image_count,
        "attachment_poses": pose_count,
        "bytes": out.stat().st_size,
        "counters": parser.counters,
    }


def sensor_noise(image: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """``image`` (BGR uint8) with a camera sensor's noise: Gaussian, ``sigma`` grey levels."""
    noise = np.random.default_rng(seed).normal(0.0, sigma, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def hose_in_front(
    attachment, T_world_tee: np.ndarray, T_world_camera: np.ndarray, distance_m: float = 0.45
) -> Occluder:
    """A loose hose swinging in front of the lens, ``distance_m`` from it, just wide enough to
    hide every tag plate of the attachment (at ``T_world_tee``) and no more: the moment the
    camera sees the reference tag but no attachment tag."""
    corners = []
    for plate in attachment.tags:
        h = plate.size_m * (0.5 + QUIET_ZONE)
        square = np.array([[-h, -h, 0, 1], [h, -h, 0, 1], [h, h, 0, 1], [-h, h, 0, 1]]).T
        corners.append(
            (inverse_transform(T_world_camera) @ T_world_tee @ frame_in_link(plate.frame) @ square)[
                :3
            ].T
        )
    in_camera = np.vstack(corners)
    # the plates' outline as seen, brought to the hose's distance along the rays through it
    at_hose = in_camera[:, :2] / in_camera[:, 2:3] * distance_m
    low, high = at_hose.min(axis=0), at_hose.max(axis=0)
    margin_m = 0.1 * float(np.max(high - low))
    T_camera_hose = np.eye(4)
    T_camera_hose[:3, 3] = [*(0.5 * (low + high)), distance_m]
    return Occluder(
        T_world_camera @ T_camera_hose,
        (*(high - low + 2 * margin_m), 0.04),
    )


def in_sight(
    tags: list[SceneTag],
    T_base_camera: np.ndarray,
    sightlines: Sightlines,
    joints_rad: np.ndarray,
    T_base_attachments: dict[str, np.ndarray],
) -> list[SceneTag]:
    """The tags of which the robot (at ``joints_rad``) and the attachments hide no corner of the
    white plate: the simulator leaves a tag out whole rather than drawing it cut, as the detector
    would not decode a tag with its quiet zone or a corner covered."""
    if not tags:
        return tags
    outlines = [
        (T_base_camera @ tag.T_camera_tag @ plate_outline(tag.size_m))[:3].T for tag in tags
    ]
    covered = sightlines.hidden(
        joints_rad, T_base_attachments, T_base_camera[:3, 3], np.vstack(outlines)
    )
    covered = covered.reshape(len(tags), -1).any(axis=1)
    return [tag for tag, out in zip(tags, covered) if not out]


DEMO_RECORDING = "demo_session.mcap"


def demo_path() -> Path:
    return assets_dir() / DEMO_RECORDING
