"""The benchmark script runs and prints its one JSON line: every figure there, a finite number
of its unit, the targets judged (the figures themselves are judged by a person, not here)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parent.parent / "scripts" / "benchmark.py"
sys.path.insert(0, str(BENCHMARK.parent))
from benchmark import TARGETS  # noqa: E402

# Plausible bounds per unit (a figure outside them is a unit slip, not a slow machine).
UNIT_BOUNDS = {
    "_us": (0.0, 1e7),
    "_ms": (0.0, 60_000.0),
    "_s": (0.0, 600.0),
    "_fps": (1.0, 1e9),
    "_mm": (0.0, 1000.0),
    "_m": (0.0, 10.0),
    "_per_s": (1.0, 10_000.0),
    "_mb": (1.0, 100_000.0),
}
FIGURES = (
    "docking_solve_median_us",
    "placement_map_201_ms",
    "ik_single_us",
    "ik_batch_10k_ms",
    "serial_parse_fps",
    "tag_detect_pnp_1280x720_ms",
    "tag_detect_pnp_around_last_tags_ms",
    "sensor_to_update_sent_p50_ms",
    "sensor_to_update_sent_p99_ms",
    "sensor_to_update_sent_max_ms",
    "sensor_to_client_p50_ms",
    "sensor_to_client_p99_ms",
    "sensor_to_pixels_p50_ms",
    "sensor_to_pixels_p90_ms",
    "browser_frame_render_p50_ms",
    "demo_start_to_first_frame_s",
    "demo_start_to_url_s",
    "demo_start_to_connected_s",
    "ticks_per_s",
    "sensor_frames_per_s",
    "baseline_algorithm1_loop_0p05deg_ms",
    "baseline_joint4_error_mm",
    "baseline_distance_error_m",
    "exact_distance_error_m",
    "baseline_split_and_crc_only_fps",
    "baseline_cv2_apriltag_refinement_ms",
    "baseline_viser_window_client_p50_ms",
    "baseline_viser_window_client_p99_ms",
    "ten_viewers_sensor_to_sent_p99_ms",
)
RECORDING_FIGURES = (
    "demo_start_to_first_frame_s",
    "short_file_demo_start_to_first_frame_s",
    "shipped_demo_start_to_first_frame_s",
    "demo_peak_rss_mb",
    "replay_open_to_first_image_s",
    "replay_peak_rss_mb",
    "seek_median_ms",
    "seek_max_ms",
    "baseline_load_s",
    "baseline_peak_rss_mb",
)
VIEWER_FIGURES = (
    "sensor_to_sent_p50_ms",
    "sensor_to_sent_p99_ms",
    "sensor_to_client_p99_ms",
    "page_lag_p99_ms",
    "ticks_per_s",
    "sensor_frames_per_s",
)


def _unit(key: str) -> str:
    return next(unit for unit in sorted(UNIT_BOUNDS, key=len, reverse=True) if key.endswith(unit))


def test_benchmark_prints_one_json_line():
    # one run of the console's pipeline (the script's own default is three, for a steadier p99)
    done = subprocess.run(
        [sys.executable, str(BENCHMARK)],
        capture_output=True,
        text=True,
        timeout=300,
        # and half a minute of recording (the script's own default is an hour) recorded for 3 s
        env={
            **os.environ,
            "BENCHMARK_LATENCY_RUNS": "1",
            "BENCHMARK_RECORDING_MINUTES": "0.5",
            "BENCHMARK_RECORD_SECONDS": "3",
            "BENCHMARK_CAMERA_DISTANCES_M": "2",
        },
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1
    figures = json.loads(lines[0])
    for key in FIGURES:
        value = figures[key]
        low, high = UNIT_BOUNDS[_unit(key)]
        assert isinstance(value, int | float) and not isinstance(value, bool), (key, value)
        assert math.isfinite(value) and low <= value <= high, (key, value)
    # the runs' own p99s and the host's steal beside the pooled figure, one entry per run
    assert len(figures["sensor_to_update_sent_p99_each_run_ms"]) == 1
    assert len(figures["steal_ms_each_run"]) == 1
    # every SPEC 7 target judged, as a yes or no
    meets = figures["meets_spec7"]
    assert set(TARGETS) <= set(meets) and all(isinstance(v, bool) for v in meets.values())
    # per tick, transforms and texts only (the message types viser sent in the steady state)
    assert figures["per_tick_sends_no_mesh"] is True
    assert not any("Mesh" in kind for kind in figures["per_tick_message_types"])
    # 1, 3 and 10 pages at once: every page connected and fed, the same bytes for each
    viewers = figures["viewers"]
    assert sorted(viewers, key=int) == ["1", "3", "10"]
    for count, run in viewers.items():
        assert run["pages_connected"] == int(count)
        for key in VIEWER_FIGURES:
            low, high = UNIT_BOUNDS[_unit(key)]
            assert math.isfinite(run[key]) and low <= run[key] <= high, (count, key, run[key])
        assert 0.5 < run["slowest_page_updates_per_tick"] < 1.5, (count, run)
        assert 100 < run["bytes_per_tick_per_viewer"] < 20_000, (count, run)
    assert figures["ten_viewers_sensor_to_sent_p99_ms"] == viewers["10"]["sensor_to_sent_p99_ms"]
    # the live Foxglove bridge's run: its viewer got /tf at the link's rate, the guidance at the
    # panel's, every tick sent, the cost per tick and the latency with it on beside the others
    bridge = figures["foxglove_bridge"]
    heard = bridge["viewer_messages_per_s"]
    assert heard["/tf"] > 80 and heard["/joint_states"] > 80, heard
    assert 5 < heard["/guidance/scene"] < 15, heard
    assert bridge["ticks_not_sent"] == 0
    assert len(bridge["sensor_to_update_sent_p99_each_run_ms"]) == 1  # as many as without it
    for key in ("sensor_to_update_sent_p99_ms", "send_max_ms"):
        assert math.isfinite(bridge[key]) and 0 < bridge[key] < 1000, (key, bridge[key])
    assert 0 < bridge["send_per_tick_ms"][0] <= bridge["send_per_tick_ms"][1]
    assert isinstance(meets["sensor_to_update_sent_p99_with_foxglove_ms"], bool)
    # the baseline solves the same problem: its answer is within its 0.05 deg step of the exact one
    assert figures["baseline_joint4_error_mm"] < 1.2
    # recordings at scale: a 30 Hz 1280x720 file generated, replayed, seeked, a recorder run
    recording = figures["recording"]
    assert recording["minutes"] == 0.5 and recording["images"] == 900
    for key in RECORDING_FIGURES:
        low, high = UNIT_BOUNDS[_unit(key)]
        value = recording[key]
        assert isinstance(value, int | float) and math.isfinite(value), (key, value)
        assert low <= value <= high, (key, value)
    assert len(recording["seek_each_ms"]) == 10
    assert recording["recorder"]["file_complete"] is True
    assert recording["recorder"]["images_per_s"] > 20  # the camera's 30 Hz, on a busy machine
    assert set(recording["meets_issue15"]) == {
        "first_frame_s",
        "peak_rss_mb",
        "seek_ms",
        "record_cpu_fraction_of_one_core",
        "recorder_missed_no_frame",
    }
    # the camera beside its peer on the same frames: both posed every clean frame
    camera = figures["camera"]
    assert camera["frames"] == 12 and camera["peer"].startswith("pupil-apriltags")
    for who in ("ours", "peer"):
        clean = camera["accuracy"]["clean"][who]["2m"]
        assert clean["position_mm"]["missed"] == 0 and clean["position_mm"]["worst"] < 50
        assert clean["rotation_deg"]["worst"] < 10  # the frames' conventions agree
    # the training mode's rendered camera, timed at both sizes
    rendered = figures["training_rendered_camera"]
    assert 0 < rendered["1280x720"]["median_ms"] < 1000 and rendered["library"].startswith(
        "moderngl"
    )
    # the console on train's simulated robot and rendered camera: both at their rates, judged
    trained = figures["training"]
    assert trained["sensor_frames_per_s"] > 80 and trained["camera_frames_per_s"] > 5, trained
    assert 0 < trained["sensor_to_update_sent_p99_ms"] < 1000, trained
    gap_p50, gap_p99 = trained["sensor_gap_p50_p99_ms"]
    assert 0 < gap_p50 <= gap_p99, trained  # the link's pace, as the reader saw it
    assert isinstance(meets["sensor_to_update_sent_p99_in_training_ms"], bool)
    # the JSON and protobuf images hold the same JPEG: within a few bytes of each other stored
    sizes = recording["encoding_per_image"]
    assert abs(sizes["protobuf_bytes"] - sizes["jpeg_bytes"]) < 64
    assert sizes["json_base64_bytes"] > 1.3 * sizes["jpeg_bytes"]
