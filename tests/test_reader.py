"""The serial reader end to end: a real pty and pyserial, a TCP socket, a vanishing port, bad
names."""

import json
import select
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from waiting import wait_for

from console.config import load_calibration
from console.core.sensing import JointEstimator
from console.sensors.pty import PtySink
from console.sensors.reader import PortError, SerialReader
from console.sensors.simulator import (
    Fault,
    FaultKind,
    TcpSink,
    Trajectory,
    frames_for,
    play,
    stream,
)
from console.sensors.source import LinkState

RATE_HZ = 100.0
PREPARATION = np.radians([0.0, 87.3, -99.6, -58.6, 103.5])


@pytest.fixture(scope="module")
def estimator(robot):
    return JointEstimator(robot, load_calibration(robot))


def _trajectory(seconds: float) -> Trajectory:
    """Joint 4 turning slowly, as in range alignment."""
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    q = np.tile(PREPARATION, (t.size, 1))
    q[:, 3] += 0.05 * t
    return Trajectory(t, q, contact_closed=t > seconds - 0.5)


class _Player:
    def __init__(self, sink, chunks):
        self.stop = threading.Event()
        self.thread = threading.Thread(target=play, args=(sink, chunks, self.stop), daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *_):
        self.stop.set()
        self.thread.join(5)


def test_pty_stream_with_a_disconnect_and_reconnect(estimator, tmp_path):
    link = tmp_path / "ttyROBOT"
    sink = PtySink(link)
    frames = frames_for(estimator, _trajectory(6.0), noise_m=2e-5, seed=3)
    faults = [
        Fault(FaultKind.CORRUPT, 0.8, count=2),
        Fault(FaultKind.GAP, 1.2, count=5),
        Fault(FaultKind.DISCONNECT, 2.0, duration_s=1.5),
    ]
    with (
        SerialReader(str(link), estimator) as reader,
        _Player(sink, stream(frames, faults, seed=4)),
    ):
        assert wait_for(lambda: reader.latest() is not None and reader.health().connected)
        reading = reader.latest()
        np.testing.assert_allclose(reading.joints.joints_rad[:3], PREPARATION[:3], atol=2e-3)
        assert reading.age_s < 0.5
        # the port vanishes: the link says so and the reading ages
        assert wait_for(lambda: not reader.health().connected, timeout_s=4.0)
        down = reader.health()
        assert down.state is LinkState.DISCONNECTED and down.reason and down.reconnects == 0
        time.sleep(0.6)
        assert reader.latest().age_s > 0.5
        # it comes back at the same path: reconnected, frames flow again
        assert wait_for(
            lambda: reader.health().reconnects == 1 and reader.health().connected, timeout_s=5.0
        )
        assert wait_for(lambda: reader.latest().age_s < 0.2, timeout_s=3.0)
        assert wait_for(lambda: reader.latest().joints.contact_closed, timeout_s=6.0)
        health = reader.health()
    sink.close()
    counters = health.counters
    assert counters.corrupt >= 1  # the flipped bits
    assert counters.dropped >= 5  # the gap
    assert counters.resyncs >= 1
    assert 60 < health.rate_hz <= 110  # 100 Hz, over the last 2 s of a live link
    # the outage: the frames sent while the port was gone are counted as dropped when it is back
    assert counters.dropped >= 5 + 100


def test_reader_never_writes_to_the_robot(estimator, tmp_path):
    sink = PtySink(tmp_path / "ttyROBOT")
    frames = frames_for(estimator, _trajectory(1.0))
    with SerialReader(str(sink.link), estimator) as reader, _Player(sink, stream(frames)):
        assert wait_for(lambda: reader.latest() is not None)
        time.sleep(0.3)
        readable, _, _ = select.select([sink._master], [], [], 0.1)
        assert readable == []  # nothing came back down the line
    sink.close()


def test_tcp_socket_url(estimator):
    sink = TcpSink()
    frames = frames_for(estimator, _trajectory(4.0))
    with (
        SerialReader(sink.url, estimator) as reader,
        _Player(sink, stream(frames, [Fault(FaultKind.DISCONNECT, 1.0, 1.5)])),
    ):
        assert wait_for(lambda: reader.latest() is not None)
        # the board is off the network
        assert wait_for(lambda: not reader.health().connected, timeout_s=3.0)
        time.sleep(0.5)
        assert not reader.health().connected and reader.latest().age_s > 0.5
        assert wait_for(
            lambda: reader.health().reconnects >= 1 and reader.latest().age_s < 0.2, timeout_s=5.0
        )
    sink.close()


