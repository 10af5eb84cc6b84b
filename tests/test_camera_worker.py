"""The camera pipeline in its own process gives what it gives in-process, and a dead worker is
replaced."""

import os
import time

import numpy as np
import pytest

from console.assembly import CAMERA_PIPELINE
from console.camera import worker as worker_module
from console.camera.estimator import CameraJob
from console.camera.worker import RESTART_BACKOFF_S, WORKER_NICE, CameraWorker
from console.config import attachment_names, load_attachment, load_tracking
from console.core.tracking import TrackState
from console.pipeline import CameraPipeline
from console.recording import schemas
from console.recording.session import read_session
from console.recording.simulate import demo_path


@pytest.fixture(scope="module")
def demo():
    session = read_session(demo_path())
    return session, session.intrinsics, session.messages[schemas.JOINTS], None


def _jobs(demo, first_s: float, count: int):
    session, _, joints, _ = demo
    start = session.start_ns
    frames = [
        (i, (t - start) / 1e9, jpeg)
        for i, (t, jpeg) in enumerate(session.images)
        if (t - start) / 1e9 >= first_s
    ]
    joint_times = np.array([(t - start) / 1e9 for t, _ in joints])
    for index, at_s, jpeg in frames[:count]:
        state = joints[int(np.searchsorted(joint_times, at_s)) - 1][1]
        q = np.array([np.nan if v is None else v for v in state["position_rad"]], dtype=float)
        yield CameraJob(index, at_s, None, jpeg, q, change=1)


def _side_args(robot, demo) -> tuple:
    return (
        robot,
        {name: load_attachment(name) for name in attachment_names()},
        demo[1],
        load_tracking(),
    )


def test_worker_results_equal_in_process_results(robot, demo):
    pipeline = CameraPipeline(*_side_args(robot, demo))
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    try:
        for job in _jobs(demo, 45.0, 6):
            ours, theirs = pipeline.process(job), worker.process(job)
            mine, its = ours.estimate, theirs.estimate
            assert its.index == job.index and its.tracked.state == mine.tracked.state
            if mine.tracked.T_base_tee is not None:
                np.testing.assert_allclose(
                    its.tracked.T_base_tee, mine.tracked.T_base_tee, atol=1e-12
                )
                assert theirs.solution.usable == ours.solution.usable
                assert (
                    theirs.solution.base_target.tee_target == ours.solution.base_target.tee_target
                )
            assert theirs.panel_jpeg == ours.panel_jpeg
        # the demo at 45 s: the hammer in view, tracked after a few frames
        assert mine.tracked.state is TrackState.TRACKING
    finally:
        worker.stop()


def test_a_dead_worker_is_restarted(robot, demo):
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    try:
        jobs = list(_jobs(demo, 45.0, 2))
        assert worker.process(jobs[0]).estimate.index == jobs[0].index
        worker._process.kill()
        worker._process.join()
        with pytest.raises(RuntimeError, match="restarted"):
            worker.process(jobs[1])
        with pytest.raises(RuntimeError, match="restarting"):  # not replaced in a tight loop
            worker.process(jobs[1])
        time.sleep(RESTART_BACKOFF_S[0] + 0.1)
        assert worker.process(jobs[1]).estimate.index == jobs[1].index  # the new one works
    finally:
        worker.stop()


def test_a_bad_frame_is_an_error_not_the_end(robot, demo):
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    try:
        with pytest.raises(RuntimeError):
            worker.process(CameraJob(0, 0.0, None, b"not a jpeg", None, change=1))
        good = next(_jobs(demo, 45.0, 1))
        assert worker.process(good).estimate.index == good.index
    finally:
        worker.stop()


def test_stop_ends_an_idle_worker_and_never_restarts_it(robot, demo):
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    process = worker._process
    worker.stop()
    assert not process.is_alive()
    with pytest.raises(RuntimeError, match="stopping"):
        worker.process(next(_jobs(demo, 45.0, 1)))
    assert worker._process is None  # nothing was started again


needs_idle_policy = pytest.mark.skipif(
    not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's"
)


def _policies(pid: int) -> set[int]:
    """The scheduling policy of every thread of the process (OpenCV runs threads of its own)."""
    return {os.sched_getscheduler(int(tid)) for tid in os.listdir(f"/proc/{pid}/task")}


def _may_leave_idle() -> bool:
    """Leaving SCHED_IDLE at nice WORKER_NICE takes root or an RLIMIT_NICE of 20 - WORKER_NICE."""
    import resource

    return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_NICE)[0] >= 20 - WORKER_NICE


@needs_idle_policy
def test_a_ready_worker_runs_at_idle_priority(robot, demo):
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    try:
        # while it imports
        assert os.getpriority(os.PRIO_PROCESS, worker._process.pid) == WORKER_NICE
        job = next(_jobs(demo, 45.0, 1))
        assert worker.process(job).estimate.index == job.index
        assert _policies(worker._process.pid) == {os.SCHED_IDLE}  # every thread, OpenCV's too
    finally:
        worker.stop()


