"""Load and validate the robot and attachment config files under ``assets/``.

Config files are TOML with the unit in every key name (``_m``, ``_deg``).
Loading converts degrees to radians and checks every value; an error names the
file and the offending key, e.g. ``robot.toml: links.l3_m: must be > 0, got -1``.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from console.core.model import (
    JOINT_NAMES,
    ArmGeometry,
    Attachment,
    JointRange,
    PlacementSettings,
    QuickHitch,
    RobotModel,
)

ASSETS_ENV = "DEMOLITION_CONSOLE_ASSETS"


class ConfigError(ValueError):
    """A config file is missing, malformed, or has a bad value; the message names the key."""


def assets_dir() -> Path:
    """The ``assets/`` folder: ``$DEMOLITION_CONSOLE_ASSETS`` or the one beside the package."""
    override = os.environ.get(ASSETS_ENV)
    path = Path(override) if override else Path(__file__).resolve().parent.parent / "assets"
    if not (path / "robot.toml").is_file():
        raise ConfigError(f"no robot.toml in assets folder {path} (set ${ASSETS_ENV} to override)")
    return path


class _Table:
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

    def table(self, key: str) -> _Table:
        value = self._raw(key)
        if not isinstance(value, Mapping):
            raise self.fail(key, "must be a table")
        path = f"{self._path}.{key}" if self._path else key
        return _Table(value, path, self._source)

    def text(self, key: str) -> str:
        value = self._raw(key)
        if not isinstance(value, str) or not value.strip():
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        return value

    def integer(self, key: str, minimum: int | None = None) -> int:
        value = self._raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value}")
        return value

    def number(self, key: str, *, positive: bool = False) -> float:
        return self._check_number(key, self._raw(key), positive)

    def pair(self, key: str, *, positive: bool = False, ordered: bool = False) -> tuple[float, float]:
        value = self._raw(key)
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(key, f"must be a list of two numbers, got {value!r}")
        a, b = (self._check_number(key, v, positive) for v in value)
        if ordered and not a < b:
            raise self.fail(key, f"must be [min, max] with min < max, got {value!r}")
        return a, b

    def _check_number(self, key: str, value: Any, positive: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        return float(value)

    def done(self) -> None:
        unknown = sorted(set(self._data) - self._used)
        if unknown:
            raise self.fail(unknown[0], "unknown key (misspelt?)")


def _read_toml(path: Path) -> _Table:
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path.name}: not valid TOML: {exc}") from None
    return _Table(data, "", path.name)


def load_robot(path: Path | None = None) -> RobotModel:
    """Read ``assets/robot.toml`` (or ``path``) into a validated :class:`RobotModel`."""
    root = _read_toml(path or assets_dir() / "robot.toml")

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
        grid_points=placement.integer("grid_points", minimum=2),
        recommended_min_theta2_rad=math.radians(placement.number("recommended_min_theta2_deg")),
        footprint_length_m=placement.number("footprint_length_m", positive=True),
        footprint_width_m=placement.number("footprint_width_m", positive=True),
    )
    placement.done()
    root.done()

    return RobotModel(
        name=name,
        arm=arm,
        joint_ranges=tuple(ranges),
        hitch=hitch,
        max_lift_rad=math.radians(max_lift_deg),
        placement=settings,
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
    root = _read_toml(path)

    head = root.table("attachment")
    name = head.text("name")
    if name != path.stem:
        raise head.fail("name", f"must match the file name {path.stem!r}, got {name!r}")
    display_name = head.text("display_name")
    tag_id = head.integer("tag_id", minimum=0)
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
    root.done()

    return Attachment(
        name=name,
        display_name=display_name,
        tag_id=tag_id,
        rest_rz_rad=rest_rz_rad,
        support_radius_m=radius,
        support_drop_m=drop,
        coupling_centre_m=centre,
        coupling_semi_axes_m=semi_axes,
    )
