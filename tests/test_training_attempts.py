"""Training attempts (issue 19): the scripted trainee's reading and levers, the attempt's lifecycle
and report, and the summary against the paper's Table 3 with its plot."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

from console.config import load_console_configs, load_robot
from console.core.stages import Stage
from console.training.machine import Function
from console.training.report import (
    AttemptReport,
    Outcome,
    load_attempt_reports,
    plot_summary,
    summarize,
    summary_rows,
    write_attempt_report,
)
from console.training.trainee import (
    ReadMove,
    ScriptedTrainee,
    TraineeStyle,
    base_levers,
    read_moves,
    trainee_levers,
)
from console.training.trainer import LOCK_GRACE_S, AttemptSettings, Trainer

PAGE_TEXT = """Drive the robot into the white wireframe
boom up 4.1° ● near
◀ down
target
up ▶
fore arm in 12.0° ✔ on target
drive back 340 mm
turn left 3.0°
shift right 0 mm ✔ on target

Base forward -340 mm, sideways -0 mm, yaw 3.0 °
"""


def test_the_trainee_reads_the_moves_as_the_page_words_them():
    controls = load_robot().controls
    moves = {m.axis: m for m in read_moves(PAGE_TEXT, controls)}
    assert set(moves) == {"theta2", "theta4", "forward", "yaw", "sideways"}
    assert moves["theta2"].signed == pytest.approx(math.radians(4.1))
    assert not moves["theta2"].on_target
    assert (
        moves["theta4"].signed == pytest.approx(-math.radians(12.0)) and moves["theta4"].on_target
    )
    assert moves["forward"].signed == pytest.approx(-0.34)
    assert moves["yaw"].signed == pytest.approx(math.radians(3.0))
    assert moves["sideways"].signed == 0.0 and moves["sideways"].on_target
    assert read_moves("no numbers: the attachment is not in view", controls) == ()


def test_the_trainees_levers_follow_the_signs_and_stop_on_target():
    levers = trainee_levers(
        [
            ReadMove("theta2", math.radians(30.0), False),  # far: full
            ReadMove("theta3", -math.radians(1.0), False),  # close: slow, the way it goes
            ReadMove("theta5", math.radians(2.0), True),  # on target: still
        ]
    )
    assert levers[Function.BOOM] == 1.0
    assert -0.2 < levers[Function.ARM] < 0.0
    assert levers[Function.TOOL] == 0.0 and levers[Function.LOCK] == 0.0
    assert trainee_levers([]) == dict.fromkeys(Function, 0.0)  # nothing read: nothing moves
    assert (
        max(abs(v) for v in trainee_levers([ReadMove("theta4", 1.0, False)], most=0.15).values())
        == 0.15
    )


def test_the_base_turns_to_the_parking_place_then_drives_then_turns_to_its_heading():
    style = TraineeStyle()
    # straight ahead: both tracks forward
    ahead = base_levers(1.0, 0.0, 0.0, style)
    assert ahead[Function.TRACK_LEFT] == ahead[Function.TRACK_RIGHT] == style.drive_most
    # far off to the left: turn left in place first (left track back, right forward)
    left = base_levers(1.0, 1.0, 0.0, style)
    assert left[Function.TRACK_LEFT] < 0 < left[Function.TRACK_RIGHT]
    # far, a few degrees off: driven through, steered (the right track faster), not turned on
    through = base_levers(1.5, 0.1, 0.0, style)
    assert 0 < through[Function.TRACK_LEFT] < through[Function.TRACK_RIGHT]
    # behind: reverse
    behind = base_levers(-0.5, 0.0, 0.0, style)
    assert behind[Function.TRACK_LEFT] < 0 and behind[Function.TRACK_RIGHT] < 0
    # there, turned: turn right in place to its heading
    there = base_levers(0.0, 0.0, -math.radians(5.0), style)
    assert there[Function.TRACK_LEFT] > 0 > there[Function.TRACK_RIGHT]
    assert base_levers(0.01, 0.0, 0.0, style) == {
        Function.TRACK_LEFT: 0.0,
        Function.TRACK_RIGHT: 0.0,
    }


def test_near_the_parking_place_the_trainee_steps_stops_and_looks():
    """Within step_within_m it holds the tracks for a share of what is left (the camera's
    numbers come late: a lever held until they say "there" drives past), lets go when due,
    and steps again only once two looks after the stop agree."""
    speeds = dict.fromkeys(Function, math.radians(20.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0, track_speed_m_s=0.7, track_gauge_m=0.95)
    style = trainee.style

    def base(forward_m: float, yaw_rad: float = 0.0):
        return [
            ReadMove("forward", forward_m, False),
            ReadMove("sideways", 0.0, False),
            ReadMove("yaw", yaw_rad, False),
        ]

    def tracks(levers) -> tuple[float, float]:
        return levers[Function.TRACK_LEFT], levers[Function.TRACK_RIGHT]

    # still, it looks first: nothing moves until two looks settle_after_s after the stop agree
    assert tracks(trainee.levers("initialization", base(0.2), 0.0)) == (0.0, 0.0)
    assert tracks(trainee.levers("initialization", base(0.2), 0.7)) == (0.0, 0.0)
    step = trainee.levers("initialization", base(0.2), 1.4)
    left, right = tracks(step)
    assert left == right > 0.0  # forward, straight
    # held for step_share of the 0.2 m at that lever's track speed
    hold_s = style.step_share * 0.2 / (left * 0.7)
    assert trainee.due_s == pytest.approx(1.4 + hold_s)
    # the numbers it reads meanwhile (late) do not change the step
    assert trainee.levers("initialization", base(0.19), 1.6) == step
    assert tracks(trainee.levers("initialization", base(0.15), 1.4 + hold_s)) == (0.0, 0.0)
    # looks: one too soon after the stop (the camera's lag), then ones that differ (the image
    # catching up; it reads the base as the median of its last three readings), then two alike
    at = 1.4 + hold_s
    for dt_s, forward_m in ((0.2, 0.12), (0.7, 0.07), (1.4, 0.06), (2.1, 0.06)):
        assert tracks(trainee.levers("initialization", base(forward_m), at + dt_s)) == (0, 0)
    small = trainee.levers("initialization", base(0.06), at + 2.8)
    assert tracks(small)[0] == tracks(small)[1] == pytest.approx(style.least)
    assert trainee.due_s == pytest.approx(
        at + 2.8 + max(style.step_least_s, style.step_share * 0.06 / (style.least * 0.7))
    )

    # parked but turned: a turn in place, for step_share of the heading at the spin's rate
    turner = ScriptedTrainee(speeds, lock_travel_s=1.0, track_speed_m_s=0.7, track_gauge_m=0.95)
    yaw = math.radians(3.0)
    for t in (0.0, 0.7, 1.4):
        turn = turner.levers("initialization", base(0.01, yaw), t)
    left, right = tracks(turn)
    assert left == -right and right > 0.0  # turning left, toward the heading
    spin_rad_s = (right - left) * 0.7 / 0.95
    assert turner.due_s == pytest.approx(
        1.4 + max(style.step_least_s, style.step_share * yaw / spin_rad_s)
    )

    # a step's end is the stage's own: in another stage nothing is due
    turner.levers("range alignment", [ReadMove("theta4", 0.3, False)], 1.5)
    assert turner.due_s is None

    # far off it drives on as trainee_levers says, without steps
    far = ScriptedTrainee(speeds, lock_travel_s=1.0)
    driving = far.levers("initialization", base(2.0), 0.0)
    assert driving == trainee_levers(base(2.0), style, most=style.arm_most)
    assert tracks(driving)[0] > 0.0 and far.due_s is None


def test_without_numbers_in_angle_alignment_the_trainee_finishes_the_turn_then_locks():
    speeds = dict.fromkeys(Function, math.radians(25.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0, feather=0.2)
    turn = ReadMove("theta4", math.radians(2.0), False)  # slow zone: half the feather, 2.5 deg/s
    # in steps: two looks, then the fore arm for first_turn_share of the 2 degrees (how fast a
    # step closes the angle is not known yet)
    for t in (0.0, 0.7):
        assert trainee.levers("angle alignment", [turn], t)[Function.FORE_ARM] == 0.0
    step = trainee.levers("angle alignment", [turn], 1.4)
    assert step[Function.FORE_ARM] == pytest.approx(0.1)
    assert trainee.due_s == pytest.approx(1.4 + trainee.style.first_turn_share * 2.0 / 2.5)
    blind = trainee.levers("angle alignment", [], 1.5)  # the tag left the camera: the step goes on
    assert blind[Function.FORE_ARM] == pytest.approx(0.1) and blind[Function.LOCK] == 0.0
    # then the rest of the turn blind: 2 deg at 2.5 deg/s from the reading at 1.4 s, done at 2.2 s
    assert trainee.levers("angle alignment", [], 2.1)[Function.FORE_ARM] == pytest.approx(0.1)
    closing = trainee.levers("angle alignment", [], 2.3)
    assert closing[Function.FORE_ARM] == 0.0 and closing[Function.LOCK] == 1.0
    # the pin refused (still angle alignment after its travel): open, step back, close again
    opening = trainee.levers("angle alignment", [], 3.9)
    assert opening[Function.LOCK] == -1.0
    back = trainee.levers("angle alignment", [], 5.3)
    assert back[Function.FORE_ARM] < 0.0
    assert trainee.levers("done", [], 10.0)[Function.LOCK] == 1.0


def test_in_angle_alignment_the_trainee_learns_how_fast_a_step_closes_the_angle():
    """The lifted attachment turns the other way as the fore arm turns: the angle closes faster
    than the fore arm's speed says. The first step is a careful share of the angle; the next
    holds the lever for step_share of what is left at the rate the first closed it."""
    speeds = dict.fromkeys(Function, math.radians(25.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0, feather=0.2)
    style = trainee.style

    def read(deg: float) -> list[ReadMove]:
        return [ReadMove("theta4", math.radians(deg), False)]

    for t in (0.0, 0.7):
        trainee.levers("angle alignment", read(20.0), t)
    first = trainee.levers("angle alignment", read(20.0), 1.4)  # beyond slow_rad: lever 0.2
    assert first[Function.FORE_ARM] == pytest.approx(0.2)
    first_s = style.first_turn_share * 20.0 / 5.0  # at the fore arm's 5 deg/s at that lever
    assert trainee.due_s == pytest.approx(1.4 + first_s)
    # the step closed 15 degrees (2.5 times the fore arm's turn): 5 left, read after it stopped
    stopped_s = 1.4 + first_s
    assert not any(trainee.levers("angle alignment", read(5.0), stopped_s).values())
    for t in (stopped_s + 0.7, stopped_s + 1.4):
        second = trainee.levers("angle alignment", read(5.0), t)
    rate_deg_s = 0.1 * 15.0 / (first_s * 0.2)  # the slow zone's lever 0.1 at the learned rate
    assert second[Function.FORE_ARM] == pytest.approx(0.1)
    assert trainee.due_s == pytest.approx(stopped_s + 1.4 + style.step_share * 5.0 / rate_deg_s)


def test_a_refused_pin_is_opened_and_tried_again():
    """The numbers say aligned and the pin is refused: open, turn back a little, close again;
    a pin the page says is refused before docking (closed on nothing) is opened."""
    speeds = dict.fromkeys(Function, math.radians(25.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0, feather=0.2)
    aligned = ReadMove("theta4", math.radians(0.5), True)
    assert trainee.levers("angle alignment", [aligned], 0.0)[Function.LOCK] == 1.0
    # refused: the cycle begins (it closed), then opens
    trainee.levers("angle alignment", [aligned], 0.1, lock_refused=True)
    assert trainee.levers("angle alignment", [aligned], 0.2)[Function.LOCK] == -1.0
    # open (its travel), then a little back, then closed again, the page's pin no longer refused
    back = trainee.levers("angle alignment", [aligned], 1.6)
    assert back[Function.FORE_ARM] < 0.0 and back[Function.LOCK] == 0.0
    closing = trainee.levers("angle alignment", [aligned], 5.0)
    assert closing[Function.LOCK] == 1.0 and closing[Function.FORE_ARM] == 0.0
    # before docking, a refused pin is opened whatever else it does
    fresh = ScriptedTrainee(speeds, lock_travel_s=1.0)
    far = [ReadMove("forward", 2.0, False)]
    assert fresh.levers("initialization", far, 0.0, lock_refused=True)[Function.LOCK] == -1.0
    assert fresh.levers("initialization", far, 0.1)[Function.LOCK] == 0.0


def _report(guidance: bool, outcome: Outcome, times: tuple[float, ...], n: int) -> AttemptReport:
    stages = ("initialization", "preparation", "range alignment", "angle alignment")
    return AttemptReport(
        trainee=f"T{n}",
        scenario="easy",
        guidance=guidance,
        seed=1,
        started_utc=f"2026-12-17T05:0{n}:00Z",
        outcome=outcome,
        duration_s=sum(times),
        time_limit_s=300.0,
        stage_times_s=dict(zip(stages, times)),
        reached="done" if outcome is Outcome.COMPLETED else "preparation",
        collisions=n % 2,
        locked=outcome is Outcome.COMPLETED,
        attempt=n,
    )


@pytest.fixture
def attempts(tmp_path) -> Path:
    paper = load_console_configs().paper_times_s
    reports = [
        _report(True, Outcome.COMPLETED, (50, 60, 5, 5), 1),
        _report(True, Outcome.COMPLETED, (70, 80, 7, 3), 2),
        _report(False, Outcome.COMPLETED, (100, 120, 10, 10), 3),
        _report(False, Outcome.TIMED_OUT, (150, 150, 0, 0), 4),
    ]
    for report in reports:
        write_attempt_report(tmp_path, report, paper)
    (tmp_path / "training_attempt_broken.json").write_text("{not json", encoding="utf-8")
    return tmp_path


def test_the_summary_gives_each_stages_mean_and_spread_by_guidance(attempts):
    reports, problems = load_attempt_reports(attempts)
    assert len(reports) == 4 and len(problems) == 1 and "broken" in problems[0]
    summary = summarize(reports)
    on, off = summary[True], summary[False]
    assert (on.attempts, on.completed, off.attempts, off.completed) == (2, 2, 2, 1)
    assert on.stages["initialization"].mean_s == pytest.approx(60.0)
    assert on.stages["initialization"].sd_s == pytest.approx(math.sqrt(200.0))
    assert on.stages["total"].mean_s == pytest.approx(140.0)
    # the timed-out attempt is counted, not averaged
    assert off.stages["total"].n == 1 and off.stages["total"].mean_s == pytest.approx(240.0)
    rows = summary_rows(summary, load_console_configs().paper_times_s)
    assert rows[0][1].startswith("guidance off (1 of 2 done)")
    assert rows[-1][0] == "total" and rows[-1][-2:] == ["250 s", "135 s"]  # Table 3's totals
    markdown = (attempts / "training_attempt_20261217T050100Z_easy_T1_1.md").read_text()
    assert "guidance on" in markdown and "completed" in markdown


def test_the_plot_is_drawn(attempts, tmp_path):
    reports, _ = load_attempt_reports(attempts)
    path = tmp_path / "summary.png"
    plot_summary(summarize(reports), load_console_configs().paper_times_s, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "console", *args], capture_output=True, text=True, timeout=120
    )


def test_training_summary_prints_the_table_the_json_and_writes_the_plot(attempts, tmp_path):
    from viser_browser import SCREENSHOT_DIR

    plot = SCREENSHOT_DIR / "training_summary.png"
    done = _cli("training-summary", str(attempts), "--plot", str(plot))
    assert done.returncode == 0, done.stderr
    assert "4 attempts" in done.stdout and "| total |" in done.stdout
    assert "not an attempt report" in done.stderr  # the broken file is named, not fatal
    assert plot.stat().st_size > 20_000
    data = json.loads(_cli("training-summary", str(attempts), "--json").stdout)
    assert data["summary"]["guidance_on"]["completed"] == 2
    assert data["summary"]["guidance_off"]["stages"]["total"]["n"] == 1
    for bad, said in (
        ([str(tmp_path / "nothing")], "not a folder"),
        ([str(tmp_path / "nothing.txt"), "--plot", "x.txt"], "a plot is"),
    ):
        run = _cli("training-summary", *bad)
        assert run.returncode == 2 and said in run.stderr and "Traceback" not in run.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    run = _cli("training-summary", str(empty))
    assert run.returncode == 2 and "no training attempt reports" in run.stderr


@dataclass
class _Status:
    collisions: int = 0
    collision: str | None = None
    locked: bool = False
    lock_refused: bool = False
    dropped: int = 0


@dataclass
class _Robot:
    status: _Status = field(default_factory=_Status)
    resets: int = 0

    def reset(self) -> None:
        self.resets += 1


@dataclass
class _Snapshot:
    state: object


@dataclass
class _State:
    guidance: object


@dataclass
class _Guidance:
    stage: Stage
    stage_times_s: dict


def test_an_attempt_ends_completed_timed_out_or_abandoned_each_with_its_report(tmp_path):
    now = [0.0]
    robot = _Robot()
    changes = [0]
    shown: list[bool] = []
    stopped: list[int] = []
    trainer = Trainer(
        robot,
        scenario="easy",
        seed=3,
        settings=AttemptSettings("Ada", True, 60.0),
        report_dir=tmp_path,
        paper_times_s=load_console_configs().paper_times_s,
        stop_levers=lambda: stopped.append(1),
        new_change=lambda: None,  # asked for; the console's tick begins it later (below)
        changes=lambda: changes[0],
        show_guidance=shown.append,
        clock=lambda: now[0],
    )

    def tick(stage: Stage, times: dict) -> None:
        trainer.publish(_Snapshot(_State(_Guidance(stage, times))), None)

    # the console's last change said done before the reset: not this attempt's
    trainer.start_attempt()
    tick(Stage.DONE, {Stage.INITIALIZATION: 99.0})
    assert trainer.status().ended is None
    changes[0] += 1  # the reset came through
    now[0] = 10.0
    tick(Stage.PREPARATION, {Stage.INITIALIZATION: 8.0, Stage.PREPARATION: 2.0})
    robot.status = _Status(collisions=1, collision="the hydraulic coupling")
    assert "collision: the quick-hitch hits the hydraulic coupling" in trainer.status().text()
    # the console says done (the axes aligned): the attempt runs on until the lock pin is in
    now[0] = 28.0
    times = {Stage.INITIALIZATION: 8.0, Stage.PREPARATION: 12.0, "range alignment": 5.0}
    tick(Stage.DONE, times)
    assert trainer.status().ended is None
    now[0] = 30.0
    robot.status = _Status(collisions=1, locked=True)
    tick(Stage.DONE, times)
    status = trainer.status()
    assert status.ended is Outcome.COMPLETED and status.report is not None
    first = json.loads(status.report.read_text())
    assert first["outcome"] == "completed" and first["guidance"] is True and first["locked"]
    assert first["collisions"] == 1 and first["stage_times_s"]["preparation"] == 12.0
    assert first["duration_s"] == 30.0 and robot.resets == 1 and shown == [True]

    # guidance off, a shorter limit: timed out, the levers stopped
    trainer.start_attempt(AttemptSettings("Ada", False, 20.0))
    changes[0] += 1
    now[0] = 51.0
    tick(Stage.INITIALIZATION, {Stage.INITIALIZATION: 21.0})
    second = trainer.status()
    assert second.ended is Outcome.TIMED_OUT and shown[-1] is False
    data = json.loads(second.report.read_text())
    assert data["outcome"] == "timed out" and data["collisions"] == 0 and not data["guidance"]

    # done but the lock never closed: completed after the grace, and the report says unlocked
    robot.status = _Status()
    trainer.start_attempt(AttemptSettings("Ada", True, 60.0))
    changes[0] += 1
    now[0] = 60.0
    tick(Stage.DONE, times)
    now[0] = 60.0 + LOCK_GRACE_S
    tick(Stage.DONE, times)
    unlocked = json.loads(trainer.status().report.read_text())
    assert unlocked["outcome"] == "completed" and not unlocked["locked"]

    # a fourth, left for a fifth: abandoned; the session's end abandons the fifth
    trainer.start_attempt()
    changes[0] += 1
    tick(Stage.PREPARATION, {Stage.INITIALIZATION: 1.0})
    trainer.start_attempt()
    trainer.stop()
    outcomes = [json.loads(p.read_text())["outcome"] for p in trainer.reports]
    assert outcomes == ["completed", "timed out", "completed", "abandoned", "abandoned"]
    assert robot.resets == 5


def test_an_attempt_whose_change_begins_at_once_still_times_out(tmp_path):
    """The console's tick thread may begin the new change before start_attempt reads the count
    again (a loaded host): the attempt's ticks are still its own, and it ends at its limit."""
    now = [0.0]
    changes = [0]
    trainer = Trainer(
        _Robot(),
        scenario="easy",
        seed=3,
        settings=AttemptSettings("Ada", True, 45.0),
        report_dir=tmp_path,
        paper_times_s=load_console_configs().paper_times_s,
        stop_levers=lambda: None,
        # the reset comes through within the call, as the tick thread can do it
        new_change=lambda: changes.__setitem__(0, changes[0] + 1),
        changes=lambda: changes[0],
        show_guidance=lambda on: None,
        clock=lambda: now[0],
    )
    trainer.start_attempt()
    now[0] = 46.0
    trainer.publish(_Snapshot(_State(_Guidance(Stage.PREPARATION, {}))), None)
    status = trainer.status()
    assert status.ended is Outcome.TIMED_OUT and status.report is not None


