"""The sensor stream's wire format and parser (docs/wire_format.md): exact, incremental,
unbreakable."""

import math
import struct
import zlib

import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from console.core.sensing import SensorFrame
from console.sensors.wire import MAX_CHUNK_BYTES, FrameParser, encode_frame


def frame(
    seq=0,
    t=0.0,
    displacement=(0.1, 0.2, 0.3, 0.05),
    slew=0.1,
    pitch=0.01,
    roll=-0.02,
    contact=False,
    lock=False,
    status=0,
):
    return SensorFrame(seq, t, displacement, slew, pitch, roll, contact, lock, status)


def run(n=50, start=0):
    """Frames whose values are whole micro-units, as the wire carries them."""
    return [
        frame(
            seq=(start + i) & 0xFFFF,
            t=(start + i) / 100,
            displacement=((100_000 + 100 * i) / 1e6, 0.2, 0.3, 0.05),
        )
        for i in range(n)
    ]


def parse(data, pieces=1):
    parser = FrameParser()
    out = []
    step = max(1, len(data) // pieces)
    for i in range(0, len(data), step):
        out += parser.feed(data[i : i + step])
    return out, parser.counters


frames_strategy = st.builds(
    frame,
    seq=st.integers(0, 0xFFFF),
    t=st.integers(0, 10**12).map(lambda us: us / 1e6),
    displacement=st.tuples(*[st.integers(-5000, 1_000_000).map(lambda um: um / 1e6)] * 4),
    slew=st.integers(-3_141_592, 3_141_592).map(lambda u: u / 1e6),
    pitch=st.integers(-1_570_796, 1_570_796).map(lambda u: u / 1e6),
    roll=st.integers(-1_570_796, 1_570_796).map(lambda u: u / 1e6),
    contact=st.booleans(),
    lock=st.booleans(),
    status=st.integers(0, 0xFF),
)


@settings(max_examples=300, deadline=None)
@given(frames_strategy)
def test_a_frame_round_trips_exactly(sample):
    data = encode_frame(sample)
    assert len(data) == 49 and data.endswith(b"\x00") and data.count(0) == 1
    out, counters = parse(data)
    assert out == [sample] and counters.corrupt == 0


def test_frames_come_out_whatever_the_pieces():
    data = b"".join(encode_frame(f) for f in run(40))
    whole, _ = parse(data)
    assert whole == run(40)
    for pieces in (len(data), 7, 3):  # byte by byte, and odd splits
        out, counters = parse(data, pieces)
        assert out == whole and counters.frames == 40 and counters.corrupt == counters.resyncs == 0


def test_gaps_duplicates_and_restarts():
    frames = run(30)
    sent = frames[:10] + frames[14:20] + [frames[19]] + frames[20:]  # 4 missing, one twice
    out, counters = parse(b"".join(encode_frame(f) for f in sent))
    assert counters.dropped == 4 and counters.duplicates == 1 and len(out) == 26
    wrapped = run(5, start=0xFFFE)  # 65534, 65535, 0, 1, 2
    out, counters = parse(b"".join(encode_frame(f) for f in wrapped))
    assert len(out) == 5 and counters.dropped == 0
    rebooted = run(10, start=500) + [frame(seq=0, t=0.0), frame(seq=1, t=0.01)]
    out, counters = parse(b"".join(encode_frame(f) for f in rebooted))
    assert counters.restarts == 1 and counters.dropped == 0 and len(out) == 12


def test_resynchronises_after_garbage():
    frames = run(6)
    garbage = b"\x55\xaa\x13" * 5
    # garbage ended by a zero byte costs nothing but itself
    data = (
        b"".join(encode_frame(f) for f in frames[:3])
        + garbage
        + b"\x00"
        + b"".join(encode_frame(f) for f in frames[3:])
    )
    out, counters = parse(data)
    assert (
        out == frames and counters.corrupt == 1 and counters.resyncs == 1 and counters.dropped == 0
    )
    # garbage run into the next frame takes that frame with it: seen as corrupt, then dropped
    data = (
        b"".join(encode_frame(f) for f in frames[:3])
        + garbage
        + b"".join(encode_frame(f) for f in frames[3:])
    )
    out, counters = parse(data)
    assert (
        out == frames[:3] + frames[4:]
        and counters.corrupt == 1
        and counters.dropped == 1
        and counters.resyncs == 1
    )
    # a long run with no delimiter at all (noise, wrong baud rate) is dropped as it comes
    noise = b"\x7f" * (10 * MAX_CHUNK_BYTES)
    data = encode_frame(frames[0]) + noise + b"".join(encode_frame(f) for f in frames[1:])
    for pieces in (1, 40, len(data)):  # one overlong run counts once, however the bytes arrive
        out, counters = parse(data, pieces=pieces)
        assert out == [frames[0]] + frames[2:]  # the frame the noise ran into is gone with it
        assert counters.resyncs == 1 and counters.dropped == 1 and counters.corrupt == 1


def test_replay_after_a_reconnect_is_dropped_not_a_restart():
    frames = run(12)
    out, counters = parse(b"".join(encode_frame(f) for f in frames[:10] + frames[6:12]))
    assert [f.sequence for f in out] == list(range(12))  # old data is never published as new
    assert counters.duplicates == 4 and counters.restarts == 0 and counters.dropped == 0


def test_outage_longer_than_the_sequence_counter():
    """Counted in full once the frame after the outage is vouched for by the next one (a frame
    whose time jumped alone is a fault: test_one_frame_with_an_absurd_time_is_a_fault)."""
    before, after, next_one = (
        frame(seq=100, t=1.00),
        frame(seq=(101 + 70_000) & 0xFFFF, t=1.00 + 70_001 * 0.01),
        frame(seq=(102 + 70_000) & 0xFFFF, t=1.00 + 70_002 * 0.01),
    )
    steady = [frame(seq=90 + i, t=0.90 + i / 100) for i in range(10)]
    out, counters = parse(b"".join(encode_frame(f) for f in steady + [before, after, next_one]))
    assert counters.dropped == 70_000 and counters.restarts == 0
    assert out[-2:] == [after, next_one]  # both passed on, in order


# a million seconds, and (within float rounding) the top of the 64-bit microsecond counter
@pytest.mark.parametrize("absurd_s", [1e6, (2**64 - 10**6) / 1e6])
def test_one_frame_with_an_absurd_time_is_a_fault(absurd_s):
    """One CRC-valid frame whose board time jumps by a million seconds (or the counter's top),
    the stream going on as before: one fault, not 10^8 to 10^18 frames dropped."""
    steady = run(20)
    absurd = frame(seq=20, t=absurd_s)
    after = [frame(seq=21 + i, t=0.21 + i / 100) for i in range(10)]
    out, counters = parse(b"".join(encode_frame(f) for f in steady + [absurd] + after))
    assert counters.dropped == 0 and counters.restarts == 0
    assert counters.corrupt == 1 and counters.impossible == 1
    assert absurd not in out and len(out) == 30


def test_a_board_restart_within_seconds_of_boot_is_a_restart_not_duplicates():
    """The board boots, runs 1.5 s, restarts: sequence and clock from 0 again, new readings. Not
    a replay of what came before (that is the same frames again, to the bit)."""
    first = run(150)
    again = [
        frame(seq=i, t=i / 100, displacement=((300_000 + 50 * i) / 1e6, 0.2, 0.3, 0.05))
        for i in range(100)
    ]
    out, counters = parse(b"".join(encode_frame(f) for f in first + again))
    assert counters.restarts == 1 and counters.duplicates == 0 and counters.dropped == 0
    assert len(out) == 250


def test_a_clock_step_back_with_the_sequence_reset_is_a_restart():
    steady = [frame(seq=5_000 + i, t=50.0 + i / 100) for i in range(50)]
    reset = [frame(seq=i, t=49.8 + i / 100, displacement=(0.4, 0.2, 0.3, 0.05)) for i in range(20)]
    out, counters = parse(b"".join(encode_frame(f) for f in steady + reset))
    assert counters.restarts == 1 and counters.duplicates == 0 and len(out) == 70


def test_a_replay_after_a_reconnect_is_dropped_as_duplicates():
    frames = run(100)
    out, counters = parse(b"".join(encode_frame(f) for f in frames + frames[60:] + run(20, 100)))
    assert counters.duplicates == 40 and counters.restarts == 0 and counters.dropped == 0
    assert [f.sequence for f in out] == list(range(120))


def test_restart_with_a_later_clock_is_still_a_restart():
    """The sequence starts again at 0 but the new uptime happens to be past the last one seen."""
    steady = [frame(seq=60_000 + i, t=10.0 + i / 100) for i in range(10)]
    out, counters = parse(
        b"".join(encode_frame(f) for f in steady + [frame(seq=0, t=20.0), frame(seq=1, t=20.01)])
    )
    assert counters.restarts == 1 and counters.dropped < 1100 and len(out) == 12


def test_joining_the_stream_halfway_is_not_corruption():
    data = b"".join(encode_frame(f) for f in run(5))
    out, counters = parse(data[20:])
    assert [f.sequence for f in out] == [1, 2, 3, 4]
    assert counters.corrupt == 0 and counters.resyncs == 1


def _raw(version=1, kind=1, displacement_um=100_000, slew=0, pitch=0, roll=0, switches=0, status=0):
    body = struct.pack(
        "<BBHQiiiiiiiBH",
        version,
        kind,
        7,
        1000,
        displacement_um,
        0,
        0,
        0,
        slew,
        pitch,
        roll,
        switches,
        status,
    )
    return cobs.encode(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"


def test_physically_impossible_values_are_rejected_even_with_a_good_crc():
    good = _raw()
    for bad in (
        _raw(displacement_um=1_500_000),
        _raw(displacement_um=-10_000),
        _raw(slew=4_000_000),
        _raw(pitch=1_600_000),
        _raw(roll=-1_600_000),
        _raw(switches=0x04),
        _raw(status=0x0100),
    ):
        out, counters = parse(good + bad + good)
        # the second good one: a duplicate
        assert len(out) == 1 and counters.corrupt == 1 and counters.impossible == 1
    for unknown in (_raw(version=2), _raw(kind=9)):  # a stream this receiver does not speak
        out, counters = parse(good + unknown)
        assert len(out) == 1 and counters.corrupt == 1 and counters.impossible == 0


def test_a_bad_crc_is_corrupt():
    data = bytearray(encode_frame(frame(seq=1)))
    data[10] ^= 0x01 if data[10] != 0x01 else 0x02  # one bit, not a new delimiter
    out, counters = parse(
        bytes(encode_frame(frame(seq=0))) + bytes(data) + encode_frame(frame(seq=2))
    )
    assert [f.sequence for f in out] == [0, 2] and counters.corrupt == 1 and counters.dropped == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=4000), st.integers(1, 50))