@needs_idle_policy
@pytest.mark.parametrize("may_leave_idle", [True, False])
def test_a_starved_worker_goes_back_to_its_nice_level(
    robot, demo, monkeypatch, caplog, may_leave_idle
):
    if may_leave_idle and not _may_leave_idle():
        pytest.skip("this user may not leave SCHED_IDLE (the other case is the replacement)")
    monkeypatch.setattr(worker_module, "STARVED_S", 0.0)  # every frame counts as starved
    if not may_leave_idle:  # as for an unprivileged user: SCHED_IDLE is for good (RLIMIT_NICE 0)
        setscheduler = os.sched_setscheduler

        def refuse_to_leave_idle(pid, policy, param):
            if policy != os.SCHED_IDLE:
                raise PermissionError(1, "Operation not permitted")
            setscheduler(pid, policy, param)

        monkeypatch.setattr(worker_module.os, "sched_setscheduler", refuse_to_leave_idle)
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    try:
        jobs = list(_jobs(demo, 45.0, 2))
        first = worker._process.pid
        assert worker.process(jobs[0]).estimate.index == jobs[0].index  # the result still counts
        assert "idle priority" in caplog.text
        assert worker.process(jobs[1]).estimate.index == jobs[1].index
        pid = worker._process.pid
        assert (
            pid == first
        ) == may_leave_idle  # a worker that could not leave idle priority was replaced
        assert _policies(pid) == {os.SCHED_OTHER}
        assert os.getpriority(os.PRIO_PROCESS, pid) == WORKER_NICE
    finally:
        worker.stop()


@needs_idle_policy
def test_a_worker_starved_outright_is_replaced_by_a_niced_one(robot, demo, monkeypatch, caplog):
    """No result at all at idle priority (a machine busy on every core): the next worker is not
    idle."""
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    try:
        jobs = list(_jobs(demo, 45.0, 2))
        worker._await_ready()
        assert worker._idle
        monkeypatch.setattr(worker_module, "RESULT_TIMEOUT_S", 0.0)  # the result is never in time
        with pytest.raises(RuntimeError, match="restarted"):
            worker.process(jobs[0])
        assert "no result at idle priority" in caplog.text
        monkeypatch.setattr(worker_module, "RESULT_TIMEOUT_S", 5.0)
        time.sleep(RESTART_BACKOFF_S[0] + 0.1)
        assert worker.process(jobs[1]).estimate.index == jobs[1].index
        assert _policies(worker._process.pid) == {os.SCHED_OTHER}
        assert os.getpriority(os.PRIO_PROCESS, worker._process.pid) == WORKER_NICE
    finally:
        worker.stop()


def test_a_frame_in_flight_when_the_console_stops_fails_as_stopping(robot, demo):
    """stop() on the console's thread while a frame is being worked out on the camera's: the
    frame ends with RuntimeError (the pipeline's quiet case), never another error (it once
    found the connection gone: AttributeError, a traceback in the log). The stop is made to
    land exactly while the frame waits for its result."""
    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    job = next(iter(_jobs(demo, 45.0, 1)))
    worker.process(job)  # ready, one frame done

    class StopsWhileWaiting:
        """The worker's connection, but the console stops while the frame waits on it."""

        def __init__(self, real):
            self.real = real

        def poll(self, timeout):
            worker.stop()
            return True

        def __getattr__(self, name):
            return getattr(self.real, name)

    worker._connection = StopsWhileWaiting(worker._connection)
    with pytest.raises(RuntimeError, match="stopping"):
        worker.process(job)


def test_stop_never_writes_into_a_frame_being_sent(robot, demo):
    """stop() on the console's thread while the camera's thread is still writing a frame to the
    worker: its end-of-work message waits for the frame's last byte (it once landed inside the
    frame, and the worker died on a garbled message with a traceback when train was stopped).
    The frame's send is made to pause half-way, and stop() called meanwhile."""
    import pickle
    import threading

    worker = CameraWorker(CAMERA_PIPELINE).start().setup(*_side_args(robot, demo))
    job = next(iter(_jobs(demo, 45.0, 1)))
    worker.process(job)  # ready, one frame done
    halfway, written = threading.Event(), []

    class PausesMidSend:
        """The worker's connection, but a frame's bytes go in two halves with a pause between."""

        def __init__(self, real):
            self.real = real

        def send(self, message):
            if message is None:
                written.append("end of work")
                return self.real.send(None)
            data = pickle.dumps(message)
            self.real._send(len(data).to_bytes(4, "big", signed=True))
            self.real._send(data[: len(data) // 2])
            halfway.set()
            time.sleep(0.3)  # stop() runs now, on the other thread
            self.real._send(data[len(data) // 2 :])
            written.append("frame")

        def __getattr__(self, name):
            return getattr(self.real, name)

    worker._connection = PausesMidSend(worker._connection)
    process = worker._process
    stopper = threading.Thread(target=lambda: (halfway.wait(5.0), worker.stop()))
    stopper.start()
    try:
        worker.process(job)  # the frame's result, or "stopping": either is the quiet case
    except RuntimeError as exc:
        assert "stopping" in str(exc)
    stopper.join(5.0)
    assert written == ["frame", "end of work"]
    # the worker read the whole frame, then the end: it ended cleanly, not on a garbled message
    assert process.exitcode == 0, process.exitcode
