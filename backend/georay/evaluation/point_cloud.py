"""A LAS/LAZ point cloud gridded onto a DSM's grid: the highest return per cell (a surface model).

Points of the noise classes 7 (low noise) and 18 (high noise) are left out; the file is read in
chunks of :data:`LIDAR_CHUNK_POINTS`, its x/y reprojected onto the grid's CRS with pyproj.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from georay.camera.geodesy import transform_xy
from georay.errors import BadInput
from georay.evaluation.crs import no_overlap, parse_crs
from georay.grid import Grid, crs_label

POINT_CLOUD_SUFFIXES = (".las", ".laz")
LIDAR_NOISE_CLASSES = (7, 18)
LIDAR_CHUNK_POINTS = 2_000_000


def grid_point_cloud(path, grid: Grid, crs_option=None) -> tuple[np.ndarray, dict]:
    """Grid a LAS/LAZ point cloud onto ``grid``: the highest return per cell.

    Points of the noise classes 7 (low noise) and 18 (high noise) are left out. Cells that no
    point falls in are NaN.

    Returns:
        ([H, W] float64 heights, info dict with point counts and the CRS used).

    Raises:
        BadInput: unreadable file, no CRS in the header and none given, no point on the grid.
    """
    import laspy

    path = Path(path)
    if not path.is_file():
        raise BadInput(f"reference {path} does not exist")
    top = np.full(grid.height * grid.width, -np.inf)
    n_total = n_kept = n_inside = 0
    lo = np.array([np.inf, np.inf])
    hi = -lo
    try:
        with laspy.open(path) as reader:
            crs, crs_source = _point_cloud_crs(reader.header, path, crs_option)
            horizontal = _horizontal_part(crs).to_wkt()
            for chunk in reader.chunk_iterator(LIDAR_CHUNK_POINTS):
                n_total += len(chunk)
                keep = ~np.isin(np.asarray(chunk.classification), LIDAR_NOISE_CLASSES)
                z = np.asarray(chunk.z, float)[keep]
                n_kept += z.size
                if not z.size:
                    continue
                gx, gy = transform_xy(np.asarray(chunk.x, float)[keep], np.asarray(chunk.y, float)[keep], horizontal,
                                      grid.crs.to_wkt())
                lo = np.minimum(lo, [np.min(gx), np.min(gy)])
                hi = np.maximum(hi, [np.max(gx), np.max(gy)])
                row, col = grid.rowcol(gx, gy)
                r = np.floor(row + 0.5).astype(np.int64)
                c = np.floor(col + 0.5).astype(np.int64)
                inside = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width) & np.isfinite(z)
                n_inside += int(inside.sum())
                np.maximum.at(top, r[inside] * grid.width + c[inside], z[inside])
    except (BadInput, MemoryError):
        raise
    except Exception as exc:  # laspy raises several types for a corrupt or foreign file
        raise BadInput(f"reference {path} could not be read as LAS/LAZ: {exc}") from None
    if n_kept == 0:
        raise BadInput(f"reference {path} has no points (after leaving out noise classes 7 and 18)")
    if n_inside == 0:
        raise no_overlap(path, (lo[0], lo[1], hi[0], hi[1]), grid)
    top[np.isneginf(top)] = np.nan
    info = {
        "path": str(path),
        "kind": "point cloud",
        "crs": crs_label(crs),
        "crs_source": crs_source,
        "gridding": "highest return per cell, noise classes 7 and 18 left out",
        "points_total": int(n_total),
        "points_on_grid": int(n_inside),
        "_tags": {},
        "_crs": crs,
    }
    return top.reshape(grid.shape), info


def _point_cloud_crs(header, path, crs_option):
    """(CRS, source) of a LAS/LAZ file: the option, else the header's GeoTIFF keys or WKT VLR."""
    if crs_option:
        return parse_crs(crs_option, "--reference-crs"), "option"
    try:
        header_crs = header.parse_crs()
    except Exception:  # a malformed GeoTIFF key / WKT VLR is an unknown CRS
        header_crs = None
    if header_crs is None:
        raise BadInput(
            f"reference {path} has no CRS in its LAS header (unknown coordinate reference system): give --reference-crs"
        )
    return parse_crs(header_crs.to_wkt(), f"CRS in the header of {path}"), "file"


def _horizontal_part(crs):
    """The horizontal CRS of a compound CRS (the CRS itself otherwise)."""
    from pyproj import CRS as ProjCRS
    from rasterio.crs import CRS

    pcrs = ProjCRS.from_user_input(crs.to_wkt())
    if pcrs.is_compound:
        for sub in pcrs.sub_crs_list:
            if not sub.is_vertical:
                return CRS.from_wkt(sub.to_wkt())
    return crs
