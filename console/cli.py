"""The ``demolition-console`` command line: one entry point, one sub-command per job.

Degrees and millimetres appear only here, at the edge; the core works in
radians and metres. Exit codes: 0 done, 1 the answer is "not reachable" (or,
for decode, no frame decoded), 2 bad arguments, config or port (one line on
stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import re
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from console import __version__
from console.config import ConfigError, load_attachment, load_robot
from console.core.docking import ArmPlanePose, DockingPlan, solve_docking_point
from console.core.kinematics import IKSolution, inverse_kinematics
from console.core.model import JOINT_NAMES, Attachment, RobotModel

if TYPE_CHECKING:  # the heavy modules load only for the commands that need them
    import viser

    from console.app import ConsoleApp, TickPublisher
    from console.camera.intrinsics import CameraIntrinsics
    from console.camera.sources import CameraSource
    from console.camera.worker import CameraWorker
    from console.config import ConsoleConfigs
    from console.foxglove_bridge import FoxgloveBridge
    from console.recording.index import RecordingIndex
    from console.recording.replay import Replay
    from console.sensors.source import SensorSource
    from console.station import Access, Station
    from console.view.lever_controls import Remote

log = logging.getLogger(__name__)

EXIT_OK, EXIT_UNREACHABLE, EXIT_USAGE = 0, 1, 2
EXIT_FAILED = 1  # a command that started but could not finish its work (record: a full disk)
DEFAULT_ATTACHMENT = "breaker_hammer"


class UsageError(Exception):
    """Bad arguments or config: reported in one line with exit code 2."""


# Positions on a robot of this size: anything farther is a typing error.
MAX_DISTANCE_M = 100.0


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse takes "-1e-3" (or "-inf") for an option unless told that it is a number: then
        # the argument's own type says what is wrong with it
        self._negative_number_matcher = re.compile(
            r"^-((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf|infinity|nan)$", re.IGNORECASE
        )

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def _distance(text: str) -> float:
    value = _finite(text)
    if abs(value) > MAX_DISTANCE_M:
        raise argparse.ArgumentTypeError(
            f"{text} m is farther than {MAX_DISTANCE_M:.0f} m from the robot"
        )
    return value


# one turn either way (the paper's 73.5 deg is also -286.5): beyond it a typing slip, not a pose
RZ_RANGE_DEG = (-360.0, 360.0)


def _angle_deg(text: str) -> float:
    """RZ_T in degrees, within RZ_RANGE_DEG."""
    value = _finite(text)
    low, high = RZ_RANGE_DEG
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"RZ_T is {low:g} to {high:g} degrees, got {text}")
    return value


def _whole(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def _seed(text: str) -> int:
    value = _whole(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"a seed is 0 or more, got {value}")
    return value


def _png_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"the map is a PNG: name the file *.png, not {text!r}")
    return path


PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def _plot_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() not in PLOT_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"a plot is {', '.join(PLOT_SUFFIXES)}: name the file so, not {text!r}"
        )
    return path


BAUD_RANGE = (50, 4_000_000)  # pyserial's standard rates span this; custom ones lie within


def _baud(text: str) -> int:
    value = _whole(text)
    low, high = BAUD_RANGE
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"a baud rate is {low} to {high}, got {value}")
    return value


def _count(text: str) -> int:
    value = _whole(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"a count is 1 or more, got {value}")
    return value


def _minutes(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"a duration is more than 0 minutes, got {text}")
    return value


def _seconds(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"a duration is more than 0 s, got {text}")
    return value


def _time_limit(text: str) -> float:
    from console.training.trainer import TIME_LIMIT_RANGE_S

    value, (low_s, high_s) = _finite(text), TIME_LIMIT_RANGE_S
    if not low_s <= value <= high_s:
        raise argparse.ArgumentTypeError(
            f"an attempt's time limit is {low_s:.0f} to {high_s:.0f} s (as on the page), got {text}"
        )
    return value


def _operator_code(text: str) -> str:
    if not (text.isdigit() and len(text) >= 4):
        raise argparse.ArgumentTypeError("an operator code is 4 or more digits")
    return text


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 1 to 65535, got {port}")
    return port


def check_listen_address(host: str, port: int) -> None:
    """UsageError unless ``host:port`` can be listened on now: a name that does not resolve, an
    address not of this machine, or a port another program holds is said so at once (viser
    would move to the next free port without a word, or retry a bad address for ever)."""
    import errno

    try:
        addresses = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(f"cannot listen on {host}:{port}: unknown host ({exc})") from None
    for family, kind, protocol, _, address in addresses:
        with socket.socket(family, kind, protocol) as probe:
            # as the server will bind: an address in TIME_WAIT is not "in use"
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    why = f"port {port} is in use (another console, or another program)"
                elif exc.errno == errno.EADDRNOTAVAIL:
                    why = f"{host} is not an address of this machine"
                else:
                    why = exc.strerror or str(exc)
                raise UsageError(f"cannot listen on {host}:{port}: {why}") from None


LOG_LEVELS = ("debug", "info", "warning", "error")
# the long-running commands say what their links, camera and reports do; the others only trouble
CHATTY = ("demo", "serve", "record", "train")


def _logging_options() -> argparse.ArgumentParser:
    """``--log-level`` for every command (logs go to stderr; stdout is the command's output)."""
    options = argparse.ArgumentParser(add_help=False)
    options.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        metavar="LEVEL",
        help="debug, info, warning or error (default: info for demo, serve and record, "
        "warning for the rest)",
    )
    return options


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="demolition-console", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    logs = _logging_options()

    plan = commands.add_parser(
        "plan",
        parents=[logs],
        help="docking point of joint {4} and the joint angles for a {T} pose",
    )
    plan.add_argument("x_t", type=_distance, metavar="X_T", help="{T} ahead of the base, metres")
    plan.add_argument("z_t", type=_distance, metavar="Z_T", help="{T} above the base, metres")
    plan.add_argument(
        "rz_t_deg",
        type=_angle_deg,
        metavar="RZ_T_DEG",
        help="{T}'s rotation about its Z axis, degrees (-360 to 360)",
    )
    plan.add_argument(
        "--attachment",
        default=DEFAULT_ATTACHMENT,
        help="attachment config name (default: %(default)s)",
    )
    plan.add_argument("--json", action="store_true", help="print one JSON object")
    plan.set_defaults(run=_run_plan)

    region = commands.add_parser(
        "region",
        parents=[logs],
        help="where to park the base: the paper's Figure 7 map",
    )
    region.add_argument(
        "--rz",
        type=_angle_deg,
        metavar="DEG",
        help="RZ_T in degrees, -360 to 360 (default: the attachment's rest pose)",
    )
    region.add_argument(
        "--z",
        type=_distance,
        metavar="Z_T",
        help="report the X_T intervals at this height, metres (within the map's Z_T range)",
    )
    region.add_argument("--png", type=_png_path, metavar="FILE.png", help="write the map as a PNG")
    region.add_argument(
        "--attachment",
        default=DEFAULT_ATTACHMENT,
        help="attachment config name (default: %(default)s)",
    )
    region.add_argument("--json", action="store_true", help="print JSON")
    region.set_defaults(run=_run_region)

    decode = commands.add_parser(
        "decode",
        parents=[logs],
        help="decode the robot's sensor stream: a file of raw bytes or a serial URL",
    )
    decode.add_argument(
        "source",
        metavar="SOURCE",
        help="a file, a device path, or a socket://host:port (or hwgrep://, loop://) URL",
    )
    decode.add_argument("--json", action="store_true", help="one JSON object per line")
    decode.add_argument(
        "--baud",
        type=_baud,
        default=115200,
        help="serial baud rate, 50 to 4000000 (default: %(default)s)",
    )
    decode.add_argument(
        "--count", type=_count, metavar="N", help="stop after N frames, 1 or more (serial)"
    )
    decode.add_argument(
        "--seconds", type=_seconds, metavar="S", help="stop after S seconds, > 0 (serial)"
    )
    decode.set_defaults(run=_run_decode)

    info = commands.add_parser(
        "info",
        parents=[logs],
        help="what a recording holds: length, start, topics, finished or cut off, robot",
    )
    info.add_argument("recording", type=Path, metavar="FILE", help="an MCAP session recording")
    info.add_argument("--json", action="store_true", help="one JSON object")
    info.set_defaults(run=_run_info)

    export = commands.add_parser(
        "export",
        parents=[logs],
        help="a recording with what the console showed, for Foxglove (the full /tf, the guidance)",
    )
    export.add_argument("recording", type=Path, metavar="FILE", help="an MCAP session recording")
    export.add_argument(
        "--foxglove",
        type=Path,
        metavar="OUT",
        help="an MCAP file to write for Foxglove: the raw topics and the console's reading of them",
    )
    export.add_argument(
        "--ros2",
        type=Path,
        metavar="OUT",
        help="a ROS 2 bag (a new folder: ros2 profile, CDR, MCAP storage) with the standard "
        "messages: ros2 bag play, RViz",
    )
    export.set_defaults(run=_run_export)

    locate = commands.add_parser(
        "locate",
        parents=[logs],
        help="the tags in camera images, and the attachment's {T} in {W}",
    )
    locate.add_argument("images", nargs="+", metavar="IMAGE", help="image files (png, jpg, ...)")
    locate.add_argument("--json", action="store_true", help="one JSON object per image")
    locate.set_defaults(run=_run_locate)

    calibrate = commands.add_parser(
        "calibrate",
        parents=[logs],
        help="camera intrinsics from images of the printed ChArUco board",
    )
    calibrate.add_argument(
        "images",
        nargs="+",
        metavar="IMAGE",
        help="4 or more images of assets/print/charuco_board.png",
    )
    calibrate.add_argument(
        "--out", type=Path, metavar="FILE", help="where to write (default: assets/camera.toml)"
    )
    calibrate.set_defaults(run=_run_calibrate)

    simulate = commands.add_parser(
        "simulate",
        parents=[logs],
        help="make a recording of a simulated guided attachment change",
    )
    simulate.add_argument(
        "--out", type=Path, required=True, metavar="FILE", help="the MCAP file to write"
    )
    simulate.add_argument(
        "--seed",
        type=_seed,
        default=1,
        help="0 or more; the same seed makes the same file (default: %(default)s)",
    )
    simulate.set_defaults(run=_run_simulate)

    record = commands.add_parser(
        "record",
        parents=[logs],
        help="record the robot's serial stream and the camera, until Ctrl-C",
    )
    record.add_argument(
        "--serial", required=True, metavar="URL", help="a device path or pyserial URL"
    )
    record.add_argument(
        "--camera",
        required=True,
        metavar="SOURCE",
        help="a camera index, a video file or a stream URL",
    )
    record.add_argument(
        "--out", type=Path, required=True, metavar="FILE", help="the MCAP file to write"
    )
    record.add_argument("--seconds", type=_seconds, metavar="S", help="stop after S seconds, > 0")
    record.add_argument(
        "--split-minutes",
        type=_minutes,
        metavar="N",
        help="a new file every N minutes, > 0: FILE's name with each file's UTC start time "
        "(shift.mcap: shift_20261216T080000Z.mcap, ...), each finished and indexed",
    )
    record.add_argument(
        "--baud",
        type=_baud,
        default=115200,
        help="serial baud rate, 50 to 4000000 (default: %(default)s)",
    )
    record.set_defaults(run=_run_record)

    demo = commands.add_parser(
        "demo",
        parents=[logs],
        help="the console on a recorded session (no robot needed)",
    )
    demo.add_argument(
        "--recording",
        type=Path,
        metavar="FILE",
        help="an MCAP session, or a ROS 2 bag (its folder, .mcap or .db3; topics and joints "
        "mapped by assets/ros2_mapping.toml) (default: the shipped demo)",
    )
    demo.add_argument(
        "--speed",
        type=_finite,
        default=1.0,
        metavar="S",
        help="replay speed, times real time: 0.25 to 8 (default: %(default)s)",
    )
    _console_options(demo)
    demo.set_defaults(run=_run_demo)

    train = commands.add_parser(
        "train",
        parents=[logs],
        help="training: the console on a simulated robot driven from the page's remote",
    )
    train.add_argument(
        "--scenario",
        default="easy",
        metavar="NAME",
        help="where the attempt starts: a name in assets/scenarios.toml, or 'drawn' (from "
        "--seed) (default: %(default)s)",
    )
    train.add_argument(
        "--attachment",
        default=DEFAULT_ATTACHMENT,
        metavar="NAME",
        help="the attachment of a drawn scenario (default: %(default)s)",
    )
    train.add_argument(
        "--seed",
        type=_seed,
        default=1,
        help="0 or more: the drawn scenario and the sensors' noise (default: %(default)s)",
    )
    train.add_argument(
        "--trainee",
        default="trainee",
        metavar="NAME",
        help="who drives: in the attempt's recording and its report (default: %(default)s)",
    )
    train.add_argument(
        "--record-dir",
        type=Path,
        metavar="DIR",
        help="record each attempt there, in the console's format with the remote's levers "
        "(<UTC start>_<scenario>_<trainee>_<n>.mcap; replay it with demo --recording)",
    )
    train.add_argument(
        "--guidance",
        choices=("on", "off"),
        default="on",
        help="the first attempt's guidance: on, or off (no targets, no numbers: the camera and "
        "the robot only, as without the planning); the page's Training folder sets the next "
        "ones (default: %(default)s)",
    )
    train.add_argument(
        "--time-limit",
        type=_time_limit,
        default=600.0,
        metavar="S",
        help="an attempt not done after S seconds is over, timed out; the page's Training "
        "folder sets the next ones' (default: %(default)s)",
    )
    train.add_argument(
        "--gamepad",
        choices=("auto", "off"),
        default="auto",
        help="the station's game controller drives too where one is plugged in (python-evdev; "
        "its layout: assets/training.toml [gamepad]); off: the page's remote only "
        "(default: %(default)s)",
    )
    _console_options(train)
    train.set_defaults(run=_run_train)

    summary = commands.add_parser(
        "training-summary",
        parents=[logs],
        help="the training attempts' stage times, guidance on against off, beside Table 3",
    )
    summary.add_argument(
        "folder", type=Path, metavar="DIR", help="where train wrote the attempts' reports"
    )
    summary.add_argument(
        "--plot",
        type=_plot_path,
        metavar="FILE",
        help="write the comparison as a plot (.png, .svg or .pdf): per stage, mean and spread",
    )
    summary.add_argument("--json", action="store_true", help="print JSON")
    summary.set_defaults(run=_run_training_summary)

    serve = commands.add_parser(
        "serve",
        parents=[logs],
        help="the console on the live robot: its serial stream and the camera",
    )
    serve.add_argument(
        "--serial",
        required=True,
        metavar="URL",
        help="a device path or a socket://host:port URL (hwgrep:// too; not rfc2217://)",
    )
    serve.add_argument(
        "--camera",
        required=True,
        metavar="SOURCE",
        help="a camera index, a video file or a stream URL",
    )
    serve.add_argument(
        "--baud",
        type=_baud,
        default=115200,
        help="serial baud rate, 50 to 4000000 (default: %(default)s)",
    )
    serve.add_argument(
        "--intrinsics",
        type=Path,
        metavar="FILE",
        help="camera intrinsics TOML from `calibrate` (default: assets/camera.toml)",
    )
    _console_options(serve)
    serve.set_defaults(run=_run_serve)
    return parser


