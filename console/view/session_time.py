"""A session's time as the operator reads and types it: mm:ss, or h:mm:ss past an hour.

Seconds inside; this text only at the panel's edge (the replay's position,
its length, a paused session's moment, a seek typed by hand).
"""

from __future__ import annotations

import re

# [h:]mm:ss or ss: digits only, decimals in the last field
_CLOCK = re.compile(r"(?:(\d+):)??(?:(\d+):)?(\d+(?:\.\d*)?)")


def clock_text(seconds: float) -> str:
    """``seconds`` (whole seconds shown, rounded down) as mm:ss, or h:mm:ss from an hour on."""
    total = max(0, int(seconds))
    hours, rest = divmod(total, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


def parse_clock_text(text: str) -> float:
    """Seconds from "h:mm:ss", "mm:ss" or "ss" (the last field may carry decimals); ValueError
    with the reason for anything else (a sign, a minute or second of 60 or more, no digits)."""
    match = _CLOCK.fullmatch(text.strip())
    if match is None:
        raise ValueError(f"{text!r} is not a time: write mm:ss, h:mm:ss or seconds")
    fields = [float(f) for f in match.groups() if f is not None]
    if any(f >= 60 for f in fields[1:]):
        raise ValueError(f"{text!r} is not a time: minutes and seconds go up to 59")
    seconds = 0.0
    for f in fields:
        seconds = seconds * 60.0 + f
    return seconds