def test_a_failing_callback_does_not_end_the_link(estimator, tmp_path):
    sink = PtySink(tmp_path / "ttyROBOT")
    calls = []

    def broken(reading):
        calls.append(reading)
        raise RuntimeError("a bug downstream")

    with (
        SerialReader(str(sink.link), estimator, on_reading=broken) as reader,
        _Player(sink, stream(frames_for(estimator, _trajectory(2.0)))),
    ):
        assert wait_for(lambda: len(calls) > 20)
        assert reader.health().connected and reader.latest().age_s < 0.2
    sink.close()


def test_stop_ends_the_thread_and_start_runs_again(estimator, tmp_path):
    reader = SerialReader(str(tmp_path / "ttyNONE"), estimator).start()
    assert reader.stop() is True
    reader.start()
    assert wait_for(lambda: "No such file" in (reader.health().reason or ""))
    assert reader.stop() is True


def test_a_port_that_opens_and_fails_is_not_reopened_in_a_tight_loop(estimator):
    import socket

    server = socket.create_server(("127.0.0.1", 0))
    accepted = []

    def refuse():
        server.settimeout(0.1)
        while not done.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            accepted.append(time.monotonic())
            conn.close()  # opens, then fails on the first read

    done = threading.Event()
    thread = threading.Thread(target=refuse, daemon=True)
    thread.start()
    seen = []
    with SerialReader(f"socket://127.0.0.1:{server.getsockname()[1]}", estimator) as reader:
        end = time.monotonic() + 2.0
        while time.monotonic() < end:  # the link's state as the panel would show it, throughout
            seen.append(reader.health())
            time.sleep(0.01)
    done.set()
    thread.join(2)
    server.close()
    # said to be down, with the reason, and never a frame shown as if one had come
    assert any(h.state is LinkState.DISCONNECTED and h.reason for h in seen)
    assert seen[-1].state is not LinkState.STOPPED
    assert all(h.last_frame_age_s is None and h.counters.frames == 0 for h in seen)
    assert 1 <= len(accepted) <= 8  # backoff 0.1, 0.2, 0.4, 0.8 s ...: a handful, not thousands


def test_wrong_port_name_is_a_clear_state_not_a_crash(estimator, tmp_path):
    missing = tmp_path / "ttyUSB9"
    with SerialReader(str(missing), estimator) as reader:
        assert wait_for(lambda: "No such file or directory" in (reader.health().reason or ""))
        health = reader.health()
        assert not health.connected and health.last_frame_age_s is None and reader.latest() is None
    with pytest.raises(PortError, match="not a serial port or URL: 'tcp://x'"):
        SerialReader("tcp://x", estimator)
    with pytest.raises(PortError, match="expected socket://host:port"):
        SerialReader("socket://localhost", estimator)


def test_stall_shows_as_an_ageing_reading(estimator, tmp_path):
    sink = PtySink(tmp_path / "ttyROBOT")
    frames = frames_for(estimator, _trajectory(3.0))
    with (
        SerialReader(str(sink.link), estimator) as reader,
        _Player(sink, stream(frames, [Fault(FaultKind.STALL, 0.5, 1.0)])),
    ):
        assert wait_for(lambda: reader.latest() is not None)
        # still connected, but nothing new
        assert wait_for(lambda: reader.latest().age_s > 0.7, timeout_s=3.0)
        assert reader.health().connected
        assert wait_for(lambda: reader.latest().age_s < 0.2, timeout_s=3.0)
    sink.close()


def _cli(*args, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "console", *args],
        capture_output=True,
        text=True,
        timeout=60,
        **kwargs,
    )


