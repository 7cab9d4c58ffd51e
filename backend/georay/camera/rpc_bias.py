"""The image-space pointing correction of an RPC camera (seed Eq. obsmodel): q' = q + a + A (q − c).

Image points are (col, row) px in GDAL's pixel convention (DESIGN.md §3); arrays of any shape.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImageBias:
    """Image-space pointing correction (seed Eq. obsmodel): q' = q + a + A (q − c).

    ``a`` = (a_col, a_row) px is the constant part; ``A`` (2×2, px/px) the linear drift about
    the reference point ``c`` = (col, row) (usually the image centre), so ``a`` keeps its
    meaning as the bias at the centre.
    """

    a_col_px: float = 0.0
    a_row_px: float = 0.0
    A: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    centre: tuple[float, float] = (0.0, 0.0)

    def is_zero(self) -> bool:
        return self.a_col_px == 0 and self.a_row_px == 0 and not np.any(np.asarray(self.A))

    def matrix(self) -> np.ndarray:
        """[2, 2] the linear part I + A of q ↦ q'."""
        return np.eye(2) + np.asarray(self.A, float)

    def apply(self, col, row):
        """(col', row') px: image points with this bias applied."""
        if self.is_zero():
            return col, row
        A = np.asarray(self.A, float)
        c0, r0 = self.centre
        dc, dr = col - c0, row - r0
        return (col + self.a_col_px + A[0, 0] * dc + A[0, 1] * dr, row + self.a_row_px + A[1, 0] * dc + A[1, 1] * dr)

    def remove(self, col, row):
        """(col, row) px: the inverse of :meth:`apply`."""
        if self.is_zero():
            return col, row
        A = np.asarray(self.A, float)
        c0, r0 = self.centre
        Mi = np.linalg.inv(np.eye(2) + A)
        # q' = M q + a - A c  =>  q = M^-1 (q' - a + A c)
        t_c = col - self.a_col_px + A[0, 0] * c0 + A[0, 1] * r0
        t_r = row - self.a_row_px + A[1, 0] * c0 + A[1, 1] * r0
        return Mi[0, 0] * t_c + Mi[0, 1] * t_r, Mi[1, 0] * t_c + Mi[1, 1] * t_r

    def compose(self, other: ImageBias) -> ImageBias:
        """The bias ``other`` applied after ``self`` (as one affine map about self's centre)."""
        A1 = np.asarray(self.A, float)
        A2 = np.asarray(other.A, float)
        c1 = np.asarray(self.centre, float)
        c2 = np.asarray(other.centre, float)
        a1 = np.array([self.a_col_px, self.a_row_px])
        a2 = np.array([other.a_col_px, other.a_row_px])
        # q2 = q1 + a2 + A2 (q1 - c2), q1 = q + a1 + A1 (q - c1)
        M = (np.eye(2) + A2) @ (np.eye(2) + A1) - np.eye(2)
        t = a1 + a2 + A2 @ (a1 + c1 - c2)
        return ImageBias(float(t[0]), float(t[1]), tuple(map(tuple, M.tolist())), tuple(c1.tolist()))

    def cropped(self, col0: float, row0: float) -> ImageBias:
        """The same correction in the pixels of a crop whose top-left corner is (col0, row0) px."""
        return dataclasses.replace(self, centre=(self.centre[0] - col0, self.centre[1] - row0))

    def scaled(self, factor: float) -> ImageBias:
        """The same correction in an image resampled by ``factor`` (0.5 = half the pixels per side)."""
        return ImageBias(self.a_col_px * factor, self.a_row_px * factor, self.A,
                         (self.centre[0] * factor, self.centre[1] * factor))

    def to_dict(self) -> dict:
        return {"a_col_px": self.a_col_px, "a_row_px": self.a_row_px,
                "A": [list(r) for r in self.A], "centre": list(self.centre)}

    @classmethod
    def from_dict(cls, d: dict) -> ImageBias:
        return cls(float(d["a_col_px"]), float(d["a_row_px"]),
                   tuple(tuple(float(v) for v in r) for r in d["A"]), tuple(float(v) for v in d["centre"]))
