"""Helpers of the evaluation protocol (SatGauge tiles, control budgets) shared by the evaluation commands.

Control points for a budget k are taken from the reference (truth) DSM the way an analyst picks
them: spread over the area (one per cell of a ⌈k / ⌈√k⌉⌉ × ⌈√k⌉ layout over its central 80 %) and on
smooth ground (the least steep of a random sample in each cell), never on a roof edge, and never
on a perfectly level patch (water, flat roofs).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np


def synthetic_tile(tile, tier: str, seed: int, size: int) -> Path:
    """A synthetic three-view tile at ``tile`` (made once) and its evaluation truth; returns the truth's path."""
    from georay.synth import make_scene

    tile = Path(tile)
    if not (tile / "scene.json").is_file():
        make_scene(tier, seed, size, 3, tile)
    truth = tile / "truth_eval.tif"  # the truth inside the area every view sees
    if not truth.is_file():
        evaluation_reference(tile, truth)
    return truth


def reconstruct_once(tile, rec, **job) -> tuple[Path, Path, dict | None]:
    """DSM and σ of a tile's views in folder ``rec``, reconstructed only if not there yet.

    ``job``: further :class:`georay.reconstruct.pipeline.ReconstructJob` fields (model, fusion, …). Returns
    (dsm, sigma, the reconstruct outputs or None when cached).
    """
    from georay.progress import Reporter
    from georay.reconstruct.pipeline import ReconstructJob, reconstruct

    rec = Path(rec)
    rec.mkdir(parents=True, exist_ok=True)
    dsm, sig = rec / "dsm.tif", rec / "sigma.tif"
    if dsm.is_file():
        return dsm, sig, None
    views = sorted(str(p) for p in Path(tile).glob("view_*.tif"))
    info = reconstruct(ReconstructJob(images=views, out_dsm=str(dsm), out_sigma=str(sig), **job), Reporter("quiet"))
    return dsm, sig, info


def raw_sigma_reconstruction(tiles, tier: str, seed: int, size: int, model) -> tuple[Path, Path, Path]:
    """A calibration or validation tile reconstructed by ``model`` with its raw σ (no calibration).

    The tile is made once in ``tiles/<tier>_<seed>``; the reconstruction is cached per model in
    ``tiles/rec/<model file stem>/<tier>_<seed>``, so ``georay calibrate`` and ``georay
    compare-models`` on the same folder share it. Returns (truth, DSM, σ) paths.
    """
    tile = Path(tiles) / f"{tier}_{seed}"
    truth = synthetic_tile(tile, tier, seed, size)
    dsm, sig, _ = reconstruct_once(tile, Path(tiles) / "rec" / Path(model).stem / tile.name, model=model,
                                   calibrate_sigma=False)
    return truth, dsm, sig


def pick_control_points(truth_path, k: int, seed: int) -> tuple[list[dict], str]:
    """k control points (id, x, y, height_m) from a truth DSM; returns them and the DSM's CRS."""
    import rasterio

    with rasterio.open(truth_path) as ds:
        z = ds.read(1, masked=True).filled(np.nan).astype(float)
        transform, crs = ds.transform, ds.crs.to_string()
    gy, gx = np.gradient(z)
    rough = np.where(np.isfinite(gx) & np.isfinite(gy), np.hypot(gx, gy), np.inf)
    # a perfectly level 5 × 5 patch is water or a flat roof, where no analyst puts a control point
    from scipy.ndimage import maximum_filter, minimum_filter

    filled = np.where(np.isfinite(z), z, np.nanmedian(z))
    level = (maximum_filter(filled, 5) - minimum_filter(filled, 5)) < 0.02
    near_level = maximum_filter(level, 5)  # and the pixels just inside its edge
    if np.isfinite(np.where(near_level, np.inf, rough)).any():
        rough = np.where(near_level, np.inf, rough)
    h, w = z.shape
    rng = np.random.default_rng(seed)
    n_cols = int(np.ceil(np.sqrt(k)))
    n_rows = int(np.ceil(k / n_cols))
    points = []
    for idx in range(k):
        i, j = divmod(idx, n_cols)
        r0, r1 = int(h * (0.1 + 0.8 * i / n_rows)), int(h * (0.1 + 0.8 * (i + 1) / n_rows))
        c0, c1 = int(w * (0.1 + 0.8 * j / n_cols)), int(w * (0.1 + 0.8 * (j + 1) / n_cols))
        cand = np.argwhere(np.isfinite(rough[r0:r1, c0:c1])) + (r0, c0)
        if not len(cand):  # the cell lies outside the reference's valid area: nearest valid pixels
            valid = np.argwhere(np.isfinite(rough))
            centre = ((r0 + r1) / 2, (c0 + c1) / 2)
            cand = valid[np.argsort(np.hypot(valid[:, 0] - centre[0], valid[:, 1] - centre[1]))[:256]]
        pick = cand[rng.integers(0, len(cand), 64)]
        rr, cc = pick[:, 0], pick[:, 1]
        best = int(np.argmin(rough[rr, cc]))
        x, y = transform * (cc[best] + 0.5, rr[best] + 0.5)
        points.append({"id": f"gcp{idx + 1}", "x": float(x), "y": float(y), "height_m": float(z[rr[best], cc[best]])})
    return points, crs


