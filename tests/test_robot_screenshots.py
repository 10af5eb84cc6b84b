"""The robot drawn through viser in a real headless Chromium (SPEC 6), stowed and in the docking
pose.

Pixels are checked where the kinematics say the parts are: FK points are
projected through the camera the server set, and the colour found there must
be the part's. The renders are kept in tests/screenshots/ for a person.
"""

import math
import socket

import numpy as np
import pytest
import viser
from viser_browser import SCREENSHOT_DIR, ViewCamera, browser_on, save_png

from console.config import load_attachment, load_robot
from console.core.kinematics import forward_kinematics
from console.description.shapes import load_robot_shape
from console.view.robot_drawing import AttachmentDrawing, RobotDrawing
from console.view.scene import configure_scene

STOWED_DEG = (0.0, 130.0, -105.0, -95.0, 50.0)
DOCKING_DEG = (0.0, 87.3, -99.6, -58.6, 103.5)  # SPEC 2.2: the preparation pose for {T} below
TEE_M, RZ_T_DEG = (2.8, 0.0, 0.485), 73.5
CAMERA = ViewCamera(position=(1.7, -6.0, 2.0), look_at=(1.7, 0.0, 0.8), fov_rad=0.75)
WIDTH, HEIGHT = 1200, 800


def _lying(rz_t_deg, yaw_deg, position):
    """An attachment lying at rest (its {T} X at RZ_T0 in its vertical plane), turned by yaw about
    the vertical."""
    rz, yaw = math.radians(rz_t_deg), math.radians(yaw_deg)
    # the floor direction of its rest frame's X
    along = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    pose = np.eye(4)
    pose[:3, :3] = np.c_[
        math.cos(rz) * along + math.sin(rz) * up,
        -math.sin(rz) * along + math.cos(rz) * up,
        np.cross(along, up),
    ]
    pose[:3, 3] = position
    return pose


GRABBER_POSE = _lying(80.0, 25.0, (3.9, 1.1, 0.47))  # the grabber lies beside, turned 25 deg
GRABBER_JAWS = (
    np.array([3.9, 1.1, 0.47])
    + 0.36 * np.array([math.cos(math.radians(25)), math.sin(math.radians(25)), 0])
    + np.array([0.0, 0.0, -0.27])
)  # the jaw body's centre (assets/shapes/grabber.toml), in {B}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tee_pose() -> np.ndarray:
    rz = math.radians(RZ_T_DEG)
    pose = np.eye(4)  # {T}'s Z along -Y of {B}, its X at RZ_T in the arm plane
    pose[:3, :3] = [[math.cos(rz), -math.sin(rz), 0], [0, 0, -1], [math.sin(rz), math.cos(rz), 0]]
    pose[:3, 3] = TEE_M
    return pose


def blue(rgb):
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (b > 90) & (b > r + 40) & (b > g + 10)


def orange(rgb):
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (r > 120) & (b < r * 0.4) & (g > r * 0.35) & (g < r * 0.65)


def yellow(rgb):
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (r > 120) & (b < r * 0.45) & (g >= r * 0.65) & (g < r * 0.95)


def background(rgb):
    return rgb.max(axis=-1) < 60


def share(image, point, kind, half=4):
    """Fraction of a small patch around a projected point that is of a kind."""
    u, v = (int(round(c)) for c in point)
    patch = image[max(v - half, 0) : v + half + 1, max(u - half, 0) : u + half + 1]
    return float(kind(patch).mean())


def _points(robot, joints_deg):
    """Where FK puts the parts the test looks for, in {B} (= the world here)."""
    q = np.radians(joints_deg)
    f = forward_kinematics(robot.arm, q)
    j3, j4, j5 = f[1, :3, 3], f[2, :3, 3], f[3, :3, 3]
    # the right guide plate, facing the camera
    quick_hitch = f[4] @ np.array([0.02, -0.15, 0.19, 1.0])
    return {
        "middle_arm": 0.5 * (f[2, :3, 3] + f[3, :3, 3]),
        "fore_arm": f[3, :3, 3] + 0.45 * (f[4, :3, 3] - f[3, :3, 3]),
        "quick_hitch": quick_hitch[:3],
        "joint3": j3,
        "joint4": j4,
        "joint5": j5,
    }


