"""The command line: plan and region, their JSON, their errors and the Figure 7 PNG."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from console.cli import main, plan_report
from console.config import load_attachment, load_robot
from console.core.docking import ArmPlanePose, solve_docking_point
from console.core.kinematics import inverse_kinematics

SCRIPT = Path(sys.executable).with_name("demolition-console")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_json_gives_the_papers_joint_angles(capsys):
    code, out, err = run(capsys, "plan", "2.8", "0.485", "73.5", "--json")
    assert code == 0 and err == ""
    report = json.loads(out)
    assert set(report) == {
        "joint4",
        "rz4_deg",
        "distance_error_m",
        "joints_deg",
        "reachable",
        "violations",
    }
    assert report["joint4"]["x"] == pytest.approx(1.936, abs=1.5e-3)
    assert report["joint4"]["z"] == pytest.approx(1.195, abs=1.5e-3)
    assert report["rz4_deg"] == pytest.approx(-70.9, abs=0.05)
    assert report["distance_error_m"] == pytest.approx(0.019, abs=5e-4)
    np.testing.assert_allclose(report["joints_deg"], [0, 87.3, -99.6, -58.6, 103.5], atol=0.2)
    assert report["reachable"] is True and report["violations"] == []


def test_plan_prints_for_a_person(capsys):
    code, out, _ = run(capsys, "plan", "2.8", "0.485", "73.5")
    assert code == 0
    assert "x 1.936 m, z 1.195 m, RZ4 -70.9 deg" in out
    assert "theta2 87.2" in out and "theta3 -99.6" in out and "theta5 103.5" in out
    assert "reachable       yes" in out


def test_unreachable_plan_has_no_angles_and_says_why(capsys):
    code, out, _ = run(capsys, "plan", "4.5", "0.485", "73.5", "--json")
    report = json.loads(out)
    assert code == 1
    assert report["reachable"] is False and report["joints_deg"] is None
    assert any("out of the arm's reach" in v for v in report["violations"])
    code, out, _ = run(capsys, "plan", "2.2", "0.485", "73.5")
    assert code == 1 and "theta3 = " in out and "below its minimum -108.0 deg" in out


def _strict_json(text):
    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_attachment_pose_with_no_docking_point_is_reported_not_crashed(capsys):
    """Hammer with RZ_T = 0: the quick-hitch edge is in the coupling from the first candidate on."""
    code, out, _ = run(capsys, "plan", "2.8", "0.485", "0", "--json")
    report = _strict_json(out)
    assert code == 1 and report["reachable"] is False and report["joints_deg"] is None
    assert report["violations"][0].startswith("no collision-free docking point")


def test_infinite_distance_error_is_null_in_json():
    """A plan whose {W} cannot follow the lift has no number to print, and says so."""
    robot = load_robot()
    plan = solve_docking_point(
        robot, load_attachment("breaker_hammer"), ArmPlanePose(2.8, 0.485, 1.28)
    )
    lost = dataclasses.replace(plan, distance_error_m=float("inf"))
    report = plan_report(
        lost, inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    )
    assert report["distance_error_m"] is None and report["reachable"] is False
    assert report["violations"][0] == "no docking point: {W} cannot follow {T} over the lift"
    json.dumps(report, allow_nan=False)


@pytest.mark.parametrize(
    "argv",
    [
        ["plan", "2.8", "0.485"],
        ["plan", "2.8", "x", "73.5"],
        ["plan", "2.8", "nan", "73.5"],
        ["plan", "2.8", "0.485", "73.5", "--attachment", "anvil"],
        ["region", "--z", "high"],
        ["region", "--z", "1e308"],
        ["plan", "1e300", "0.485", "73.5"],
        ["region", "--png", "/no/such/folder/map.png"],
        ["fly"],
        [],
        # outside the problem: refused with the range, not answered
        ["plan", "2.8", "0.485", "-1e308"],
        ["plan", "2.8", "0.485", "361"],
        ["plan", "2.8", "-inf", "73.5"],
        ["plan", "2.8", "0.485", "-nan"],
        ["region", "--z", "5"],
        ["region", "--z", "-0.1"],
        ["region", "--rz", "400"],
        ["region", "--png", "out.txt"],
        ["simulate", "--seed", "-5", "--out", "x.mcap"],
        ["simulate", "--seed", "1.5", "--out", "x.mcap"],
        ["decode", "loop://", "--count", "-1"],
        ["decode", "loop://", "--seconds", "-1"],
        ["decode", "loop://", "--baud", "0"],
        ["serve", "--serial", "loop://", "--camera", "0", "--baud", "12"],
        ["record", "--serial", "loop://", "--camera", "0", "--out", "x.mcap", "--baud", "-9600"],
        # a path that is there but cannot be a serial port: refused at once, not retried for
        # ever (a device not there yet is retried: test_reader)
        ["serve", "--serial", "/etc/passwd", "--camera", "none"],
        ["serve", "--serial", "/dev/null", "--camera", "none"],
        ["serve", "--serial", "/tmp", "--camera", "none"],
        ["record", "--serial", "/dev/null", "--camera", "none", "--out", "x.mcap"],
        ["decode", "/dev/null"],
        ["demo", "--seconds", "0"],
        # an attempt's limit the page's Training folder cannot show (its box is 10-3600 s)
        ["train", "--time-limit", "8"],
        ["train", "--time-limit", "5000"],
    ],
)
def test_bad_arguments_get_one_line_and_exit_2(capsys, argv):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("demolition-console: error: ")


def test_region_at_a_height(capsys):
    code, out, _ = run(capsys, "region", "--z", "0.485", "--json")
    assert code == 0
    report = json.loads(out)
    assert report["z_t"] == 0.485
    assert report["recommended_x"] == pytest.approx([2.68, 2.91], abs=5e-3)
    assert report["feasible_x"][0] == pytest.approx(report["recommended_x"][0])
    assert report["feasible_x"][1] > report["recommended_x"][1]
    # the top of the map (Z_T 0 to 2 m): no base position reaches it; above the map, the height
    # is refused (test_the_error_names_the_range)
    code, out, _ = run(capsys, "region", "--z", "2.0", "--json")
    assert code == 1
    assert json.loads(out)["feasible_x"] is None and json.loads(out)["recommended_x"] is None


def test_negative_numbers_in_any_notation(capsys):
    code, out, _ = run(capsys, "plan", "2.8", "-1e-3", "-286.5", "--json")
    assert code in (0, 1) and "joint4" in json.loads(out)
    code, out, _ = run(capsys, "plan", "2.8", "0.485", "-286.5", "--json")  # = 73.5 deg
    np.testing.assert_allclose(
        json.loads(out)["joints_deg"], [0, 87.3, -99.6, -58.6, 103.5], atol=0.2
    )


def test_region_map_json_and_text(capsys):
    code, out, _ = run(capsys, "region", "--json")
    region = _strict_json(out)
    assert len(region["x_t"]) == len(region["z_t"]) == 201
    assert len(region["theta2_deg"]) == 201 and len(region["theta2_deg"][0]) == 201
    assert any(v is None for row in region["theta2_deg"] for v in row)
    code, out, _ = run(capsys, "region", "--rz", "73.5")
    assert code == 0 and "Z_T 0.500 m: feasible X_T" in out


def test_region_png_is_figure_7(capsys, tmp_path):
    """A real PNG with the colour map (dark red for theta2 >= 90 deg) and the white band outline."""
    matplotlib_image = pytest.importorskip("matplotlib.image")
    path = tmp_path / "region.png"
    code, out, _ = run(capsys, "region", "--z", "0.485", "--png", str(path))
    assert code == 0 and f"map written to {path}" in out
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rgb = matplotlib_image.imread(path)[..., :3]
    assert rgb.shape[0] > 500 and rgb.shape[1] > 700
    dark_red = (rgb[..., 0] > 0.4) & (rgb[..., 1] < 0.1) & (rgb[..., 2] < 0.1)
    white = rgb.min(axis=-1) > 0.97
    grey = np.all(np.abs(rgb - 0.851) < 0.01, axis=-1)  # "change not possible"
    assert dark_red.sum() > 5000 and grey.sum() > 50000 and white.sum() > 1000


@pytest.mark.parametrize("command", [[sys.executable, "-m", "console"], [str(SCRIPT)]])
def test_entry_points(command):
    if not Path(command[0]).exists():
        pytest.fail(f"{command[0]} is not installed")
    done = subprocess.run(
        [*command, "plan", "2.8", "0.485", "73.5", "--json"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["reachable"] is True


def test_demo_command_serves_the_shipped_recording(tmp_path):
    """`demo` starts the console on the demo recording, says where to open it, and stops cleanly."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "console",
            "demo",
            "--port",
            str(port),
            "--seconds",
            "4",
            "--speed",
            "4",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert f"open http://127.0.0.1:{port}/" in done.stdout
    assert "Traceback" not in done.stderr and "console tick failed" not in done.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "console", "demo", "--recording", str(tmp_path / "none.mcap")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "no recording at" in bad.stderr
    # a file that is not a recording: refused before the server starts (no URL printed)
    readme = Path(__file__).parents[1] / "README.md"
    wrong = subprocess.run(
        [sys.executable, "-m", "console", "demo", "--recording", str(readme), "--seconds", "5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert wrong.returncode == 2 and f"{readme} is not a recording" in wrong.stderr
    assert "open http" not in wrong.stdout and wrong.stderr.count("\n") == 1


@pytest.mark.parametrize(
    ("option", "said"),
    [
        (["--port", "99999"], "a port is 1 to 65535, got 99999"),
        (["--port", "-1"], "a port is 1 to 65535, got -1"),
        (["--host", "256.1.1.1"], "cannot listen on 256.1.1.1:8080: unknown host"),
        (["--host", "no-such-host.invalid"], "cannot listen on no-such-host.invalid:8080: unknown"),
        (["--host", "192.0.2.1"], "192.0.2.1 is not an address of this machine"),
        # the speeds the replay's controls offer, no other (1e308 spun the replay)
        (["--speed", "1e308"], "--speed must be from 0.25 to 8, not 1e+308"),
        (["--speed", "0.1"], "--speed must be from 0.25 to 8, not 0.1"),
    ],
)
def test_a_bad_address_is_refused_at_once(option, said):
    """A bad --host, --port or --speed: exit 2 with one line, within seconds (viser would retry
    for ever)."""
    import time

    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "console", "demo", "--seconds", "5", *option],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and said in done.stderr and done.stderr.count("\n") == 1
    assert "open http" not in done.stdout
    assert time.monotonic() - started < 15.0


def test_a_port_in_use_is_an_error_not_another_port():
    """viser moves to the next free port by itself: the station's usual URL would then show
    whatever holds the port. The console says the port is taken instead."""
    import socket

    with socket.create_server(("127.0.0.1", 0)) as holder:
        port = holder.getsockname()[1]
        done = subprocess.run(
            [sys.executable, "-m", "console", "demo", "--seconds", "5", "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 2, done.stderr
    assert f"cannot listen on 127.0.0.1:{port}: port {port} is in use" in done.stderr
    assert done.stderr.count("\n") == 1 and "open http" not in done.stdout


def _demo_until_served(*options: str) -> tuple[subprocess.Popen, str]:
    """A demo subprocess and the URL it printed, once it serves."""
    process = subprocess.Popen(
        [sys.executable, "-m", "console", "demo", "--seconds", "60", *options],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    for line in process.stdout:
        if "open http" in line:
            return process, line.split("open ", 1)[1].strip()
    raise RuntimeError("the demo never said where to open it")


@pytest.mark.parametrize("options", [["--token", "s3cr3t-t0ken"], ["--host", "0.0.0.0"]])
def test_pages_need_the_access_token_when_asked_or_reachable_from_the_network(options):
    """With --token, or bound to more than this machine, a websocket without the token is refused
    at its handshake (HTTP 403: it never opens, so it gets nothing); with it, the page gets the
    scene."""
    import socket
    import time
    from urllib.parse import parse_qs, urlparse

    from raw_page import RawPage

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    process, url = _demo_until_served("--port", str(port), *options)
    try:
        websocket = urlparse(parse_qs(urlparse(url).query)["websocket"][0])
        assert websocket.path.startswith("/access/") and len(websocket.path) > len("/access/8")
        if "--token" in options:
            assert websocket.path == "/access/s3cr3t-t0ken"
        from websockets.exceptions import InvalidStatus

        for path in ("/", "/access/wrong", websocket.path + "x"):
            with pytest.raises(InvalidStatus) as refused:
                RawPage(port, path)
            response = refused.value.response
            assert response.status_code == 403, path
            assert b"access token required" in response.body, path
        allowed = RawPage(port, websocket.path)
        deadline = time.monotonic() + 20.0
        while not allowed.messages("SceneNodeUpdateMessage") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert allowed.messages("SceneNodeUpdateMessage") and not allowed.closed.is_set()
        allowed.close()
    finally:
        process.terminate()
        process.wait(10)


def test_on_this_machine_only_no_token_is_needed():
    from raw_page import RawPage

    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    process, url = _demo_until_served("--port", str(port))
    try:
        assert url == f"http://127.0.0.1:{port}/"
        page = RawPage(port)
        assert wait_for_messages(page)
        page.close()
    finally:
        process.terminate()
        process.wait(10)


def wait_for_messages(page, timeout_s: float = 20.0) -> bool:
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if page.messages("SceneNodeUpdateMessage"):
            return not page.closed.is_set()
        time.sleep(0.1)
    return False


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["plan", "2.8", "0.485", "-1e308"], "RZ_T is -360 to 360 degrees, got -1e308"),
        (["plan", "2.8", "-inf", "73.5"], "argument Z_T: not a finite number: '-inf'"),
        (["region", "--z", "5"], "Z_T is 0 to 2 m"),
        (["region", "--rz", "400"], "RZ_T is -360 to 360 degrees, got 400"),
        (["region", "--png", "out.txt"], "name the file *.png"),
        (["simulate", "--seed", "-5", "--out", "x.mcap"], "a seed is 0 or more, got -5"),
        (["serve", "--serial", "x", "--camera", "0", "--baud", "0"], "a baud rate is 50 to"),
        (["decode", "loop://", "--count", "0"], "a count is 1 or more, got 0"),
        (["demo", "--seconds", "-1"], "a duration is more than 0 s, got -1"),
    ],
)
def test_the_error_names_the_range(capsys, argv, said):
    code, _, err = run(capsys, *argv)
    assert code == 2 and said in err


def test_a_negative_angle_within_range_is_an_angle(capsys):
    code, out, err = run(capsys, "plan", "2.8", "0.485", "-73.5")
    assert code in (0, 1) and "RZ_T -73.5" in out, err


@pytest.mark.parametrize("content", [b"", b"\x00\x01not an image", None])
def test_locate_answers_each_image_on_its_own(capsys, tmp_path, content):
    """An empty file, /dev/null or garbage among the images: that one is said unreadable, and the
    image after it is still located."""
    from console.recording.session import read_session
    from console.recording.simulate import demo_path

    bad = Path("/dev/null") if content is None else tmp_path / "bad.png"
    if content is not None:
        bad.write_bytes(content)
    good = tmp_path / "good.jpg"
    session = read_session(demo_path())
    at_70_s = next(jpeg for t, jpeg in session.images if t - session.start_ns >= 70e9)
    good.write_bytes(at_70_s)  # range alignment: both tags in view
    code, out, err = run(capsys, "locate", str(bad), str(good), "--json")
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["image"] for r in records] == [str(bad), str(good)], err
    assert records[0]["problem"] == "cannot read this file as an image"
    assert records[1]["tee_in_hitch"] is not None
    assert code == 1  # not every image located


def test_calibrate_names_the_image_it_cannot_read(capsys, tmp_path):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    code, _, err = run(capsys, "calibrate", str(empty), "/dev/null")
    assert code == 2 and f"cannot read {empty} as an image" in err


def test_every_command_takes_a_log_level():
    import argparse

    from console.cli import _build_parser

    parser = _build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in commands.choices.items():
        args = command.parse_args(
            {
                "plan": ["2.8", "0.485", "73.5"],
                "locate": ["x.png"],
                "calibrate": ["x.png"],
                "decode": ["x"],
                "simulate": ["--out", "x.mcap"],
                "record": ["--serial", "x", "--camera", "0", "--out", "x.mcap"],
                "serve": ["--serial", "x", "--camera", "0"],
                "info": ["x.mcap"],
                "export": ["x.mcap", "--foxglove", "y.mcap"],
                "training-summary": ["x"],
            }.get(name, [])
            + ["--log-level", "debug"]
        )
        assert args.log_level == "debug", name
    done = subprocess.run(
        [sys.executable, "-m", "console", "plan", "2.8", "0.485", "73.5", "--log-level", "loud"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "--log-level" in done.stderr and "loud" in done.stderr
