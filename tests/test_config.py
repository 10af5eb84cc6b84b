"""Config files: the values of record load, and every bad value is named by its key."""

import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from console.config import ConfigError, assets_dir, attachment_names, load_attachment, load_robot


def test_robot_config_holds_the_spec_model(robot):
    assert (robot.arm.l1_m, robot.arm.l2_m, robot.arm.l3_m, robot.arm.l4_m, robot.arm.l5_m) == (
        0.680,
        0.515,
        0.820,
        1.415,
        0.938,
    )
    assert (robot.arm.wx_m, robot.arm.wy_m) == (0.219, 0.206)
    assert math.degrees(robot.joint_range("theta2").lower_rad) == pytest.approx(30.0)
    assert math.degrees(robot.joint_range("theta3").upper_rad) == pytest.approx(-18.0)
    assert math.degrees(robot.joint_range("theta4").lower_rad) == pytest.approx(-100.0)
    assert math.degrees(robot.hitch.docking_angle_rad) == pytest.approx(103.5)
    assert robot.hitch.edge_radius_m == 1.185
    assert robot.hitch.reserve_angle_rad == pytest.approx(math.pi / 10)
    assert robot.max_lift_rad == pytest.approx(math.pi / 6)


def test_hammer_config_holds_spec_2_4(hammer):
    assert hammer.support_radius_m == 1.120 and hammer.support_drop_m == 0.485
    assert hammer.support_run_m == pytest.approx(1.0096, abs=1e-4)
    assert hammer.coupling_centre_m == (-0.223, -0.040)
    assert hammer.coupling_semi_axes_m == (0.096, 0.060)
    assert math.degrees(hammer.rest_rz_rad) == pytest.approx(73.5)
    assert "breaker_hammer" in attachment_names()


@pytest.fixture()
def assets_copy(tmp_path: Path) -> Path:
    copy = tmp_path / "assets"
    shutil.copytree(assets_dir(), copy)
    return copy


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path.name}"
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        ("l3_m = 0.820", "l3_m = -1", "links.l3_m: must be > 0"),
        ("l3_m = 0.820", 'l3_m = "long"', "links.l3_m: must be a number"),
        ("l3_m = 0.820", "l3m = 0.820", "links.l3_m: missing"),
        ("l5_m = 0.938", "l5_m = 0.938\nl6_m = 1.0", "links.l6_m: unknown key"),
        (
            "theta2_deg = [30.0, 140.0]",
            "theta2_deg = [140.0, 30.0]",
            "joints.theta2_deg: must be [min, max]",
        ),
        (
            "theta2_deg = [30.0, 140.0]",
            "theta2_deg = [30.0]",
            "joints.theta2_deg: must be a list of two",
        ),
        (
            "docking_angle_deg = 103.5",
            "docking_angle_deg = 150.0",
            "quick_hitch.docking_angle_deg: outside",
        ),
        ("max_lift_deg = 30.0", "max_lift_deg = 95.0", "docking.max_lift_deg: must be < 90"),
        ("grid_points = 201", "grid_points = 1.5", "placement.grid_points: must be an integer"),
        ("[docking]", "[dokcing]", "docking: missing"),
        # so large that the maths overflows (an OverflowError traceback once)
        ("l3_m = 0.820", "l3_m = 1e300", "links.l3_m: must be within ±1e+06, got 1e+300"),
        ("grid_points = 201", "grid_points = 100000", "placement.grid_points: must be <= 2001"),
        # within the magnitude, but no robot's length: it sized region's search (minutes)
        ("l3_m = 0.820", "l3_m = 999999", "links.l3_m: a length within ±100 m, got 999999"),
    ],
)
def test_bad_robot_value_is_named(assets_copy, old, new, named):
    path = assets_copy / "robot.toml"
    _edit(path, old, new)
    with pytest.raises(ConfigError, match="robot.toml") as err:
        load_robot(path)
    assert named in str(err.value)


@pytest.mark.parametrize("name", ["robot.toml", "attachments/breaker_hammer.toml", "camera.toml"])
def test_a_config_that_is_not_utf8_is_named_through_the_cli(assets_copy, name, monkeypatch):
    """A stray byte (a file saved in another encoding, or not text at all): one line naming the
    file, exit 2, from the command that reads it."""
    path = assets_copy / name
    path.write_bytes(b"\xff\xfe" + path.read_bytes())
    monkeypatch.setenv("DEMOLITION_CONSOLE_ASSETS", str(assets_copy))
    argv = ["locate", "/dev/null"] if name == "camera.toml" else ["plan", "2.8", "0.485", "73.5"]
    done = subprocess.run(
        [sys.executable, "-m", "console", *argv], capture_output=True, text=True, timeout=60
    )
    short = Path(name).name
    assert done.returncode == 2, done.stderr
    assert done.stderr == f"demolition-console: error: {short}: not UTF-8 text (byte 0xff at 0)\n"


