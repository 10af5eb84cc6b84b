"""What the view draws in one tick, immutable (SPEC 4): the planner's state, the health of the
sources, where the camera is, and the camera's annotated image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.camera.sources import SourceHealth
from console.core.planner import ConsoleState
from console.sensors.source import LinkHealth


@dataclass(frozen=True)
class PanelImage:
    """The camera's latest frame with its detections drawn, as JPEG (encoded where the camera's
    work runs: the console's process moves ~40 kB a frame and never encodes)."""

    index: int  # the camera frame's own: a view sends each image once
    jpeg: bytes


@dataclass(frozen=True)
class ConsoleSnapshot:
    state: ConsoleState
    link: LinkHealth | None  # None: no sensor link at all
    camera: SourceHealth | None
    tag_age_s: float | None  # since the attachment was last seen; None: never
    T_base_camera: np.ndarray | None  # {C} through the reference tag; None unless seen lately
    camera_image: PanelImage | None  # None before the first camera frame
    paused: bool = False  # a paused replay: the session as it was, neither live nor stale
    # no sensor frame for longer than the tolerance (or none yet): its rate is not shown as live
    sensors_stale: bool = False
