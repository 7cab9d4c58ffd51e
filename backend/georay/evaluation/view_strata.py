"""Where a synthetic tile is hard to match, cell by cell: how many views see it, water, low texture, edge strips.

Evaluation only (it reads ``scene.json`` and the per-view truth, which inference never sees);
the strata of issue 16 on a DSM's grid:

- ``all_views`` / ``two_views`` / ``one_view``: the cells every view, exactly two views, or at
  most one view sees (``one_view``: occlusion shadows, where no pair of views can match). A cell's
  truth point (x, y, H*) is seen by view i when it projects inside the image through the view's
  true camera (``rpc_unbiased`` of scene.json, RPC frame: H* + the tile's datum offset) and the
  image's first-surface truth height there (``truth_view_<i>.tif``, nearest pixel) lies within
  ``tol_m`` of H* (1 m + 2 GSD: a slope moves the height across half a pixel);
- ``water``: the cells of the water cover group (``truth_classes.tif``);
- ``low_texture``: the cells whose reference-image patch (7 × 7 px about the cell's projection
  into view 0) has a standard deviation of the counts at most the tile's 10th percentile (a
  featureless area larger than a tenth of the tile is in it whole: ties are included);
- ``edge_strip``: the cells within ``edge_m`` (10 m) of the edge of the evaluation area (where
  the views' footprints end, so fewer windows and views reach them).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

STRATA = ("all", "all_views", "two_views", "one_view", "water", "low_texture", "edge_strip")
EDGE_M = 10.0
LOW_TEXTURE_SHARE = 0.10
TEXTURE_PATCH_PX = 7


def _read_plain(path: Path) -> np.ndarray:
    """Band 1 of a raster without a geotransform (a view or its truth), float64, −9999 → NaN."""
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(path) as ds:
            a = ds.read(1).astype(np.float64)
    return np.where(a <= -9998.0, np.nan, a)


def _sample_nearest(image: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``image`` at GDAL pixel coordinates (centre at +0.5), NaN outside."""
    i, j = np.floor(row).astype(np.int64), np.floor(col).astype(np.int64)
    inside = (i >= 0) & (j >= 0) & (i < image.shape[0]) & (j < image.shape[1])
    out = np.full(col.shape, np.nan)
    out[inside] = image[i[inside], j[inside]]
    return out


def views_seeing(tile: Path, truth: np.ndarray, grid, tol_m: float | None = None):
    """Per view, which cells' truth points it sees ([n_views, H, W] bool), and each cell's (col, row) in view 0.

    Args:
        tile: the synthetic tile's folder; truth: [H, W] truth-frame heights H* on ``grid`` (NaN: none).
        grid: the DSM's north-up UTM :class:`georay.grid.Grid`.
        tol_m: the visibility tolerance (module docstring), default 1 m + 2 GSD.
    """
    from georay.camera.geodesy import utm_to_lonlat
    from georay.camera.rpc import RPCModel

    scene = json.loads((Path(tile) / "scene.json").read_text())
    tol = 1.0 + 2.0 * float(scene["gsd_m"]) if tol_m is None else tol_m
    lon, lat = utm_to_lonlat(*grid.centres(), grid.epsg)
    ok = np.isfinite(truth)
    h = np.where(ok, truth, 0.0)
    seen, ref_px = [], None
    for view in scene["views"]:
        rpc = RPCModel.from_dict(view["rpc_unbiased"])
        col, row = rpc.project(lon, lat, h + float(scene["datum_offset_m"]["total"]))
        first_surface = _sample_nearest(_read_plain(Path(tile) / view["truth"]), col, row)
        seen.append(ok & (np.abs(first_surface - h) <= tol))
        if ref_px is None:
            ref_px = (col, row)
    return np.stack(seen), ref_px


def _edge_strip(valid: np.ndarray, cell_m: float, edge_m: float) -> np.ndarray:
    """Valid cells within ``edge_m`` of a cell outside the valid area (or the grid's edge)."""
    from scipy.ndimage import distance_transform_edt

    padded = np.pad(valid, 1, constant_values=False)
    return valid & (distance_transform_edt(padded)[1:-1, 1:-1] * cell_m <= edge_m)


def _low_texture(tile: Path, ref_px, valid: np.ndarray) -> np.ndarray:
    """Valid cells whose local contrast in view 0 is at most the :data:`LOW_TEXTURE_SHARE` quantile (ties in)."""
    from georay.reconstruct.photo import box_filter

    image = _read_plain(Path(tile) / "view_0.tif")
    mean = box_filter(image, TEXTURE_PATCH_PX)
    std = np.sqrt(np.maximum(box_filter(image * image, TEXTURE_PATCH_PX) - mean * mean, 0.0))
    at_cell = _sample_nearest(std, *ref_px)
    ok = valid & np.isfinite(at_cell)
    if not ok.any():
        return np.zeros_like(valid)
    return ok & (at_cell <= np.quantile(at_cell[ok], LOW_TEXTURE_SHARE))


def tile_strata(tile, truth: np.ndarray, grid, cover: np.ndarray | None = None,
                edge_m: float = EDGE_M) -> dict[str, np.ndarray]:
    """The strata of the module docstring as [H, W] bool masks of the truth's valid cells.

    Args:
        tile: the tile's folder; truth, grid: as :func:`views_seeing`.
        cover: [H, W] cover groups on the grid (:func:`georay.evaluation.land_cover.read_cover`) or None.
    """
    from georay.evaluation.land_cover import WATER

    valid = np.isfinite(truth)
    seen, ref_px = views_seeing(Path(tile), truth, grid)
    n_seen = seen.sum(axis=0)
    n_views = seen.shape[0]
    out = {"all": valid, "all_views": valid & (n_seen == n_views),
           "two_views": valid & (n_seen == 2) if n_views > 2 else np.zeros_like(valid),
           "one_view": valid & (n_seen <= 1),
           "water": valid & (cover == WATER) if cover is not None else np.zeros_like(valid),
           "low_texture": _low_texture(Path(tile), ref_px, valid),
           "edge_strip": _edge_strip(valid, grid.resolution_m, edge_m)}
    return out
