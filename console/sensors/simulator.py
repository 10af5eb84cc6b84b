"""A stand-in for the robot's sensor module: the wire stream of a joint trajectory, with faults.

It emits what the board would for the robot moving along a trajectory: the
cylinder displacements (through the same triangles and calibration the
console reads them back with), the slew angle, the inclinometer and the
switches, at a chosen rate, with optional sensor noise and injected faults:
corrupted frames, gaps in the sequence, stalls and disconnects. The stream
goes to a file, a pseudo-terminal (as a serial device) or a TCP socket.
"""

from __future__ import annotations

import math
import random
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from console.core.sensing import CYLINDER_ORDER, JointEstimator, SensorFrame
from console.sensors.pty import PtySink
from console.sensors.wire import encode_frame


class FaultKind(StrEnum):
    CORRUPT = "corrupt"  # flip ``count`` random bits in the next frame
    GAP = "gap"  # skip the next ``count`` frames (the sequence jumps)
    STALL = "stall"  # the board sends nothing for ``duration_s``, then goes on where it was
    DISCONNECT = "disconnect"  # the link is gone for ``duration_s``; what the board sends is lost


@dataclass(frozen=True)
class Fault:
    """Something to go wrong at ``at_s`` (trajectory time); see :class:`FaultKind`."""

    kind: FaultKind
    at_s: float
    duration_s: float = 0.0
    count: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", FaultKind(self.kind))  # "gap" is read as FaultKind.GAP


@dataclass(frozen=True)
class Trajectory:
    """Sampled robot motion: times (s), joints (N, 5) rad, switches and chassis tilt."""

    times_s: np.ndarray
    joints_rad: np.ndarray
    contact_closed: np.ndarray | None = None  # (N,) bool
    lock_engaged: np.ndarray | None = None
    pitch_rad: np.ndarray | None = None
    roll_rad: np.ndarray | None = None

    def resampled(self, rate_hz: float) -> Trajectory:
        """The same motion sampled at ``rate_hz`` (joints and tilt interpolated, switches held)."""
        if not rate_hz > 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        times = np.arange(self.times_s[0], self.times_s[-1] + 1e-9, 1.0 / rate_hz)

        def held(values):
            if values is None:
                return None
            index = np.clip(
                np.searchsorted(self.times_s, times, side="right") - 1, 0, len(self.times_s) - 1
            )
            return np.asarray(values)[index]

        def linear(values):
            return None if values is None else np.interp(times, self.times_s, values)

        joints = np.stack(
            [np.interp(times, self.times_s, self.joints_rad[:, j]) for j in range(5)], axis=1
        )
        return Trajectory(
            times,
            joints,
            held(self.contact_closed),
            held(self.lock_engaged),
            linear(self.pitch_rad),
            linear(self.roll_rad),
        )


def frames_for(
    estimator: JointEstimator,
    trajectory: Trajectory,
    *,
    noise_m: float = 0.0,
    noise_rad: float = 0.0,
    seed: int = 0,
    first_sequence: int = 0,
) -> list[SensorFrame]:
    """The frames the board sends along a trajectory (sensor noise is Gaussian, sigma as given)."""
    rng = np.random.default_rng(seed)
    n = len(trajectory.times_s)
    offsets = estimator.calibration.joint_offsets_rad
    sensor_joints = [estimator.triangles[name].joint_index for name in CYLINDER_ORDER]
    zeros = np.zeros(n)
    contact = (
        trajectory.contact_closed if trajectory.contact_closed is not None else zeros.astype(bool)
    )
    lock = trajectory.lock_engaged if trajectory.lock_engaged is not None else zeros.astype(bool)
    pitch = trajectory.pitch_rad if trajectory.pitch_rad is not None else zeros
    roll = trajectory.roll_rad if trajectory.roll_rad is not None else zeros
    frames = []
    for i in range(n):
        q = trajectory.joints_rad[i]
        displacement = tuple(
            estimator.displacement_for(name, float(q[j] - offsets[j]))
            + (rng.normal(0.0, noise_m) if noise_m else 0.0)
            for name, j in zip(CYLINDER_ORDER, sensor_joints)
        )
        slew = math.remainder(
            float(q[0] - offsets[0]) + (rng.normal(0.0, noise_rad) if noise_rad else 0.0),
            2 * math.pi,
        )
        frames.append(
            SensorFrame(
                (first_sequence + i) & 0xFFFF,
                float(trajectory.times_s[i]),
                displacement,
                slew,
                float(pitch[i]),
                float(roll[i]),
                bool(contact[i]),
                bool(lock[i]),
                0,
            )
        )
    return frames