def _console_options(command: argparse.ArgumentParser) -> None:
    """What ``demo`` and ``serve`` share: where to listen, where reports go, how long to run."""
    command.add_argument(
        "--port", type=_port, default=8080, metavar="P", help="HTTP port (default: %(default)s)"
    )
    command.add_argument(
        "--host",
        default="127.0.0.1",
        metavar="H",
        help="address to listen on (default: %(default)s, this machine only)",
    )
    command.add_argument(
        "--report-dir",
        type=Path,
        metavar="DIR",
        help="where each completed change's timing report goes "
        "(default: $XDG_STATE_HOME/demolition-console/reports, or ~/.local/state/...)",
    )
    command.add_argument(
        "--seconds",
        type=_seconds,
        metavar="S",
        help="stop after S seconds, > 0 (default: run until Ctrl-C)",
    )
    command.add_argument(
        "--token",
        metavar="TOKEN",
        help="the access token pages must carry (default: $DEMOLITION_CONSOLE_TOKEN, or a new one "
        "printed in the URL when --host is not this machine only)",
    )
    command.add_argument(
        "--foxglove-port",
        type=_port,
        metavar="P",
        help="also publish the console's topics live to Foxglove on ws://H:P (the Foxglove SDK's "
        "server; the page's access rule: off this machine the URL's path carries the token)",
    )
    command.add_argument(
        "--operator-code",
        type=_operator_code,
        metavar="CODE",
        help="the code a page takes control with (default: a new one, printed at start-up)",
    )