def test_in_preparation_the_trainee_steps_the_arm_and_looks():
    """Every joint within step_within_rad: one step for all, held the time the longest takes at
    arm_most, each lever the share of its own move (in 5 % notches, rounded down), let go
    together, and the next step only once two looks after the stop agree; the arm's move waits
    for the boom's (joint 4 hangs on joint 3)."""
    speeds = dict.fromkeys(Function, math.radians(20.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0)
    style = trainee.style

    def read(boom_deg: float, tool_deg: float, arm_deg: float = 3.0) -> list[ReadMove]:
        return [
            ReadMove("theta2", math.radians(boom_deg), abs(boom_deg) < 0.5),
            ReadMove("theta3", math.radians(arm_deg), False),
            ReadMove("theta5", math.radians(tool_deg), False),
        ]

    for t in (0.0, 0.7):  # looks: the first too soon after it stood still
        assert not any(trainee.levers("preparation", read(-2.0, 1.0), t).values())
    step = trainee.levers("preparation", read(-2.0, 1.0), 1.4)
    boom, tool = step[Function.BOOM], step[Function.TOOL]
    # the boom's 2 degrees at arm_most set the time; the tool's 1 degree at half that lever
    hold_s = style.step_share * math.radians(2.0) / (style.arm_most * speeds[Function.BOOM])
    assert boom == pytest.approx(-style.arm_most)
    assert tool == pytest.approx(math.floor(style.arm_most / 2 / 0.05) * 0.05)
    assert step[Function.ARM] == 0.0  # the boom first
    assert trainee.due_s == pytest.approx(1.4 + max(style.step_least_s, hold_s))
    # both let go together, then still until two looks agree again
    later = trainee.levers("preparation", read(-0.7, 0.3), trainee.due_s)
    assert not any(later.values()) and trainee.due_s is None
    assert not any(trainee.levers("preparation", read(-0.7, 0.3), 2.0).values())
    # the boom on target: the arm's turn now
    assert not any(trainee.levers("preparation", read(0.2, 0.0), 3.0).values())
    arm_step = trainee.levers("preparation", read(0.2, 0.0), 3.7)
    assert arm_step[Function.ARM] == pytest.approx(style.arm_most)
    assert arm_step[Function.BOOM] == 0.0 and arm_step[Function.TOOL] == 0.0
    # moves beyond step_within_rad (the camera's measure jumped, say) are moved at once
    far = ScriptedTrainee(speeds, lock_travel_s=1.0)
    beyond = math.degrees(style.step_within_rad) + 5.0
    assert far.levers("preparation", read(-beyond, 4.0), 0.0)[Function.BOOM] < 0.0
    # a step is held for at most step_most_s, then it looks
    slow = ScriptedTrainee(dict.fromkeys(Function, math.radians(2.0)), lock_travel_s=1.0)
    for t in (0.0, 0.7, 1.4):
        slow.levers("preparation", read(-40.0, 0.0), t)
    assert slow.due_s == pytest.approx(1.4 + style.step_most_s)


def test_numbers_lost_in_preparation_the_trainee_finishes_the_move_then_backs_off():
    """The arm coming down can hide the reference tag: the trainee finishes the corrections it
    last read, then, the numbers still gone, pulls the fore arm in a second at a time (a second
    to look between) until they come back, at most three times."""
    speeds = dict.fromkeys(Function, math.radians(60.0))
    style = replace(TraineeStyle(), step_within_rad=math.radians(10.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0, feather=0.2, style=style)
    # beyond step_within_rad: a move held, not a step
    boom = ReadMove("theta2", math.radians(-11.0), False)
    moving = trainee.levers("preparation", [boom], 0.0)
    assert moving[Function.BOOM] < 0.0
    # the lever's 11 degrees at its speed, carried on blind
    carried = trainee.levers("preparation", [], 0.1)
    assert carried[Function.BOOM] == moving[Function.BOOM] and carried[Function.FORE_ARM] == 0.0
    done_s = 11.0 / 60.0 / abs(moving[Function.BOOM])
    waiting = trainee.levers("preparation", [], done_s + 0.5)
    assert not any(waiting.values())
    assert done_s + 0.5 < 0.1 + 2.0
    # two seconds after it last moved a lever (its last call that did, at 0.1 s)
    backing = [
        trainee.levers("preparation", [], 0.1 + 2.0 + t)[Function.FORE_ARM]
        for t in (0.3, 1.3, 2.3, 3.3, 4.3, 5.3, 6.3, 7.3)
    ]
    assert backing == [-0.2, 0.0, -0.2, 0.0, -0.2, 0.0, 0.0, 0.0], backing
    # the numbers back: it works by them again
    again = trainee.levers("preparation", [boom], 20.0)
    assert again[Function.BOOM] < 0.0 and again[Function.FORE_ARM] == 0.0


def test_in_range_alignment_the_trainee_steps_the_path_fix_and_turns_the_fore_arm_on():
    """Range alignment's boom correction (a degree, say) is a step and a look, whatever its
    size, while the fore arm turns on at its feathered lever: held until the page says on
    target, the boom would go past by its speed times the page's lag, off preparation's
    spheres and back into that stage."""
    speeds = dict.fromkeys(Function, math.radians(20.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0)
    style = trainee.style

    def read(boom_deg: float) -> list[ReadMove]:
        return [
            ReadMove("theta4", math.radians(20.0), False),
            ReadMove("theta2", math.radians(boom_deg), False),
        ]

    for t in (0.0, 0.7):  # looking: the boom still, the fore arm turning
        levers = trainee.levers("range alignment", read(-1.0), t)
        assert levers[Function.BOOM] == 0.0 and levers[Function.FORE_ARM] == trainee.feather
    step = trainee.levers("range alignment", read(-1.0), 1.4)
    assert step[Function.BOOM] < 0.0 and step[Function.FORE_ARM] == trainee.feather
    held_s = (
        style.step_share * math.radians(1.0) / (abs(step[Function.BOOM]) * speeds[Function.BOOM])
    )
    until = 1.4 + max(style.step_least_s, held_s)
    assert trainee.due_s == pytest.approx(until, abs=0.05)  # a notch's rounding down at most
    # let go when due; the next step only after two looks agree again
    after = trainee.levers("range alignment", read(-0.5), until)
    assert after[Function.BOOM] == 0.0 and after[Function.FORE_ARM] == trainee.feather
    assert trainee.levers("range alignment", read(-0.5), until + 0.1)[Function.BOOM] == 0.0


def test_two_looks_too_close_together_do_not_make_a_step():
    """Two reads of a page that has not drawn in between agree whatever the machine does: a look
    counts look_apart_s after the last one (and settle_after_s after the stop)."""
    speeds = dict.fromkeys(Function, math.radians(20.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0)
    style = trainee.style
    boom = [ReadMove("theta2", math.radians(-2.0), False)]
    first = style.settle_after_s
    close = first + 0.5 * style.look_apart_s
    for t in (0.0, first, close):
        assert not any(trainee.levers("preparation", boom, t).values())
    assert trainee.levers("preparation", boom, first + style.look_apart_s)[Function.BOOM] < 0.0


def test_the_tracks_step_in_the_remotes_notches_without_a_stray_steer():
    """Near its place the base's step is timed for the lever the remote can be set to: a drive
    of 13 % goes at 15 %, and the drive's slight steer toward a place 2 mm aside rounds to
    none (one notch of steer, 5 %, turned the base 8 degrees)."""
    speeds = dict.fromkeys(Function, math.radians(20.0))
    trainee = ScriptedTrainee(speeds, lock_travel_s=1.0)
    ahead = [ReadMove("forward", 0.2, False), ReadMove("sideways", -0.002, False)]
    for t in (0.0, 0.7):
        trainee.levers("initialization", ahead, t)
    step = trainee.levers("initialization", ahead, 1.4)
    assert step[Function.TRACK_LEFT] == step[Function.TRACK_RIGHT] == pytest.approx(0.15)
    hold_s = trainee.style.step_share * math.hypot(0.2, 0.002) / (0.15 * 0.7)
    assert trainee.due_s == pytest.approx(1.4 + hold_s)