def test_random_bytes_never_raise(data, pieces):
    out, counters = parse(data, pieces)
    assert counters.bytes == len(data)
    for (
        f
    ) in out:  # with CRC-32, a random frame is practically never accepted; if one is, it is sane
        assert (
            all(-0.005 <= d <= 1.0 for d in f.cylinder_displacement_m)
            and abs(f.pitch_rad) <= math.pi / 2
        )


edits = st.lists(
    st.tuples(
        st.sampled_from(["flip", "insert", "delete", "zero", "garbage", "cut"]),
        st.integers(0, 10**6),
        st.integers(0, 255),
    ),
    min_size=1,
    max_size=12,
)


@settings(max_examples=400, deadline=None)
@given(edits, st.integers(1, 30))
def test_no_corrupted_frame_is_ever_accepted(changes, pieces):
    frames = run(40)
    data = bytearray(b"".join(encode_frame(f) for f in frames))
    for kind, where, value in changes:
        i = where % len(data)
        if kind == "flip":
            data[i] ^= 1 << (value % 8)
        elif kind == "insert":
            data.insert(i, value)
        elif kind == "delete":
            del data[i]
        elif kind == "zero":
            data[i] = 0
        elif kind == "garbage":
            data[i:i] = bytes((value + k * 37) % 256 for k in range(value % 300))
        elif kind == "cut":
            del data[i:]
        if not data:
            data = bytearray(b"\x00")
    out, counters = parse(bytes(data), pieces)
    originals = set(frames)
    assert all(f in originals for f in out)  # every accepted frame is one that was sent, unchanged
    sequences = [f.sequence for f in out]
    assert sequences == sorted(sequences) and len(set(sequences)) == len(sequences)
    assert counters.frames == len(out)


