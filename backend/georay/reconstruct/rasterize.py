"""Reference-view heights onto a north-up UTM grid (the DSM product).

The network predicts a height H (and σ) per reference pixel. Each pixel's ray, cut at its
height, is a 3-D point ``L_r(p, H)``; its UTM (x, y) falls into one output cell. The DSM keeps
the highest point per cell (a surface model sees roofs, not the ground beneath their edges), σ
that point's σ; cells hit by no point but surrounded by hit ones (sampling gaps) are filled by
GDAL's inverse-distance fill within a small radius, larger gaps (occlusions) stay nodata.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from georay.camera.rpc import RPCModel
from georay.errors import BadInput


@dataclass(frozen=True)
class Grid:
    """A north-up UTM grid: EPSG code, origin (west, north) in metres, cell size, shape."""

    epsg: int
    west_m: float
    north_m: float
    resolution_m: float
    width: int
    height: int

    @property
    def transform(self):
        from rasterio.transform import from_origin

        return from_origin(self.west_m, self.north_m, self.resolution_m, self.resolution_m)

    @property
    def crs(self):
        from rasterio.crs import CRS

        return CRS.from_epsg(self.epsg)

    def cell_of(self, x, y):
        """(row, col) integer cell indices of UTM points (may fall outside the grid)."""
        col = np.floor((np.asarray(x) - self.west_m) / self.resolution_m).astype(np.int64)
        row = np.floor((self.north_m - np.asarray(y)) / self.resolution_m).astype(np.int64)
        return row, col

    def centres(self):
        """[H, W] UTM x and y of the cell centres."""
        x = self.west_m + (np.arange(self.width) + 0.5) * self.resolution_m
        y = self.north_m - (np.arange(self.height) + 0.5) * self.resolution_m
        return np.meshgrid(x, y)

    def to_dict(self) -> dict:
        return {"epsg": self.epsg, "west_m": self.west_m, "north_m": self.north_m,
                "resolution_m": self.resolution_m, "width": self.width, "height": self.height}


def grid_for_bounds(epsg: int, xmin: float, ymin: float, xmax: float, ymax: float, resolution_m: float) -> Grid:
    """The grid of cells of ``resolution_m`` covering a UTM box, snapped to multiples of the cell size."""
    if not resolution_m > 0:
        raise BadInput(f"--resolution {resolution_m}: the output cell size must be a positive number of metres")
    west = np.floor(xmin / resolution_m) * resolution_m
    north = np.ceil(ymax / resolution_m) * resolution_m
    width = int(np.ceil((xmax - west) / resolution_m))
    height = int(np.ceil((north - ymin) / resolution_m))
    if width <= 0 or height <= 0:
        raise BadInput("the area of interest is empty")
    if width * height > 50_000 ** 2:
        raise BadInput(f"output grid of {width} x {height} cells is too large: choose a coarser --resolution")
    return Grid(int(epsg), float(west), float(north), float(resolution_m), width, height)


def splat_points(grid: Grid, x, y, z, s):
    """Highest point per cell: (dsm, sigma) float32 arrays [H, W], NaN where no point fell."""
    x, y, z, s = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (x, y, z, s))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & np.isfinite(s)
    row, col = grid.cell_of(x[ok], y[ok])
    inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
    flat = row[inside] * grid.width + col[inside]
    zz, ss = z[ok][inside], s[ok][inside]
    dsm = np.full(grid.height * grid.width, np.nan, dtype=np.float64)
    sig = np.full(grid.height * grid.width, np.nan, dtype=np.float64)
    if flat.size:
        order = np.lexsort((zz, flat))  # by cell, then height: the last of each cell is the highest
        flat_o = flat[order]
        last = np.r_[flat_o[1:] != flat_o[:-1], True]
        dsm[flat_o[last]] = zz[order][last]
        sig[flat_o[last]] = ss[order][last]
    return dsm.reshape(grid.height, grid.width).astype(np.float32), sig.reshape(grid.height, grid.width).astype(np.float32)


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
    """Half the max − min height in each 3×3 neighbourhood (NaN-aware)."""
    from numpy.lib.stride_tricks import sliding_window_view

    p = np.pad(a, 1, constant_values=np.nan)
    win = sliding_window_view(p, (3, 3))
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return 0.5 * (np.nanmax(win, axis=(-1, -2)) - np.nanmin(win, axis=(-1, -2)))


def rasterize_reference_heights(ref: RPCModel, grid: Grid, col0: int, row0: int, height_m: np.ndarray,
                                sigma_m: np.ndarray, supersample: int = 2, fill_px: float = 3.0):
    """Cut every reference pixel's ray at its height and grid the points.

    Args:
        ref: reference-view RPC (full-image pixel coordinates).
        grid: output UTM grid.
        col0, row0: top-left pixel of the height window in the reference image.
        height_m, sigma_m: [h, w] heights (metres above the ellipsoid) and σ per reference pixel,
            NaN where not predicted.
        supersample: rays per pixel side; each sub-ray takes its pixel's height (nearest), so
            heights are never blended across a discontinuity.
        fill_px: largest sampling gap (cells) to fill.

    Returns:
        (dsm, sigma) float32 [grid.height, grid.width], NaN where undefined.
    """
    from georay.camera.geodesy import lonlat_to_utm

    h, w = height_m.shape
    s = int(supersample)
    offs = (np.arange(s) + 0.5) / s
    cc = (col0 + np.arange(w)[:, None] + offs[None, :]).reshape(-1)
    rr = (row0 + np.arange(h)[:, None] + offs[None, :]).reshape(-1)
    C, R = np.meshgrid(cc, rr)
    H = np.repeat(np.repeat(height_m, s, axis=0), s, axis=1)
    S = np.repeat(np.repeat(sigma_m, s, axis=0), s, axis=1)
    ok = np.isfinite(H) & np.isfinite(S)
    lon, lat = ref.localize(C[ok], R[ok], H[ok])
    x, y = lonlat_to_utm(lon, lat, grid.epsg)
    dsm, sig = splat_points(grid, x, y, H[ok], S[ok])
    if fill_px > 0:
        dsm, sig = fill_small_gaps(dsm, sig, fill_px)
    return dsm, sig
