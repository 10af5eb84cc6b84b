"""The console built in one place, for ``demo``, ``serve``, the benchmark scripts and the tests.

A console is: a sensor source and a camera source (live, a replay, or a test's
own), the camera's pipeline (in a worker process, or in-process), the view on
a viser server, and the tick that joins them (console.app). Heavy modules are
imported inside the functions, so that the command line starts the camera's
worker before it loads them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import viser

    from console.app import ConsoleApp, SessionClock, TickObserver, TickPublisher
    from console.camera.intrinsics import CameraIntrinsics
    from console.camera.sources import CameraSource
    from console.camera.worker import CameraWorker
    from console.config import ConsoleConfigs
    from console.sensors.source import SensorSource
    from console.station import Station
    from console.view.lever_controls import Remote
    from console.view.replay_controls import Playback

# What the camera's worker process runs, by name: it imports the pipeline itself, at its priority.
CAMERA_PIPELINE = "console.pipeline:CameraPipeline"


def start_camera_worker() -> CameraWorker:
    """The camera's worker process, spawned at once: its imports run while the console starts."""
    from console.camera.worker import CameraWorker

    return CameraWorker(CAMERA_PIPELINE).start()


def build_console(
    server: viser.ViserServer,
    configs: ConsoleConfigs,
    sensors: SensorSource,
    camera: CameraSource,
    intrinsics: CameraIntrinsics,
    *,
    worker: CameraWorker | None = None,
    clock: SessionClock | None = None,
    playback: Playback | None = None,
    report_dir: Path | None = None,
    report_source: str = "the live robot",
    observer: TickObserver | None = None,
    station: Station | None = None,
    publisher: TickPublisher | None = None,
    remote: Remote | None = None,
) -> ConsoleApp:
    """The console on these sources: the camera's work in ``worker`` (or in-process without
    one), the session's time from ``clock`` (the monotonic clock without one), a replay's
    controls for ``playback``, the operator chosen by ``station`` (one with a fresh operator
    code without one); not started (``ConsoleApp.start``, or ``step`` by hand)."""
    from console.app import ConsoleApp, LiveClock
    from console.pipeline import CameraPipeline, CameraStage, InProcessCamera
    from console.station import Station, new_operator_code
    from console.view.console_view import ConsoleView

    pipeline_args = (configs.robot, configs.attachments, intrinsics, configs.tracking)
    if worker is not None:
        processor = worker.setup(*pipeline_args)
    else:
        processor = InProcessCamera(CameraPipeline(*pipeline_args))
    stage = CameraStage(camera, sensors, processor, stale_after_s=configs.tolerances.stale_after_s)
    view = ConsoleView(
        server,
        configs.robot,
        configs.shape,
        configs.attachments,
        configs.paper_times_s,
        station or Station(new_operator_code()),
        playback=playback,
        tolerances=configs.tolerances,
        remote=remote,
    )
    app = ConsoleApp(
        configs,
        sensors,
        stage,
        view,
        clock or LiveClock(),
        report_dir=report_dir,
        report_source=report_source,
        observer=observer,
        publisher=publisher,
    )
    stage.stage = app.stage  # the camera draws the stage's guidance on its image
    stage.annotate = lambda: view.guidance_shown  # ... and nothing at all when it is hidden
    return app
