"""The training attempts' reports and their summary against the paper's Table 3 (issue 19).

Each attempt is one JSON file (and a Markdown twin a trainer reads): who, which scenario, guidance
on or off, each stage's seconds as the console timed them, how it ended, the collisions, and the
attempt's recording. :func:`summarize` groups attempts by guidance and gives, per stage, the
mean and spread of the completed ones; :func:`plot_summary` draws that beside the paper's two
columns. Pure but for the file functions at the end.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path

from console.core.stages import TIMED_STAGES
from console.reports import markdown_table

REPORT_PREFIX = "training_attempt_"


class Outcome(StrEnum):
    """How an attempt ended."""

    COMPLETED = "completed"  # the console's stages reached done
    TIMED_OUT = "timed out"  # the attempt's time limit passed first
    ABANDONED = "abandoned"  # the trainer started another, or the session ended


@dataclass(frozen=True)
class AttemptReport:
    trainee: str
    scenario: str
    guidance: bool
    seed: int
    started_utc: str  # ISO 8601, seconds
    outcome: Outcome
    duration_s: float  # from the attempt's start to its end
    time_limit_s: float  # what the trainer allowed
    stage_times_s: dict[str, float]  # per stage name, as the console timed it
    reached: str  # the stage the attempt was in at its end ("done" when completed)
    collisions: int  # the quick-hitch's contacts with the coupling or the attachment's body
    locked: bool  # the simulated lock pin went through (the machine's truth)
    recording: str | None = None  # the attempt's recording's file name, if recorded
    attempt: int = 1  # its number in the session
    drops: int = 0  # times the shaft left the hook (docked too far from the plan: it fell back)
    notes: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict:
        data = asdict(self)
        data["outcome"] = str(self.outcome)
        return data

    @staticmethod
    def from_json(data: dict) -> AttemptReport:
        fields = dict(data)
        fields["outcome"] = Outcome(fields["outcome"])
        fields["stage_times_s"] = {str(k): float(v) for k, v in fields["stage_times_s"].items()}
        return AttemptReport(**fields)


@dataclass(frozen=True)
class StageStats:
    """One stage's seconds over the completed attempts of one guidance setting."""

    n: int
    mean_s: float
    sd_s: float  # sample standard deviation (0 for one attempt)
    min_s: float
    max_s: float


@dataclass(frozen=True)
class GuidanceSummary:
    guidance: bool
    attempts: int
    completed: int
    stages: dict[str, StageStats]  # per stage, and "total"
    collisions_per_attempt: float


def stage_stats(values: list[float]) -> StageStats:
    n = len(values)
    if n == 0:
        return StageStats(0, math.nan, math.nan, math.nan, math.nan)
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return StageStats(n, mean, sd, min(values), max(values))


def summarize(reports: list[AttemptReport]) -> dict[bool, GuidanceSummary]:
    """Per guidance setting (True: on), the completed attempts' stage times (an attempt that did
    not finish has no time for the stages it never ended: it is counted, not averaged)."""
    out: dict[bool, GuidanceSummary] = {}
    for guidance in (True, False):
        group = [r for r in reports if r.guidance is guidance]
        if not group:
            continue
        done = [r for r in group if r.outcome is Outcome.COMPLETED]
        stages = {
            stage: stage_stats([r.stage_times_s.get(stage, 0.0) for r in done])
            for stage in TIMED_STAGES
        }
        stages["total"] = stage_stats(
            [sum(r.stage_times_s.get(s, 0.0) for s in TIMED_STAGES) for r in done]
        )
        collisions = sum(r.collisions for r in group) / len(group)
        out[guidance] = GuidanceSummary(guidance, len(group), len(done), stages, collisions)
    return out


def _cell(stats: StageStats) -> str:
    if stats.n == 0:
        return "–"
    return f"{stats.mean_s:.0f} ± {stats.sd_s:.0f} s"


def summary_rows(
    summary: dict[bool, GuidanceSummary], paper_times_s: dict[str, dict[str, float]]
) -> list[list[str]]:
    """The comparison as a table: per stage, the trainees' mean ± SD without and with guidance,
    then the paper's two columns (assets/console.toml [paper_table3])."""
    header = ["stage"]
    for guidance in (False, True):
        if guidance in summary:
            s = summary[guidance]
            header.append(
                f"guidance {'on' if guidance else 'off'} ({s.completed} of {s.attempts} done)"
            )
    header += ["paper, without planning", "paper, with planning"]
    rows = [header]
    without = paper_times_s.get("without_planning_s", {})
    with_ = paper_times_s.get("with_planning_s", {})
    for stage in (*TIMED_STAGES, "total"):
        row = [str(stage)]
        for guidance in (False, True):
            if guidance in summary:
                row.append(_cell(summary[guidance].stages[stage]))
        if stage == "total":
            row += [f"{sum(without.values()):.0f} s", f"{sum(with_.values()):.0f} s"]
        else:
            row += [f"{without.get(stage, math.nan):.0f} s", f"{with_.get(stage, math.nan):.0f} s"]
        rows.append(row)
    return rows


