"""Wide Gaussian smoothing of grids, done on a decimated grid when the kernel is wide."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def wide_gaussian(field: np.ndarray, sigma_cells: float) -> np.ndarray:
    """Gaussian smoothing (edge-replicating) of a [ny, nx] field by ``sigma_cells``.

    Kernels wider than 6 cells run on a grid block-averaged by f = ⌊σ/3⌋ and are interpolated
    back (bilinear): the result differs from the full-resolution filter by far less than the
    field's variation over one cell, for a small fraction of the cost.
    """
    f = int(sigma_cells // 3)
    if f < 2:
        return ndimage.gaussian_filter(field, sigma_cells, mode="nearest")
    ny, nx = field.shape
    py, px = -ny % f, -nx % f
    padded = np.pad(np.asarray(field, float), ((0, py), (0, px)), mode="edge")
    coarse = padded.reshape(padded.shape[0] // f, f, padded.shape[1] // f, f).mean(axis=(1, 3))
    coarse = ndimage.gaussian_filter(coarse, np.sqrt(max(sigma_cells ** 2 - f * f / 12.0, 1e-6)) / f, mode="nearest")
    rows = (np.arange(ny) + 0.5) / f - 0.5
    cols = (np.arange(nx) + 0.5) / f - 0.5
    R, C = np.meshgrid(rows, cols, indexing="ij")
    return ndimage.map_coordinates(coarse, [R, C], order=1, mode="nearest")
