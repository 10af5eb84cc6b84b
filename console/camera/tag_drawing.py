"""The printed fiducials as pictures: a tag on its plate and the ChArUco calibration board.

One drawing serves the printable sheets (console.camera.printables) and the
synthetic camera (console.camera.synthetic), so what the tests render is
what the operator prints.
"""

from __future__ import annotations

import cv2
import numpy as np

from console.camera.detect import DICTIONARY

QUIET_ZONE = 0.2  # white border on each side, as a fraction of the tag's edge (the printed plates)
# The ChArUco board for `calibrate`: 7 x 5 squares of 30 mm, on A4 landscape.
CHARUCO_SQUARES = (7, 5)
CHARUCO_SQUARE_M = 0.030
CHARUCO_MARKER_M = 0.022
CHARUCO_DICTIONARY = cv2.aruco.DICT_5X5_100


def plate_image(tag_id: int, cell_px: int = 30) -> np.ndarray:
    """The printed plate: the tag (with its black border) on a white quiet zone, grey levels."""
    marker_px = 8 * cell_px  # 6 data cells and a black border cell on each side
    marker = cv2.aruco.generateImageMarker(
        cv2.aruco.getPredefinedDictionary(DICTIONARY), tag_id, marker_px, borderBits=1
    )
    margin = int(round(QUIET_ZONE * marker_px))
    return cv2.copyMakeBorder(
        marker, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255
    )


def charuco_board() -> cv2.aruco.CharucoBoard:
    return cv2.aruco.CharucoBoard(
        CHARUCO_SQUARES,
        CHARUCO_SQUARE_M,
        CHARUCO_MARKER_M,
        cv2.aruco.getPredefinedDictionary(CHARUCO_DICTIONARY),
    )
