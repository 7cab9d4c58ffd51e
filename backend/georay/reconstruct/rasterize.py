"""Reference-view heights onto a north-up UTM grid (the DSM product).

The network predicts a height H (and σ) per reference pixel. Each pixel's ray, cut at its
height, is a 3-D point ``L_r(p, H)``; its UTM (x, y) falls into one output cell. The DSM keeps
the highest point per cell (a surface model sees roofs, not the ground beneath their edges), σ
that point's σ; with a confidence ratio r, the highest of the points whose σ is at most r × the
cell's smallest (an unsure point cut too high does not cover a sure one). Cells hit by no point
but surrounded by hit ones (sampling gaps) are filled by
GDAL's inverse-distance fill within a small radius, larger gaps (occlusions) stay nodata.
"""

from __future__ import annotations

import warnings

import numpy as np

from georay.grid import Grid

# rasterio's fill wraps a bare array in a dataset without a geotransform and warns that it has none; the
# arrays here are on the output grid by construction. One process-wide filter, set once: a
# ``catch_warnings`` per call would race between the worker threads that fill windows side by side.
warnings.filterwarnings("ignore", message="Dataset has no geotransform", module=r"rasterio\.fill")


def splat_points(grid: Grid, x, y, z, *values, confidence=None):
    """Highest point per cell: (dsm, *rasters) float32 [H, W], each value of that point, NaN where none fell.

    A point counts where x, y, z and every value are finite; the cell's choice is made once for all
    the values (one sort). ``confidence`` (σ ratio r, with σ the first value): only the points whose σ is
    at most r × the smallest σ in their cell compete for the highest.
    """
    x, y, z = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (x, y, z))
    values = [np.asarray(v, dtype=np.float64).reshape(-1) for v in values]
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    for v in values:
        ok &= np.isfinite(v)
    row, col = grid.cell_of(x[ok], y[ok])
    inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
    flat = row[inside] * grid.width + col[inside]
    index = np.flatnonzero(ok)[inside]  # the points that count, in the cells' order below
    if confidence is not None and flat.size:
        sig = values[0][index]
        best = np.full(grid.height * grid.width, np.inf)
        np.minimum.at(best, flat, sig)
        keep = sig <= confidence * best[flat]
        flat, index = flat[keep], index[keep]
    columns = [z] + values
    rasters = [np.full(grid.height * grid.width, np.nan, dtype=np.float64) for _ in columns]
    if flat.size:
        order = np.lexsort((z[index], flat))  # by cell, then height: the last of each cell is the highest
        flat_o = flat[order]
        last = np.r_[flat_o[1:] != flat_o[:-1], True]
        cells, chosen = flat_o[last], index[order[last]]
        for raster, v in zip(rasters, columns):
            raster[cells] = v[chosen]
    return tuple(r.reshape(grid.height, grid.width).astype(np.float32) for r in rasters)


def fill_values(values: np.ndarray, valid: np.ndarray, max_distance_px: float) -> np.ndarray:
    """GDAL FillNodata of ``values`` where not ``valid``, up to ``max_distance_px``; NaN beyond."""
    from rasterio.fill import fillnodata

    mask = valid.astype(np.uint8)
    filled = fillnodata(np.where(valid, values, 0).astype(np.float32), mask=mask,
                        max_search_distance=max_distance_px, smoothing_iterations=0)
    reach = fillnodata(valid.astype(np.float32), mask=mask, max_search_distance=max_distance_px,
                       smoothing_iterations=0)
    return np.where(valid, values, np.where(reach > 0.5, filled, np.nan)).astype(np.float32)


def fill_small_gaps(dsm: np.ndarray, sigma: np.ndarray, max_distance_px: float = 3.0):
    """Fill sampling gaps up to ``max_distance_px`` cells from data (GDAL FillNodata).

    Filled σ is the filled value plus the local height spread, so interpolated cells never
    claim more confidence than their neighbours.
    """
    valid = np.isfinite(dsm)
    if valid.all() or not valid.any():
        return dsm, sigma
    out = fill_values(dsm, valid, max_distance_px)
    spread = np.nan_to_num(_local_spread(np.where(valid, dsm, np.nan)), nan=0.0)
    sig = np.where(valid, sigma, fill_values(sigma, valid, max_distance_px) + spread)
    return out, np.where(np.isfinite(out), sig, np.nan).astype(np.float32)


def _local_spread(a: np.ndarray) -> np.ndarray:
    """Half the max − min height in each 3×3 neighbourhood (NaN-aware; NaN where all nine are NaN).

    Without np.nanmax: its "All-NaN slice" warning cannot be silenced from the worker threads of a
    reconstruction (``warnings.catch_warnings`` changes one process-wide filter list, not the thread's).
    """
    from numpy.lib.stride_tricks import sliding_window_view

    p = np.pad(a, 1, constant_values=np.nan)
    known = np.isfinite(p)
    high = sliding_window_view(np.where(known, p, -np.inf), (3, 3)).max(axis=(-1, -2))
    low = sliding_window_view(np.where(known, p, np.inf), (3, 3)).min(axis=(-1, -2))
    seen = sliding_window_view(known, (3, 3)).any(axis=(-1, -2))
    return np.where(seen, 0.5 * (high - low), np.nan)  # unseen: −inf − inf, no warning, replaced
