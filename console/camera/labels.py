"""The camera image's labels laid out so that none lies on another (issue 16 item 5).

Every label names a point of the image (a tag's corner, the docking spot, a
joint's target). They are placed in order of importance, each at the first
of a few places round its point (near it, then further out with a leader
line) where its box meets no box already placed, the image's edge, the
status line or a tag's outline; a label with no such place is left out (the
lesser one: the drawing of its point stays). Pure geometry on pixel
boxes; drawing is cv2.putText's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
# where a label may sit round its point: right and up first (the text reads from the point),
# then the other corners, then beside it; each at the gap, then further out (REACH: in gaps),
# with a leader line to its point
PLACES = ((1, -1), (-1, -1), (1, 1), (-1, 1), (1, 0), (-1, 0))
REACH = (1, 4, 8)


@dataclass(frozen=True)
class Label:
    """A label to place: ``text`` naming the pixel ``at`` (x, y), drawn in ``colour`` (BGR);
    the smaller ``rank``, the sooner it is placed (and the later it is left out)."""

    text: str
    at: tuple[float, float]
    colour: tuple[int, int, int]
    rank: int


@dataclass(frozen=True)
class Placed:
    label: Label
    box: tuple[int, int, int, int]  # x0, y0, x1, y1 of the text and its outline, px
    origin: tuple[int, int]  # cv2.putText's: the text's baseline at its left
    leader: bool = False  # placed away from its point: a line leads to it


def text_box(text: str, scale: float, thickness: int) -> tuple[int, int, int]:
    """(width, height above the baseline, depth below it) of ``text`` as putText draws it."""
    (width, height), baseline = cv2.getTextSize(text, FONT, scale, thickness)
    return width, height, baseline


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def place_labels(
    labels: list[Label],
    image_size: tuple[int, int],
    scale: float,
    thickness: int,
    gap_px: int,
    keep_out: tuple[tuple[int, int, int, int], ...] = (),
) -> list[Placed]:
    """The labels that fit, each in its first free place round its point (see PLACES), in order
    of rank; ``keep_out``: boxes no label may cover (the status line). ``image_size``: (width,
    height); ``gap_px``: between the point and the text's box."""
    width, height = image_size
    taken = list(keep_out)
    placed: list[Placed] = []
    pad = thickness + 1  # the dark outline drawn round the letters
    for label in sorted(labels, key=lambda item: item.rank):
        x, y = label.at
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        w, h, depth = text_box(label.text, scale, thickness)
        box_w, box_h = w + 2 * pad, h + depth + 2 * pad
        found = None
        for reach in REACH:
            gap = gap_px * reach
            for dx, dy in PLACES:
                x0 = x + gap if dx > 0 else x - gap - box_w
                y0 = y - gap - box_h if dy < 0 else y + gap if dy > 0 else y - box_h / 2
                box = tuple(int(round(v)) for v in (x0, y0, x0 + box_w, y0 + box_h))
                inside = box[0] >= 0 and box[1] >= 0 and box[2] <= width and box[3] <= height
                if inside and not any(_overlaps(box, other) for other in taken):
                    found = Placed(label, box, (box[0] + pad, box[1] + pad + h), reach > 1)
                    break
            if found is not None:
                break
        if found is not None:
            taken.append(found.box)
            placed.append(found)
    return placed


def draw_labels(out: np.ndarray, placed: list[Placed], scale: float, thickness: int) -> None:
    """Each placed label in its colour over a dark outline (readable on the floor and the
    robot's paint alike), in place."""
    for p in placed:
        if p.leader:  # from its point to the nearest point of its box
            x, y = p.label.at
            nx = min(max(x, p.box[0]), p.box[2])
            ny = min(max(y, p.box[1]), p.box[3])
            for colour, width in (
                ((0, 0, 0), thickness + 2),
                (p.label.colour, max(1, thickness // 2)),
            ):
                cv2.line(out, (int(x), int(y)), (int(nx), int(ny)), colour, width, cv2.LINE_AA)
        for colour, width in (((0, 0, 0), thickness + 2), (p.label.colour, thickness)):
            cv2.putText(out, p.label.text, p.origin, FONT, scale, colour, width, cv2.LINE_AA)
