"""What the console says first when the data goes: the root cause (SPEC 5, issue 14 item 7).

The demo, stepped at 100 Hz as the screenshot tests step it, with the
robot's link falling silent at a moment of each stage: from that moment on,
the first reason the guidance gives for not being live is "sensor data is
stale", never a consequence of it (the attachment "not in view" because no
joint angle places it), and it comes within the staleness tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_console_screenshots import stepped_console

from console.config import load_console_configs

STALE = "sensor data is stale"


@pytest.mark.parametrize("silent_from_s", [46.0, 71.0, 82.0])  # preparation, range, angle
def test_a_silent_link_is_said_first(silent_from_s):
    stale_after_s = load_console_configs().tolerances.stale_after_s
    with stepped_console() as (app, link, camera):
        reasons = []
        for index, (at_s, _) in enumerate(camera.frames[:-1]):
            if at_s < silent_from_s - 6.0:
                continue
            if at_s > silent_from_s + 1.5:
                break
            for now_s in np.arange(at_s, camera.frames[index + 1][0], 0.01):
                camera.index, link.now = index, now_s
                link.silent_from = silent_from_s if now_s >= silent_from_s else None
                guidance = app.step(now_s).state.guidance
                if now_s >= silent_from_s:
                    reasons.append((now_s - silent_from_s, guidance.why_not_live))
        said = [(t, why) for t, why in reasons if why is not None]
        assert said, reasons[:5]
        first_t, first = said[0]
        assert first == STALE, said[:3]
        assert first_t <= stale_after_s + 0.02
        assert all(why == STALE for t, why in said if t > stale_after_s + 0.02), said[-3:]
