"""The timing report of one attachment change, like the paper's Table 3, as Markdown and JSON files.

``timing_table`` is the table itself (pure); ``write_timing_report`` saves it
under a time-stamped name so no change overwrites another.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from console.core.stages import TIMED_STAGES


def default_report_dir() -> Path:
    """Where reports go unless told: the user's state folder, not the working tree
    ($XDG_STATE_HOME/demolition-console/reports, ~/.local/state/... without it)."""
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "demolition-console" / "reports"


def replay_source(recording: Path) -> str:
    """Where a change was seen, for its report: a replay of this recording."""
    return f"a replay of the recording {recording.name} ({recording})"


def live_source(serial: str, camera: str) -> str:
    """Where a change was seen, for its report: the robot, on this link and camera."""
    return f"the live robot (serial {serial}, camera {camera})"


# Column titles for the paper's Table 3, keyed as in assets/console.toml [paper_table3].
PAPER_COLUMNS = {
    "without_planning_s": "paper, without planning",
    "with_planning_s": "paper, with planning",
}


def timing_table(
    stage_times_s: dict[str, float], paper_times_s: dict[str, dict[str, float]]
) -> list[list[str]]:
    """Rows: a header, one per stage, the total; this change's seconds, then each paper column."""
    columns = list(paper_times_s)
    rows = [["stage", "this change"] + [PAPER_COLUMNS.get(c, c) for c in columns]]
    for stage in TIMED_STAGES:
        rows.append(
            [stage, f"{stage_times_s.get(stage, 0.0):.0f} s"]
            + [f"{paper_times_s[c][stage]:.0f} s" for c in columns]
        )
    rows.append(
        ["total", f"{sum(stage_times_s.get(s, 0.0) for s in TIMED_STAGES):.0f} s"]
        + [f"{sum(paper_times_s[c].values()):.0f} s" for c in columns]
    )
    return rows


def markdown_table(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(row) + " |" for row in rows[1:]]
    return "\n".join(lines)


def write_timing_report(
    folder: Path,
    stage_times_s: dict[str, float],
    paper_times_s: dict[str, dict[str, float]],
    attachment: str | None,
    finished_at: float | None = None,
    source: str = "the live robot",
) -> Path:
    """Write ``attachment_change_<UTC time>.md`` and ``.json`` into ``folder``; the Markdown file's
    path. ``source`` says where the change was seen (the live robot, or a replay of a
    recording, named)."""
    finished_at = time.time() if finished_at is None else finished_at
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(finished_at))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"attachment_change_{stamp}.md"
    n = 1
    # two changes in one second: both kept
    while path.exists() or path.with_suffix(".json").exists():
        n += 1
        path = folder / f"attachment_change_{stamp}_{n}.md"
    finished = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(finished_at))
    title = f"# Attachment change, {finished}\n\n"
    body = f"Attachment: {attachment or 'unknown'}\n\nSeen on: {source}\n\n" + markdown_table(
        timing_table(stage_times_s, paper_times_s)
    )
    path.write_text(title + body + "\n", encoding="utf-8")
    data = {
        "finished_utc": stamp,
        "attachment": attachment,
        "source": source,
        "stage_times_s": {s: round(stage_times_s.get(s, 0.0), 3) for s in TIMED_STAGES},
        "paper_table3_s": paper_times_s,
    }
    path.with_suffix(".json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return path
