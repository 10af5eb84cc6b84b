"""The Jetson sensor stream (docs/wire_format.md): frames to bytes, and bytes back to frames.

Binary frames, CRC-32 protected, COBS-stuffed and ended by a zero byte. The
parser is incremental (feed it whatever the port delivered, get the frames it
completed), resynchronises at the next zero byte after garbage, never raises
on any input, and counts what it had to throw away.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from cobs import cobs

from console.core.sensing import STATUS_KNOWN, SensorFrame

VERSION = 1
TYPE_SENSOR_SAMPLE = 1
DELIMITER = b"\x00"
_BODY = struct.Struct("<BBHQiiiiiiiBH")  # everything the CRC covers
_CRC = struct.Struct("<I")
FRAME_BYTES = _BODY.size + _CRC.size  # 47 before stuffing
ENCODED_BYTES = FRAME_BYTES + 1  # COBS adds one byte to a frame this short
MAX_CHUNK_BYTES = 4 * ENCODED_BYTES  # longer without a delimiter: garbage, drop it
# A frame from up to this far back in board time that is one already taken in,
# to the bit, is a replay (sent again after a reconnect) and is dropped; any
# other frame from the past means the board restarted.
REPLAY_WINDOW_S = 2.0
# A frame after which the next one continues within this (board time) vouches for
# its own time: one that jumped and the next did not was a fault.
FOLLOW_S = 1.0
# A jump of the board's clock that the frames' arrival contradicts: the board time went on by
# more than CLOCK_RATIO times the time between the frames' arrivals plus CLOCK_SLACK_S, which
# no outage explains (an outage passes on the station's clock too): the board restarted, or its
# clock stepped. The ratio leaves room for a replay, which plays a recording through the same
# reader at up to 8 times real time (console.recording.replay.SPEEDS).
CLOCK_RATIO = 10.0
CLOCK_SLACK_S = 1.0

# The integer fields count micro-units (um, urad, us).
PER_UNIT = 1_000_000
# Physically possible readings (docs/wire_format.md); anything else is a corrupt frame.
DISPLACEMENT_RANGE_M = (-0.005, 1.000)  # the sensors measure 0..1 m; 5 mm below zero is noise
SLEW_LIMIT_RAD = math.pi + 1e-6
TILT_LIMIT_RAD = math.pi / 2
SWITCH_BITS = 0x03


def encode_frame(frame: SensorFrame) -> bytes:
    """One frame as the board sends it, delimiter included."""
    switches = (1 if frame.contact_closed else 0) | (2 if frame.lock_engaged else 0)
    body = _BODY.pack(
        VERSION,
        TYPE_SENSOR_SAMPLE,
        frame.sequence & 0xFFFF,
        round(frame.board_time_s * PER_UNIT),
        *(round(d * PER_UNIT) for d in frame.cylinder_displacement_m),
        round(frame.slew_rad * PER_UNIT),
        round(frame.pitch_rad * PER_UNIT),
        round(frame.roll_rad * PER_UNIT),
        switches,
        frame.status,
    )
    return cobs.encode(body + _CRC.pack(zlib.crc32(body))) + DELIMITER


@dataclass
class LinkCounters:
    """What the parser saw; only ever grows."""

    bytes: int = 0
    frames: int = 0  # accepted
    corrupt: int = 0  # chunks thrown away: bad stuffing, length, CRC, version or values
    impossible: int = 0  # of those, frames with a good CRC but physically impossible values
    dropped: int = 0  # frames missing by sequence number
    duplicates: int = 0  # a sequence number seen twice running (dropped)
    restarts: int = 0  # the board's clock went back: it restarted
    resyncs: int = 0  # times the stream was regained after bytes had to be skipped


class Rejected(Enum):
    """Why a chunk between two delimiters is not a frame."""

    BROKEN = "broken"  # bad stuffing, length, CRC, version or type
    IMPOSSIBLE = "impossible"  # a true frame (its CRC holds) with physically impossible values


def _decode(chunk: bytes) -> SensorFrame | Rejected:
    """A frame, or why the chunk is none."""
    if len(chunk) != ENCODED_BYTES:
        return Rejected.BROKEN
    try:
        raw = cobs.decode(chunk)
    except cobs.DecodeError:
        return Rejected.BROKEN
    if (
        len(raw) != FRAME_BYTES
        or zlib.crc32(raw[: _BODY.size]) != _CRC.unpack_from(raw, _BODY.size)[0]
    ):
        return Rejected.BROKEN
    version, kind, sequence, time_us, d1, d2, d3, d4, slew, pitch, roll, switches, status = (
        _BODY.unpack_from(raw)
    )
    if version != VERSION or kind != TYPE_SENSOR_SAMPLE:
        return Rejected.BROKEN  # a stream this receiver does not speak: not "impossible"
    displacements = (d1 / PER_UNIT, d2 / PER_UNIT, d3 / PER_UNIT, d4 / PER_UNIT)
    slew, pitch, roll = slew / PER_UNIT, pitch / PER_UNIT, roll / PER_UNIT
    low, high = DISPLACEMENT_RANGE_M
    if (
        not all(low <= d <= high for d in displacements)
        or abs(slew) > SLEW_LIMIT_RAD
        or abs(pitch) > TILT_LIMIT_RAD
        or abs(roll) > TILT_LIMIT_RAD
        or switches & ~SWITCH_BITS
        or status & ~STATUS_KNOWN
    ):
        return Rejected.IMPOSSIBLE
    return SensorFrame(
        sequence,
        time_us / PER_UNIT,
        displacements,
        slew,
        pitch,
        roll,
        bool(switches & 1),
        bool(switches & 2),
        status,
    )


@dataclass
class FrameParser:
    """Incremental: ``feed(bytes)`` returns the frames completed so far, in order."""

    counters: LinkCounters = field(default_factory=LinkCounters)
    _buffer: bytearray = field(default_factory=bytearray)
    _started: bool = False  # the first chunk has been seen (it may be the tail of a frame)
    # dropped an overlong run: the rest of it, up to the next delimiter, goes too
    _skipping: bool = False
    _lost: bool = False  # bytes were thrown away since the last good frame
    _last_sequence: int | None = None
    _last_time_s: float = -1.0
    _period_s: float | None = None  # the board's frame period, learnt from consecutive frames
    # a frame whose board time jumped past what its sequence number says, until the next one
    _suspect: SensorFrame | None = None
    _suspect_arrival_s: float | None = None
    # when the chunk being parsed arrived and when the last frame taken in did (the station's
    # clock, s; None where the caller does not say: a file of bytes)
    _arrival_s: float | None = None
    _last_arrival_s: float | None = None
    # the frames taken in over the last REPLAY_WINDOW_S of board time, by sequence number
    _recent: dict[int, SensorFrame] = field(default_factory=dict)
    _recent_order: deque[SensorFrame] = field(default_factory=deque)
    # frames during which the first break in sequence or time starts the count afresh,
    # uncounted: a stream that starts again (a replay's seek) may still deliver the old one's tail
    rebase_within: int = 0

    def feed(self, data: bytes, arrival_s: float | None = None) -> list[SensorFrame]:
        """The frames completed by ``data``; ``arrival_s``: when it arrived (the station's
        monotonic clock), which tells a jump of the board's clock from a long outage."""
        self._arrival_s = arrival_s
        counters = self.counters
        counters.bytes += len(data)
        if self._skipping:  # inside an overlong run: throw bytes away up to its end, unbuffered
            end = data.find(0)
            if end < 0:
                return []
            self._skipping = False
            data = data[end + 1 :]
        buffer = self._buffer
        buffer += data
        frames: list[SensorFrame] = []
        start = 0
        while (end := buffer.find(0, start)) >= 0:
            chunk = bytes(buffer[start:end])
            start = end + 1
            if not chunk:
                continue  # idle: zero bytes between frames are allowed
            frame = _decode(chunk)
            if not isinstance(frame, SensorFrame):
                if self._started:
                    counters.corrupt += 1
                    counters.impossible += frame is Rejected.IMPOSSIBLE
                # else: the tail of a frame the stream was joined in the middle of
                self._started = self._lost = True
                continue
            self._started = True
            frames.extend(self._take(frame))
        del buffer[:start]
        if len(buffer) > MAX_CHUNK_BYTES:  # no delimiter for too long: noise, or a wrong baud rate
            buffer.clear()
            counters.corrupt += 1  # once per run, however the bytes arrive
            self._skipping = self._lost = True
        return frames

    def restart_stream(self) -> None:
        """The port was reopened: bytes left from before are meaningless; the counts and sequence go
        on.

        The first chunk after this may be the tail of a frame; it is dropped
        as such (and counts a resync then), not as corruption.
        """
        self._buffer.clear()
        self._started = self._skipping = False

    def _take(self, frame: SensorFrame) -> list[SensorFrame]:
        """The frames to pass on now that ``frame`` came: none, it, or a held one and it."""
        suspect, self._suspect = self._suspect, None
        if suspect is None:
            return self._classify(frame)
        if self._continues(frame, suspect):
            if self._clock_jumped(suspect, self._suspect_arrival_s):
                # the board's clock went on by far more than the station's while the frames
                # came: a restart or a clock fault, not frames dropped (a million seconds of
                # board time in 20 ms of arrivals counted 10^8 dropped)
                self.counters.restarts += 1
                self._rebase()
                return [self._accept(suspect, 0), *self._take(frame)]
            # the jump was real: a long outage
            return [self._accept(suspect, self._outage_gap(suspect)), *self._take(frame)]
        # one frame whose board time no outage explains, the next back on the old count: a fault
        # (CRC-valid, its time impossible), and its sequence number was seen, not dropped
        self.counters.corrupt += 1
        self.counters.impossible += 1
        return self._classify(frame, seen_between=1)

    def _classify(self, frame: SensorFrame, seen_between: int = 0) -> list[SensorFrame]:
        """Sequence bookkeeping against the last frame taken in: pass it on, drop it (a
        replay), or hold it (its time jumped further than its sequence number says)."""
        counters = self.counters
        if self._last_sequence is None:
            return [self._accept(frame, 0)]
        elapsed = frame.board_time_s - self._last_time_s
        ahead = (frame.sequence - self._last_sequence) & 0xFFFF
        if self.rebase_within > 0:
            self.rebase_within -= 1
            if not (ahead == 1 and elapsed > 0.0):  # the old stream's tail, then the new one
                self.rebase_within = 0
                self._rebase()
                return [self._accept(frame, 0)]
        if elapsed < 0.0 or (elapsed == 0.0 and not 0 < ahead < 0x8000):
            if elapsed >= -REPLAY_WINDOW_S and self._recent.get(frame.sequence) == frame:
                counters.duplicates += 1  # the same frame again (a replay after a reconnect)
                return []
            # back in time, not a frame seen: the board restarted (its sequence reset, or its
            # clock stepped back), within seconds of boot too
            counters.restarts += 1
            self._rebase()
            return [self._accept(frame, 0)]
        gap = (frame.sequence - self._last_sequence - 1) & 0xFFFF
        if self._period_s is not None:
            missing = elapsed / self._period_s - 1.0  # what the board's clock says went missing
            tolerance = max(10.0, 0.1 * missing)
            if gap > missing + tolerance:
                # far more numbers skipped than time passed: it restarted
                counters.restarts += 1
                self._rebase()
                return [self._accept(frame, 0)]
            if missing - gap > tolerance:
                # more time than numbers: an outage longer than the counter's turn, or one frame
                # with a wrong time; the next frame says which
                self._suspect, self._suspect_arrival_s = frame, self._arrival_s
                return []
        elif gap == 0:
            self._period_s = elapsed
        return [self._accept(frame, max(0, gap - seen_between))]

    def _continues(self, frame: SensorFrame, previous: SensorFrame) -> bool:
        """``frame`` follows ``previous`` closely, in its sequence and in board time."""
        ahead = (frame.sequence - previous.sequence) & 0xFFFF
        return 0 < ahead < 0x8000 and 0.0 < frame.board_time_s - previous.board_time_s <= FOLLOW_S

    def _outage_gap(self, frame: SensorFrame) -> int:
        """Frames missing before ``frame``, its sequence counter's full turns included."""
        gap = (frame.sequence - self._last_sequence - 1) & 0xFFFF
        missing = (frame.board_time_s - self._last_time_s) / self._period_s - 1.0
        return gap + 0x10000 * max(0, round((missing - gap) / 0x10000))

    def _clock_jumped(self, frame: SensorFrame, arrival_s: float | None) -> bool:
        """``frame``'s board time is further from the last frame's than their arrivals allow."""
        if arrival_s is None or self._last_arrival_s is None:
            return False  # no station clock to compare with: the board's time is believed
        board_s = frame.board_time_s - self._last_time_s
        return board_s > CLOCK_RATIO * max(0.0, arrival_s - self._last_arrival_s) + CLOCK_SLACK_S

    def _rebase(self) -> None:
        """A new run of the board's counts: no frame before it can come again as a replay."""
        self._recent.clear()
        self._recent_order.clear()

    def _accept(self, frame: SensorFrame, dropped: int) -> SensorFrame:
        counters = self.counters
        counters.dropped += dropped
        self._last_arrival_s = self._arrival_s
        if self._last_sequence is not None and self._period_s is not None and dropped == 0:
            elapsed = frame.board_time_s - self._last_time_s
            if 0.0 < elapsed < 2.0 * self._period_s:  # consecutive: the period, tracked
                self._period_s += 0.05 * (elapsed - self._period_s)
        self._last_sequence, self._last_time_s = frame.sequence, frame.board_time_s
        # the frames of the replay window, to tell a frame sent again from a new one
        self._recent[frame.sequence] = frame
        self._recent_order.append(frame)
        while self._recent_order and (
            frame.board_time_s - self._recent_order[0].board_time_s > REPLAY_WINDOW_S
        ):
            old = self._recent_order.popleft()
            if self._recent.get(old.sequence) is old:
                del self._recent[old.sequence]
        counters.frames += 1
        if self._lost:
            counters.resyncs += 1
            self._lost = False
        return frame