def _load(attachment_name: str) -> tuple[RobotModel, Attachment]:
    try:
        return load_robot(), load_attachment(attachment_name)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def plan_report(plan: DockingPlan, ik: IKSolution) -> dict:
    """The ``plan --json`` object."""
    violations = [v.message for v in ik.violations]
    if not plan.collision_free:
        violations.insert(
            0, "no collision-free docking point: the quick-hitch edge enters the coupling region"
        )
    if not math.isfinite(plan.distance_error_m):
        violations.insert(0, "no docking point: {W} cannot follow {T} over the lift")
    reachable = ik.reachable and plan.dockable
    return {
        "joint4": {"x": plan.joint4.x_m, "z": plan.joint4.z_m},
        "rz4_deg": math.degrees(plan.joint4.rz_rad),
        "distance_error_m": plan.distance_error_m if math.isfinite(plan.distance_error_m) else None,
        "joints_deg": [math.degrees(a) for a in ik.joints_rad] if reachable else None,
        "reachable": reachable,
        "violations": violations,
    }


def _run_plan(args: argparse.Namespace) -> int:
    robot, attachment = _load(args.attachment)
    tee = ArmPlanePose(args.x_t, args.z_t, math.radians(args.rz_t_deg))
    plan = solve_docking_point(robot, attachment, tee)
    ik = inverse_kinematics(robot, plan.joint4.x_m, plan.joint4.z_m, plan.joint4.rz_rad)
    report = plan_report(plan, ik)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"attachment      {attachment.display_name} ({attachment.name})")
        print(
            f"{{T}}             X_T {tee.x_m:.3f} m, Z_T {tee.z_m:.3f} m, "
            f"RZ_T {args.rz_t_deg:.1f} deg"
        )
        print(
            f"joint {{4}}       x {plan.joint4.x_m:.3f} m, z {plan.joint4.z_m:.3f} m, "
            f"RZ4 {report['rz4_deg']:.1f} deg"
        )
        if report["distance_error_m"] is not None:
            print(
                f"distance error  {plan.distance_error_m * 1000:.1f} mm "
                "({W} to {T} during angle alignment)"
            )
        if report["joints_deg"] is not None:
            angles = ", ".join(f"{n} {a:.1f}" for n, a in zip(JOINT_NAMES, report["joints_deg"]))
            print(f"joints          {angles} deg")
        print(f"reachable       {'yes' if report['reachable'] else 'no'}")
        for text in report["violations"]:
            print(f"  - {text}")
    return EXIT_OK if report["reachable"] else EXIT_UNREACHABLE