def plot_summary(
    summary: dict[bool, GuidanceSummary],
    paper_times_s: dict[str, dict[str, float]],
    path: Path,
) -> None:
    """Per stage, bars: the trainees' mean with their spread (one SD as the error bar) without
    and with guidance, beside the paper's Table 3; saved as ``path`` (PNG, SVG or PDF, by its
    suffix). Raises ValueError for a suffix matplotlib cannot write."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = list(TIMED_STAGES)

    def trainees(guidance: bool, colour: str) -> list[tuple[str, list, list | None, str]]:
        if guidance not in summary:
            return []
        s = summary[guidance]
        label = (
            f"trainees, guidance {'on' if guidance else 'off'} ({s.completed}/{s.attempts} done)"
        )
        means = [s.stages[st].mean_s for st in stages]
        return [(label, means, [s.stages[st].sd_s for st in stages], colour)]

    def paper(key: str, label: str, colour: str) -> list[tuple[str, list, list | None, str]]:
        return [(label, [paper_times_s[key][st] for st in stages], None, colour)]

    # each without-guidance bar beside its paper counterpart, then the with-guidance pair
    series = (
        paper("without_planning_s", "paper, without planning", "#bbbbbb")
        + trainees(False, "#e07b39")
        + paper("with_planning_s", "paper, with planning", "#777777")
        + trainees(True, "#2f8fdd")
    )
    figure, axes = plt.subplots(figsize=(9, 4.8), dpi=110)
    width = 0.8 / len(series)
    for k, (label, means, spreads, colour) in enumerate(series):
        x = [i + (k - (len(series) - 1) / 2) * width for i in range(len(stages))]
        heights = [0.0 if not math.isfinite(m) else m for m in means]
        errors = None if spreads is None else [0.0 if not math.isfinite(e) else e for e in spreads]
        axes.bar(x, heights, width, label=label, color=colour, yerr=errors, capsize=3)
    axes.set_xticks(range(len(stages)), [str(s) for s in stages])
    axes.set_ylabel("time in stage (s)")
    axes.set_title("Attachment change per stage: trainees (mean ± SD) against the paper's Table 3")
    axes.legend(fontsize=8)
    axes.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    try:
        figure.savefig(path)
    finally:
        plt.close(figure)


def markdown_report(report: AttemptReport, paper_times_s: dict[str, dict[str, float]]) -> str:
    """The attempt for a trainer to read: who, what, how it ended, the stage times beside the
    paper's."""
    rows = [["stage", "this attempt", "paper, without planning", "paper, with planning"]]
    for stage in TIMED_STAGES:
        rows.append(
            [
                str(stage),
                f"{report.stage_times_s.get(stage, 0.0):.0f} s",
                f"{paper_times_s['without_planning_s'][stage]:.0f} s",
                f"{paper_times_s['with_planning_s'][stage]:.0f} s",
            ]
        )
    lines = [
        f"# Training attempt {report.attempt}: {report.trainee}, {report.scenario}",
        "",
        f"- started {report.started_utc}, guidance {'on' if report.guidance else 'off'}, "
        f"seed {report.seed}",
        f"- outcome: **{report.outcome}** after {report.duration_s:.0f} s "
        f"of {report.time_limit_s:.0f} s allowed (in {report.reached}); "
        f"lock {'closed' if report.locked else 'not closed'}; "
        f"collisions {report.collisions}; the attachment fell from the hook {report.drops}x",
        f"- recording: {report.recording or 'none (train without --record-dir)'}",
        "",
        markdown_table(rows),
    ]
    return "\n".join(lines) + "\n"


def report_stem(report: AttemptReport) -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in report.trainee) or "trainee"
    stamp = report.started_utc.replace("-", "").replace(":", "")
    return f"{REPORT_PREFIX}{stamp}_{report.scenario}_{safe}_{report.attempt}"


def write_attempt_report(
    folder: Path, report: AttemptReport, paper_times_s: dict[str, dict[str, float]]
) -> Path:
    """``training_attempt_<start>_<scenario>_<trainee>_<n>.json`` and ``.md`` in ``folder``;
    the JSON's path. Raises OSError."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / (report_stem(report) + ".json")
    path.write_text(json.dumps(report.to_json(), indent=2) + "\n", encoding="utf-8")
    path.with_suffix(".md").write_text(markdown_report(report, paper_times_s), encoding="utf-8")
    return path


def load_attempt_reports(folder: Path) -> tuple[list[AttemptReport], list[str]]:
    """Every attempt report in ``folder`` (and its subfolders), oldest first, and a line for
    each file that is not one (named, with why)."""
    reports, problems = [], []
    for path in sorted(folder.rglob(f"{REPORT_PREFIX}*.json")):
        try:
            reports.append(AttemptReport.from_json(json.loads(path.read_text(encoding="utf-8"))))
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
            problems.append(f"{path}: not an attempt report ({exc})")
    reports.sort(key=lambda r: (r.started_utc, r.attempt))
    return reports, problems


def utc_stamp(at_s: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(at_s))
