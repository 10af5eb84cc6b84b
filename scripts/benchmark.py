"""Benchmark of the planning core against SPEC 7; prints one JSON line.

Runs pinned to one core. Each figure is a median over repeats (this 2-core
machine is shared and noisy). Baselines in the same run: the paper's
Algorithm 1 as a plain per-candidate loop at 0.05 deg steps (what the exact
solve replaces, and how far its answer lands from the exact one), and for the
serial parser, splitting the stream at delimiters and checking CRCs alone,
and for the tags, cv2's own APRILTAG corner refinement (as accurate as ours).
The console's rows come from scripts/console_latency.py (the demo pipeline at
100 Hz with websocket clients in a process of their own, one page, then 3
and 10 pages at once for the "viewers" figures; its latencies are
percentiles over every frame of BENCHMARK_LATENCY_RUNS runs, default 3, with
each run's p99 and the host's steal time beside them; baseline: viser's default 1/60 s message
window instead of a flush per tick; "foxglove_bridge": one more run with the live Foxglove
bridge on and a Foxglove viewer subscribed to all of it, each tick's publish timed) and
scripts/console_startup.py (demo start to the first frame with the robot in
headless Chromium) and scripts/console_pixels.py (a sensor frame written to
the link to the page's pixels changing, in headless Chromium), both run
first and unpinned: the console and the browser are two programs. The
"recording" rows come from scripts/recording_scale.py (a recording of
BENCHMARK_RECORDING_MINUTES, default 60, at 30 Hz 1280x720 generated in a
temporary directory: start to the first frame, peak memory, seeks, the
recorder's CPU; baseline: the whole file read into memory first, on a
2-minute file), also unpinned. The "camera" rows come from
scripts/camera_accuracy.py (one tag ray-cast at BENCHMARK_CAMERA_DISTANCES_M,
default 1,2,3,4 m, under four conditions: the console's pose errors and time
per frame beside pupil-apriltags', the peer, on the same frames, one thread each). The
"training_rendered_camera" row is scripts/render_benchmark.py: the training mode's camera
(console/camera/rendered.py, OpenGL through EGL) per frame at 1280x720 and 960x540; the
"training" row is one console run on train's simulated robot (its 100 Hz link and its rendered
camera at 10 frames/s from a process on the other core) instead of the recording.

    .venv/bin/python scripts/benchmark.py
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import statistics
import sys
import time
import zlib
from collections.abc import Callable

import numpy as np

from console.config import load_attachment, load_robot
from console.core.docking import (
    ArmPlanePose,
    DockingGeometry,
    docking_geometry,
    ellipse_level,
    solve_docking_point,
)
from console.core.kinematics import inverse_kinematics, inverse_kinematics_batch
from console.core.placement import placement_map, tee_at_rest_in_world
from console.core.sensing import SensorFrame
from console.sensors.wire import DELIMITER, FrameParser, encode_frame

# SPEC 7 targets.
TARGETS = {
    "docking_solve_median_us": 1000.0,
    "placement_map_201_ms": 50.0,
    "ik_single_us": 5.0,
    "ik_batch_10k_ms": 2.0,
    "serial_parse_fps": 100_000.0,  # at least
    "tag_detect_pnp_1280x720_ms": 15.0,
    "sensor_to_update_sent_p99_ms": 5.0,
    "sensor_to_pixels_p90_ms": 100.0,
    "demo_start_to_first_frame_s": 5.0,
    "ten_viewers_sensor_to_sent_p99_ms": 5.0,  # to every viewer
}
VIEWERS = (1, 3, 10)  # pages reading at once: the sweep's, 1 the baseline of the others
PARSE_FRAMES = 50_000
# runs of the console's 100 Hz pipeline
LATENCY_RUNS = int(os.environ.get("BENCHMARK_LATENCY_RUNS", "3"))
BASELINE_STEP_RAD = math.radians(0.05)
# the camera's accuracy against a peer (camera_accuracy.py), at these distances (m)
CAMERA_DISTANCES_M = os.environ.get("BENCHMARK_CAMERA_DISTANCES_M", "1,2,3,4")


def pin_to_one_core() -> int | None:
    try:
        core = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return core
    except (AttributeError, OSError):
        return None


def median_seconds(fn: Callable[[], object], repeats: int, inner: int = 1) -> float:
    fn()  # warm up caches and lazy imports
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - start) / inner)
    return statistics.median(samples)


def algorithm1_plain_loop(g: DockingGeometry) -> tuple[float, float]:
    """Algorithm 1 as printed, one candidate at a time, every angle at 0.05 deg: (alpha, d)."""
    lift = np.arange(0.0, -g.max_lift_rad - 1e-12, -BASELINE_STEP_RAD)
    tee_path = (
        g.support_m
        + g.support_radius_m
        * np.c_[np.cos(g.tee_about_support_rad + lift), np.sin(g.tee_about_support_rad + lift)]
    )
    turn = np.arange(-math.pi / 2, 1e-12, BASELINE_STEP_RAD)
    best_alpha, best_d = math.nan, math.inf
    for alpha in np.arange(math.pi / 2, math.pi + 1e-12, BASELINE_STEP_RAD):
        joint4 = g.hitch_radius_m * np.array([math.cos(alpha), math.sin(alpha)])
        height = tee_path[:, 1] - joint4[1]
        x_hitch = joint4[0] + np.sqrt(np.maximum(g.hitch_radius_m**2 - height**2, 0.0))
        hitch_axis = np.arcsin(np.clip(height / g.hitch_radius_m, -1, 1)) + g.hitch_axis_lead_rad
        aligned = np.flatnonzero(hitch_axis >= g.rz_t_rad + lift)
        stop = aligned[0] if aligned.size else lift.size - 1
        d = float(np.max(np.abs(tee_path[: stop + 1, 0] - x_hitch[: stop + 1])))
        if d < best_d:
            best_alpha, best_d = float(alpha), d
        towards_tee = math.atan2(-joint4[1], -joint4[0])
        edge = (
            joint4 + g.edge_radius_m * np.c_[np.cos(towards_tee + turn), np.sin(towards_tee + turn)]
        )
        if np.min(ellipse_level(g, edge)) <= 1.0:
            break
    return best_alpha, best_d


def parse_rates() -> tuple[float, float]:
    """(frames/s of the parser, frames/s of only splitting at delimiters and checking CRCs: a floor
    for any parser)."""
    frames = [
        SensorFrame(i & 0xFFFF, i / 100, (0.1, 0.2, 0.3, 0.05), 0.1, 0.01, -0.02, False, False, 0)
        for i in range(PARSE_FRAMES)
    ]
    data = b"".join(encode_frame(f) for f in frames)
    chunks = [data[i : i + 4096] for i in range(0, len(data), 4096)]  # as a port delivers them

    def parser_run() -> None:
        parser = FrameParser()
        for chunk in chunks:
            parser.feed(chunk)
        assert parser.counters.frames == PARSE_FRAMES

    def split_only() -> None:
        for piece in data.split(DELIMITER):
            zlib.crc32(piece)

    return PARSE_FRAMES / median_seconds(parser_run, repeats=5), PARSE_FRAMES / median_seconds(
        split_only, repeats=5
    )


# The detection figures' frames: the robot's camera at preparation, joint 4 swinging by this much
# a frame (3 degrees a second at 10 frames a second, the operator's slow turn), so that the
# quick-hitch's tags move while the hammer's lie still, as through a change
DETECTION_FRAMES = 10
DETECTION_SWING_DEG = 0.3


def detection_times() -> tuple[float, float, float, float]:
    """(ms for tag detection + PnP of a 1280 x 720 frame from the robot's own camera with every
    tag it sees at preparation (the quick-hitch's two and the hammer's two), the whole frame
    searched, in a stream of frames with the arm moving; the same around the last frame's tags
    (a stream's usual frame); the same on a stream's first frame, nothing remembered of the
    frames before (the tags' print models, made once per stream, kept); ms with cv2's APRILTAG
    refinement), on one thread, the images decoded. Medians over the frames of two passes back
    and forth through the stream, after one untimed."""
    import cv2

    from console.camera.detect import DICTIONARY, TagDetector, detect_tags
    from console.camera.intrinsics import load_intrinsics
    from console.camera.synthetic import Lighting, docking_scene, render
    from console.core.compensation import frame_in_link
    from console.core.cylinders import link_frames

    robot, hammer = load_robot(), load_attachment("breaker_hammer")
    camera = load_intrinsics()
    T_base_tee = tee_at_rest_in_world(hammer)
    T_base_tee[:3, 3] = (2.8, 0.0, 0.485)
    images = []
    for k in range(DETECTION_FRAMES):
        q = np.radians([0.0, 87.3, -99.6, -58.6 + DETECTION_SWING_DEG * k, 103.5])
        # where assets/robot.toml [camera_mount] puts the camera on the turret
        view = link_frames(robot.arm, q)[1] @ frame_in_link(robot.camera_mount)
        scene = docking_scene(robot, q, [(hammer, T_base_tee)], view)
        # the same floor in every frame, the sensor's noise (2 grey levels) afresh in each
        gray = cv2.cvtColor(render(camera, scene, Lighting(blur_px=0.6)), cv2.COLOR_BGR2GRAY)
        noise = np.random.default_rng(k).normal(0.0, 2.0, gray.shape)
        noisy = np.clip(np.round(gray + noise), 0, 255).astype(np.uint8)
        images.append(cv2.cvtColor(noisy, cv2.COLOR_GRAY2BGR))
    sizes = {plate.tag_id: plate.size_m for plate in (*robot.reference_tags, *hammer.tags)}
    for image in images:
        found = {d.tag_id for d in detect_tags(image, camera, sizes)}
        assert found == set(sizes), f"the benchmark frames show tags {found}, not {set(sizes)}"
    # back and forth, no frame twice in a row: each frame moved a step from the one before
    back_and_forth = [*images, *images[-2:0:-1]]
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)

    def per_frame_ms(detector: TagDetector, first_frame: bool = False) -> float:
        for image in back_and_forth:  # once untimed: caches, and the tags' print models
            detect_tags(image, camera, sizes, detector)
        samples = []
        for image in back_and_forth * 2:
            if first_frame:
                detector.forget()
            start = time.perf_counter()
            detect_tags(image, camera, sizes, detector)
            samples.append(time.perf_counter() - start)
        return statistics.median(samples) * 1e3

    whole = per_frame_ms(TagDetector(full_every=0))
    around = per_frame_ms(TagDetector(full_every=10**9))
    first = per_frame_ms(TagDetector(full_every=0), first_frame=True)
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    apriltag = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARY), parameters)
    baseline = median_seconds(
        lambda: apriltag.detectMarkers(cv2.cvtColor(images[0], cv2.COLOR_BGR2GRAY)), repeats=5
    )
    cv2.setNumThreads(threads)
    return whole, around, first, baseline * 1e3


def console_figures() -> dict:
    """The console's rows (SPEC 7): sensor frame in -> update sent at 100 Hz, traffic per tick."""
    import console_latency

    # the p99 of one 10 s run rests on its worst ~10 frames, so one burst of the host's steal moves
    # it: the percentiles are over every frame of all the runs, each run's p99 and its steal beside
    # them
    runs = [console_latency.run() for _ in range(LATENCY_RUNS)]
    windowed = console_latency.run(flush_each_tick=False)
    # the same with the live Foxglove bridge on and a Foxglove viewer subscribed to every topic
    # (issue 18: SPEC 7's p99 with it on), as many runs as without it, pooled alike
    bridged_runs = [console_latency.run(foxglove=True) for _ in range(LATENCY_RUNS)]
    bridged = bridged_runs[0]
    # on train's simulated robot: its 100 Hz link and its rendered camera's 10 frames/s from a
    # process on the other core (issue 19: together they leave SPEC 7's figures met)
    trained = console_latency.run(training=True)
    ours = runs[0]
    no_mesh = not any("Mesh" in t or "Glb" in t for run in runs for t in run["message_types"])

    def pooled_ms(key: str, percentile: float) -> float:
        return round(
            float(np.percentile([v for run in runs for v in run[key]], percentile)) * 1e3, 2
        )

    return {
        "sensor_to_update_sent_p50_ms": pooled_ms("sent_s", 50),
        "sensor_to_update_sent_p99_ms": pooled_ms("sent_s", 99),
        "sensor_to_update_sent_p99_each_run_ms": [run["sent_ms"][1] for run in runs],
        "sensor_to_update_sent_max_ms": pooled_ms("sent_s", 100),
        "steal_ms_each_run": [run["steal_ms"] for run in runs],
        "sensor_to_client_p50_ms": pooled_ms("received_s", 50),
        "sensor_to_client_p99_ms": pooled_ms("received_s", 99),
        "ticks_per_s": ours["ticks_per_s"],
        "sensor_frames_per_s": ours["sensor_frames_per_s"],
        "no_backlog_every_run": all(
            run["ticks_per_s"] >= 0.95 * run["sensor_frames_per_s"] for run in runs
        ),
        "bytes_per_tick": ours["bytes_per_tick"],
        "first_scene_bytes": ours["first_scene_bytes"],
        "per_tick_message_types": ours["message_types"],
        "per_tick_sends_no_mesh": no_mesh,
        "baseline_viser_window_client_p50_ms": windowed["received_ms"][0],
        "baseline_viser_window_client_p99_ms": windowed["received_ms"][1],
        "viewers": viewer_figures(ours),
        "training": {
            "sensor_to_update_sent_p50_ms": trained["sent_ms"][0],
            "sensor_to_update_sent_p99_ms": trained["sent_ms"][1],
            "sensor_to_client_p99_ms": trained["received_ms"][1],
            "ticks_per_s": trained["ticks_per_s"],
            "sensor_frames_per_s": trained["sensor_frames_per_s"],
            "sensor_gap_p50_p99_ms": trained["sensor_gap_ms"],
            "camera_frames_per_s": trained["camera_frames_per_s"],
            "steal_ms": trained["steal_ms"],
        },
        "foxglove_bridge": {
            "sensor_to_update_sent_p50_ms": round(
                float(np.percentile([v for r in bridged_runs for v in r["sent_s"]], 50)) * 1e3, 2
            ),
            "sensor_to_update_sent_p99_ms": round(
                float(np.percentile([v for r in bridged_runs for v in r["sent_s"]], 99)) * 1e3, 2
            ),
            "sensor_to_update_sent_p99_each_run_ms": [r["sent_ms"][1] for r in bridged_runs],
            "ticks_per_s": min(r["ticks_per_s"] for r in bridged_runs),
            "steal_ms_each_run": [r["steal_ms"] for r in bridged_runs],
            **bridged["foxglove"],
        },
    }


def viewer_figures(one_viewer: dict) -> dict:
    """For 1, 3 and 10 pages reading at once (one client process, a thread each, on the other
    core): sensor frame in -> sent on every page's websocket, and at every page; how far the
    slowest page lags and whether it misses updates; bytes per tick per page. The one-page run
    is the latency runs' first, the baseline of the others."""
    import console_latency

    figures = {}
    for viewers in VIEWERS:
        run = one_viewer if viewers == 1 else console_latency.run(viewers=viewers)
        figures[str(viewers)] = {
            "pages_connected": run["pages_connected"],
            "sensor_to_sent_p50_ms": run["sent_ms"][0],
            "sensor_to_sent_p99_ms": run["sent_ms"][1],
            "sensor_to_client_p99_ms": run["received_ms"][1],
            "page_lag_p99_ms": run["page_lag_ms"][1],
            "slowest_page_updates_per_tick": run["slowest_page_updates_per_tick"],
            "ticks_per_s": run["ticks_per_s"],
            "sensor_frames_per_s": run["sensor_frames_per_s"],
            "bytes_per_tick_per_viewer": run["bytes_per_tick"],
            "steal_ms": run["steal_ms"],
        }
    return figures


def main() -> None:
    # stdout is for the one JSON line: whatever the servers and subprocesses print goes to stderr
    with contextlib.redirect_stdout(sys.stderr):
        line = measure()
    print(json.dumps(line))


def measure() -> dict:
    import console_pixels
    import console_startup

    # Start-up and pixels first and unpinned: the console and the browser are two programs, each
    # with a core.
    import recording_scale

    startup = console_startup.demo_start_to_first_frame_s()
    pixels = console_pixels.measure()
    recording = recording_scale.measure()
    core = pin_to_one_core()
    robot, hammer = load_robot(), load_attachment("breaker_hammer")
    tee = ArmPlanePose(2.8, 0.485, hammer.rest_rz_rad)
    at_origin = ArmPlanePose(0.0, 0.0, hammer.rest_rz_rad)

    solve = median_seconds(lambda: solve_docking_point(robot, hammer, tee), repeats=400)
    region = median_seconds(lambda: placement_map(robot, hammer, hammer.rest_rz_rad), repeats=30)
    plan = solve_docking_point(robot, hammer, tee)
    j4 = plan.joint4
    ik_one = median_seconds(
        lambda: inverse_kinematics(robot, j4.x_m, j4.z_m, j4.rz_rad), repeats=50, inner=2000
    )
    rng = np.random.default_rng(0)
    x, z = j4.x_m + rng.uniform(-0.5, 0.5, 10_000), j4.z_m + rng.uniform(-0.5, 0.5, 10_000)
    ik_batch = median_seconds(lambda: inverse_kinematics_batch(robot, x, z, j4.rz_rad), repeats=200)

    g = docking_geometry(robot, hammer, hammer.rest_rz_rad)
    baseline = median_seconds(lambda: algorithm1_plain_loop(g), repeats=7)
    alpha, baseline_d = algorithm1_plain_loop(g)
    exact = solve_docking_point(robot, hammer, at_origin)
    baseline_gap_m = g.hitch_radius_m * abs(alpha - exact.approach_angle_rad)

    parse_fps, split_fps = parse_rates()
    detect_ms, detect_roi_ms, detect_first_ms, apriltag_ms = detection_times()
    import camera_accuracy
    import render_benchmark

    # the training mode's rendered camera (issue 19): ms per frame, pinned like the rest
    rendered_camera = render_benchmark.render_times()
    camera = camera_accuracy.run(
        distances_m=tuple(float(d) for d in CAMERA_DISTANCES_M.split(",")),
    )
    figures = {
        "docking_solve_median_us": round(solve * 1e6, 1),
        "placement_map_201_ms": round(region * 1e3, 2),
        "ik_single_us": round(ik_one * 1e6, 2),
        "ik_batch_10k_ms": round(ik_batch * 1e3, 3),
        "serial_parse_fps": round(parse_fps),
        "tag_detect_pnp_1280x720_ms": round(detect_ms, 2),
        "tag_detect_pnp_around_last_tags_ms": round(detect_roi_ms, 2),
        "tag_detect_pnp_first_frame_ms": round(detect_first_ms, 2),
    }
    console = console_figures()
    figures["sensor_to_update_sent_p99_ms"] = console["sensor_to_update_sent_p99_ms"]
    figures["sensor_to_pixels_p90_ms"] = pixels["sensor_to_pixels_p90_ms"]
    figures["demo_start_to_first_frame_s"] = startup["demo_start_to_first_frame_s"]
    ten = console["viewers"]["10"]
    figures["ten_viewers_sensor_to_sent_p99_ms"] = ten["sensor_to_sent_p99_ms"]
    meets = {
        k: figures[k] is not None and figures[k] <= TARGETS[k]
        for k in TARGETS
        if k != "serial_parse_fps"
    }
    meets["serial_parse_fps"] = figures["serial_parse_fps"] >= TARGETS["serial_parse_fps"]
    # no backlog: a tick for (nearly) every frame of the 100 Hz link; per tick no mesh goes out
    meets["no_backlog_at_100_hz"] = console["no_backlog_every_run"]
    meets["per_tick_only_transforms_and_texts"] = console["per_tick_sends_no_mesh"]
    # every page connected keeps up: an update for (nearly) every tick, at every page, and the
    # console keeps its tick for every frame
    # SPEC 7's p99 with the live Foxglove bridge on and a Foxglove viewer subscribed (issue 18)
    meets["sensor_to_update_sent_p99_with_foxglove_ms"] = (
        console["foxglove_bridge"]["sensor_to_update_sent_p99_ms"]
        <= TARGETS["sensor_to_update_sent_p99_ms"]
    )
    # the same on train's simulated robot with its rendered camera (issue 19)
    training = console["training"]
    meets["sensor_to_update_sent_p99_in_training_ms"] = (
        training["sensor_to_update_sent_p99_ms"] <= TARGETS["sensor_to_update_sent_p99_ms"]
    )
    meets["training_link_and_camera_at_rate"] = (
        training["sensor_frames_per_s"] >= 95.0 and training["camera_frames_per_s"] >= 9.5
    )
    meets["no_viewer_falls_behind"] = all(
        v["pages_connected"] == int(n)
        and v["slowest_page_updates_per_tick"] >= 0.95
        and v["ticks_per_s"] >= 0.95 * v["sensor_frames_per_s"]
        for n, v in console["viewers"].items()
    )
    return {
        **figures,
        **{k: v for k, v in console.items() if k not in figures},
        **{k: v for k, v in pixels.items() if k not in figures},
        "demo_start_to_url_s": startup["demo_start_to_url_s"],
        "demo_start_to_connected_s": startup["demo_start_to_connected_s"],
        "baseline_algorithm1_loop_0p05deg_ms": round(baseline * 1e3, 1),
        "docking_speedup_vs_baseline": round(baseline / solve, 1),
        "baseline_joint4_error_mm": round(baseline_gap_m * 1e3, 3),
        "baseline_distance_error_m": round(baseline_d, 5),
        "exact_distance_error_m": round(exact.distance_error_m, 5),
        "baseline_split_and_crc_only_fps": round(split_fps),
        "baseline_cv2_apriltag_refinement_ms": round(apriltag_ms, 1),
        "meets_spec7": meets,
        "recording": recording,
        "camera": camera,
        "training_rendered_camera": rendered_camera,
        "pinned_core": core,
    }


if __name__ == "__main__":
    main()
