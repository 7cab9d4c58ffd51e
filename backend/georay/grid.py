"""The one raster grid of GeoRay: CRS, affine transform and size.

Used by the reconstruct output (a north-up UTM grid snapped to the cell size), the scorer and
its reference readers (any raster's grid), the block writer and the synthetic generator (the
truth DSM's grid). Pixel (row, col) covers ``transform * (col, row)`` to ``transform * (col + 1,
row + 1)``; its centre is at ``(col + 0.5, row + 0.5)`` (GDAL's convention, DESIGN.md §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from georay.errors import BadInput

MAX_CELLS = 50_000 ** 2  # an output grid larger than this is a wrong --resolution, not a product


@dataclass(frozen=True)
class Grid:
    """A raster grid.

    Attributes:
        crs: rasterio CRS (projected, metres, for a DSM).
        transform: affine pixel → CRS transform (GDAL convention, corner of pixel (0, 0)).
        width, height: size in cells.
    """

    crs: object
    transform: object
    width: int
    height: int

    # ------------------------------------------------------------------ construction

    @classmethod
    def north_up(cls, epsg: int, west_m: float, north_m: float, resolution_m: float, width: int, height: int) -> Grid:
        """A north-up grid of square cells of ``resolution_m`` with its top-left corner at (west, north)."""
        from rasterio.crs import CRS
        from rasterio.transform import from_origin

        return cls(CRS.from_epsg(int(epsg)), from_origin(west_m, north_m, resolution_m, resolution_m),
                   int(width), int(height))

    @classmethod
    def for_bounds(cls, epsg: int, xmin: float, ymin: float, xmax: float, ymax: float, resolution_m: float) -> Grid:
        """The north-up grid of ``resolution_m`` cells covering a box, snapped to multiples of the cell size.

        Raises:
            BadInput: a resolution that is not a positive number, an empty box, or a grid so
                large that the resolution must be wrong (naming ``--resolution``).
        """
        if not resolution_m > 0:
            raise BadInput(f"--resolution {resolution_m}: the output cell size must be a positive number of metres")
        west = np.floor(xmin / resolution_m) * resolution_m
        north = np.ceil(ymax / resolution_m) * resolution_m
        width = int(np.ceil((xmax - west) / resolution_m))
        height = int(np.ceil((north - ymin) / resolution_m))
        if width <= 0 or height <= 0:
            raise BadInput("the area of interest is empty")
        if width * height > MAX_CELLS:
            raise BadInput(f"output grid of {width} x {height} cells is too large: choose a coarser --resolution")
        return cls.north_up(epsg, float(west), float(north), float(resolution_m), width, height)

    def subgrid(self, row0: int, col0: int, rows: int, cols: int) -> Grid:
        """The grid of the cells [row0, row0 + rows) × [col0, col0 + cols) of this one."""
        from affine import Affine

        t = self.transform
        if t.b == 0 and t.d == 0:  # north-up: origin moved by whole cells, exactly as the writer places them
            origin = (t.c + col0 * t.a, t.f + row0 * t.e)
        else:
            origin = t * (col0, row0)
        return Grid(self.crs, Affine(t.a, t.b, origin[0], t.d, t.e, origin[1]), int(cols), int(rows))

    # ------------------------------------------------------------------ properties

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (self.height, self.width)

    @property
    def epsg(self) -> int | None:
        """EPSG code of the CRS (None when it has none)."""
        return self.crs.to_epsg()

    @property
    def west_m(self) -> float:
        """x of the grid's left edge (CRS units)."""
        return self.transform.c

    @property
    def north_m(self) -> float:
        """y of the grid's top edge (CRS units)."""
        return self.transform.f

    @property
    def resolution_m(self) -> float:
        """Cell size of a north-up grid of square cells (CRS units)."""
        return self.transform.a

    @property
    def pixel_size_m(self) -> tuple[float, float]:
        """(x, y) pixel size in CRS units (metres for a UTM grid), both positive."""
        t = self.transform
        return (float(np.hypot(t.a, t.d)), float(np.hypot(t.b, t.e)))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(left, bottom, right, top) in CRS units."""
        from rasterio.transform import array_bounds

        return tuple(float(v) for v in array_bounds(self.height, self.width, self.transform))

    # ------------------------------------------------------------------ coordinates

    def xy(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """CRS coordinates of the centres of cells at integer ``rows``, ``cols`` (arrays of any shape)."""
        t = self.transform
        c = np.asarray(cols, float) + 0.5
        r = np.asarray(rows, float) + 0.5
        return t.a * c + t.b * r + t.c, t.d * c + t.e * r + t.f

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """([H, W] x, [H, W] y) CRS coordinates of every cell centre."""
        rows, cols = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        return self.xy(rows, cols)

    def rowcol(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (row, col) of CRS points; cell centres are at integers."""
        inv = ~self.transform
        xx = np.asarray(x, float)
        yy = np.asarray(y, float)
        col = inv.a * xx + inv.b * yy + inv.c - 0.5
        row = inv.d * xx + inv.e * yy + inv.f - 0.5
        return row, col

    def cell_of(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of the cells holding CRS points of a north-up grid (may be outside)."""
        col = np.floor((np.asarray(x) - self.west_m) / self.resolution_m).astype(np.int64)
        row = np.floor((self.north_m - np.asarray(y)) / self.resolution_m).astype(np.int64)
        return row, col

    # ------------------------------------------------------------------ comparison, description

    def same_as(self, other: Grid) -> bool:
        """True when ``other`` is the same grid (CRS, size, transform to 1e-6 pixel)."""
        if (self.width, self.height) != (other.width, other.height) or self.crs != other.crs:
            return False
        tol = 1e-6 * max(self.pixel_size_m)
        return all(abs(a - b) <= tol for a, b in zip(tuple(self.transform)[:6], tuple(other.transform)[:6]))

    def describe(self) -> dict:
        """JSON-ready description of the grid."""
        return {
            "crs": crs_label(self.crs),
            "transform": [float(v) for v in tuple(self.transform)[:6]],
            "width": self.width,
            "height": self.height,
            "pixel_size_m": list(self.pixel_size_m),
        }


def crs_label(crs) -> str | None:
    """``"EPSG:32640"`` when the CRS has an EPSG code, else its WKT (None for no CRS)."""
    if crs is None:
        return None
    epsg = crs.to_epsg() if hasattr(crs, "to_epsg") else None
    if epsg:
        return f"EPSG:{epsg}"
    try:  # a compound CRS such as EPSG:32740+5773 (UTM 40S + EGM96 height)
        from pyproj import CRS as ProjCRS

        codes = [sub.to_epsg() for sub in ProjCRS.from_user_input(crs.to_wkt()).sub_crs_list]
        if codes and all(codes):
            return "EPSG:" + "+".join(str(c) for c in codes)
    except Exception:  # not parseable by pyproj: fall back to the WKT
        pass
    return crs.to_wkt()