def test_decode_a_file(estimator, tmp_path):
    from console.sensors.simulator import write_file

    path = tmp_path / "stream.bin"
    frames = frames_for(estimator, _trajectory(1.0))
    write_file(
        path,
        stream(
            frames,
            [Fault(FaultKind.CORRUPT, 0.3, count=1), Fault(FaultKind.GAP, 0.6, count=3)],
            seed=1,
        ),
    )
    done = _cli("decode", str(path), "--json")
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    summary = lines[-1]
    assert summary["summary"] is True
    assert {"frames", "corrupt", "dropped", "resyncs"} <= set(summary)
    assert summary["frames"] == len(lines) - 1 == len(frames) - 4
    assert summary["corrupt"] >= 1 and summary["dropped"] == 4 and summary["resyncs"] == 1
    first = lines[0]
    np.testing.assert_allclose(first["joints_deg"], np.degrees(PREPARATION), atol=1e-3)
    assert set(first["cylinders_mm"]) == {"upper_arm", "middle_arm", "fore_arm", "quick_hitch"}
    text = _cli("decode", str(path))
    assert text.returncode == 0 and text.stdout.splitlines()[-1].startswith(
        f"frames {summary['frames']}, corrupt"
    )
    assert (
        "joints deg" in text.stdout.splitlines()[0]
        and "cylinders mm" in text.stdout.splitlines()[0]
    )


def test_decode_a_serial_port(estimator, tmp_path):
    sink = PtySink(tmp_path / "ttyROBOT")
    frames = frames_for(estimator, _trajectory(3.0))
    with _Player(sink, stream(frames)):
        done = _cli("decode", str(sink.link), "--count", "20", "--json")
    sink.close()
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1])["frames"] >= 20


def test_decode_a_wrong_port(tmp_path):
    done = _cli("decode", str(tmp_path / "ttyUSB9"))
    assert done.returncode == 2 and done.stdout == ""
    assert (
        done.stderr.count("\n") == 1
        and "cannot open" in done.stderr
        and "No such file" in done.stderr
    )


def test_trajectory_at_a_chosen_rate(estimator):
    coarse = Trajectory(
        np.array([0.0, 1.0]),
        np.array([PREPARATION, PREPARATION + [0, 0, 0, 0.1, 0]]),
        contact_closed=np.array([False, True]),
    )
    fine = coarse.resampled(50.0)
    assert len(fine.times_s) == 51 and fine.times_s[1] == pytest.approx(0.02)
    assert fine.joints_rad[25, 3] == pytest.approx(PREPARATION[3] + 0.05)
    assert not fine.contact_closed[:-1].any() and fine.contact_closed[-1]
    frames = frames_for(estimator, fine)
    assert [f.sequence for f in frames] == list(range(51))
    state = estimator.estimate(frames[25])
    assert state.joints_rad[3] == pytest.approx(PREPARATION[3] + 0.05, abs=1e-9)


def test_a_consumer_that_skipped_readings_learns_when_each_arrived(estimator, tmp_path):
    """wait_for_reading skips to the newest; arrivals_after says when each skipped one came."""
    from console.sensors.wire import encode_frame

    sink = PtySink(tmp_path / "tty")
    reader = SerialReader(str(sink.link), estimator).start()
    try:
        frames = frames_for(estimator, _trajectory(0.2))
        # pyserial drops what came before
        assert wait_for(lambda: reader.health().connected, timeout_s=5.0)
        sink.write(encode_frame(frames[0]))
        assert wait_for(lambda: reader.latest() is not None, timeout_s=5.0)
        seen = reader.wait_for_reading(0, 1.0)
        written = []
        for frame in frames[1:6]:  # five frames while the consumer is busy, each in its own read
            written.append(time.monotonic())
            sink.write(encode_frame(frame))
            time.sleep(0.05)
        assert wait_for(lambda: reader.health().counters.frames >= 6, timeout_s=5.0)
        newest = reader.wait_for_reading(seen, 1.0)
        arrivals = reader.arrivals_after(seen)
        assert len(arrivals) == newest - seen == 5 and arrivals == sorted(arrivals)
        # each when it came (after it was written, before the next was), not all at the newest one's
        # time
        assert all(w <= a for a, w in zip(arrivals, written)) and all(
            a < w for a, w in zip(arrivals, written[1:])
        )
        assert reader.arrivals_after(newest) == []
        # bounded above too: what came after a consumer took its reading is not counted as shown
        assert reader.arrivals_after(seen, seen + 2) == arrivals[:2]
    finally:
        reader.stop()
        sink.close()


