"""Load and validate the robot and attachment config files under ``assets/``.

Config files are TOML with the unit in every key name (``_m``, ``_deg``).
Loading converts degrees to radians and checks every value; an error names the
file and the offending key, e.g. ``robot.toml: links.l3_m: must be > 0, got -1``.

The validator is our own and small (:class:`TomlTable`) rather than
msgspec's: msgspec checks types and bounds, but its errors name neither the
file nor the value (``Expected `float` > 0.0 - at `$.links.l3_m```), and
the unit conversions and the checks across keys (the docking angle inside
theta5's range, a cylinder between the two sides of its joint) would still
be code of ours.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from console.core.directions import AXES
from console.core.model import (
    JOINT_NAMES,
    LINK_NAMES,
    ArmGeometry,
    Attachment,
    ControlWords,
    Cylinder,
    JointRange,
    MountedFrame,
    PlacementSettings,
    QuickHitch,
    RobotModel,
    TagPlate,
)
from console.core.sensing import Calibration, CylinderCalibration, JointEstimator
from console.core.stages import TIMED_STAGES, Tolerances
from console.core.tracking import TrackingSettings

if TYPE_CHECKING:
    from console.description.shapes import RobotShape

ASSETS_ENV = "DEMOLITION_CONSOLE_ASSETS"


# No quantity in the configs (metres, degrees, seconds, pixels, hertz) comes near a million
# units: anything larger is a slip, and would overflow the maths that squares it.
MAX_MAGNITUDE = 1e6
# No length of a demolition robot, its attachments, camera or station comes near 100 m (keys in
# metres end in _m): a longer one is a slip, and it sizes the placement map's search (l3_m =
# 999999 passed the magnitude check and `region` ran for minutes).
MAX_LENGTH_M = 100.0


class ConfigError(ValueError):
    """A config file is missing, malformed, or has a bad value; the message names the key."""


def assets_dir() -> Path:
    """The ``assets/`` folder: ``$DEMOLITION_CONSOLE_ASSETS`` or the one beside the package."""
    override = os.environ.get(ASSETS_ENV)
    path = Path(override) if override else Path(__file__).resolve().parent.parent / "assets"
    if not (path / "robot.toml").is_file():
        raise ConfigError(f"no robot.toml in assets folder {path} (set ${ASSETS_ENV} to override)")
    return path


class TomlTable:
    """One TOML table being read: remembers which keys were used to reject unknown ones."""

    def __init__(self, data: Mapping[str, Any], path: str, source: str) -> None:
        self._data = data
        self._path = path
        self._source = source
        self._used: set[str] = set()

    def _where(self, key: str) -> str:
        return f"{self._source}: {self._path}.{key}" if self._path else f"{self._source}: {key}"

    def fail(self, key: str, why: str) -> ConfigError:
        return ConfigError(f"{self._where(key)}: {why}")

    def _raw(self, key: str) -> Any:
        self._used.add(key)
        if key not in self._data:
            raise self.fail(key, "missing")
        return self._data[key]

    def table(self, key: str) -> TomlTable:
        value = self._raw(key)
        if not isinstance(value, Mapping):
            raise self.fail(key, "must be a table")
        path = f"{self._path}.{key}" if self._path else key
        return TomlTable(value, path, self._source)

    def text(self, key: str) -> str:
        value = self._raw(key)
        if not isinstance(value, str) or not value.strip():
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        return value

    def integer(
        self, key: str, minimum: int | None = None, maximum: int = int(MAX_MAGNITUDE)
    ) -> int:
        value = self._raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value}")
        if value > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {value}")
        return value

    def number(self, key: str, *, positive: bool = False) -> float:
        return self._check_number(key, self._raw(key), positive)

    def pair(
        self, key: str, *, positive: bool = False, ordered: bool = False
    ) -> tuple[float, float]:
        value = self._raw(key)
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(key, f"must be a list of two numbers, got {value!r}")
        a, b = (self._check_number(key, v, positive) for v in value)
        if ordered and not a < b:
            raise self.fail(key, f"must be [min, max] with min < max, got {value!r}")
        return a, b

    def numbers(self, key: str, lengths: tuple[int, ...]) -> tuple[float, ...]:
        value = self._raw(key)
        if not isinstance(value, list) or len(value) not in lengths:
            raise self.fail(
                key, f"must be a list of {' or '.join(map(str, lengths))} numbers, got {value!r}"
            )
        return tuple(self._check_number(key, v, False) for v in value)

    def triple(self, key: str) -> tuple[float, float, float]:
        value = self._raw(key)
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(key, f"must be a list of three numbers, got {value!r}")
        x, y, z = (self._check_number(key, v, False) for v in value)
        return x, y, z

    def choice(self, key: str, allowed: tuple[str, ...]) -> str:
        value = self.text(key)
        if value not in allowed:
            raise self.fail(key, f"must be one of {', '.join(allowed)}, got {value!r}")
        return value

    def tables(self) -> list[tuple[str, TomlTable]]:
        """Every sub-table, in file order (marks them all as used)."""
        return [(key, self.table(key)) for key in list(self._data)]

    def table_list(self, key: str) -> list[TomlTable]:
        """An array of tables (``[[key]]``), each named by its index in errors."""
        value = self._raw(key)
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.fail(key, "must be an array of tables ([[...]])")
        path = f"{self._path}.{key}" if self._path else key
        return [TomlTable(v, f"{path}[{i}]", self._source) for i, v in enumerate(value)]

    def keys(self) -> list[str]:
        return list(self._data)

    def has(self, key: str) -> bool:
        return key in self._data

    def _check_number(self, key: str, value: Any, positive: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        if abs(value) > MAX_MAGNITUDE:  # its squares and products would overflow the maths
            raise self.fail(key, f"must be within ±{MAX_MAGNITUDE:g}, got {value!r}")
        if key.endswith("_m") and abs(value) > MAX_LENGTH_M:
            raise self.fail(key, f"a length within ±{MAX_LENGTH_M:g} m, got {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        return float(value)

    def done(self) -> None:
        unknown = sorted(set(self._data) - self._used)
        if unknown:
            raise self.fail(unknown[0], "unknown key (misspelt?)")


def read_config_file(path: Path) -> TomlTable:
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8: a binary file, or another encoding
        raise ConfigError(
            f"{path.name}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at {exc.start})"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path.name}: not valid TOML: {exc}") from None
    except OSError as exc:  # a folder, no permission, a device that fails
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return TomlTable(data, "", path.name)


def load_robot(path: Path | None = None) -> RobotModel:
    """Read ``assets/robot.toml`` (or ``path``) into a validated :class:`RobotModel`."""
    root = read_config_file(path or assets_dir() / "robot.toml")

    robot = root.table("robot")
    name = robot.text("name")
    robot.done()

    links = root.table("links")
    # Link lengths must be positive; the {5} -> {W} offsets may take any sign.
    arm = ArmGeometry(
        **{k: links.number(k, positive=k.startswith("l")) for k in ArmGeometry.__dataclass_fields__}
    )
    links.done()

    joints = root.table("joints")
    ranges = []
    for joint in JOINT_NAMES:
        lo, hi = joints.pair(f"{joint}_deg", ordered=True)
        ranges.append(JointRange(joint, math.radians(lo), math.radians(hi)))
    joints.done()

    hitch_table = root.table("quick_hitch")
    hitch = QuickHitch(
        docking_angle_rad=math.radians(hitch_table.number("docking_angle_deg")),
        edge_radius_m=hitch_table.number("edge_radius_m", positive=True),
        reserve_angle_rad=math.radians(hitch_table.number("reserve_angle_deg", positive=True)),
        lower_seat_m=hitch_table.pair("lower_seat_m"),
    )
    theta5 = ranges[4]
    if theta5.excess_rad(hitch.docking_angle_rad) != 0.0:
        raise hitch_table.fail("docking_angle_deg", "outside joints.theta5_deg")
    hitch_table.done()

    docking = root.table("docking")
    max_lift_deg = docking.number("max_lift_deg", positive=True)
    if max_lift_deg >= 90.0:
        raise docking.fail("max_lift_deg", f"must be < 90, got {max_lift_deg}")
    docking.done()

    placement = root.table("placement")
    settings = PlacementSettings(
        x_t_range_m=placement.pair("x_t_range_m", ordered=True),
        z_t_range_m=placement.pair("z_t_range_m", ordered=True),
        # 2001 x 2001 cells (1 mm over the 2 m map) at most: more is memory, not accuracy
        grid_points=placement.integer("grid_points", minimum=2, maximum=2001),
        recommended_min_theta2_rad=math.radians(placement.number("recommended_min_theta2_deg")),
        footprint_length_m=placement.number("footprint_length_m", positive=True),
        footprint_width_m=placement.number("footprint_width_m", positive=True),
    )
    placement.done()

    cylinders = tuple(_cylinder(key, table) for key, table in root.table("cylinders").tables())
    driven = sorted(c.joint for c in cylinders)
    if driven != sorted(JOINT_NAMES[1:]):
        raise root.fail("cylinders", f"must drive theta2..theta5 once each, got {driven}")
    camera = root.table("camera_mount")
    camera_mount = _mounted_frame(camera, LINK_NAMES)
    camera.done()
    tag_table = root.table("reference_tag")
    reference_tag = _tag_plate(tag_table, LINK_NAMES)
    tag_table.done()
    extra = []
    if root.has("reference_extra_tags"):
        for table in root.table_list("reference_extra_tags"):
            # on {R}'s own link: the bundle is one rigid part
            extra.append(_tag_plate(table, fixed_link=reference_tag.frame.link))
            table.done()
    ids = [plate.tag_id for plate in (reference_tag, *extra)]
    if len(set(ids)) != len(ids):
        raise root.fail("reference_extra_tags", f"tag ids must differ, got {ids}")
    controls = _controls(root.table("controls"))
    root.done()

    return RobotModel(
        name=name,
        arm=arm,
        joint_ranges=tuple(ranges),
        hitch=hitch,
        max_lift_rad=math.radians(max_lift_deg),
        placement=settings,
        cylinders=cylinders,
        camera_mount=camera_mount,
        reference_tag=reference_tag,
        controls=controls,
        reference_extra_tags=tuple(extra),
    )


def _controls(table: TomlTable) -> dict[str, ControlWords]:
    """[controls]: each axis's control (name, and the words for its value growing and
    shrinking), every axis once."""
    controls = {}
    for axis, entry in table.tables():
        if axis not in AXES:
            raise table.fail(axis, f"is not an axis: one of {', '.join(AXES)}")
        words = ControlWords(entry.text("name"), entry.text("increasing"), entry.text("decreasing"))
        if words.increasing == words.decreasing:
            raise entry.fail("decreasing", f"is the same word as increasing ({words.increasing!r})")
        entry.done()
        controls[axis] = words
    missing = [axis for axis in AXES if axis not in controls]
    if missing:
        raise table.fail(missing[0], "is missing: every axis has its control")
    table.done()
    return controls


def _cylinder(name: str, table: TomlTable) -> Cylinder:
    cylinder = Cylinder(
        name=name,
        joint=table.choice("joint", JOINT_NAMES[1:]),
        barrel_link=table.choice("barrel_link", LINK_NAMES),
        barrel_pivot_m=table.triple("barrel_pivot_m"),
        rod_link=table.choice("rod_link", LINK_NAMES),
        rod_pivot_m=table.triple("rod_pivot_m"),
        stroke_m=table.pair("stroke_m", positive=True, ordered=True),
        barrel_diameter_m=table.number("barrel_diameter_m", positive=True),
        rod_diameter_m=table.number("rod_diameter_m", positive=True),
    )
    # The joint turns the rod's link against the barrel's: they must be its two sides.
    joint_link = LINK_NAMES[JOINT_NAMES.index(cylinder.joint)]
    sides = {LINK_NAMES.index(cylinder.barrel_link), LINK_NAMES.index(cylinder.rod_link)}
    if sides != {LINK_NAMES.index(joint_link), LINK_NAMES.index(joint_link) + 1}:
        raise table.fail(
            "rod_link",
            f"{cylinder.barrel_link} and {cylinder.rod_link} are not the two sides of "
            f"{cylinder.joint}",
        )
    if cylinder.rod_diameter_m >= cylinder.barrel_diameter_m:
        raise table.fail("rod_diameter_m", "must be smaller than barrel_diameter_m")
    table.done()
    return cylinder


def _mounted_frame(
    table: TomlTable, links: tuple[str, ...] = (), fixed_link: str | None = None
) -> MountedFrame:
    rpy = table.triple("rpy_deg")
    return MountedFrame(
        link=fixed_link or table.choice("link", links),
        position_m=table.triple("position_m"),
        rpy_rad=(math.radians(rpy[0]), math.radians(rpy[1]), math.radians(rpy[2])),
    )


def _tag_plate(
    table: TomlTable,
    links: tuple[str, ...] = (),
    fixed_link: str | None = None,
    id_key: str = "tag_id",
) -> TagPlate:
    return TagPlate(
        tag_id=table.integer(id_key, minimum=0),
        size_m=table.number("size_m", positive=True),
        frame=_mounted_frame(table, links, fixed_link),
    )


def attachment_names(assets: Path | None = None) -> list[str]:
    """Names of the attachments that have a config file in ``assets/attachments/``."""
    folder = (assets or assets_dir()) / "attachments"
    return sorted(p.stem for p in folder.glob("*.toml"))


def load_attachment(name: str, assets: Path | None = None) -> Attachment:
    """Read ``assets/attachments/<name>.toml`` into a validated :class:`Attachment`."""
    known = attachment_names(assets)
    if name not in known:
        raise ConfigError(f"unknown attachment {name!r}; known: {', '.join(known) or 'none'}")
    path = (assets or assets_dir()) / "attachments" / f"{name}.toml"
    return load_attachment_file(path)


def load_attachment_file(path: Path) -> Attachment:
    root = read_config_file(path)

    head = root.table("attachment")
    name = head.text("name")
    if name != path.stem:
        raise head.fail("name", f"must match the file name {path.stem!r}, got {name!r}")
    display_name = head.text("display_name")
    head.done()

    rest = root.table("rest_pose")
    rest_rz_rad = math.radians(rest.number("rz_t0_deg"))
    rest.done()

    support = root.table("support_point")
    radius = support.number("support_radius_m", positive=True)
    drop = support.number("support_drop_m")
    if abs(drop) >= radius:
        raise support.fail("support_drop_m", f"must be smaller than support_radius_m ({radius})")
    support.done()

    ellipse = root.table("collision_ellipse")
    centre = ellipse.pair("centre_m")
    semi_axes = ellipse.pair("semi_axes_m", positive=True)
    ellipse.done()

    shafts = root.table("shafts")
    lower_shaft = shafts.pair("lower_shaft_m")
    shaft_diameter = shafts.number("shaft_diameter_m", positive=True)
    shaft_length = shafts.number("shaft_length_m", positive=True)
    shafts.done()

    tag_table = root.table("tag")
    # the tag sits on the attachment itself
    tag = _tag_plate(tag_table, fixed_link=name, id_key="id")
    tag_table.done()
    extra = []
    if root.has("extra_tags"):
        for table in root.table_list("extra_tags"):
            extra.append(_tag_plate(table, fixed_link=name, id_key="id"))
            table.done()
    ids = [plate.tag_id for plate in (tag, *extra)]
    if len(set(ids)) != len(ids):
        raise root.fail("extra_tags", f"tag ids must differ, got {ids}")
    root.done()

    return Attachment(
        name=name,
        display_name=display_name,
        rest_rz_rad=rest_rz_rad,
        support_radius_m=radius,
        support_drop_m=drop,
        coupling_centre_m=centre,
        coupling_semi_axes_m=semi_axes,
        lower_shaft_m=lower_shaft,
        shaft_diameter_m=shaft_diameter,
        shaft_length_m=shaft_length,
        tag=tag,
        extra_tags=tuple(extra),
    )


def load_calibration(robot: RobotModel, path: Path | None = None) -> Calibration:
    """Read ``assets/calibration.toml`` (or ``path``): one entry per cylinder of the robot, and
    joint offsets."""
    root = read_config_file(path or assets_dir() / "calibration.toml")
    table = root.table("cylinders")
    cylinders = {}
    for cylinder in robot.cylinders:
        entry = table.table(cylinder.name)
        cylinders[cylinder.name] = CylinderCalibration(
            length_at_zero_m=entry.number("length_at_zero_m", positive=True),
            scale=entry.number("scale", positive=True),
        )
        entry.done()
    table.done()
    offsets_table = root.table("joint_offsets_deg")
    offsets = tuple(math.radians(offsets_table.number(name)) for name in JOINT_NAMES)
    offsets_table.done()
    root.done()
    return Calibration(cylinders, offsets)


def load_tolerances(path: Path | None = None) -> Tolerances:
    """Read ``assets/console.toml`` [stages] into the stage machine's :class:`Tolerances`."""
    return load_console_settings(path).tolerances


