"""The ArUco calibration board: markers laid at known places on the robot's half of the table.

Dictionary DICT_4X4_50 (OpenCV); each marker 0.16 m across its black border, on a white square one cell
(0.027 m) wider on every side so it can be found on the dark table. Centres on the table surface (z = 0),
world frame; each marker's image x axis along world +x and its image "up" along world +y. Corners
are listed as OpenCV reports them: top-left, top-right, bottom-right, bottom-left of the marker image.
"""

from __future__ import annotations

import numpy as np

DICTIONARY = "DICT_4X4_50"
MARKER_SIZE = 0.16  # m, the black square
CELLS = 6  # 4 x 4 data cells + a one-cell black border on each side
QUIET = 2 * MARKER_SIZE / CELLS  # m of white margin on each side (two cells: room for corner refinement)
MARKERS: dict[int, tuple[float, float]] = {
    0: (-0.50, -0.30),
    1: (0.50, -0.30),
    2: (-0.50, -1.05),
    3: (0.50, -1.05),
    4: (0.0, -0.68),
}


def marker_corners(marker_id: int) -> np.ndarray:
    """World corners (4, 3) of a marker, in OpenCV's order (TL, TR, BR, BL of the marker image)."""
    cx, cy = MARKERS[marker_id]
    h = MARKER_SIZE / 2
    return np.array([[cx - h, cy + h, 0.0], [cx + h, cy + h, 0.0], [cx + h, cy - h, 0.0], [cx - h, cy - h, 0.0]])


def aruco_dictionary():
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY))


def marker_bitmap(marker_id: int) -> np.ndarray:
    """The marker's cells (CELLS, CELLS) as 0 (black) / 1 (white)."""
    import cv2

    return (cv2.aruco.generateImageMarker(aruco_dictionary(), marker_id, CELLS) > 127).astype(np.uint8)