@pytest.fixture(scope="module")
def renders():
    robot, shape, hammer = load_robot(), load_robot_shape(), load_attachment("breaker_hammer")
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        configure_scene(server)
        drawing = RobotDrawing(server, robot, shape)
        attachment = AttachmentDrawing(server, hammer)
        attachment.set_pose(_tee_pose())
        grabber = AttachmentDrawing(server, load_attachment("grabber"), root="/grabber")
        # any attachment, at any pose: this one turned and further off
        grabber.set_pose(GRABBER_POSE)
        images = {}
        with browser_on(server, width=WIDTH, height=HEIGHT) as page:
            page.set_camera(CAMERA)
            for name, joints in (("stowed", STOWED_DEG), ("docking", DOCKING_DEG)):
                drawing.update(np.radians(joints))
                page.settled_screenshot()
                images[name] = page.render(WIDTH, HEIGHT)
                save_png(images[name], f"robot_{name}")
            (SCREENSHOT_DIR / "robot_docking_page.png").write_bytes(page.settled_screenshot())
        return robot, images
    finally:
        server.stop()


def test_renders_are_not_blank(renders):
    _, images = renders
    for image in images.values():
        assert image.shape == (HEIGHT, WIDTH, 3)
        assert blue(image).sum() > 20_000  # the machine's blue
        assert yellow(image).sum() > 5_000  # the hammer lying in front of it
        assert background(image).mean() > 0.3


@pytest.mark.parametrize("pose", ["stowed", "docking"])
def test_arm_is_where_the_kinematics_put_it(renders, pose):
    robot, images = renders
    image = images[pose]
    points = _points(robot, STOWED_DEG if pose == "stowed" else DOCKING_DEG)
    pixels = {k: CAMERA.project(p[None, :], WIDTH, HEIGHT)[0] for k, p in points.items()}
    assert share(image, pixels["middle_arm"], blue) > 0.5
    assert share(image, pixels["fore_arm"], blue) > 0.5
    assert share(image, pixels["quick_hitch"], orange) > 0.5


def test_the_two_poses_differ_where_the_arm_moved(renders):
    robot, images = renders
    docking = {
        k: CAMERA.project(p[None, :], WIDTH, HEIGHT)[0]
        for k, p in _points(robot, DOCKING_DEG).items()
    }
    stowed = {
        k: CAMERA.project(p[None, :], WIDTH, HEIGHT)[0]
        for k, p in _points(robot, STOWED_DEG).items()
    }
    # the quick-hitch has left the place it had: empty floor or hammer there now
    assert share(images["stowed"], docking["quick_hitch"], orange) < 0.1
    assert share(images["docking"], stowed["quick_hitch"], orange) < 0.1
    assert share(images["stowed"], docking["fore_arm"], blue) < 0.1


def red(rgb):
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (r > 90) & (g < r * 0.45) & (b < r * 0.45)


def test_grabber_is_drawn_at_its_own_pose(renders):
    _, images = renders
    side = GRABBER_JAWS + 0.171 * np.array(
        [math.sin(math.radians(25)), -math.cos(math.radians(25)), 0.0]
    )
    pixel = CAMERA.project(side[None, :], WIDTH, HEIGHT)[
        0
    ]  # the jaw body's face towards the camera
    for image in images.values():
        assert share(image, pixel, red, half=3) > 0.5
        assert red(image).sum() > 2000


def test_hammer_lies_at_its_pose(renders):
    _, images = renders
    # the housing's centre, from assets/shapes
    body = np.array([TEE_M[0] + 0.45, 0.0, TEE_M[2] - 0.315])
    side = body + [0.0, -0.151, 0.0]  # its face towards the camera
    pixel = CAMERA.project(side[None, :], WIDTH, HEIGHT)[0]
    for image in images.values():
        assert share(image, pixel, yellow) > 0.5