def _interval_text(interval: tuple[float, float] | None) -> str:
    return "none" if interval is None else f"{interval[0]:.3f} to {interval[1]:.3f} m"


def _run_region(args: argparse.Namespace) -> int:
    # Imported here: matplotlib is needed only for this command.
    from console.core.placement import placement_map, tee_x_intervals, widest
    from console.region_plot import save_region_png

    robot, attachment = _load(args.attachment)
    z_low, z_high = robot.placement.z_t_range_m
    if args.z is not None and not z_low <= args.z <= z_high:
        raise UsageError(
            f"--z {args.z:g} m is outside the map: Z_T is {z_low:g} to {z_high:g} m "
            "(robot.toml placement.z_t_range_m)"
        )
    rz_t = math.radians(args.rz) if args.rz is not None else attachment.rest_rz_rad
    region = placement_map(robot, attachment, rz_t)

    def intervals_at(z_t: float) -> dict:
        feasible = tee_x_intervals(
            robot, attachment, rz_t, z_t, recommended=False, offset=region.docking
        )
        good = tee_x_intervals(
            robot, attachment, rz_t, z_t, recommended=True, offset=region.docking
        )
        return {
            "z_t": z_t,
            "feasible_x": list(widest(feasible)) if feasible else None,
            "recommended_x": list(widest(good)) if good else None,
            "feasible_intervals": [list(iv) for iv in feasible],
            "recommended_intervals": [list(iv) for iv in good],
        }

    at_height = intervals_at(args.z) if args.z is not None else None
    if args.png is not None:
        marked = None
        if at_height is not None:
            good = at_height["recommended_x"]
            marked = (args.z, tuple(good) if good else None)
        try:
            save_region_png(
                region,
                args.png,
                attachment_name=attachment.display_name,
                recommended_min_theta2_rad=robot.placement.recommended_min_theta2_rad,
                marked_height=marked,
            )
        except (OSError, ValueError) as exc:  # a folder that is not there, a format refused
            why = getattr(exc, "strerror", None) or exc
            raise UsageError(f"cannot write {args.png}: {why}") from None

    # With --z the answer may be "no base position reaches it": exit 1, like plan.
    code = (
        EXIT_UNREACHABLE if at_height is not None and at_height["feasible_x"] is None else EXIT_OK
    )
    if args.json:
        if at_height is not None:
            print(json.dumps(at_height))
        else:
            theta2 = [
                [None if math.isnan(v) else round(math.degrees(v), 3) for v in row]
                for row in region.theta2_rad
            ]
            print(
                json.dumps(
                    {
                        "rz_t_deg": math.degrees(rz_t),
                        "x_t": region.x_t_m.round(6).tolist(),
                        "z_t": region.z_t_m.round(6).tolist(),
                        "theta2_deg": theta2,
                        "recommended": region.recommended.tolist(),
                    }
                )
            )
        return code

    print(
        f"{attachment.display_name}, RZ_T {math.degrees(rz_t):.1f} deg; "
        "recommended means theta2 >= "
        f"{math.degrees(robot.placement.recommended_min_theta2_rad):.0f} deg"
    )
    heights = [args.z] if args.z is not None else [round(z, 3) for z in region.z_t_m[::25]]
    for z_t in heights:
        row = at_height if at_height is not None else intervals_at(z_t)
        print(
            f"Z_T {z_t:.3f} m: feasible X_T {_interval_text(row['feasible_x'])}, "
            f"recommended {_interval_text(row['recommended_x'])}"
        )
    if args.png is not None:
        print(f"map written to {args.png}")
    return code


def _run_info(args: argparse.Namespace) -> int:
    from console.recording.index import RecordingError, open_index
    from console.recording.info import info_lines, info_record
    from console.recording.session import recording_problem

    path = args.recording
    if not path.is_file():
        raise UsageError(f"no recording at {path}")
    problem = recording_problem(path)
    if problem is not None:
        raise UsageError(problem)
    try:
        record = info_record(open_index(path))
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from None
    print(json.dumps(record) if args.json else "\n".join(info_lines(record)))
    return EXIT_OK


def _run_export(args: argparse.Namespace) -> int:
    from console.recording.foxglove_view import export_foxglove
    from console.recording.index import RecordingError
    from console.recording.ros2_export import export_ros2
    from console.recording.session import recording_problem

    source = args.recording
    if args.foxglove is None and args.ros2 is None:
        raise UsageError("say what to write: --foxglove OUT, --ros2 OUT, or both")
    if not source.is_file():
        raise UsageError(f"no recording at {source}")
    problem = recording_problem(source)
    if problem is not None:
        raise UsageError(problem)
    for option, out in (("--foxglove", args.foxglove), ("--ros2", args.ros2)):
        if out is None:
            continue
        if out.resolve() == source.resolve():
            raise UsageError(f"{option} {out}: the export would overwrite the recording it reads")
        if not out.parent.is_dir():
            raise UsageError(f"{option} {out}: no folder {out.parent}")
    if args.ros2 is not None and args.ros2.exists():
        raise UsageError(f"--ros2 {args.ros2}: already there (a bag is a new folder)")
    configs = _console_configs()
    for out, export in ((args.foxglove, export_foxglove), (args.ros2, export_ros2)):
        if out is None:
            continue
        try:
            counts = export(source, out, configs)
        except (RecordingError, ValueError) as exc:
            raise UsageError(f"{source}: {exc}") from None
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
        print(
            f"wrote {out}: "
            + ", ".join(f"{topic} {count}" for topic, count in sorted(counts.items()))
        )
    return EXIT_OK


