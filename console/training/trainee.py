"""The scripted trainee: an operator model that drives the remote from what the guidance says.

A person in training reads the panel's moves ("drive forward 340 mm", "boom up 4.1°  ✔ on
target") and works the levers until each is on target; this does the same, so that the training
mode can be exercised end to end (tests, the benchmark) without a person. It reads only what
the page shows: :func:`read_moves` parses the moves' text in the robot config's words, and
:func:`trainee_levers` turns them into lever positions, pure. Without guidance there are no
moves to read, and it keeps the levers still: it cannot read the camera image, which is all a
person then has.

The policy is a proportional operator with a dead zone: each axis's lever in proportion to
what is still to go, full beyond ``full_at``, never below ``least`` while not on target (a
valve's flow below a few per cent moves nothing), and stopped once the page says on target.
The base is driven as a tracked machine is: turn toward the parking place, drive, turn to its
heading (the tracks cannot move sideways).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from console.core.model import ControlWords
from console.training.levers import drive_and_steer, tracks_for
from console.training.machine import Function

ON_TARGET_MARK = "on target"
STALE_MARK = "stale"  # a move held from before the data went: not what is to go now
# the lifted attachment's turn adds to the fore arm's: the angle left closes at most this many
# times faster than the fore arm turns (a learned rate beyond is a misreading)
MAX_TURN_RATIO = 4.0
# range alignment's correction of {W}'s path about joint 4 (console.core.directions)
PATH_FIX_AXES = ("theta1", "theta2", "theta3")
JOINT_LEVERS = {
    "theta1": Function.SLEW,
    "theta2": Function.BOOM,
    "theta3": Function.ARM,
    "theta4": Function.FORE_ARM,
    "theta5": Function.TOOL,
}


@dataclass(frozen=True)
class ReadMove:
    """One move as the page says it: the axis (robot config's [controls] key), signed SI (target
    minus present: metres or radians), and whether the page marks it on target."""

    axis: str
    signed: float
    on_target: bool


@dataclass(frozen=True)
class TraineeStyle:
    """How the scripted trainee works the levers (angles in radians, distances in metres)."""

    full_at_rad: float = math.radians(12.0)  # a joint this far from target: lever full
    least: float = 0.1  # the smallest lever it uses while not on target
    fine_rad: float = math.radians(0.3)  # a joint this close it leaves, on target or not
    drive_full_at_m: float = 1.5
    # its fastest drive, a share of the tracks' speed: the camera's numbers come a few tenths of
    # a second late, and past the parking place the attachment leaves the turret camera's view
    drive_most: float = 0.5
    back_up: float = 0.15  # numbers lost in initialization after driving on: it backs up so
    back_up_s: float = 6.0  # ... for at most this long, until they come back
    turn_full_at_rad: float = math.radians(25.0)
    # its fastest turn: a track lever's share (both at this, opposed, spin the base at ~20 deg/s
    # with the config of record, the console's tracking bound, assets/console.toml)
    turn_most: float = 0.22
    park_m: float = 0.025  # closer than this the base turns to its heading, not to the place
    aim_rad: float = math.radians(3.0)  # facing the place within this, it drives
    park_yaw_rad: float = math.radians(1.0)
    arm_most: float = 0.35  # its fastest arm lever
    turn_within_m: float = 0.8  # farther than this, a bearing under steer_within is driven through
    steer_within_rad: float = math.radians(20.0)
    # Near the parking place it steps: a lever held for a share of what is left, let go, and a
    # look until the numbers stand still. The camera's numbers come late (a few tenths of a
    # second; on a busy station, seen here, over a second), and a lever held until they say
    # "there" drives past by the speed times that lag, out of the stage and back.
    step_within_m: float = 0.5
    step_share: float = 0.7  # each step goes this share of what is left
    step_least_s: float = 0.15  # no shorter step: the valve's ramp and the page's own lag
    settle_m: float = 0.004  # two looks this close (and settle_rad) and the numbers stand still
    settle_rad: float = math.radians(0.3)
    settle_after_s: float = 0.6  # a look counts from this long after the stop (the camera's lag)
    look_apart_s: float = 0.5  # and this long after the last look (the page redraws, loaded)
    # the arm in preparation steps too while every joint is within this of its target (a
    # move beyond is the camera's measure jumping: moved at once, proportionally), and so do
    # range alignment's slew, boom or arm corrections; two looks at the joints' moves this
    # close stand still (their targets move with the camera's measure of the attachment, a few
    # tenths of a degree). Not only the last degrees: a lever held until the page says "there"
    # turns past by its speed times the page's lag, and on a loaded station (seen: this
    # host's CI, the page read a second or more late) a proportional arm swung about its
    # targets, out of range alignment and back into preparation, for the rest of the attempt.
    step_within_rad: float = math.radians(60.0)
    settle_joint_rad: float = math.radians(0.5)
    step_most_s: float = 4.0  # no longer step: a person counts a few seconds, then looks
    first_turn_share: float = 0.3  # angle alignment's first step, its closing rate unknown
    lever_notch: float = (
        0.05  # the remote's sliders go in 5 % notches (console/view/lever_controls)
    )


def read_moves(text: str, controls: Mapping[str, ControlWords]) -> tuple[ReadMove, ...]:
    """Every move in ``text`` (the panel's guidance as a person reads it, one move a line), in
    page order, one per axis.

    A move's line is "<control> <direction> <number> <mm|°>", then perhaps the "on target"
    mark; the words are the robot config's, so a control's name may hold a space ("fore arm").
    A move marked stale (the page holds it greyed while the data is lost) is not read: a
    person does not drive by it.
    """
    by_words = {(w.name, w.increasing): (axis, 1.0) for axis, w in controls.items()}
    by_words |= {(w.name, w.decreasing): (axis, -1.0) for axis, w in controls.items()}
    names = "|".join(
        re.escape(w.name) for w in sorted(controls.values(), key=lambda w: -len(w.name))
    )
    line = re.compile(rf"^\s*({names}) (\S+) (\d+(?:\.\d+)?) ?(mm|°)(.*)$", re.MULTILINE)
    seen: dict[str, ReadMove] = {}
    for match in line.finditer(text):
        name, direction, number, unit, tail = match.groups()
        known = by_words.get((name, direction))
        if known is None:
            continue
        axis, sign = known
        if STALE_MARK in tail:
            continue
        value = float(number) * (1e-3 if unit == "mm" else math.pi / 180.0)
        seen.setdefault(axis, ReadMove(axis, sign * value, ON_TARGET_MARK in tail))
    return tuple(seen.values())


def _agree(a: tuple[float, ...], b: tuple[float, ...], style: TraineeStyle) -> bool:
    """Two looks (at s, forward m, sideways m, yaw rad) alike: the numbers stand still."""
    return (
        abs(a[1] - b[1]) <= style.settle_m
        and abs(a[2] - b[2]) <= style.settle_m
        and abs(a[3] - b[3]) <= style.settle_rad
    )


def _joints_agree(a: Mapping[str, float], b: Mapping[str, float], style: TraineeStyle) -> bool:
    """Two looks at the joints' moves alike (the same axes, each within settle_joint_rad)."""
    return a.keys() == b.keys() and all(abs(a[k] - b[k]) <= style.settle_joint_rad for k in a)


def _proportional(signed: float, full_at: float, least: float) -> float:
    lever = max(-1.0, min(1.0, signed / full_at))
    return math.copysign(max(abs(lever), least), signed)


def _joint_lever(move: ReadMove, style: TraineeStyle) -> float:
    if move.on_target or abs(move.signed) <= style.fine_rad:
        return 0.0
    return _proportional(move.signed, style.full_at_rad, style.least)


def _notched_tracks(levers: dict[Function, float], notch: float) -> dict[Function, float]:
    """``levers`` with the tracks' as the page's drive and steer in its notches (the nearest;
    where both round to stop, the larger one notch): what the remote can be set to."""
    drive, steer = drive_and_steer(levers[Function.TRACK_LEFT], levers[Function.TRACK_RIGHT])
    notched = [round(v / notch) * notch for v in (drive, steer)]
    if not any(notched) and (drive or steer):
        larger = 0 if abs(drive) >= abs(steer) else 1
        notched[larger] = math.copysign(notch, (drive, steer)[larger])
    left, right = tracks_for(*notched)
    return levers | {Function.TRACK_LEFT: left, Function.TRACK_RIGHT: right}


def _track_levers(forward: float, turn: float) -> dict[Function, float]:
    """(left, right) for a forward and a turn-left demand, each -1..1: their sum within the
    levers' travel, the turn kept (a tracked machine steers by slowing one side)."""
    scale = max(1.0, abs(forward) + abs(turn))
    return {
        Function.TRACK_LEFT: (forward - turn) / scale,
        Function.TRACK_RIGHT: (forward + turn) / scale,
    }


def base_levers(
    forward_m: float, sideways_m: float, yaw_rad: float, style: TraineeStyle
) -> dict[Function, float]:
    """The tracks' levers toward the parking place {B*} seen from {B} (forward, left, turn left):
    turn to face it (or its back, when it is behind), drive, and once there turn to its
    heading."""
    distance = math.hypot(forward_m, sideways_m)
    if distance <= style.park_m:
        if abs(yaw_rad) <= style.park_yaw_rad:
            return _track_levers(0.0, 0.0)
        turn = _proportional(yaw_rad, style.turn_full_at_rad, style.least)
        return _track_levers(0.0, max(-style.turn_most, min(style.turn_most, turn)))
    backwards = forward_m < 0.0
    # the turn that points the robot's front (or back, reversing) at the place
    aim = (
        math.atan2(sideways_m, forward_m) if not backwards else math.atan2(-sideways_m, -forward_m)
    )
    # far off, a small bearing is driven through (turning in place would swing the attachment
    # out of the turret camera's view); near the place its bearing swings as the base passes it:
    # drive along, do not turn on it
    far = distance > style.turn_within_m and abs(aim) < style.steer_within_rad
    if abs(aim) > style.aim_rad and distance > 4 * style.park_m and not far:
        turn = _proportional(aim, style.turn_full_at_rad, style.least)
        return _track_levers(0.0, max(-style.turn_most, min(style.turn_most, turn)))
    speed = min(style.drive_most, _proportional(distance, style.drive_full_at_m, style.least))
    steer = 0.0 if distance <= 4 * style.park_m else 0.5 * aim / style.turn_full_at_rad
    return _track_levers(-speed if backwards else speed, steer)


def trainee_levers(
    moves: Sequence[ReadMove],
    style: TraineeStyle = TraineeStyle(),
    lock: bool = False,
    most: float = 1.0,
) -> dict[Function, float]:
    """The levers for the moves the page shows now: the base's axes (forward, sideways, yaw) to
    the tracks, the joints' to their levers; ``lock`` pulls the lock lever (the trainee closes
    the quick-hitch once the page says the fore arm is on target in angle alignment). Every
    lever not named is stopped; no moves (guidance off, or not live): everything stopped.
    ``most``: the largest lever it uses (docking, an operator feathers the fore arm: SPEC's
    Table 3 turns it at a tenth to a seventh of its speed, assets/training.toml)."""
    levers = dict.fromkeys(Function, 0.0)
    by_axis = {move.axis: move for move in moves}
    if {"forward", "sideways", "yaw"} & by_axis.keys():
        levers.update(
            base_levers(
                by_axis["forward"].signed if "forward" in by_axis else 0.0,
                by_axis["sideways"].signed if "sideways" in by_axis else 0.0,
                by_axis["yaw"].signed if "yaw" in by_axis else 0.0,
                style,
            )
        )
    for axis, function in JOINT_LEVERS.items():
        if axis in by_axis:
            levers[function] = _joint_lever(by_axis[axis], style)
    levers = {f: max(-most, min(most, v)) for f, v in levers.items()}
    if lock:
        levers[Function.LOCK] = 1.0
    return levers


class ScriptedTrainee:
    """The operator model over time: :func:`trainee_levers` while the page guides, and what a
    person does in the last degrees of angle alignment once the numbers go (the lifted
    attachment turns its tag from the camera): keep turning the fore arm by the angle last
    read, at the same feathered speed, then close the lock; refused (the pin does not go in:
    the stage stays), open it, turn back a little and close again. The instruction says as
    much ("keep turning joint 4 until the quick-hitch closes").

    The preparation stage ends as the spheres come within their tolerance, a few centimetres,
    which can leave {W}'s path passing {T} too far for the hook: range alignment then shows the
    slew, boom or arm correction with the fore arm's turn, and it works those as any move. The
    numbers lost in preparation (the arm coming down turns a tag from the camera), it finishes
    the corrections it last read.

    It knows its machine (assets/training.toml): each joint's speed at full lever
    (``joint_speeds_rad_s``, by lever), the tracks' and the lock pin's travel time. ``feather``: its
    fore-arm lever in the docking stages, half that in the last ``slow_rad``.
    """

    def __init__(
        self,
        joint_speeds_rad_s: Mapping[Function, float],
        lock_travel_s: float,
        track_speed_m_s: float = 0.7,
        style: TraineeStyle = TraineeStyle(),
        track_gauge_m: float = 0.95,
        feather: float = 0.15,
        slow_rad: float = math.radians(8.0),
        step_back_rad: float = math.radians(1.5),
        tries: int = 5,
    ) -> None:
        self.style, self.feather, self.slow_rad = style, feather, slow_rad
        self.speeds = dict(joint_speeds_rad_s)
        self.fore_arm_speed_rad_s = self.speeds[Function.FORE_ARM]
        self.lock_travel_s, self.track_speed_m_s = lock_travel_s, track_speed_m_s
        self.track_gauge_m = track_gauge_m
        # stepping near the parking place: the step under way (levers, until s), the looks since
        # the last one stopped ((at s, forward, sideways, yaw)), None while not looking
        self._step: tuple[dict[Function, float], float] | None = None
        self._looks: list[tuple[float, float, float, float]] | None = None
        self._stopped_s = 0.0
        self.due_s: float | None = None  # when it lets go of the step's levers: call it then
        self._last_levers: dict[Function, float] = {}
        # the arm's steps in preparation: each joint's (lever, until s) under way, and the looks
        # since they stopped ((at s, {axis: signed rad}))
        self._joint_steps: dict[Function, tuple[float, float]] | None = None
        self._joint_looks: list[tuple[float, dict[str, float]]] | None = None
        self._joints_stopped_s = 0.0
        self._stage = ""  # the stage of the last call
        # angle alignment's last degrees in steps too: the fore arm's (lever, until s), the looks
        self._turn_step: tuple[float, float] | None = None
        self._turn_looks: list[tuple[float, float]] | None = None  # (at s, signed rad)
        self._turn_stopped_s = 0.0
        # the angle left's closing rate per unit of fore-arm lever (rad/s) as the last step
        # showed it, and (angle left, lever, held s) of the step under way or just ended
        self._turn_rate_per_lever: float | None = None
        self._turn_from: tuple[float, float, float] | None = None
        self.step_back_rad, self.tries = step_back_rad, tries
        # the blind part of angle alignment: (phase, until s, sign of the turn, tries left)
        self._blind: tuple[str, float, float, int] | None = None
        self._last_turn: tuple[float, float] | None = None  # (signed rad, at s) last read
        self._driving: tuple[float, float] = (0.0, 0.0)  # (forward m, at s) as last read
        self._base_history: list[dict[str, ReadMove]] = []
        self._prepared: tuple[tuple[ReadMove, ...], float] | None = None  # last preparation read
        self._turn_readings: list[tuple[float, float]] = []  # angle alignment's (signed, at s)
        self._lost_since: float | None = None  # when the numbers went, in preparation or range
        self._backed = 0  # seconds of backing off (and looking) since
        self.back_off_after_s, self.back_offs = 2.0, 3

    def _feather(self, signed: float) -> float:
        return self.feather * (0.5 if abs(signed) <= self.slow_rad else 1.0)

    def levers(
        self,
        stage: str,
        moves: Sequence[ReadMove],
        now_s: float,
        lock_refused: bool = False,
    ) -> dict[Function, float]:
        """The levers for the page as it is at ``now_s`` (seconds, any monotonic clock):
        ``stage`` its stage's name, ``moves`` what it reads (:func:`read_moves`),
        ``lock_refused`` whether the page says the lock pin was refused. Once the base is parked
        it is left there: what its parking leaves off {T}, range alignment's slew, boom or arm
        correction takes (console.core.directions). Where ``due_s`` is set afterwards, it
        wants to be asked again then (a step of the tracks ends) with what it reads then, or
        with the same page."""
        self.due_s = None  # set again by a step under way
        levers = self._levers(stage, moves, now_s, lock_refused)
        if lock_refused and stage in ("initialization", "preparation", "range alignment"):
            # a pin closed with no shaft in it (left so from an attempt before, say): the page
            # says open it, and the hook cannot go in while it is out
            levers = levers | {Function.LOCK: -1.0}
        self._last_levers = levers
        return levers

    def _levers(self, stage, moves, now_s, lock_refused) -> dict[Function, float]:
        by_axis = {move.axis: move for move in moves}
        if stage != self._stage:
            # a new stage: the arm's step and looks of the last one are not this one's (its
            # moves are other axes, or the same axes toward another goal)
            self._joint_steps = self._joint_looks = None
            self._stage = stage
        if stage == "preparation" and moves:
            self._prepared = (tuple(moves), now_s)
        if stage == "range alignment":
            return self._back_off(moves, self._range_levers(moves, by_axis, now_s), now_s)
        if stage == "done":
            # the console says aligned; the pin refused (the turn went on a little past): open
            # it, turn back a little, close again, as in the blind part of angle alignment
            if self._blind is None and (not lock_refused or self._last_turn is None):
                return trainee_levers((), self.style, lock=True)
            if self._blind is None:
                sign = math.copysign(1.0, self._last_turn[0])
                self._blind = ("close", now_s, sign, self.tries)
            return self._blind_levers(now_s)
        if stage == "initialization":
            moves = self._steady_base(moves)
            stepped = self._stepped_base(moves, now_s)
            if stepped is not None:
                return stepped
            if moves:
                forward = next((m.signed for m in moves if m.axis == "forward"), 0.0)
                self._driving = (forward, now_s)
            elif self._driving[0] > self.style.park_m:
                return self._drive_blind(now_s)
        else:
            self._step = self._looks = None
        if stage != "angle alignment":
            self._last_turn = self._blind = None
            self._turn_readings.clear()
            # the arm at most at arm_most: the camera's image is some tenths of a second older
            # than the joints it is worked out with, so a fast arm moves the measured attachment
            if stage == "preparation":
                stepped = self._stepped_joints(moves, now_s)
                if stepped is not None:
                    self._lost_since = None
                    return stepped
            else:
                self._joint_steps = self._joint_looks = None
            levers = trainee_levers(moves, self.style, most=self.style.arm_most)
            if stage == "preparation" and not moves:
                levers.update(self._carry_on(now_s))
                return self._back_off(moves, levers, now_s)
            self._lost_since = None
            return levers
        if "theta4" in by_axis:
            turn = by_axis["theta4"]
            if turn.on_target and (lock_refused or self._blind is not None):
                # the numbers say aligned, the pin says not (the page: open it, align, close
                # again): open, turn back a little, close again, as after a blind turn
                if self._blind is None:
                    sign = math.copysign(1.0, turn.signed) if turn.signed else 1.0
                    self._blind = ("close", now_s, sign, self.tries)
                return self._blind_levers(now_s)
            # the numbers are back (the console works them out from the joints once the docked
            # hitch hides the tag): follow them, not the blind turn begun without them
            self._blind = None
            self._last_turn = (turn.signed, now_s)
            self._turn_readings.append((turn.signed, now_s))
            stepped = None if turn.on_target else self._stepped_turn(turn, now_s)
            if stepped is not None:
                return stepped
            self._turn_step = self._turn_looks = self._turn_from = None
            return trainee_levers(
                moves, self.style, lock=turn.on_target, most=self._feather(turn.signed)
            )
        if self._turn_step is not None and now_s < self._turn_step[1]:
            self.due_s = self._turn_step[1]  # the numbers went during a step: it ends as begun
            return dict.fromkeys(Function, 0.0) | {Function.FORE_ARM: self._turn_step[0]}
        self._turn_step = self._turn_looks = self._turn_from = None
        if self._last_turn is None:  # nothing read yet in this stage: wait for the numbers
            return trainee_levers((), self.style)
        return self._blind_levers(now_s)

    def _may_look(self, looks: list, stopped_s: float, now_s: float) -> bool:
        """Does a look at ``now_s`` count: ``settle_after_s`` after the stop at ``stopped_s``, and
        ``look_apart_s`` after the last look in ``looks`` (each (at s, ...))? Two reads of a
        page that has not drawn in between agree whatever the machine does (seen: a page
        drawing a frame in 0.4 s or more, two reads alike while the base drove on at 0.1 m/s,
        and the next step taken from where it had been: 250 mm past the parking place)."""
        style = self.style
        if now_s - stopped_s < style.settle_after_s:
            return False
        return not looks or now_s - looks[-1][0] >= style.look_apart_s

    def _stepped_base(self, moves: Sequence[ReadMove], now_s: float):
        """Near the parking place, the tracks' levers in steps: one held for ``step_share`` of
        what is left at the machine's speed for that lever, let go (``due_s`` says when), then
        still until two looks ``settle_after_s`` after the stop agree; None where it drives on
        as :func:`base_levers` says (far off, nothing read and not stepping)."""
        style, stop = self.style, dict.fromkeys(Function, 0.0)
        if self._step is not None:
            levers, until_s = self._step
            if now_s < until_s:
                self.due_s = until_s
                return levers
            self._step, self._looks, self._stopped_s = None, [], now_s
            return stop
        by_axis = {move.axis: move.signed for move in moves}
        if not by_axis:
            if self._looks is None:
                return None
            self._looks = []  # nothing to look at: still, until the numbers come back
            return stop
        forward, sideways, yaw = (by_axis.get(a, 0.0) for a in ("forward", "sideways", "yaw"))
        if self._looks is None:
            if math.hypot(forward, sideways) > style.step_within_m:
                return None
            self._looks, self._stopped_s = [], now_s  # close: stop and look first
            if self._last_levers.get(Function.TRACK_LEFT) or self._last_levers.get(
                Function.TRACK_RIGHT
            ):
                return stop
        if self._may_look(self._looks, self._stopped_s, now_s):
            self._looks.append((now_s, forward, sideways, yaw))
        if len(self._looks) < 2 or not _agree(self._looks[-2], self._looks[-1], style):
            return stop
        levers = base_levers(forward, sideways, yaw, style)
        if not any(levers.values()):
            return levers  # there
        # in the remote's notches, its step held for that lever (the page's drive at 15 % for
        # a 13.8 % the trainee had timed drove 9 % further)
        levers = _notched_tracks(levers, style.lever_notch)
        self._step = (levers, now_s + self._step_time(levers, forward, sideways, yaw))
        self.due_s = self._step[1]
        return levers

    def _stepped_joints(
        self,
        moves: Sequence[ReadMove],
        now_s: float,
        axes: Sequence[str] = tuple(JOINT_LEVERS),
        within_rad: float | None = None,
        boom_first: bool = True,
    ):
        """The arm's moves in steps, as the base's last centimetres: while every joint of
        ``axes`` is within ``within_rad`` (default ``step_within_rad``), each joint not on
        target moved ``step_share`` of its way in one step, all its levers held the same time
        (``due_s``: the longest's at ``arm_most``), then all still until two looks
        ``settle_after_s`` after agree. None where
        it moves as :func:`trainee_levers` says: far off, or the numbers gone between steps (it
        then finishes what it last read, :meth:`_carry_on`). Only the levers of ``axes`` are
        set (others stopped: the caller adds its own). ``boom_first``: the arm waits for the
        boom to be on target (preparation's moves: joint 4 hangs on joint 3); range alignment's
        path fix is one move of them all."""
        style, stop = self.style, dict.fromkeys(Function, 0.0)
        within_rad = style.step_within_rad if within_rad is None else within_rad
        if self._joint_steps is not None:
            going = {f: (v, until) for f, (v, until) in self._joint_steps.items() if now_s < until}
            if going:
                self.due_s = min(until for _, until in going.values())
                return stop | {f: v for f, (v, _) in going.items()}
            self._joint_steps, self._joint_looks, self._joints_stopped_s = None, [], now_s
            return stop
        joints = {m.axis: m for m in moves if m.axis in axes}
        if not joints:
            self._joint_looks = None
            return None
        if self._joint_looks is None:
            if max(abs(m.signed) for m in joints.values()) > within_rad:
                return None
            self._joint_looks, self._joints_stopped_s = [], now_s  # close: stop and look
            if any(self._last_levers.get(JOINT_LEVERS[axis]) for axis in axes):
                return stop
        if self._may_look(self._joint_looks, self._joints_stopped_s, now_s):
            self._joint_looks.append((now_s, {a: m.signed for a, m in joints.items()}))
        looks = self._joint_looks
        if len(looks) < 2 or not _joints_agree(looks[-2][1], looks[-1][1], style):
            return stop
        # One step for every joint still to go, all held the same time, each lever the share of
        # its move over that time at its speed (in the remote's notches, rounded down: never
        # past): the levers then go back to stop together. Each its own time, the stops went
        # to the page one after another, and on a loaded page (a second a call) the last came
        # seconds late (seen: a joint held 5 s for a 2.5 s step, the arm swinging wider).
        going = {
            JOINT_LEVERS[axis]: move.signed
            for axis, move in joints.items()
            if _joint_lever(move, style)
        }
        if not going:
            return stop  # every joint on target: the stage moves on
        if boom_first and Function.BOOM in going:
            # the arm's move is the turn that puts joint 4 on its sphere from where joint 3 is
            # now (console.core.stages.measure), so the boom's move changes it: a step of both
            # turned the arm by a share of a move the boom's step then undid (seen: the arm's
            # numbers swinging wider each step). The page says it too: the boom first.
            going.pop(Function.ARM, None)
        need_s = {
            f: style.step_share * abs(d) / (style.arm_most * self.speeds[f])
            for f, d in going.items()
        }
        hold_s = min(style.step_most_s, max(style.step_least_s, max(need_s.values())))
        longest = max(need_s, key=need_s.get)
        steps = {}
        for function, signed in going.items():
            lever = min(style.arm_most, need_s[function] * style.arm_most / hold_s)
            lever = math.floor(lever / style.lever_notch + 1e-9) * style.lever_notch
            if function is longest:
                lever = max(lever, style.lever_notch)  # its last fraction of a degree
            if lever:
                steps[function] = (math.copysign(lever, signed), now_s + hold_s)
        self._joint_steps = steps
        self.due_s = now_s + hold_s
        return stop | {f: v for f, (v, _) in steps.items()}

    def _stepped_turn(self, turn: ReadMove, now_s: float):
        """Angle alignment within ``step_within_rad`` in steps: the fore arm at its feathered
        lever for ``step_share`` of the angle left at the rate the last step closed it, then
        still until two looks agree; None beyond (it turns on as before). The lifted
        attachment turns too, the other way, so the angle closes faster than the fore arm
        turns, by a ratio of the geometry: until a step has shown it, the step is
        ``first_turn_share`` of the angle at the fore arm's own speed (a person's first,
        careful nudge; seen here, a full step at that speed turned 10 degrees past). The lock
        is not its business: on target, the caller closes it."""
        style, stop = self.style, dict.fromkeys(Function, 0.0)
        if self._turn_step is not None:
            lever, until_s = self._turn_step
            if now_s < until_s:
                self.due_s = until_s
                return stop | {Function.FORE_ARM: lever}
            self._turn_step, self._turn_looks, self._turn_stopped_s = None, [], now_s
            return stop
        if self._turn_looks is None:
            if abs(turn.signed) > style.step_within_rad:
                return None
            self._turn_looks, self._turn_stopped_s = [], now_s
            if self._last_levers.get(Function.FORE_ARM):
                return stop
        if self._may_look(self._turn_looks, self._turn_stopped_s, now_s):
            self._turn_looks.append((now_s, turn.signed))
        looks = self._turn_looks
        if len(looks) < 2 or abs(looks[-1][1] - looks[-2][1]) > style.settle_joint_rad:
            return stop
        if self._turn_from is not None:  # what the last step did: the angle's closing rate
            before, lever_before, held_s = self._turn_from
            closed = (before - turn.signed) * math.copysign(1.0, before)
            if closed > 0.0:
                rate = closed / (held_s * abs(lever_before))
                speed = self.fore_arm_speed_rad_s
                self._turn_rate_per_lever = max(speed, min(MAX_TURN_RATIO * speed, rate))
            self._turn_from = None
        lever = math.copysign(self._feather(turn.signed), turn.signed)
        if self._turn_rate_per_lever is None:
            share, rate_rad_s = style.first_turn_share, abs(lever) * self.fore_arm_speed_rad_s
        else:
            share, rate_rad_s = style.step_share, abs(lever) * self._turn_rate_per_lever
        hold_s = share * abs(turn.signed) / rate_rad_s
        hold_s = min(style.step_most_s, max(style.step_least_s, hold_s))
        self._turn_from = (turn.signed, lever, hold_s)
        self._turn_step = (lever, now_s + hold_s)
        self.due_s = self._turn_step[1]
        return stop | {Function.FORE_ARM: lever}

    def _step_time(self, levers, forward: float, sideways: float, yaw: float) -> float:
        """How long to hold these track levers to go ``step_share`` of the way: forward at the
        tracks' mean speed, or turning at their difference over the gauge toward the bearing
        (or, parked, the heading) that :func:`base_levers` turns to."""
        style = self.style
        left, right = levers[Function.TRACK_LEFT], levers[Function.TRACK_RIGHT]
        distance = math.hypot(forward, sideways)
        if abs(left + right) > 1e-9:
            speed_m_s = abs(0.5 * (left + right)) * self.track_speed_m_s
            rest = distance
        else:
            speed_m_s = abs(right - left) * self.track_speed_m_s / self.track_gauge_m
            backwards = forward < 0.0
            aim = (
                math.atan2(sideways, forward) if not backwards else math.atan2(-sideways, -forward)
            )
            rest = abs(yaw) if distance <= style.park_m else abs(aim)
        hold_s = style.step_share * rest / speed_m_s
        return min(style.step_most_s, max(style.step_least_s, hold_s))

    def _drive_blind(self, now_s: float) -> dict[Function, float]:
        """The attachment went from view while driving to it (the quick-hitch of the stowed arm
        hides it from the turret camera for a stretch): carry on at the same lever for what was
        left to go, then back up slowly until it is seen again."""
        forward_m, at_s = self._driving
        levers = dict.fromkeys(Function, 0.0)
        lever = min(
            self.style.drive_most, _proportional(forward_m, self.style.drive_full_at_m, 0.1)
        )
        done_at_s = at_s + forward_m / (lever * self.track_speed_m_s)
        if now_s < done_at_s:
            levers[Function.TRACK_LEFT] = levers[Function.TRACK_RIGHT] = lever
        elif now_s < done_at_s + self.style.back_up_s:
            levers[Function.TRACK_LEFT] = levers[Function.TRACK_RIGHT] = -self.style.back_up
        return levers

    def _steady_base(self, moves: Sequence[ReadMove]) -> tuple[ReadMove, ...]:
        """The base's moves as the median of the last three readings: a person does not turn
        on one number that jumps (a far tag's pose flickers) and back on the next."""
        if not moves:
            self._base_history.clear()
            return ()
        self._base_history.append({m.axis: m for m in moves})
        del self._base_history[:-3]
        steady = []
        for move in moves:
            values = sorted(h[move.axis].signed for h in self._base_history if move.axis in h)
            steady.append(ReadMove(move.axis, values[len(values) // 2], move.on_target))
        return tuple(steady)

    def _carry_on(self, now_s: float) -> dict[Function, float]:
        """The numbers went in preparation (the arm, coming down, turns the quick-hitch's tag from
        the camera or covers the attachment's): each joint's last correction carried on for
        what it still had to go, as last read, as a person finishes the move under way."""
        if self._prepared is None:
            return {}
        moves, at_s = self._prepared
        levers = {}
        for move in moves:
            function = JOINT_LEVERS.get(move.axis)
            lever = _joint_lever(move, self.style) if function is not None else 0.0
            lever = max(-self.style.arm_most, min(self.style.arm_most, lever))
            if lever and now_s < at_s + abs(move.signed) / abs(lever * self.speeds[function]):
                levers[function] = lever
        return levers

    def _back_off(self, moves, levers: dict[Function, float], now_s: float):
        """The numbers gone for ``back_off_after_s`` with nothing left to carry on (the reference
        tag hidden, the hitch at the attachment): pull the fore arm in a little, a second at a
        time, until the camera sees the tags again, as a person backs the hitch off what hides
        it; at most ``back_offs`` times, then it waits."""
        if moves:
            self._lost_since, self._backed = None, 0
            return levers
        if self._lost_since is None:
            self._lost_since = now_s
        if any(levers.values()):
            self._lost_since = now_s  # still finishing a move
            return levers
        lost_s = now_s - self._lost_since
        if lost_s < self.back_off_after_s or self._backed >= 2 * self.back_offs:
            return levers
        # a second of fore arm in, then a second still to look, and again
        cycle = int((lost_s - self.back_off_after_s) // 1.0)
        self._backed = max(self._backed, cycle + 1)
        if cycle % 2 == 0:
            levers = dict(levers)
            levers[Function.FORE_ARM] = -self.feather
        return levers

    def _range_levers(self, moves, by_axis, now_s: float) -> dict[Function, float]:
        """The fore arm turned on at its feathered lever; the slew, boom or arm correction that
        brings {W}'s path onto {T} in steps (:meth:`_stepped_joints`, whatever its size)."""
        fixes = [m for m in moves if m.axis in PATH_FIX_AXES]
        levers = self._stepped_joints(fixes, now_s, PATH_FIX_AXES, math.inf, boom_first=False)
        levers = dict.fromkeys(Function, 0.0) if levers is None else levers
        if "theta4" in by_axis:
            turn = by_axis["theta4"]
            self._last_turn = (turn.signed, now_s)
            most = self._feather(turn.signed)
            levers[Function.FORE_ARM] = max(-most, min(most, _joint_lever(turn, self.style)))
        elif self._last_turn is not None:
            # the numbers went a moment (the hitch's tag turned from the camera): carry on
            signed, at_s = self._last_turn
            speed = self._feather(signed) * self.fore_arm_speed_rad_s
            if speed * (now_s - at_s) < abs(signed) - self.style.fine_rad:
                levers[Function.FORE_ARM] = math.copysign(self._feather(signed), signed)
        return levers

    def _seen_rate(self, least_rad_s: float) -> float:
        """How fast (rad/s) the angle left was seen closing over the last second of readings at
        the slow lever (its last ``slow_rad``, the blind turn's lever too); ``least_rad_s``, the
        fore arm's own speed at that lever, where too few readings tell."""
        slow = [(v, t) for v, t in self._turn_readings if abs(v) <= self.slow_rad]
        if len(slow) < 2:
            return least_rad_s
        last_v, last_t = slow[-1]
        first_v, first_t = next(((v, t) for v, t in slow if t >= last_t - 1.0), slow[0])
        if last_t - first_t < 0.3:
            return least_rad_s
        return max(least_rad_s, abs(first_v - last_v) / (last_t - first_t))

    def _blind_levers(self, now_s: float) -> dict[Function, float]:
        levers = dict.fromkeys(Function, 0.0)
        if self._blind is None:
            signed, at_s = self._last_turn
            # the angle left closes at the rate it was seen closing at the same lever (the lifted
            # attachment turns too: faster than the fore arm alone)
            speed = self._seen_rate(0.5 * self.feather * self.fore_arm_speed_rad_s)
            rest_s = max(0.0, (abs(signed) - speed * (now_s - at_s)) / speed)
            self._blind = ("turn", now_s + rest_s, math.copysign(1.0, signed), self.tries)
        phase, until_s, sign, tries = self._blind
        if now_s >= until_s:  # the next phase
            if phase == "turn" or phase == "back":
                phase, until_s = "close", now_s + self.lock_travel_s + 0.5
            elif phase == "close" and tries > 0:  # still not done: the pin was refused
                phase, until_s, tries = "open", now_s + self.lock_travel_s + 0.3, tries - 1
            elif phase == "open":
                speed = 0.5 * self.feather * self.fore_arm_speed_rad_s
                phase, until_s = "back", now_s + self.step_back_rad / speed
            self._blind = (phase, until_s, sign, tries)
        if phase == "turn":
            levers[Function.FORE_ARM] = sign * 0.5 * self.feather
        elif phase == "back":
            levers[Function.FORE_ARM] = -sign * 0.5 * self.feather
        elif phase == "close":
            levers[Function.LOCK] = 1.0
        elif phase == "open":
            levers[Function.LOCK] = -1.0
        return levers
