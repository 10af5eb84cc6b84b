"""The benchmark script runs and prints its one JSON line (figures are judged by a person, not
here)."""

import json
import os
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parent.parent / "scripts" / "benchmark.py"


def test_benchmark_prints_one_json_line():
    # one run of the console's pipeline (the script's own default is three, for a steadier p99)
    done = subprocess.run(
        [sys.executable, str(BENCHMARK)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "BENCHMARK_LATENCY_RUNS": "1"},
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    for key in (
        "docking_solve_median_us",
        "placement_map_201_ms",
        "ik_single_us",
        "ik_batch_10k_ms",
        "baseline_algorithm1_loop_0p05deg_ms",
        "docking_speedup_vs_baseline",
        "serial_parse_fps",
        "baseline_split_and_crc_only_fps",
        "tag_detect_pnp_1280x720_ms",
    ):
        assert figures[key] > 0
    assert (
        figures["sensor_to_update_sent_p99_ms"] > 0
        and len(figures["sensor_to_update_sent_p99_each_run_ms"]) == 1
    )
    # the baseline solves the same problem: its answer is within its 0.05 deg step of the exact one
    assert figures["baseline_joint4_error_mm"] < 1.2