def test_decode_into_a_closed_pipe_stops_quietly(estimator, tmp_path):
    """`decode ... | head -1`: the reader goes after one line; no traceback (as Unix tools)."""
    from console.sensors.simulator import write_file

    path = tmp_path / "stream.bin"
    write_file(path, stream(frames_for(estimator, _trajectory(2.0))))
    done = subprocess.run(
        f"{sys.executable} -m console decode {path} | head -1",
        shell=True,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and done.stdout.count("\n") == 1
    assert done.stderr == "", done.stderr


def test_decode_of_a_file_that_cannot_be_read_is_one_line(tmp_path):
    done = _cli("decode", "/proc/self/mem")
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "cannot read /proc/self/mem" in done.stderr and "Traceback" not in done.stderr


def test_a_port_not_there_yet_is_retried_and_each_try_said(estimator, tmp_path, caplog):
    """The robot switched on later: the reader keeps trying, with backoff, a log line each time;
    then the port appears and frames come."""
    import logging

    caplog.set_level(logging.WARNING, logger="console.sensors.reader")
    link = tmp_path / "ttyLATER"
    with SerialReader(str(link), estimator) as reader:
        assert wait_for(lambda: caplog.text.count("trying again in") >= 3, 5.0)
        tries = [r.getMessage() for r in caplog.records if "cannot open" in r.getMessage()]
        assert all(str(link) in t and "No such file" in t for t in tries)
        assert reader.health().state is LinkState.DISCONNECTED
        sink = PtySink(link)
        try:
            with _Player(sink, stream(frames_for(estimator, _trajectory(2.0)))):
                assert wait_for(lambda: reader.latest() is not None, 10.0)
                assert reader.health().state is LinkState.CONNECTED
        finally:
            sink.close()


def test_nothing_goes_out_on_any_kind_of_port(estimator, tmp_path):
    """A device (a pty: its other end is what the robot's side would receive) and socket:// (a
    serial server's TCP port): the reader takes frames in and not one byte comes out."""
    import os
    import socket

    chunks = list(stream(frames_for(estimator, _trajectory(5.0))))
    data = b"".join(chunk.data for chunk in chunks[:100])
    # a device: the pty's other end holds whatever the reader would send
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    device = os.ttyname(slave)
    # a serial server: a TCP listener that sends the stream and keeps what it is sent
    server = socket.create_server(("127.0.0.1", 0))
    received = bytearray()
    done = threading.Event()

    def serve() -> None:
        # every connection gets the stream: a reader that reconnects (its first attempt failed
        # on a busy machine) is served again, not left waiting on a server that accepted once
        server.settimeout(0.1)
        while not done.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            # paced as a robot streams: pyserial's socket open discards what already waits
            # (reset_input_buffer), so a stream sent in one burst at accept could be lost whole;
            # whatever the reader sends back is taken between sends and after the last one
            conn.settimeout(0.1)
            sent = 0
            while not done.is_set():
                if sent < len(chunks):
                    conn.sendall(b"".join(chunk.data for chunk in chunks[sent : sent + 10]))
                    sent += 10
                try:
                    chunk = conn.recv(4096)
                except TimeoutError:
                    continue
                if not chunk:
                    break
                received.extend(chunk)
            conn.setblocking(False)
            try:
                received.extend(conn.recv(4096))
            except BlockingIOError:
                pass
            conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    url = f"socket://127.0.0.1:{server.getsockname()[1]}"
    with SerialReader(url, estimator) as by_socket, SerialReader(device, estimator) as by_device:
        # once open (opening a port flushes what waited in it)
        assert wait_for(lambda: by_device.health().state is LinkState.CONNECTED, 10.0)
        os.write(master, data)
        assert wait_for(lambda: by_socket.health().counters.frames > 50, 10.0)
        assert wait_for(lambda: by_device.health().counters.frames > 50, 10.0)
        time.sleep(0.3)
    done.set()
    thread.join(2.0)
    server.close()
    readable, _, _ = select.select([master], [], [], 0.2)
    sent_to_device = os.read(master, 4096) if readable else b""
    os.close(master)
    os.close(slave)
    assert bytes(received) == b"" and sent_to_device == b""


@pytest.mark.parametrize(
    ("url", "said"),
    [
        ("rfc2217://127.0.0.1:2217", "RFC 2217 negotiates the port's settings"),
        ("spy://127.0.0.1:2217", "this console opens a device path, or socket://"),
        (
            "alt:///dev/ttyS0?class=PosixPollSerial",
            "this console opens a device path, or socket://",
        ),
    ],
)
def test_a_url_whose_protocol_sends_bytes_is_refused(estimator, url, said):
    with pytest.raises(PortError, match=said):
        SerialReader(url, estimator)
    done = _cli("decode", url)
    assert done.returncode == 2 and said in done.stderr and done.stderr.count("\n") == 1


@pytest.mark.parametrize("kind", ["pty", "socket"])
def test_each_read_ends_at_a_frame_where_the_stream_gives_one(estimator, kind):
    """One read is one recorded message: a pty gave the first byte of each frame alone (reads
    of 1, 47, 1, 47 ... bytes) and a serial server's 8-byte segments gave six messages a frame.
    A read that ends inside a frame waits for the rest; one that ends with a frame's delimiter
    is given at once (nothing waits on the next frame, 10 ms later)."""
    import os
    import socket

    from console.sensors.reader import DELIMITER, open_port, read_chunk
    from console.sensors.wire import encode_frame

    frames = [encode_frame(f) for f in frames_for(estimator, _trajectory(0.3))]
    if kind == "pty":
        master, slave = os.openpty()
        url = os.ttyname(slave)

        def send(data: bytes) -> None:
            os.write(master, data)

        def close() -> None:
            os.close(master)
            os.close(slave)

        pieces = 1  # the simulator writes each frame whole: the reader woke on its first byte
    else:
        server = socket.create_server(("127.0.0.1", 0))
        url = f"socket://127.0.0.1:{server.getsockname()[1]}"
        accepted = []
        threading.Thread(target=lambda: accepted.append(server.accept()[0]), daemon=True).start()

        def send(data: bytes) -> None:
            accepted[0].sendall(data)

        def close() -> None:
            accepted[0].close()
            server.close()

        pieces = 6  # a serial server's 8-byte segments
    port = open_port(url, 115200)
    try:
        if kind == "socket":
            assert wait_for(lambda: accepted, 5.0)
            time.sleep(0.2)  # pyserial's socket open discards what already waits

        def play() -> None:
            for frame in frames:
                size = -(-len(frame) // pieces)
                for k in range(0, len(frame), size):
                    send(frame[k : k + size])
                    time.sleep(0.0005)
                time.sleep(0.01)

        player = threading.Thread(target=play, daemon=True)
        player.start()
        reads, sent = [], sum(len(f) for f in frames)
        deadline = time.monotonic() + 10.0
        while sum(len(r) for r in reads) < sent and time.monotonic() < deadline:
            data = read_chunk(port)
            if data:
                reads.append(data)
        player.join(5)
    finally:
        port.close()
        close()
    assert b"".join(reads) == b"".join(frames)  # every byte, in order
    sizes = [len(r) for r in reads]
    # every read ends with a frame's delimiter: as many messages as frames at most
    assert all(r.endswith(DELIMITER) for r in reads), sizes
    assert len(reads) <= len(frames), sizes


@pytest.mark.parametrize("absurd_s", [1e6, (2**64 - 10**6) / 1e6])
def test_decode_counts_one_absurd_board_time_as_a_fault_not_drops(estimator, tmp_path, absurd_s):
    """Through the CLI, where the user meets the link's counters: a stream with one CRC-valid
    frame whose board time is a million seconds (or the counter's top) says one impossible
    frame and nothing dropped, not 10^8 to 10^18."""
    from dataclasses import replace as with_fields

    from console.sensors.wire import encode_frame

    frames = frames_for(estimator, _trajectory(0.5))
    frames[20] = with_fields(frames[20], board_time_s=absurd_s)
    path = tmp_path / "stream.bin"
    path.write_bytes(b"".join(encode_frame(f) for f in frames))
    done = _cli("decode", str(path), "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout.splitlines()[-1])
    assert summary["dropped"] == 0 and summary["corrupt"] == 1, summary
    assert summary["frames"] == len(frames) - 1