def load_paper_times(path: Path | None = None) -> dict[str, dict[str, float]]:
    """The paper's Table 3 from ``assets/console.toml``: column -> stage -> seconds."""
    return load_console_settings(path).paper_times_s


def load_tracking(path: Path | None = None) -> TrackingSettings:
    """Read ``assets/console.toml`` [tracking]: which tag poses are used, and the filter."""
    return load_console_settings(path).tracking


@dataclass(frozen=True)
class ConsoleSettings:
    """``assets/console.toml``: how the console judges the stages and tracks the attachment."""

    tolerances: Tolerances
    tracking: TrackingSettings
    paper_times_s: dict[str, dict[str, float]]  # the paper's Table 3: column -> stage -> seconds


def load_console_settings(path: Path | None = None) -> ConsoleSettings:
    root = read_config_file(path or assets_dir() / "console.toml")
    tolerances = _tolerances(root.table("stages"))
    tracking = _tracking(root.table("tracking"))
    paper = {}
    if root.has("paper_table3"):
        columns = root.table("paper_table3")
        for column, times in columns.tables():
            paper[column] = {stage: times.number(stage, positive=True) for stage in TIMED_STAGES}
            times.done()
        columns.done()
    root.done()
    return ConsoleSettings(tolerances, tracking, paper)