def test_a_stream_started_afresh_takes_the_old_ones_tail_as_its_start():
    """After a replay's seek the reader counts afresh, but the old stream's last frames may still
    come before the new one: that one break is the new start, not a drop or a restart. A break
    later on is counted again."""
    from console.sensors.wire import FrameParser

    old_tail = [frame(seq=3_000 + i, t=30.0 + i / 100) for i in range(3)]
    new = [frame(seq=7_000 + i, t=70.0 + i / 100) for i in range(60)]
    later = [frame(seq=7_065 + i, t=70.65 + i / 100) for i in range(5)]  # 5 frames lost
    parser = FrameParser(rebase_within=50)
    out = parser.feed(b"".join(encode_frame(f) for f in old_tail + new + later))
    assert len(out) == 68
    assert parser.counters.dropped == 5 and parser.counters.restarts == 0
    back = FrameParser(rebase_within=50)  # a loop: the new play starts earlier in time
    back.feed(b"".join(encode_frame(f) for f in new[-3:] + old_tail + new[:10]))
    assert back.counters.restarts == 0 and back.counters.dropped > 0  # 30.02 s -> 70.0 s counted


def _arriving(frames, period_s=0.01):
    """Frames fed one at a time as they arrive, ``period_s`` apart on the station's clock."""
    parser = FrameParser()
    out = []
    for i, f in enumerate(frames):
        out += parser.feed(encode_frame(f), arrival_s=100.0 + i * period_s)
    return out, parser.counters