def corrupt(data: bytes, bits: int, rng: random.Random) -> bytes:
    """Flip ``bits`` random bits of an encoded frame (never only its delimiter: that is a split,
    tested apart)."""
    out = bytearray(data)
    for _ in range(bits):
        i = rng.randrange(len(out) - 1)
        out[i] ^= 1 << rng.randrange(8)
    return bytes(out)


@dataclass(frozen=True)
class Chunk:
    """What to send next: bytes at a trajectory time, or a link event."""

    at_s: float
    data: bytes = b""
    event: FaultKind | None = None  # a stall or a disconnect
    duration_s: float = 0.0


def stream(
    frames: Sequence[SensorFrame], faults: Sequence[Fault] = (), seed: int = 0
) -> Iterator[Chunk]:
    """The byte stream of the frames with the faults applied, in time order."""
    rng = random.Random(seed)
    pending = sorted(faults, key=lambda f: f.at_s)
    skip = 0
    flips = 0
    for frame in frames:
        while pending and pending[0].at_s <= frame.board_time_s:
            fault = pending.pop(0)
            if fault.kind is FaultKind.CORRUPT:
                flips += fault.count
            elif fault.kind is FaultKind.GAP:
                skip += fault.count
            elif fault.kind in (FaultKind.STALL, FaultKind.DISCONNECT):
                yield Chunk(frame.board_time_s, event=fault.kind, duration_s=fault.duration_s)
        if skip:
            skip -= 1
            continue
        data = encode_frame(frame)
        if flips:
            data, flips = corrupt(data, flips, rng), 0
        yield Chunk(frame.board_time_s, data)


class TcpSink:
    """A TCP server the reader reaches as ``socket://host:port``; one client at a time."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._host = host
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None
        self._listen(port)
        self.url = f"socket://{host}:{self._port}"

    def _listen(self, port: int) -> None:
        self._server = socket.create_server((self._host, port))  # SO_REUSEADDR: the same port again
        self._server.settimeout(0.05)
        self._port = self._server.getsockname()[1]

    def write(self, data: bytes) -> None:
        if self._server is None:
            return
        if self._client is None:
            try:
                self._client, _ = self._server.accept()
            except (TimeoutError, OSError):
                return  # nobody listening yet: the board sends into the void
        try:
            self._client.sendall(data)
        except OSError:
            self._client.close()
            self._client = None

    def open(self) -> None:
        if self._server is None:
            self._listen(self._port)  # back on the same port; the next write accepts the client

    def drop(self) -> None:
        """The board goes off the network: the connection and the listening port are gone."""
        for sock in (self._client, self._server):
            if sock is not None:
                sock.close()
        self._client = self._server = None

    def close(self) -> None:
        self.drop()


def write_file(path: Path, chunks: Iterator[Chunk]) -> int:
    """The raw byte stream to a file (stalls and disconnects leave no trace in bytes). Returns the
    size."""
    data = b"".join(chunk.data for chunk in chunks)
    path.write_bytes(data)
    return len(data)


def play(
    sink: PtySink | TcpSink, chunks: Iterator[Chunk], stop: threading.Event, speed: float = 1.0
) -> None:
    """Send the chunks in real time (scaled by ``speed``) until done or ``stop`` is set."""
    start = time.monotonic()
    first: float | None = None
    shift = 0.0  # a stall pushes the rest of the stream later
    link_back_at = -math.inf  # while the link is down, what the board sends is lost
    for chunk in chunks:
        if stop.is_set():
            return
        first = chunk.at_s if first is None else first
        due = start + (chunk.at_s - first + shift) / speed
        if stop.wait(max(0.0, due - time.monotonic())):
            return
        if chunk.event is FaultKind.STALL:
            shift += chunk.duration_s
        elif chunk.event is FaultKind.DISCONNECT:
            sink.drop()
            link_back_at = chunk.at_s + chunk.duration_s
        elif chunk.at_s >= link_back_at:
            if link_back_at > -math.inf:
                sink.open()
                link_back_at = -math.inf
            sink.write(chunk.data)