def _tolerances(table: TomlTable) -> Tolerances:
    hysteresis = table.number("hysteresis", positive=True)
    if hysteresis < 1.0:
        raise table.fail("hysteresis", f"must be at least 1, got {hysteresis}")
    near = table.number("near", positive=True)
    if near <= 1.0:
        raise table.fail("near", f"must be more than 1 (tolerances), got {near}")
    tolerances = Tolerances(
        base_m=table.number("base_m", positive=True),
        base_yaw_rad=math.radians(table.number("base_yaw_deg", positive=True)),
        sphere_m=table.number("sphere_m", positive=True),
        hitch_angle_rad=math.radians(table.number("hitch_angle_deg", positive=True)),
        dock_m=table.number("dock_m", positive=True),
        aligned_rad=math.radians(table.number("aligned_deg", positive=True)),
        hysteresis=hysteresis,
        stale_after_s=table.number("stale_after_s", positive=True),
        near_factor=near,
        hook_m=table.number("hook_m", positive=True),
    )
    table.done()
    return tolerances


def _tracking(table: TomlTable) -> TrackingSettings:
    smoothing = table.number("smoothing", positive=True)
    if smoothing > 1.0:
        raise table.fail("smoothing", f"must be at most 1, got {smoothing}")
    settings = TrackingSettings(
        max_view_angle_rad=math.radians(table.number("max_view_angle_deg", positive=True)),
        max_ambiguity=table.number("max_ambiguity", positive=True),
        mirror_apart_rad=math.radians(table.number("mirror_apart_deg", positive=True)),
        jump_m=table.number("jump_m", positive=True),
        jump_rad=math.radians(table.number("jump_deg", positive=True)),
        confirm_frames=table.integer("confirm_frames", minimum=1),
        smoothing=smoothing,
        lost_after_s=table.number("lost_after_s", positive=True),
        max_speed_m_s=table.number("max_speed_m_s", positive=True),
        max_turn_rad_s=math.radians(table.number("max_turn_deg_s", positive=True)),
        velocity_smoothing=table.number("velocity_smoothing"),
    )
    if not 0.0 <= settings.velocity_smoothing <= settings.smoothing:
        raise table.fail(
            "velocity_smoothing",
            f"must be 0 to smoothing ({settings.smoothing}), got {settings.velocity_smoothing}",
        )
    table.done()
    return settings


@dataclass(frozen=True)
class ConsoleConfigs:
    """Everything the console reads from ``assets/``, loaded once and checked (for ``demo``,
    ``serve``, the benchmark scripts and the tests)."""

    robot: RobotModel
    attachments: dict[str, Attachment]  # every attachment type with a config file, by name
    estimator: JointEstimator  # sensor frames to joint angles, with this machine's calibration
    shape: RobotShape  # what the robot looks like
    tracking: TrackingSettings
    tolerances: Tolerances
    paper_times_s: dict[str, dict[str, float]]  # the paper's Table 3: column -> stage -> seconds


def load_console_configs() -> ConsoleConfigs:
    """Read ``assets/``; raises ConfigError naming the bad value."""
    # here, not at the top: the shapes' loader reads its files through this module
    from console.description.shapes import load_robot_shape

    robot = load_robot()
    settings = load_console_settings()
    return ConsoleConfigs(
        robot=robot,
        attachments={name: load_attachment(name) for name in attachment_names()},
        estimator=JointEstimator(robot, load_calibration(robot)),
        shape=load_robot_shape(),
        tracking=settings.tracking,
        tolerances=settings.tolerances,
        paper_times_s=settings.paper_times_s,
    )
