"""Joint states and link counters as text and JSON, degrees and millimetres: for ``decode`` and the
logs."""

from __future__ import annotations

import math
from dataclasses import asdict

from console.core.sensing import CYLINDER_ORDER, JointState
from console.sensors.wire import LinkCounters


def _deg(value: float) -> float | None:
    return None if math.isnan(value) else round(math.degrees(value), 4)


def frame_record(state: JointState) -> dict:
    return {
        "sequence": state.sequence,
        "board_time_s": round(state.board_time_s, 6),
        "joints_deg": [_deg(a) for a in state.joints_rad],
        "cylinders_mm": {
            n: round(length * 1000, 3) for n, length in zip(CYLINDER_ORDER, state.cylinder_length_m)
        },
        "pitch_deg": _deg(state.pitch_rad),
        "roll_deg": _deg(state.roll_rad),
        "contact": state.contact_closed,
        "lock": state.lock_engaged,
        "problems": list(state.problems),
    }


def _switch(value: bool | None, closed: str, opened: str) -> str:
    return "fault" if value is None else (closed if value else opened)


def frame_line(state: JointState) -> str:
    joints = " ".join(
        "  n/a " if math.isnan(a) else f"{math.degrees(a):7.2f}" for a in state.joints_rad
    )
    cylinders = " ".join(f"{length * 1000:6.1f}" for length in state.cylinder_length_m)
    tilt = (
        "n/a"
        if math.isnan(state.pitch_rad)
        else f"{math.degrees(state.pitch_rad):.2f}/{math.degrees(state.roll_rad):.2f}"
    )
    line = (
        f"#{state.sequence:5d} t {state.board_time_s:11.6f} s  joints deg {joints}  "
        f"cylinders mm {cylinders}  "
        f"pitch/roll deg {tilt}  contact {_switch(state.contact_closed, 'closed', 'open')}  "
        f"lock {_switch(state.lock_engaged, 'engaged', 'open')}"
    )
    return line + "".join(f"  [{p}]" for p in state.problems)


def summary_record(counters: LinkCounters) -> dict:
    return {"summary": True, **asdict(counters)}


def summary_line(counters: LinkCounters) -> str:
    c = counters
    return (
        f"frames {c.frames}, corrupt {c.corrupt} (impossible values {c.impossible}), "
        f"dropped {c.dropped}, "
        f"duplicates {c.duplicates}, restarts {c.restarts}, resyncs {c.resyncs}, bytes {c.bytes}"
    )
