"""The robot and attachment model of SPEC.md section 2, as plain frozen data.

Everything is in SI units and radians. The numbers themselves live in the
config files under ``assets/``; ``console.config`` reads them into these types.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

JOINT_NAMES: tuple[str, ...] = ("theta1", "theta2", "theta3", "theta4", "theta5")
# The links of the robot, each carrying one frame of SPEC 2.1: base_link is
# {B}, then {1}..{5}. The URDF uses these names.
LINK_NAMES: tuple[str, ...] = (
    "base_link",
    "turret",
    "upper_arm",
    "middle_arm",
    "fore_arm",
    "quick_hitch",
)

# An angle this close to a limit is on it: FK -> IK round trips land within
# ~1e-15 rad of where they started, and a limit must not reject its own value.
RANGE_TOLERANCE_RAD = 1e-9


@dataclass(frozen=True)
class ArmGeometry:
    """Link constants of the paper's eq. (1)-(2), metres (SPEC 2.1)."""

    l1_m: float
    l2_m: float
    l3_m: float
    l4_m: float
    l5_m: float
    wx_m: float
    wy_m: float


@dataclass(frozen=True)
class JointRange:
    """Allowed interval of one joint angle, radians."""

    name: str
    lower_rad: float
    upper_rad: float

    def excess_rad(self, angle_rad: float) -> float:
        """Signed amount by which ``angle_rad`` leaves the range: >0 above, <0 below, 0 inside.

        NaN is outside every range (and returns NaN), never "inside".
        """
        if (
            self.lower_rad - RANGE_TOLERANCE_RAD
            <= angle_rad
            <= self.upper_rad + RANGE_TOLERANCE_RAD
        ):
            return 0.0
        if angle_rad > self.upper_rad:
            return angle_rad - self.upper_rad
        if angle_rad < self.lower_rad:
            return angle_rad - self.lower_rad
        return math.nan


@dataclass(frozen=True)
class QuickHitch:
    """Quick-hitch constants (SPEC 2.3, 2.5)."""

    docking_angle_rad: float  # theta5 while docking
    edge_radius_m: float  # r_b: quick-hitch edge from joint {4}
    reserve_angle_rad: float  # kept for range alignment (pi/10 in the paper)
    lower_seat_m: tuple[float, float]  # lower shaft seat in {W}'s X-Y plane


@dataclass(frozen=True)
class MountedFrame:
    """A fixed frame on a link: position (metres) and URDF rpy (radians, about fixed X, Y, Z)."""

    link: str
    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]


@dataclass(frozen=True)
class TagPlate:
    """A fiducial tag (AprilTag 36h11) on a part: id, edge length and frame (Z out of its face)."""

    tag_id: int
    size_m: float
    frame: MountedFrame


@dataclass(frozen=True)
class Cylinder:
    """A hydraulic cylinder pinned between two links; pivots are points in those links' frames."""

    name: str
    joint: str  # the joint it drives, a JOINT_NAMES entry
    barrel_link: str
    barrel_pivot_m: tuple[float, float, float]
    rod_link: str
    rod_pivot_m: tuple[float, float, float]
    stroke_m: tuple[float, float]  # pin-to-pin length, retracted and extended
    barrel_diameter_m: float
    rod_diameter_m: float


@dataclass(frozen=True)
class PlacementSettings:
    """Settings of the base placement map (SPEC 2.6)."""

    x_t_range_m: tuple[float, float]
    z_t_range_m: tuple[float, float]
    grid_points: int
    recommended_min_theta2_rad: float
    footprint_length_m: float
    footprint_width_m: float


@dataclass(frozen=True)
class ControlWords:
    """A control as the operator knows it: its name, and the words for the two ways to move it
    (``increasing``: the axis's value growing, SPEC 2.1's sign)."""

    name: str
    increasing: str
    decreasing: str