def _run_decode(args: argparse.Namespace) -> int:
    from console.config import load_calibration
    from console.core.sensing import JointEstimator
    from console.sensors import report
    from console.sensors.reader import PortError, check_url, open_port, read_chunk
    from console.sensors.wire import FrameParser

    robot = _load(DEFAULT_ATTACHMENT)[0]
    try:
        estimator = JointEstimator(robot, load_calibration(robot))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    parser = FrameParser()

    def emit(data: bytes, arrival_s: float | None = None) -> int:
        frames = parser.feed(data, arrival_s)
        for frame in frames:
            state = estimator.estimate(frame)
            print(
                json.dumps(report.frame_record(state)) if args.json else report.frame_line(state),
                flush=True,
            )
        return len(frames)

    path = Path(args.source)
    try:
        if path.is_file():
            try:
                with path.open("rb") as f:
                    while chunk := f.read(65536):
                        emit(chunk)
            except BrokenPipeError:  # the output's reader went: main stops quietly
                raise
            except OSError as exc:  # a file that cannot be read (/proc/self/mem, a bad disk)
                raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from None
        else:
            try:
                check_url(args.source)
                port = open_port(args.source, args.baud)
            except (PortError, OSError, ValueError) as exc:  # SerialException is an OSError
                raise UsageError(f"cannot open {args.source}: {exc}") from None
            deadline = None if args.seconds is None else time.monotonic() + args.seconds
            decoded = 0
            with port:
                while (args.count is None or decoded < args.count) and (
                    deadline is None or time.monotonic() < deadline
                ):
                    try:
                        data = read_chunk(port)
                    except OSError as exc:
                        print(f"demolition-console: link lost: {exc}", file=sys.stderr)
                        break
                    decoded += emit(data, time.monotonic())
    except KeyboardInterrupt:
        pass
    print(
        json.dumps(report.summary_record(parser.counters))
        if args.json
        else report.summary_line(parser.counters)
    )
    return EXIT_OK if parser.counters.frames else EXIT_UNREACHABLE


def _run_locate(args: argparse.Namespace) -> int:
    from console.camera import report
    from console.camera.intrinsics import load_intrinsics
    from console.camera.locator import AttachmentLocator
    from console.config import attachment_names, load_tracking

    robot = _load(DEFAULT_ATTACHMENT)[0]
    try:
        attachments = [load_attachment(name) for name in attachment_names()]
        locator = AttachmentLocator(
            robot, attachments, load_intrinsics(), load_tracking(), stream=False
        )
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    located = 0
    for path in args.images:
        image = _read_image(path)
        if image is None:
            record = report.image_record(
                path, None, locator.registry, error="cannot read this file as an image"
            )
        else:
            record = report.image_record(path, locator.look(image), locator.registry)
            located += record["tee_in_hitch"] is not None
        print(json.dumps(record) if args.json else "\n".join(report.image_lines(record)))
    return EXIT_OK if located == len(args.images) else EXIT_UNREACHABLE


def _read_image(path: str):
    import cv2
    import numpy as np

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except (OSError, ValueError):  # missing, a folder, unreadable
        return None
    if data.size == 0:  # empty, or /dev/null: imdecode asserts on an empty buffer
        return None
    try:  # imdecode: no OpenCV warning on stderr for a file that is not an image
        return cv2.imdecode(data, cv2.IMREAD_COLOR)
    except cv2.error:
        return None


def _run_calibrate(args: argparse.Namespace) -> int:
    from console.camera.calibration import CalibrationError, calibrate
    from console.camera.intrinsics import intrinsics_toml
    from console.config import assets_dir

    images = []
    for path in args.images:
        image = _read_image(path)
        if image is None:
            raise UsageError(f"cannot read {path} as an image")
        images.append(image)
    try:
        result = calibrate(images)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    camera = result.intrinsics
    out = args.out or assets_dir() / "camera.toml"
    text = intrinsics_toml(camera, f"`demolition-console calibrate` from {result.views_used} views")
    try:
        out.write_text(text)
    except OSError as exc:
        raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(
        f"{result.views_used} of {len(images)} views used "
        f"(corners: {list(result.corners_per_view)})"
    )
    print(
        f"fx {camera.fx_px:.2f} fy {camera.fy_px:.2f} "
        f"cx {camera.cx_px:.2f} cy {camera.cy_px:.2f} px, "
        f"distortion {[round(v, 5) for v in camera.distortion_coefficients]}"
    )
    print(f"RMS reprojection error {camera.rms_reprojection_px:.3f} px; written to {out}")
    return EXIT_OK


def _run_until(seconds: float | None, failed: threading.Event | None = None) -> None:
    """Wait for Ctrl-C, for ``seconds`` if given, or for ``failed`` to be set."""
    deadline = None if seconds is None else time.monotonic() + seconds
    failed = failed or threading.Event()
    try:
        while deadline is None or time.monotonic() < deadline:
            if failed.wait(0.2):
                return
    except KeyboardInterrupt:
        pass


def _run_simulate(args: argparse.Namespace) -> int:
    from console.recording.simulate import simulate

    try:
        summary = simulate(args.out, seed=args.seed)
    except OSError as exc:
        raise UsageError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    counters = summary["counters"]
    print(
        f"wrote {args.out}: {summary['seconds']:.0f} s, {summary['serial_frames']} sensor frames "
        f"({counters.corrupt} corrupt, {counters.dropped} dropped), "
        f"{summary['images']} camera images, "
        f"{summary['attachment_poses']} attachment poses, {summary['bytes'] / 1e6:.1f} MB"
    )
    return EXIT_OK


