"""Sampling an [H, W] raster at fractional pixel positions (pixel centres at integers).

Shared by the alignment (the reference resampled under a shift) and ground control (DSM heights
at control points). NaN is nodata and never leaks into a sampled value.
"""

from __future__ import annotations

import numpy as np


def bilinear(array: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Sample ``array`` [H, W] at fractional (rows, cols); pixel centres at integers.

    A sample is NaN when it lies outside the centres' hull or when any neighbour with non-zero
    weight is NaN, so nodata never leaks into a value.
    """
    h, w = array.shape
    rows = np.asarray(rows, float)
    cols = np.asarray(cols, float)
    inside = (rows >= 0) & (rows <= h - 1) & (cols >= 0) & (cols <= w - 1)
    r0 = np.clip(np.floor(rows), 0, h - 1).astype(np.intp)
    c0 = np.clip(np.floor(cols), 0, w - 1).astype(np.intp)
    fr = np.where(inside, rows - r0, 0.0)
    fc = np.where(inside, cols - c0, 0.0)
    r1 = np.minimum(r0 + 1, h - 1)
    c1 = np.minimum(c0 + 1, w - 1)
    out = np.zeros(rows.shape)
    valid = inside.copy()
    for rr, cc, wt in ((r0, c0, (1 - fr) * (1 - fc)), (r0, c1, (1 - fr) * fc), (r1, c0, fr * (1 - fc)), (r1, c1, fr * fc)):
        v = array[rr, cc]
        used = wt > 0
        valid &= ~(used & np.isnan(v))
        out += np.where(used, v, 0.0) * wt
    out[~valid] = np.nan
    return out


def shift_raster(array: np.ndarray, shift_px) -> np.ndarray:
    """``array`` [H, W] resampled at (row + d_row, col + d_col): exact for integer shifts, bilinear otherwise."""
    dr, dc = float(shift_px[0]), float(shift_px[1])
    h, w = array.shape
    if dr == int(dr) and dc == int(dc):
        dr, dc = int(dr), int(dc)
        out = np.full(array.shape, np.nan)
        rs, re_ = max(0, -dr), min(h, h - dr)
        cs, ce = max(0, -dc), min(w, w - dc)
        if rs < re_ and cs < ce:
            out[rs:re_, cs:ce] = array[rs + dr : re_ + dr, cs + dc : ce + dc]
        return out
    rows, cols = np.mgrid[0:h, 0:w]
    return bilinear(array, rows + dr, cols + dc)