@dataclass(frozen=True)
class RobotModel:
    """The whole robot model the planning core needs."""

    name: str
    arm: ArmGeometry
    joint_ranges: tuple[JointRange, ...]  # theta1..theta5, in JOINT_NAMES order
    hitch: QuickHitch
    max_lift_rad: float  # SPEC 2.5 step 2: lift of {T} about its support point, at most
    placement: PlacementSettings
    cylinders: tuple[Cylinder, ...]
    camera_mount: MountedFrame  # {C}
    reference_tag: TagPlate  # {R}
    # each axis's control as the operator knows it (console.core.directions), by axis name
    controls: dict[str, ControlWords] = field(default_factory=dict)
    # more tags on the quick-hitch, each on a link of the arm that moves with it (a bundle with
    # {R}'s: posed as one, said as {R}'s pose)
    reference_extra_tags: tuple[TagPlate, ...] = ()

    @property
    def reference_tags(self) -> tuple[TagPlate, ...]:
        """{R}'s tag first, then the rest of the quick-hitch's."""
        return (self.reference_tag, *self.reference_extra_tags)

    def joint_range(self, name: str) -> JointRange:
        return self.joint_ranges[JOINT_NAMES.index(name)]

    def cylinder(self, name: str) -> Cylinder:
        for cylinder in self.cylinders:
            if cylinder.name == name:
                return cylinder
        raise KeyError(name)


@dataclass(frozen=True)
class Attachment:
    """Attachment data of SPEC 2.4, given for the rest pose ``rest_rz_rad``.

    Offsets are in {T}'s X-Y plane, which is the arm plane when docked.
    """

    name: str
    display_name: str
    rest_rz_rad: float  # RZ_T0
    support_radius_m: float  # A_R
    support_drop_m: float  # A_Z, below {T}
    coupling_centre_m: tuple[float, float]  # collision ellipse centre in {T}
    coupling_semi_axes_m: tuple[float, float]  # along {T}'s X, then Y
    lower_shaft_m: tuple[float, float]  # in {T}'s X-Y plane; the upper shaft is on {T}'s Z axis
    shaft_diameter_m: float
    shaft_length_m: float
    tag: TagPlate  # the positioning tag, which names it; its frame's link is the attachment's {T}
    # more tags on the same rigid part (a bundle): all visible corners go into one pose
    extra_tags: tuple[TagPlate, ...] = ()

    @property
    def tags(self) -> tuple[TagPlate, ...]:
        """Every tag on the attachment, the naming one first."""
        return (self.tag, *self.extra_tags)

    @property
    def support_run_m(self) -> float:
        """A_X = sqrt(A_R^2 - A_Z^2): horizontal distance from {T} to S at rest."""
        return math.sqrt(self.support_radius_m**2 - self.support_drop_m**2)

    @property
    def support_in_tee_m(self) -> tuple[float, float]:
        """S in {T}'s own X-Y plane: (A_X, -A_Z) of the rest pose turned back by RZ_T0."""
        c, s = math.cos(self.rest_rz_rad), math.sin(self.rest_rz_rad)
        x, y = self.support_run_m, -self.support_drop_m
        return (c * x + s * y, -s * x + c * y)


@dataclass(frozen=True)
class HitchVector:
    """Joint {4} -> {W} with theta5 at the docking angle, in frame {4} (SPEC 2.3)."""

    radius_m: float  # r_W
    angle_rad: float  # beta


def hitch_vector(arm: ArmGeometry, theta5_rad: float) -> HitchVector:
    """r_W and beta from the link constants: (l5 + wx c5 + wy s5, wx s5 - wy c5) in {4}."""
    c5, s5 = math.cos(theta5_rad), math.sin(theta5_rad)
    x = arm.l5_m + arm.wx_m * c5 + arm.wy_m * s5
    y = arm.wx_m * s5 - arm.wy_m * c5
    return HitchVector(radius_m=math.hypot(x, y), angle_rad=math.atan2(y, x))
