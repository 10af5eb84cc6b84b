"""What the view draws in one tick: the planner's state and the health of the sources, immutable
(SPEC 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.camera.sources import SourceHealth
from console.core.planner import ConsoleState
from console.sensors.reader import LinkHealth


@dataclass(frozen=True)
class ConsoleSnapshot:
    state: ConsoleState
    link: LinkHealth | None  # None: no sensor link at all
    camera: SourceHealth | None
    tag_age_s: float | None  # since the attachment was last seen; None: never
    camera_in_base: (
        np.ndarray | None
    )  # B_T_C through the reference tag; None when it is not recently seen
