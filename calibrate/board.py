"""Calibration boards: parse a spec, make the OpenCV board, detect it in a frame.

Spec: ``charuco:COLSxROWS:SQUARE:MARKER:DICT`` (e.g. charuco:7x5:40mm:30mm:DICT_5X5_100) or
``chessboard:COLSxROWS:SQUARE`` (COLS x ROWS squares; inner corners are one fewer each way).
Lengths take mm, cm or m."""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from capture.errors import EvhdrError

DEFAULT_BOARD = "charuco:7x5:40mm:30mm:DICT_5X5_100"


def _length_m(text: str) -> float:
    m = re.match(r"^([0-9.]+)\s*(mm|cm|m)$", text.strip())
    if not m:
        raise EvhdrError(f"board length {text!r}: write e.g. 40mm.")
    return float(m.group(1)) * {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[m.group(2)]


@dataclass(frozen=True)
class BoardSpec:
    kind: str  # "charuco" or "chessboard"
    cols: int  # squares across
    rows: int  # squares down
    square_m: float
    marker_m: float = 0.0
    dictionary: str = ""

    @staticmethod
    def parse(spec: str) -> BoardSpec:
        parts = spec.split(":")
        try:
            cols, rows = (int(v) for v in parts[1].lower().split("x"))
            if parts[0] == "charuco" and len(parts) == 5:
                if not hasattr(cv2.aruco, parts[4]):
                    raise EvhdrError(
                        f"board dictionary {parts[4]!r} is not an OpenCV ArUco "
                        "dictionary (e.g. DICT_5X5_100)."
                    )
                return BoardSpec(
                    "charuco", cols, rows, _length_m(parts[2]), _length_m(parts[3]), parts[4]
                )
            if parts[0] == "chessboard" and len(parts) == 3:
                return BoardSpec("chessboard", cols, rows, _length_m(parts[2]))
        except (ValueError, IndexError):
            pass
        raise EvhdrError(
            f"board {spec!r}: write charuco:COLSxROWS:SQUARE:MARKER:DICT or "
            "chessboard:COLSxROWS:SQUARE, e.g. " + DEFAULT_BOARD
        )

    @property
    def size_m(self) -> tuple[float, float]:
        return self.cols * self.square_m, self.rows * self.square_m

    def charuco(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def image(self, px_per_square: int = 120) -> np.ndarray:
        """The printed board, uint8 grey, (rows * px) x (cols * px)."""
        size = (self.cols * px_per_square, self.rows * px_per_square)
        if self.kind == "charuco":
            return self.charuco().generateImage(size, marginSize=0)
        yy, xx = np.mgrid[0 : size[1], 0 : size[0]] // px_per_square
        return np.where((xx + yy) % 2 == 0, 0, 255).astype(np.uint8)

    def detect(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Object points [N, 3] (metres, board frame) and image points [N, 2] (OpenCV pixel
        indices) of the board corners found, or None."""
        if self.kind == "charuco":
            det = cv2.aruco.CharucoDetector(self.charuco())
            corners, ids, _, _ = det.detectBoard(grey)
            if ids is None or len(ids) < 6:
                return None
            obj, img = self.charuco().matchImagePoints(corners, ids)
            return obj.reshape(-1, 3), img.reshape(-1, 2)
        pattern = (self.cols - 1, self.rows - 1)
        ok, corners = cv2.findChessboardCorners(grey, pattern)
        if not ok:
            return None
        corners = cv2.cornerSubPix(
            grey,
            corners,
            (5, 5),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3),
        )
        obj = np.zeros((pattern[0] * pattern[1], 3), np.float32)
        obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * self.square_m
        return obj, corners.reshape(-1, 2)