@pytest.mark.parametrize(
    ("new", "named"),
    [
        ("l3_m = 1e300", "links.l3_m: must be within ±1e+06, got 1e+300"),
        ("l3_m = 999999", "links.l3_m: a length within ±100 m, got 999999"),
    ],
)
def test_a_config_number_out_of_range_is_one_line_through_the_cli(
    assets_copy, monkeypatch, new, named
):
    """A number so large the maths overflows, or a length no robot has (it sized the placement
    map's search: `region` ran for minutes): one line naming the file and the key, exit 2,
    from the commands that read it."""
    _edit(assets_copy / "robot.toml", "l3_m = 0.820", new)
    monkeypatch.setenv("DEMOLITION_CONSOLE_ASSETS", str(assets_copy))
    for argv in (["plan", "2.8", "0.485", "73.5"], ["region", "--z", "0.5"]):
        done = subprocess.run(
            [sys.executable, "-m", "console", *argv], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.count("\n") == 1 and named in done.stderr, done.stderr


def test_serve_with_a_binary_intrinsics_file_is_one_line(tmp_path):
    binary = tmp_path / "camera.bin"
    binary.write_bytes(bytes(range(256)))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "console",
            "serve",
            "--serial",
            "loop://",
            "--camera",
            "0",
            "--intrinsics",
            str(binary),
            "--seconds",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "camera.bin: not UTF-8 text" in done.stderr


def test_robot_config_that_is_not_toml(assets_copy):
    path = assets_copy / "robot.toml"
    path.write_text("[links\nl1_m = 0.68\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_robot(path)


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        (
            "support_drop_m = 0.485",
            "support_drop_m = 2.0",
            "support_point.support_drop_m: must be smaller",
        ),
        (
            "semi_axes_m = [0.096, 0.060]",
            "semi_axes_m = [0.096, 0.0]",
            "collision_ellipse.semi_axes_m: must be > 0",
        ),
        ("id = 1", "id = -3", "tag.id: must be >= 0"),
        ('name = "breaker_hammer"', 'name = "hammer"', "attachment.name: must match the file name"),
    ],
)
def test_bad_attachment_value_is_named(assets_copy, old, new, named):
    _edit(assets_copy / "attachments" / "breaker_hammer.toml", old, new)
    with pytest.raises(ConfigError) as err:
        load_attachment("breaker_hammer", assets_copy)
    assert named in str(err.value)


def test_unknown_attachment_lists_the_known_ones():
    with pytest.raises(ConfigError, match="unknown attachment 'anvil'; known: .*breaker_hammer"):
        load_attachment("anvil")


def test_assets_folder_override(tmp_path, monkeypatch):
    monkeypatch.setenv("DEMOLITION_CONSOLE_ASSETS", str(tmp_path))
    with pytest.raises(ConfigError, match="no robot.toml"):
        assets_dir()


EXTRA_TAGS = """
[[extra_tags]]
id = 7
size_m = 0.120
position_m = [0.25, -0.35, -0.154]
rpy_deg = [180.0, 0.0, 0.0]

[[extra_tags]]
id = {second}
size_m = 0.150
position_m = [-0.30, -0.30, 0.05]
rpy_deg = [90.0, 0.0, 90.0]
"""


def test_an_attachment_may_carry_a_bundle_of_tags(assets_copy):
    """[[extra_tags]]: more tags on the same part, each with its pose in {T}; ids must differ."""
    path = assets_copy / "attachments" / "breaker_hammer.toml"
    original = path.read_text()
    shipped = [p.tag_id for p in load_attachment("breaker_hammer", assets_copy).tags]
    path.write_text(original + EXTRA_TAGS.format(second=8))
    hammer = load_attachment("breaker_hammer", assets_copy)
    assert [p.tag_id for p in hammer.tags] == [*shipped, 7, 8]  # in the file's order
    assert hammer.tag.tag_id == 1  # the first names the attachment
    assert hammer.extra_tags[-2].size_m == 0.120
    assert all(p.frame.link == "breaker_hammer" for p in hammer.tags)
    path.write_text(original + EXTRA_TAGS.format(second=1))
    with pytest.raises(ConfigError, match="extra_tags: tag ids must differ"):
        load_attachment("breaker_hammer", assets_copy)


def test_the_quick_hitch_may_carry_a_bundle_of_tags(assets_copy):
    """[[reference_extra_tags]]: more tags on {R}'s link, posed with it as one part."""
    path = assets_copy / "robot.toml"
    extra = (
        "\n[[reference_extra_tags]]\ntag_id = 9\nsize_m = 0.100\n"
        "position_m = [0.3, -0.13, -0.19]\nrpy_deg = [180.0, 0.0, 0.0]\n"
    )
    original = path.read_text()
    path.write_text(original + extra)
    robot = load_robot(path)
    assert [p.tag_id for p in robot.reference_tags] == [0, 5, 9]  # the shipped two, then this
    assert robot.reference_extra_tags[0].frame.link == robot.reference_tag.frame.link
    path.write_text(original + extra.replace("tag_id = 9", "tag_id = 0"))
    with pytest.raises(ConfigError, match="reference_extra_tags: tag ids must differ"):
        load_robot(path)