def _run_record(args: argparse.Namespace) -> int:
    from console import __version__
    from console.camera.intrinsics import load_intrinsics
    from console.camera.sources import CaptureSource
    from console.config import attachment_names, load_calibration, load_tracking
    from console.core.sensing import JointEstimator
    from console.description.build import ROBOT_URDF, repo_root
    from console.recording.recorder import Recorder
    from console.recording.session import SessionWriter, SplitSessionWriter
    from console.sensors.reader import PortError, check_url

    robot = _load(DEFAULT_ATTACHMENT)[0]
    try:
        check_url(args.serial)
        attachments = [load_attachment(name) for name in attachment_names()]
        estimator = JointEstimator(robot, load_calibration(robot))
        intrinsics, tracking = load_intrinsics(), load_tracking()
        session = {
            "robot": robot.name,
            "attachment": "",
            "urdf": (repo_root() / ROBOT_URDF).read_bytes(),
            "extra_metadata": {
                "software": f"demolition-console {__version__}",
                "simulated": "false",
            },
        }
        writer = (
            SessionWriter(args.out, **session)
            if args.split_minutes is None
            else SplitSessionWriter(args.out, args.split_minutes * 60.0, time.time_ns(), **session)
        )
    except (ConfigError, PortError) as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    camera = CaptureSource(int(args.camera) if args.camera.isdigit() else args.camera).start()
    recorder = Recorder(
        writer,
        args.serial,
        camera,
        robot=robot,
        estimator=estimator,
        attachments=attachments,
        intrinsics=intrinsics,
        tracking=tracking,
        baudrate=args.baud,
    ).start()
    print(f"recording to {writer.path}; Ctrl-C to stop", flush=True)
    try:
        _run_until(args.seconds, recorder.failed)
    finally:
        recorder.stop()  # writes the summary and index: the file is complete
        camera.stop()
    health = recorder.reader.health()
    files = getattr(writer, "paths", [writer.path])
    print(
        f"stopped: {health.counters.frames} sensor frames, {recorder.images} camera images "
        f"({recorder.images_missed} missed), {recorder.poses} attachment poses in "
        f"{len(files)} file{'s' if len(files) != 1 else ''}; link {health}; "
        f"camera {camera.health()}"
    )
    if recorder.failure is not None:
        print(
            f"demolition-console: error: recording stopped early: cannot write {writer.path}: "
            f"{recorder.failure.strerror or recorder.failure}; what was written reads as a file "
            "cut off",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return EXIT_OK


def _console_configs() -> ConsoleConfigs:
    """What demo and serve read from assets/, or a UsageError naming the bad value."""
    from console.config import load_console_configs

    try:
        return load_console_configs()
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def _log_to_stderr(level: str) -> None:
    """Link, camera and report events as log lines on stderr (the panel shows the same as
    states), at ``level`` and above."""
    import logging

    logging.basicConfig(
        level=level.upper(),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    # the web server's connection lines only when asked for everything
    logging.getLogger("websockets").setLevel(logging.DEBUG if level == "debug" else logging.WARNING)


def _open_server(
    args: argparse.Namespace, what: str, stack: contextlib.ExitStack, configs: ConsoleConfigs
) -> tuple[viser.ViserServer, Station, FoxgloveBridge | None]:
    """The web server first (and the Foxglove bridge, if asked for), and its URL and the
    operator code printed: the browser loads the page while the console starts."""
    import viser

    from console.station import (
        TOKEN_ENV,
        Access,
        Station,
        needs_token,
        new_operator_code,
        new_token,
    )
    from console.view.viser_private import (
        ViserVersionError,
        check_viser_version,
        guard_connections,
        refusing_handshakes,
    )

    try:
        check_viser_version()
    except ViserVersionError as exc:
        raise UsageError(str(exc)) from None
    check_listen_address(args.host, args.port)
    token = (
        args.token or os.environ.get(TOKEN_ENV) or (new_token() if needs_token(args.host) else None)
    )
    try:
        access = None if token is None else Access(token)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        # a page without the token is refused at its websocket's handshake (HTTP 403)
        with refusing_handshakes(None if access is None else access.allows):
            server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    except OSError as exc:
        raise UsageError(
            f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}"
        ) from None
    stack.callback(server.stop)
    if server.get_port() != args.port:  # taken between the check and the server: viser moved on
        raise UsageError(f"cannot listen on {args.host}:{args.port}: port {args.port} is in use")
    if access is not None:  # before the first page can connect: nothing goes to one without it
        guard_connections(server, access.allows)
    bridge = _open_bridge(args, configs, access, stack)
    station = Station(args.operator_code or new_operator_code())
    host = socket.gethostname() if args.host in ("0.0.0.0", "::", "") else args.host
    url = f"http://{host}:{args.port}/" if access is None else access.page_url(host, args.port)
    print(f"demolition console ({what}): open {url}", flush=True)
    print(
        f"operator code {station.operator_code}: a page takes control with it (the first page "
        "from this machine is the operator without it)",
        flush=True,
    )
    if bridge is not None:
        path = "/" if access is None else access.websocket_path
        print(f"Foxglove: open ws://{host}:{args.foxglove_port}{path}", flush=True)
    return server, station, bridge


def _open_bridge(
    args: argparse.Namespace,
    configs: ConsoleConfigs,
    access: Access | None,
    stack: contextlib.ExitStack,
) -> FoxgloveBridge | None:
    """The live Foxglove bridge on ``--foxglove-port`` (None without it), where the page
    listens and with its access rule."""
    if args.foxglove_port is None:
        return None
    from console.foxglove_bridge import FoxgloveBridge

    if args.foxglove_port == args.port:
        raise UsageError(f"--foxglove-port must differ from --port ({args.port})")
    check_listen_address(args.host, args.foxglove_port)
    bridge = FoxgloveBridge(
        configs, args.host, args.foxglove_port, None if access is None else access.allows
    )
    try:
        bridge.start()
    except OSError as exc:
        raise UsageError(str(exc)) from None
    stack.callback(bridge.stop)
    return bridge


def _camera_worker(stack: contextlib.ExitStack) -> CameraWorker:
    """The camera's worker process, spawned first: its imports run while the console starts."""
    from console.assembly import start_camera_worker

    worker = start_camera_worker()
    stack.callback(worker.stop)
    return worker


def _run_console(
    args: argparse.Namespace,
    stack: contextlib.ExitStack,
    server: viser.ViserServer,
    worker: CameraWorker,
    sensors: SensorSource,
    camera: CameraSource,
    intrinsics: CameraIntrinsics,
    configs: ConsoleConfigs,
    station: Station,
    source: str,
    replay: Replay | None = None,
    publisher: TickPublisher | None = None,
    remote: Remote | None = None,
    attach: Callable[[ConsoleApp], None] | None = None,
    timing_reports: bool = True,
) -> None:
    """Serve the console on a sensor source and a camera until Ctrl-C or ``--seconds``; a
    replay is the session's clock and has its controls in the panel; each tick also goes to
    ``publisher``; ``attach(app)`` runs once the app is built, before it starts (a trainer's
    hold on it); ``timing_reports`` False: no change's timing report (training writes its
    own)."""
    from console.app import tune_process_for_ticks
    from console.assembly import build_console
    from console.reports import default_report_dir

    app = build_console(
        server,
        configs,
        sensors,
        camera,
        intrinsics,
        worker=worker,
        clock=replay,
        playback=replay,
        report_dir=(args.report_dir or default_report_dir()) if timing_reports else None,
        report_source=source,
        station=station,
        publisher=publisher,
        remote=remote,
    )
    if attach is not None:
        attach(app)
    tune_process_for_ticks()
    app.start()
    # the last in, the first out: before the worker, the reader and the server
    stack.callback(app.stop)
    _run_until(args.seconds)


def _run_demo(args: argparse.Namespace) -> int:
    import tempfile

    from console.recording.replay import SPEEDS, Replay
    from console.recording.simulate import demo_path
    from console.reports import replay_source
    from console.sensors.reader import SerialReader

    path = args.recording or demo_path()
    low, high, _ = SPEEDS
    if not low <= args.speed <= high:  # the speeds the replay's controls offer
        raise UsageError(f"--speed must be from {low:g} to {high:g}, not {args.speed:g}")
    with contextlib.ExitStack() as stack:  # whatever was started is stopped, on every way out
        folder = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        # the file's index, before the server: no URL printed for a wrong file; the payloads
        # are read as the replay plays them
        recording = _recording_to_play(path, folder)
        index, intrinsics = _open_recording(recording)
        worker = _camera_worker(stack)
        configs = _console_configs()
        server, station, bridge = _open_server(args, f"demo of {path.name}", stack, configs)
        replay = Replay(
            recording, folder / "ttyREPLAY", speed=args.speed, loop=True, index=index
        ).start()
        stack.callback(replay.stop)
        reader = SerialReader(replay.serial_url, configs.estimator, clock=replay.running_s).start()
        stack.callback(reader.stop)
        _run_console(
            args,
            stack,
            server,
            worker,
            reader,
            replay.camera,
            intrinsics,
            configs,
            station,
            replay_source(path),
            replay=replay,
            publisher=bridge,
        )
    return EXIT_OK


def _recording_to_play(path: Path, folder: Path) -> Path:
    """``path``, or, where it is a ROS 2 bag (a folder, .mcap or .db3), the console recording
    it is imported to in ``folder`` (assets/ros2_mapping.toml maps its topics and joints)."""
    from console.recording.bag_kind import is_ros2_bag

    if not is_ros2_bag(path):
        return path
    from console.recording.ros2_import import import_ros2_bag, load_ros2_mapping

    out = folder / f"{path.stem}.mcap"
    log.info("importing the ROS 2 bag %s", path)
    try:
        counts = import_ros2_bag(path, out, load_ros2_mapping())
    except ValueError as exc:  # ConfigError (the mapping) is a ValueError too
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot import {path}: {exc.strerror or exc}") from None
    log.info(
        "ROS 2 bag %s: %d sensor frames, %d images, skipped %s",
        path,
        counts["frames"],
        counts["images"],
        counts["skipped"] or "none",
    )
    return out


def _open_recording(path: Path) -> tuple[RecordingIndex, CameraIntrinsics]:
    """The index of a recording to replay and its camera's intrinsics, or a UsageError saying
    why it cannot be replayed; a file cut off is said in the log (and the panel)."""
    import logging

    from console.recording.index import RecordingError, open_index
    from console.recording.session import recording_intrinsics, recording_problem
    from console.view.session_time import clock_text

    if not path.is_file():
        raise UsageError(f"no recording at {path}")
    problem = recording_problem(path)
    if problem is not None:
        raise UsageError(problem)
    try:
        index = open_index(path)
        intrinsics = recording_intrinsics(index)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (IndexError, KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{path} holds no usable camera calibration ({exc!r})") from None
    if intrinsics is None:
        raise UsageError(f"{path} holds no camera calibration")
    if index.cut is not None:
        cut = index.cut
        last = (cut.last_message_ns or index.start_ns) - index.start_ns
        logging.getLogger("console.recording").warning(
            "%s was cut off (the recorder never finished it): it plays up to %s; "
            "readable to byte %d of %d",
            path,
            clock_text(last / 1e9),
            cut.at_byte,
            cut.size_bytes,
        )
    return index, intrinsics


def _run_train(args: argparse.Namespace) -> int:
    import tempfile

    from console.app import Publishers
    from console.reports import default_report_dir
    from console.sensors.reader import SerialReader
    from console.training.attempt import RecordingTap
    from console.training.gamepad import load_gamepad_config, open_gamepad
    from console.training.levers import LeverBoard
    from console.training.live import SimulatedRobot, training_intrinsics
    from console.training.scenarios import drawn_scenario, load_scenarios
    from console.training.trainer import AttemptSettings, Trainer
    from console.view.lever_controls import TrainingHooks, remote_for

    configs = _console_configs()
    try:
        scenarios = load_scenarios(attachments=tuple(configs.attachments))
        gamepad_config = load_gamepad_config() if args.gamepad == "auto" else None
        intrinsics = training_intrinsics()  # the rendered camera's resolution (training.toml)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if args.scenario == "drawn":
        scenario = drawn_scenario(args.seed, args.attachment)
    elif args.scenario in scenarios:
        scenario = scenarios[args.scenario]
    else:
        names = ", ".join([*scenarios, "drawn"])
        raise UsageError(f"--scenario must be one of {names}, not {args.scenario!r}")
    report_dir = args.report_dir or default_report_dir()
    for folder, what in (
        (args.record_dir, "record the attempt"),
        (report_dir, "write the attempt's report"),
    ):
        # a folder it cannot write in is said before the page is served
        if folder is not None and not _writable_folder(folder):
            raise UsageError(f"cannot {what} in {folder}: not a folder this user can write in")
    with contextlib.ExitStack() as stack:  # whatever was started is stopped, on every way out
        folder = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        robot = SimulatedRobot(scenario, folder / "ttySIMULATED", seed=args.seed)
        board = LeverBoard()
        tap = RecordingTap()
        worker = _camera_worker(stack)
        server, station, bridge = _open_server(args, f"training: {scenario.name}", stack, configs)
        try:
            robot.start()
        except RuntimeError as exc:
            raise UsageError(str(exc)) from None
        stack.callback(robot.stop)
        robot.follow(board)
        gamepad = open_gamepad(board, gamepad_config) if gamepad_config is not None else None
        if gamepad is not None:
            stack.callback(gamepad.stop)
        reader = SerialReader(
            str(robot.link), configs.estimator, on_bytes=tap.on_bytes, on_reading=tap.on_reading
        ).start()
        stack.callback(reader.stop)
        console: dict = {}  # the app, once built: the trainer's orders go to it

        def record(settings: AttemptSettings, number: int):
            recording = _attempt_recording(
                args, configs, scenario, intrinsics, robot.camera, board, settings, number
            )
            tap.current = recording
            return recording

        trainer = Trainer(
            robot,
            scenario=scenario.name,
            seed=args.seed,
            settings=AttemptSettings(args.trainee, args.guidance == "on", args.time_limit),
            report_dir=report_dir,
            paper_times_s=configs.paper_times_s,
            stop_levers=board.stop_all,
            new_change=lambda: console["app"].request_new_change(),
            changes=lambda: console["app"].changes,
            show_guidance=lambda shown: console["app"].view.show_guidance(shown),
            recorder=record,
        )

        def attach(app) -> None:
            console["app"] = app
            app.view.training_status = lambda: _training_text(trainer, gamepad)
            trainer.start_attempt()
            stack.callback(trainer.stop)  # before the app stops: the last attempt's report

        hooks = TrainingHooks(
            next_settings=lambda: (
                trainer.next_settings.trainee,
                trainer.next_settings.guidance,
                trainer.next_settings.time_limit_s,
            ),
            start_attempt=lambda trainee, guidance, limit_s: trainer.start_attempt(
                AttemptSettings(trainee, guidance, limit_s)
            ),
        )
        log.info("training: %s (%s)", scenario.name, scenario.description or scenario.attachment)
        _run_console(
            args,
            stack,
            server,
            worker,
            reader,
            robot.camera,
            intrinsics,
            configs,
            station,
            f"training: {scenario.name}",
            publisher=Publishers(bridge, trainer),
            remote=remote_for(configs.robot.controls, board, hooks),
            attach=attach,
            timing_reports=False,
        )
    return EXIT_OK


def _training_text(trainer, gamepad) -> str | None:
    status = trainer.status()
    if status is None:
        return None
    controller = "" if gamepad is None else f"\n\n{gamepad.state}"
    return status.text() + controller


def _writable_folder(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return folder.is_dir() and os.access(folder, os.W_OK | os.X_OK)


def _attempt_recording(args, configs, scenario, intrinsics, camera, board, settings, number):
    """Attempt ``number``'s recording in ``--record-dir``, started (None without the option, or
    when its file cannot be made: the attempt goes on unrecorded, and the log says so)."""
    if args.record_dir is None:
        return None
    from console.description.build import ROBOT_URDF, repo_root
    from console.training.attempt import AttemptRecording, attempt_path

    path = attempt_path(args.record_dir, scenario.name, settings.trainee, time.time_ns(), number)
    try:
        return AttemptRecording(
            path,
            robot=configs.robot.name,
            attachment=scenario.attachment,
            urdf=(repo_root() / ROBOT_URDF).read_bytes(),
            intrinsics=intrinsics,
            camera=camera,
            board=board,
            metadata={
                "trainee": settings.trainee,
                "scenario": scenario.name,
                "scenario_description": scenario.description,
                "seed": str(args.seed),
                "guidance": "on" if settings.guidance else "off",
                "attempt": str(number),
            },
        ).start()
    except OSError as exc:
        log.error(
            "cannot record attempt %d in %s: %s", number, args.record_dir, exc.strerror or exc
        )
        return None


def _run_training_summary(args: argparse.Namespace) -> int:
    from console.reports import markdown_table
    from console.training.report import (
        load_attempt_reports,
        plot_summary,
        summarize,
        summary_rows,
    )

    if not args.folder.is_dir():
        raise UsageError(f"not a folder: {args.folder}")
    reports, problems = load_attempt_reports(args.folder)
    for problem in problems:
        log.warning("%s", problem)
    if not reports:
        raise UsageError(f"no training attempt reports in {args.folder}")
    configs = _console_configs()
    summary = summarize(reports)
    if args.plot is not None:
        try:
            plot_summary(summary, configs.paper_times_s, args.plot)
        except (OSError, ValueError) as exc:
            raise UsageError(f"cannot write the plot {args.plot}: {exc}") from None
    if args.json:
        data = {
            "attempts": [r.to_json() for r in reports],
            "summary": {
                ("guidance_on" if g else "guidance_off"): {
                    "attempts": s.attempts,
                    "completed": s.completed,
                    "collisions_per_attempt": s.collisions_per_attempt,
                    "stages": {
                        stage: {
                            "n": st.n,
                            "mean_s": None if st.n == 0 else st.mean_s,
                            "sd_s": None if st.n == 0 else st.sd_s,
                            "min_s": None if st.n == 0 else st.min_s,
                            "max_s": None if st.n == 0 else st.max_s,
                        }
                        for stage, st in s.stages.items()
                    },
                }
                for g, s in summary.items()
            },
            "paper_table3_s": configs.paper_times_s,
        }
        print(json.dumps(data, indent=2))
        return EXIT_OK
    print(f"{len(reports)} attempts in {args.folder}")
    print(markdown_table(summary_rows(summary, configs.paper_times_s)))
    if args.plot is not None:
        print(f"plot: {args.plot}")
    return EXIT_OK


def _run_serve(args: argparse.Namespace) -> int:
    from console.camera.intrinsics import load_intrinsics
    from console.camera.sources import CaptureSource
    from console.reports import live_source
    from console.sensors.reader import PortError, SerialReader

    configs = _console_configs()
    try:
        intrinsics = load_intrinsics(args.intrinsics)
        reader = SerialReader(args.serial, configs.estimator, baudrate=args.baud)
    except (ConfigError, PortError) as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot read {args.intrinsics}: {exc.strerror or exc}") from None
    with contextlib.ExitStack() as stack:  # whatever was started is stopped, on every way out
        worker = _camera_worker(stack)
        server, station, bridge = _open_server(
            args, f"live: {args.serial}, camera {args.camera}", stack, configs
        )
        # the console only reads: the reader never writes to the port, the camera is only captured
        reader.start()
        stack.callback(reader.stop)
        camera = CaptureSource(int(args.camera) if args.camera.isdigit() else args.camera).start()
        stack.callback(camera.stop)
        source = live_source(args.serial, args.camera)
        _run_console(
            args,
            stack,
            server,
            worker,
            reader,
            camera,
            intrinsics,
            configs,
            station,
            source,
            publisher=bridge,
        )
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
        level = args.log_level or ("info" if args.command in CHATTY else "warning")
        _log_to_stderr(level)
        return args.run(args)
    except UsageError as exc:
        print(f"demolition-console: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader went (`decode ... | head -1`): stop quietly, as Unix tools do; the rest of
        # the output goes nowhere instead of raising again at exit (Python's documented recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
