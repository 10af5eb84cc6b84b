"""Printable tag sheets and the ChArUco calibration board, made from the config (``assets/print/``).

``python -m console.camera.printables`` writes them; a test checks they are
current. Each is a PNG at 300 DPI: print it at 100 % (no "fit to page") and
check the printed black square with a ruler against the size in its caption.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from console.camera.tag_drawing import (
    CHARUCO_MARKER_M,
    CHARUCO_SQUARE_M,
    CHARUCO_SQUARES,
    QUIET_ZONE,
    charuco_board,
    plate_image,
)
from console.config import assets_dir, attachment_names, load_attachment, load_robot

DPI = 300
MM_PER_INCH = 25.4


def pixels(length_m: float) -> int:
    return int(round(length_m * 1000 / MM_PER_INCH * DPI))


def _caption(image: np.ndarray, lines: list[str]) -> np.ndarray:
    strip = np.full((pixels(0.008) * (len(lines) + 1), image.shape[1]), 255, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(
            strip,
            text,
            (pixels(0.004), pixels(0.008) * (i + 1)),
            cv2.FONT_HERSHEY_SIMPLEX,
            1.2,
            0,
            2,
            cv2.LINE_AA,
        )
    return np.vstack([image, strip])


def _png(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", dpi=(DPI, DPI))
    return buffer.getvalue()


def tag_sheet(tag_id: int, size_m: float, part: str) -> bytes:
    """The tag with its quiet zone at its true printed size, with a caption and a cut line."""
    plate_m = size_m * (1 + 2 * QUIET_ZONE)
    plate = cv2.resize(plate_image(tag_id), (pixels(plate_m),) * 2, interpolation=cv2.INTER_NEAREST)
    framed = cv2.copyMakeBorder(plate, 2, 2, 2, 2, cv2.BORDER_CONSTANT, value=160)  # grey cut line
    caption = [
        f"AprilTag 36h11 id {tag_id}: {part}",
        f"black square {size_m * 1000:.0f} mm; cut on the grey line",
        f"print at 100 %, {DPI} DPI",
    ]
    return _png(_caption(framed, caption))


def board_sheet() -> bytes:
    columns, rows = CHARUCO_SQUARES
    size = (pixels(columns * CHARUCO_SQUARE_M), pixels(rows * CHARUCO_SQUARE_M))
    image = charuco_board().generateImage(size, marginSize=0, borderBits=1)
    image = cv2.copyMakeBorder(
        image,
        pixels(0.01),
        pixels(0.01),
        pixels(0.01),
        pixels(0.01),
        cv2.BORDER_CONSTANT,
        value=255,
    )
    caption = [
        f"ChArUco {columns} x {rows}, squares {CHARUCO_SQUARE_M * 1000:.0f} mm, markers "
        f"{CHARUCO_MARKER_M * 1000:.0f} mm, DICT_5X5_100",
        f"print at 100 %, {DPI} DPI, glue flat on card",
    ]
    return _png(_caption(image, caption))


def printable_files() -> dict[Path, bytes]:
    robot = load_robot()
    files = {Path("print/charuco_board.png"): board_sheet()}
    tags = [(robot.reference_tag, "reference tag {R}, quick-hitch")]
    tags += [(plate, "quick-hitch, with {R}") for plate in robot.reference_extra_tags]
    tags += [(plate, name) for name in attachment_names() for plate in load_attachment(name).tags]
    for tag, part in tags:
        files[Path(f"print/tag_{tag.tag_id:02d}.png")] = tag_sheet(tag.tag_id, tag.size_m, part)
    return files


def write_printables() -> list[Path]:
    root = assets_dir()
    written = []
    for path, content in printable_files().items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_bytes(content)
        written.append(root / path)
    return written


if __name__ == "__main__":
    for path in write_printables():
        print(f"wrote {path}")