@pytest.mark.parametrize("jump_s", [1e6, (2**64 - 1) / 1e6 - 1.0])
def test_a_board_clock_jump_that_persists_is_a_restart_not_frames_dropped(jump_s):
    """The board's clock jumps by a million seconds (or to the counter's top) and goes on from
    there, the frames still arriving every 10 ms: no outage explains it (an outage passes on the
    station's clock too), so it is a restart of the board's counts, not 10^8 frames dropped."""
    steady = run(20)
    jumped = [frame(seq=20 + i, t=jump_s + i / 100) for i in range(30)]
    out, counters = _arriving(steady + jumped)
    assert counters.dropped == 0 and counters.restarts == 1, counters
    assert len(out) == 50


@pytest.mark.parametrize("speed", [1.0, 8.0])
def test_a_real_outage_longer_than_the_counters_turn_is_still_frames_dropped(speed):
    """The link down for 700 s (more than the 16-bit counter's 655 s at 100 Hz): the board's
    time and the station's clock agree, and the frames in between were dropped; also where a
    replay plays the recording through the reader at its top speed, 8 times real time."""
    steady = run(20)
    after = [frame(seq=(20 + 70_000 + i) & 0xFFFF, t=0.2 + 700.0 + i / 100) for i in range(10)]
    parser = FrameParser()
    out = []
    for i, f in enumerate(steady):
        out += parser.feed(encode_frame(f), arrival_s=100.0 + i / 100 / speed)
    for i, f in enumerate(after):
        out += parser.feed(encode_frame(f), arrival_s=100.0 + (700.2 + i / 100) / speed)
    assert parser.counters.restarts == 0 and parser.counters.dropped == 70_000
    assert len(out) == 30
