"""Several pages reading at once (SPEC 7, 10 viewers; the benchmark's small version): every page
is sent every scene update, none falls behind, each costs the same bytes per tick, and the
console keeps ticking.

Five hand-made websocket pages read the demo replaying at 100 Hz for a few
seconds. The latency figures (sensor frame in -> sent to every page, for 1, 3
and 10 pages) are scripts/benchmark.py's "viewers"; here only what must hold
on any machine: nothing is dropped or left queued for a page.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from raw_page import RawPage
from replaying import replaying_console
from waiting import wait_for

from console.app import TickLog
from console.view import viser_private

PAGES = 5
MEASURE_S = 3.0


@pytest.fixture()
def loaded(tmp_path):
    ticks = TickLog()
    with replaying_console(tmp_path, observer=ticks) as (app, replay, reader, server):
        pages = [RawPage(server.get_port()) for _ in range(PAGES)]
        try:
            yield app, replay, reader, ticks, pages
        finally:
            for page in pages:
                page.close()


def test_every_page_gets_every_update_and_none_falls_behind(loaded):
    app, replay, reader, ticks, pages = loaded
    assert wait_for(lambda: len(app.view.server.get_clients()) == PAGES, 20.0)
    assert wait_for(lambda: app.state is not None and app.state.joints_rad is not None, 20.0)
    time.sleep(1.0)  # the first scene (the meshes) has gone out to every page
    begin, frames_before = time.monotonic(), reader.health().counters.frames
    time.sleep(MEASURE_S)
    end, frames = time.monotonic(), reader.health().counters.frames - frames_before
    drawn = len({d for _, d, e in ticks.entries if begin <= e <= end and d is not None})
    # the console keeps ticking with five pages reading (its rate against the link's, 1.0 at
    # 100 Hz here, is the benchmark's no_backlog figure: a busy machine lowers it)
    assert drawn >= 0.5 * frames > 0
    for page in pages:
        windows = [w for w in page.windows if begin <= w[0] <= end]
        moved = sum(1 for w in windows if w[2])
        # the scene moved on this page about once a tick: windows merge ticks only if the page
        # was behind, and then it would show far fewer
        assert moved >= 0.8 * drawn, (moved, drawn)
    per_tick = [sum(w[1] for w in p.windows if begin <= w[0] <= end) / drawn for p in pages]
    assert max(per_tick) <= 1.2 * min(per_tick)  # the same traffic for every page
    assert float(np.mean(per_tick)) < 20_000  # transforms and texts, not meshes, per tick

    # paused, nothing left queued for any page: each has the robot where the console drew it
    replay.pause()
    time.sleep(0.5)
    frames = viser_private.joint_frames(app.view.robot_drawing.urdf)
    settled = {frame.name: tuple(float(v) for v in frame.wxyz) for _, frame in frames}

    def has_latest(page: RawPage) -> bool:
        """The page's last orientation of each joint the replay moved is the console's."""
        last = {}
        for message in page.messages("SetOrientationMessage"):
            last[message["name"]] = tuple(message["wxyz"])
        moved = [name for name in settled if name in last]
        return len(moved) >= 3 and all(
            np.allclose(last[name], settled[name], atol=1e-9) for name in moved
        )

    assert wait_for(lambda: all(has_latest(page) for page in pages), 3.0)