def write_points_csv(points: list[dict], path) -> Path:
    """Control points as a CSV that ``georay control`` reads (columns id, x, y, height_m)."""
    from georay.io import write_text

    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=["id", "x", "y", "height_m"])
    writer.writeheader()
    writer.writerows(points)
    return write_text(path, text.getvalue())


def evaluation_reference(scene_dir, out_path, shrink_m: float = 5.0) -> Path:
    """The truth DSM of a synthetic tile restricted to the area every view sees (the tile's AOI).

    A synthetic truth DSM covers a margin beyond every view's footprint; scoring over all of it
    would count ground no view saw as unpredicted. The evaluation region is the common footprint
    of the views at the scene's height (in the RPC frame), shrunk by ``shrink_m``; cells outside
    become nodata. Reads scene.json: evaluation only, never inference.
    """
    import json

    import rasterio
    from rasterio.features import geometry_mask
    from shapely.geometry import Polygon
    from shapely.ops import transform as shp_transform

    from georay.camera.geodesy import lonlat_to_utm
    from georay.camera.views import View, common_footprint
    from georay.io import write_geotiff

    scene_dir = Path(scene_dir)
    scene = json.loads((scene_dir / "scene.json").read_text())
    views = [View.open(str(p)) for p in sorted(scene_dir.glob("view_*.tif"))]
    h_rpc = scene["centre"]["h_m"] + scene["datum_offset_m"]["total"]
    area = common_footprint(views, h_rpc)
    with rasterio.open(scene_dir / "truth_dsm.tif") as ds:
        z = ds.read(1, masked=True).filled(np.nan).astype(np.float32)
        epsg = ds.crs.to_epsg()
        transform, tags = ds.transform, ds.tags()
    utm = shp_transform(lambda x, y: lonlat_to_utm(np.asarray(x), np.asarray(y), epsg), area)
    utm = Polygon(utm.exterior).buffer(-shrink_m)
    outside = geometry_mask([utm], out_shape=z.shape, transform=transform, invert=False)
    z[outside] = np.nan
    write_geotiff(out_path, z, f"EPSG:{epsg}", transform, tags={**tags, "GEORAY_EVALUATION_REGION":
                                                              "common footprint of the views"}, overviews=False)
    return Path(out_path)


def agreement(dsm_path, other_path) -> tuple[dict, dict]:
    """How two DSMs agree, on the first one's grid (the other warped onto it by GDAL).

    Returns:
        (figures: common pixels, median |Δ|, median Δ (a datum difference), median and p90 of
        |Δ − median Δ| (the relief difference), each one's coverage; arrays ``ours``, ``other``
        (warped) and ``diff`` (Δ − median Δ, NaN where either is empty)).
    """
    import rasterio

    from georay.evaluation.reference import read_raster, warp_raster

    grid = read_raster(dsm_path, "DSM").grid
    other, _ = warp_raster(other_path, grid)
    with rasterio.open(dsm_path) as ds:
        ours = ds.read(1, masked=True).astype(np.float64).filled(np.nan)
    with rasterio.open(other_path) as ds:
        own = ds.read(1, masked=True).astype(np.float64).filled(np.nan)
    both = np.isfinite(ours) & np.isfinite(other)
    if not both.any():
        from georay.errors import BadInput

        raise BadInput(f"{dsm_path} and {other_path} have no valid pixel in common: do they cover the same area?")
    d = (ours - other)[both]
    med = float(np.median(d))
    stats = {
        "common_pixels": int(both.sum()),
        "median_abs_diff_m": float(np.median(np.abs(d))),
        "median_diff_m": med,
        "median_abs_diff_after_datum_m": float(np.median(np.abs(d - med))),
        "p90_abs_diff_after_datum_m": float(np.percentile(np.abs(d - med), 90)),
        "dsm_valid_pct_of_its_grid": float(100 * np.isfinite(ours).mean()),
        "other_valid_pct_of_its_raster": float(100 * np.isfinite(own).mean()),
        "dsm_valid_pct_where_other_valid": float(100 * both.sum() / max(np.isfinite(other).sum(), 1)),
    }
    return stats, {"ours": ours, "other": other, "diff": np.where(both, ours - other - med, np.nan)}
