"""The simulated docking of the training mode (issue 19): the quick-hitch taking the attachment.

Stepped once per machine state (after :func:`console.training.machine.step`), it says where the
attachment is, whether the quick-hitch has it (the contact switch), whether the lock pin is
through it (the lock switch) and what the quick-hitch hits. The model is the paper's (SPEC 2.5),
with the mechanical tolerances of assets/training.toml [docking]:

- **engagement**: the hook at {W} takes the attachment's upper shaft (on {T}'s Z axis) when {W}
  comes within ``engage_m`` of {T} with the two Z axes parallel within ``engage_axis_deg``. It
  keeps the shaft while {W} stays within ``release_m`` of {T} (the hook's play, which takes
  SPEC 2.5's distance error d: 19 mm at the optimal docking point); beyond, the shaft leaves the
  hook and the attachment drops back onto the floor where it lay.
- **angle alignment's lift**: hooked, the attachment turns clockwise about its support point S
  along SPEC 2.5's lift path (eq. 9) to the height of {W} (``z_T = z_W``, the model's "equal
  height"), from 0 to at most the robot's max_lift_deg; its pose is
  :func:`console.core.docking.lifted_tee` of its rest pose for that lift. The height counts
  from where the hook took the shaft (a hook that came in above the shaft does not yank the
  attachment up to itself).
- **the lock**: the pin goes through the lower shaft only if, at the moment its travel reaches
  closed (machine lock_travel = 1), the attachment is hooked and {W}'s and {T}'s X axes are
  parallel within ``lock_aligned_deg``. Closed otherwise, the pin stands in front of the lower
  seat (``lock_refused``): open it, align, close it again. Locked, the attachment sits on the
  quick-hitch, {T} = {W} (SPEC 2: "when docked, {W} = {T}"), and moves with it. Opening the lock
  puts the attachment down: it stays hooked if {W} still holds it on its lift path, else it drops
  flat onto the floor with its support point under where it was.
- **collisions**, while not locked: the quick-hitch's edge (its lower seat, robot.toml
  lower_seat_m, the point the planner's collision margin measures) inside the coupling's
  collision ellipse (SPEC 2.4) in {T}'s X-Y plane, within the shafts' length of it across that
  plane, is "hydraulic coupling"; the quick-hitch's frame plate (a box in {W}, training.toml
  [docking.hitch_body]) overlapping a box of the attachment's body is "attachment body". The
  attachment's body is the boxes it is drawn with (assets/shapes/<name>.toml; a cylinder by its
  bounding box) less the carriage plates that hold the shafts (the quick-hitch's seats and guide
  plates take those by design). Each new contact counts once; it ends when the quick-hitch is
  ``collision_clear_m`` clear again.

Frames: T_a_b is the pose of b in a; the world is the console's (Z up, the floor at z = 0). The
attachment's arm plane is the vertical plane normal to its {T}'s Z axis; the floor is flat, so
{T}'s Z axis must be horizontal at rest.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from console.config import TomlTable, assets_dir, attachment_names, load_attachment
from console.core.docking import collision_margin, docking_geometry, lifted_tee
from console.core.kinematics import FRAME_NAMES, forward_kinematics
from console.core.model import Attachment, RobotModel
from console.core.numerics import wrap_angle
from console.core.stages import Tolerances
from console.core.transforms import inverse_transform, rpy_matrix
from console.description.shapes import Part, load_attachment_shape, load_robot_shape
from console.training.machine import MachineState, training_root

COUPLING = "hydraulic coupling"
BODY = "attachment body"
_HITCH = FRAME_NAMES.index("W")
# {T}'s Z axis this far out of the floor plane is not "lying on the floor".
_FLAT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Box:
    """An oriented box in some frame: centre (3,), its axes as the columns of a rotation, and
    half its size along each."""

    centre_m: np.ndarray
    axes: np.ndarray
    half_m: np.ndarray

    def moved(self, T_a_frame: np.ndarray) -> Box:
        """The same box, given in frame a (``T_a_frame``: its frame's pose in a)."""
        R = T_a_frame[:3, :3]
        return Box(R @ self.centre_m + T_a_frame[:3, 3], R @ self.axes, self.half_m)

    @property
    def radius_m(self) -> float:
        """Its bounding sphere's, about its centre."""
        return float(np.linalg.norm(self.half_m))

    def contains(self, point_m: np.ndarray) -> bool:
        return bool(np.all(np.abs(self.axes.T @ (point_m - self.centre_m)) <= self.half_m))


def box_gap_m(a: Box, b: Box) -> float:
    """Separating-axis test of two oriented boxes: the largest gap between their projections on
    the 15 candidate axes. > 0: apart (by at least that much); <= 0: they overlap, by at most
    minus that."""
    offset = b.centre_m - a.centre_m
    # far apart: their bounding spheres' gap is a lower bound, and the test's answer
    spheres = float(np.linalg.norm(offset)) - a.radius_m - b.radius_m
    if spheres > 0.0:
        return spheres
    A, B = a.axes.T, b.axes.T  # rows: the boxes' axes
    crosses = [np.cross(u, v) for u in A for v in B]
    axes = np.vstack([A, B, crosses])
    norms = np.linalg.norm(axes, axis=1)
    axes = axes[norms > 1e-9] / norms[norms > 1e-9, None]  # parallel edges give no axis
    reach_a = np.abs(axes @ a.axes) @ a.half_m
    reach_b = np.abs(axes @ b.axes) @ b.half_m
    return float(np.max(np.abs(axes @ offset) - reach_a - reach_b))


@dataclass(frozen=True)
class DockingTolerances:
    """assets/training.toml [docking]: the mechanical tolerances and the bodies that collide."""

    engage_m: float
    engage_axis_rad: float
    release_m: float
    lock_aligned_rad: float
    clear_m: float
    hitch_body: Box  # the quick-hitch's frame plate, in {W}
    attachment_bodies: Mapping[str, tuple[Box, ...]]  # per attachment name, in its {T}


def attachment_body(attachment: Attachment, parts: tuple[Part, ...]) -> tuple[Box, ...]:
    """The attachment's body as boxes in its {T}: its drawn parts (given in its rest frame, turned
    into {T} by -RZ_T0 as console.description does), less those a shaft passes through (the
    carriage plates, which the quick-hitch straddles)."""
    to_tee = rpy_matrix(0.0, 0.0, -attachment.rest_rz_rad)
    half_shaft = attachment.shaft_length_m / 2
    shafts = ((0.0, 0.0), attachment.lower_shaft_m)
    boxes = []
    for part in parts:
        if part.kind == "box":
            half = np.array(part.size_m) / 2
            axes = to_tee @ rpy_matrix(0.0, 0.0, math.radians(part.rotation_deg))
        else:  # cylinder or annulus: its bounding box
            half = np.full(3, part.radius_m)
            half["xyz".index(part.axis)] = part.length_m / 2
            axes = to_tee
        box = Box(to_tee @ np.array(part.centre_m), axes, half)
        across = min(half_shaft, max(-half_shaft, float(box.centre_m[2])))
        if any(box.contains(np.array([x, y, across])) for x, y in shafts):
            continue
        boxes.append(box)
    return tuple(boxes)


def load_docking_tolerances(
    path: Path | None = None, assets: Path | None = None
) -> DockingTolerances:
    """Read assets/training.toml [docking] (or ``path``'s), and every attachment's body from its
    shape file under ``assets`` (default: the assets folder). ConfigError names file and key."""
    root = training_root(path)
    table = root.table("docking")
    engage = table.number("engage_m", positive=True)
    release = table.number("release_m", positive=True)
    if release <= engage:
        raise table.fail("release_m", f"must be more than engage_m ({engage}), got {release}")
    tolerances = dict(
        engage_m=engage,
        engage_axis_rad=math.radians(_angle(table, "engage_axis_deg")),
        release_m=release,
        lock_aligned_rad=math.radians(_angle(table, "lock_aligned_deg")),
        clear_m=table.number("collision_clear_m", positive=True),
    )
    body = table.table("hitch_body")
    size = body.triple("size_m")
    if min(size) <= 0:
        raise body.fail("size_m", f"must be positive, got {list(size)}")
    hitch_body = Box(np.array(body.triple("centre_m")), np.eye(4)[:3, :3], np.array(size) / 2)
    body.done()
    table.done()

    folder = assets or assets_dir()
    materials = load_robot_shape(folder / "shapes" / "robot.toml").materials
    bodies = {
        name: attachment_body(
            load_attachment(name, folder), load_attachment_shape(name, materials, folder)
        )
        for name in attachment_names(folder)
    }
    return DockingTolerances(hitch_body=hitch_body, attachment_bodies=bodies, **tolerances)


def _angle(table: TomlTable, key: str) -> float:
    value = table.number(key, positive=True)
    if value >= 90.0:
        raise table.fail(key, f"must be < 90, got {value}")
    return value


@dataclass(frozen=True)
class DockingState:
    """The docking at one instant."""

    T_world_tee: np.ndarray  # the attachment's {T} now (at rest, or lifted/turned with the hitch)
    engaged: bool  # the quick-hitch has the attachment's upper shaft: the contact switch
    locked: bool  # the lock pin is through the lower shaft (only when aligned): the lock switch
    lift_rad: float  # how far the attachment is turned about its support point (<= 0: clockwise)
    collision: str | None  # what the quick-hitch hits now (COUPLING first, then BODY), or None
    collisions: int  # collision events so far in this attempt (each new contact counts once)
    aligned: bool = False  # hooked, with {W}'s and {T}'s X axes within lock_aligned_deg
    angle_left_rad: float = math.nan  # {T}'s X axis ahead of {W}'s about Z (stages.Measures')
    lock_refused: bool = False  # the pin is closed but not through the shaft: open, align, close
    drops: int = 0  # times the shaft left the hook so far (the attachment fell back)


class DockingSim:
    """The quick-hitch and one attachment over an attempt: step it with each machine state.

    A new attempt is a new DockingSim (the attachment back where it lay, no collisions counted).
    """

    def __init__(
        self,
        robot: RobotModel,
        attachment: Attachment,
        T_world_tee_rest: np.ndarray,
        tolerances: DockingTolerances | Tolerances | None = None,
    ) -> None:
        """``tolerances``: the mechanism's (:func:`load_docking_tolerances`). Given the console's
        stage tolerances (console.toml [stages], which judge the camera's measurement) or None,
        the mechanism's are read from assets/training.toml instead."""
        if not isinstance(tolerances, DockingTolerances):
            tolerances = load_docking_tolerances()
        if attachment.name not in tolerances.attachment_bodies:
            raise ValueError(f"no body for attachment {attachment.name!r} in the tolerances")
        self.robot, self.attachment, self.tolerances = robot, attachment, tolerances
        self._bodies = tolerances.attachment_bodies[attachment.name]
        self._seat = np.array([*robot.hitch.lower_seat_m, 0.0, 1.0])
        self._support = np.array([*attachment.support_in_tee_m, 0.0, 1.0])
        # the collision ellipse lies within its larger semi-axis of its centre
        self._coupling_centre = np.array(attachment.coupling_centre_m)
        self._coupling_reach = max(attachment.coupling_semi_axes_m)
        self._set_rest(T_world_tee_rest)
        self._T_world_tee = self._rest
        self._engaged = self._locked = False
        self._hook_offset_m = 0.0  # how far above {T} the hook took the shaft
        self._lock_was_closed: bool | None = None  # None: no step yet
        self._contacts: frozenset[str] = frozenset()
        self._collisions = 0
        self._drops = 0

    @property
    def T_world_tee_rest(self) -> np.ndarray:
        """Where the attachment lies when nothing holds it (moved only by being put down)."""
        return self._rest

    def _set_rest(self, T_world_tee: np.ndarray) -> None:
        T = np.array(T_world_tee, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_world_tee_rest must be a finite 4x4 transform, got {T.shape}")
        if abs(T[2, 2]) > _FLAT_TOLERANCE:
            raise ValueError(
                "the training floor is flat: the attachment at rest has {T}'s Z axis horizontal, "
                f"got {T[:3, 2].round(6).tolist()}"
            )
        # The attachment's arm plane: the world turned about Z until {T}'s Z is along its -Y, as
        # for the attachment of placement.tee_at_rest_in_world, which lifted_tee is written for.
        self._T_world_plane = np.eye(4)
        self._T_world_plane[:3, :3] = rpy_matrix(0.0, 0.0, math.atan2(T[0, 2], -T[1, 2]))
        self._T_plane_rest = inverse_transform(self._T_world_plane) @ T
        self._rest_rz = math.atan2(self._T_plane_rest[2, 0], self._T_plane_rest[0, 0])
        self._geometry = docking_geometry(self.robot, self.attachment, self._rest_rz)
        T.flags.writeable = False
        self._rest = T

    def _lifted(self, lift_rad: float) -> np.ndarray:
        """{T} in the world turned ``lift_rad`` about its support point (SPEC 2.5's lift path)."""
        if lift_rad == 0.0:
            return self._rest
        return self._T_world_plane @ lifted_tee(self._T_plane_rest, self._geometry, lift_rad)

    def lift_for_height(self, height_m: float) -> float:
        """The lift (in [-max_lift, 0]) that raises {T} ``height_m`` above its rest height along
        the lift path; the path's nearer end where it does not reach."""
        g = self._geometry
        ratio = (height_m - g.support_m[1]) / g.support_radius_m
        lifts = []
        if -1.0 <= ratio <= 1.0:
            up = math.asin(ratio)
            for angle in (up, math.pi - up):
                lift = math.remainder(angle - g.tee_about_support_rad, 2 * math.pi)
                if -g.max_lift_rad <= lift <= 0.0:
                    lifts.append(lift)
        if lifts:
            return max(lifts)  # the first reached from the floor
        top = g.support_m[1] + g.support_radius_m * math.sin(
            g.tee_about_support_rad - g.max_lift_rad
        )
        return -g.max_lift_rad if abs(height_m - top) < abs(height_m) else 0.0

    def _axes_parallel(self, T_world_hitch: np.ndarray, T_world_tee: np.ndarray) -> bool:
        cos = float(T_world_hitch[:3, 2] @ T_world_tee[:3, 2])
        return cos >= math.cos(self.tolerances.engage_axis_rad)

    def _hooked(self, T_world_hitch: np.ndarray) -> tuple[np.ndarray, float] | None:
        """({T}, lift) with the shaft in the hook at this {W}; None when the shaft has left it."""
        height = float(T_world_hitch[2, 3] - self._rest[2, 3]) - self._hook_offset_m
        lift = self.lift_for_height(height)
        T_world_tee = self._lifted(lift)
        apart = float(np.linalg.norm(T_world_hitch[:3, 3] - T_world_tee[:3, 3]))
        if apart <= self.tolerances.release_m and self._axes_parallel(T_world_hitch, T_world_tee):
            return T_world_tee, lift
        return None

    def _put_down(self, T_world_tee: np.ndarray) -> None:
        """The attachment let go of at this pose comes to rest flat on the floor, turned as its Z
        axis is now about the vertical, its support point on the floor under where it is."""
        z_now, z_rest = T_world_tee[:3, 2], self._rest[:3, 2]
        turn = math.atan2(z_now[1], z_now[0]) - math.atan2(z_rest[1], z_rest[0])
        rotation = rpy_matrix(0.0, 0.0, turn) @ self._rest[:3, :3]
        support_now = T_world_tee @ self._support
        support_rest = self._rest @ self._support
        down = np.eye(4)
        down[:3, :3] = rotation
        target = np.array([support_now[0], support_now[1], support_rest[2]])
        down[:3, 3] = target - rotation @ self._support[:3]
        self._set_rest(down)

    def step(self, machine: MachineState) -> DockingState:
        """The docking for this machine state: the sensor stream's contact switch is ``engaged``,
        its lock switch ``locked``; the renderer draws the attachment at ``T_world_tee``."""
        tol = self.tolerances
        joints = forward_kinematics(self.robot.arm, np.asarray(machine.joints_rad, dtype=float))
        T_world_hitch = machine.T_world_base @ joints[_HITCH]
        closed = machine.lock_travel >= 1.0
        closing = closed and self._lock_was_closed is False  # the pin reaches closed now
        self._lock_was_closed = closed

        if self._locked and not closed:  # the pin leaves the shaft: the attachment is let go
            self._locked = False
            self._put_down(self._T_world_tee)
            self._engaged, self._hook_offset_m = True, 0.0

        lift = 0.0
        angle_left = math.nan
        aligned = False
        if self._locked:
            T_world_tee = T_world_hitch
            lift = self._lift_of(T_world_tee)
            angle_left = 0.0
        else:
            T_world_tee = self._rest
            hooked = self._hooked(T_world_hitch) if self._engaged else None
            if hooked is None and self._engaged:
                self._engaged = False  # the shaft left the hook: the attachment drops
                self._drops += 1
            if not self._engaged:
                apart = float(np.linalg.norm(T_world_hitch[:3, 3] - self._rest[:3, 3]))
                if apart <= tol.engage_m and self._axes_parallel(T_world_hitch, self._rest):
                    self._engaged = True
                    self._hook_offset_m = max(0.0, float(T_world_hitch[2, 3] - self._rest[2, 3]))
                    hooked = self._hooked(T_world_hitch)
            if hooked is not None:
                T_world_tee, lift = hooked
            T_hitch_tee = inverse_transform(T_world_hitch) @ T_world_tee
            angle_left = math.atan2(float(T_hitch_tee[1, 0]), float(T_hitch_tee[0, 0]))
            aligned = self._engaged and abs(angle_left) <= tol.lock_aligned_rad
            if closing and aligned:
                self._locked = True
                T_world_tee = T_world_hitch
                lift = self._lift_of(T_world_tee)
        self._T_world_tee = T_world_tee = np.array(T_world_tee)
        T_world_tee.flags.writeable = False

        contacts = frozenset() if self._locked else self._touching(T_world_hitch, T_world_tee)
        self._collisions += len(contacts - self._contacts)
        self._contacts = contacts
        collision = COUPLING if COUPLING in contacts else BODY if BODY in contacts else None
        return DockingState(
            T_world_tee=T_world_tee,
            engaged=self._engaged,
            locked=self._locked,
            lift_rad=lift,
            collision=collision,
            collisions=self._collisions,
            aligned=aligned or self._locked,
            angle_left_rad=angle_left,
            lock_refused=closed and not self._locked,
            drops=self._drops,
        )

    def _lift_of(self, T_world_tee: np.ndarray) -> float:
        """The attachment's turn about its Z axis from its rest, in its arm plane."""
        T = inverse_transform(self._T_world_plane) @ T_world_tee
        return float(wrap_angle(math.atan2(T[2, 0], T[0, 0]) - self._rest_rz))

    def _touching(self, T_world_hitch: np.ndarray, T_world_tee: np.ndarray) -> frozenset[str]:
        """What the quick-hitch is in contact with; a contact already on holds until it is
        ``collision_clear_m`` clear."""
        clear = self.tolerances.clear_m
        T_tee_hitch = inverse_transform(T_world_tee) @ T_world_hitch
        touching = set()
        edge = T_tee_hitch @ self._seat
        slack = clear if COUPLING in self._contacts else 0.0
        near = float(np.hypot(*(edge[:2] - self._coupling_centre))) <= self._coupling_reach + slack
        if (
            near
            and abs(edge[2]) <= self.attachment.shaft_length_m / 2 + slack
            and collision_margin(self.attachment, edge[:2]) < slack
        ):
            touching.add(COUPLING)
        plate = self.tolerances.hitch_body.moved(T_tee_hitch)
        slack = clear if BODY in self._contacts else 0.0
        if any(box_gap_m(plate, body) < slack for body in self._bodies):
            touching.add(BODY)
        return frozenset(touching)
