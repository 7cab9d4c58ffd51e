"""Score DSMs with the project's own scorer (``georay score``) in one frame for every method.

``georay score`` counts coverage over the reference's valid cells *inside the scored DSM's grid*, so
a method whose output box is small looks better covered than one whose box is large. To give every
method the same denominator, each DSM is first put onto one grid (nearest cell; an exact copy when
its cells fall on that grid's lattice, as they do here: all methods write 0.5 m cells on whole
multiples of 0.5 m; ``exact`` in the JSON says so) and scored against one reference:

- synthetic tiles: the truth DSM cut to the area every view sees, empty elsewhere (the project's
  evaluation region, the one ``georay evaluate`` scores in);
- the Pleiades pair: the S2P DSM's own grid and cells.

On the cells that GeoRay and a peer both cover, both DSMs (already on the one grid) are emptied
wherever the other is empty and scored again. Every error figure comes from the scorer.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
from install import ROOT

GEORAY = [str(ROOT / ".venv" / "bin" / "python"), "-m", "georay"]


def georay_score(dsm: Path, reference: Path, out_json: Path) -> dict:
    """Run ``georay score --dsm DSM --reference REF`` and return the figures this benchmark reports.

    Returns:
        dict: ``abs_mae_m``, ``aln_mae_m``, ``aln_rmse_m``, ``coverage_pct`` (of the reference's
        valid cells in the DSM's grid), ``abs_median_m`` and ``abs_nmad_m`` (of DSM − reference),
        ``reg`` (1 when the bounded x/y/z alignment was accepted), ``shift_m``, ``cells`` (scored
        cells); or ``{"error": message}``.
    """
    proc = subprocess.run([*GEORAY, "score", "--progress", "quiet", "--dsm", str(dsm), "--reference",
                           str(reference), "--out-json", str(out_json)], capture_output=True, text=True)
    if proc.returncode != 0 or not out_json.is_file():
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        return {"error": lines[-1] if lines else f"georay score exited {proc.returncode}"}
    m = json.loads(out_json.read_text())["metrics"]
    return {"abs_mae_m": m["abs"]["mae_m"], "aln_mae_m": m["aln"]["mae_m"], "aln_rmse_m": m["aln"]["rmse_m"],
            "coverage_pct": m["coverage_pct"], "abs_median_m": m["abs"]["median_m"],
            "abs_nmad_m": m["abs"]["nmad_m"], "reg": m["reg"], "shift_m": m["alignment"]["shift_m"],
            "cells": m["counts"]["omega_eval"], "reference_cells": m["counts"]["omega_val"]}


def read_heights(path: Path):
    """(heights float64 with NaN where empty, rasterio profile)."""
    import rasterio

    with rasterio.open(path) as src:
        z = src.read(1).astype(np.float64)
        profile = src.profile
    if profile.get("nodata") is not None and np.isfinite(profile["nodata"]):
        z[z == profile["nodata"]] = np.nan
    return z, profile


def write_heights(path: Path, z: np.ndarray, like: dict) -> Path:
    import rasterio

    profile = {k: like[k] for k in ("crs", "transform")}
    profile.update(driver="GTiff", width=z.shape[1], height=z.shape[0], count=1, dtype="float32",
                   nodata=float("nan"), compress="deflate")
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(z.astype(np.float32), 1)
    return path


def evaluation_frame(scene_dir: Path, out: Path) -> Path:
    """The tile's truth DSM cut to the area every view sees: the project's own evaluation region
    (:func:`georay.evaluation.protocol.evaluation_reference`, as ``georay evaluate`` uses)."""
    from georay.evaluation.protocol import evaluation_reference

    return evaluation_reference(scene_dir, out)


def onto_grid(dsm: Path, like: Path, out: Path) -> tuple[Path, bool]:
    """Put ``dsm`` onto ``like``'s grid (nearest cell). Returns (path, exact): exact when the DSM's
    cells lie on that grid's lattice in the same CRS, so every value is copied, none interpolated."""
    from rasterio.warp import Resampling, reproject

    z, profile = read_heights(dsm)
    ref, ref_profile = read_heights(like)
    a, b = profile["transform"], ref_profile["transform"]
    src_crs, dst_crs = _horizontal(profile["crs"]), _horizontal(ref_profile["crs"])
    exact = (src_crs == dst_crs and np.isclose(a.a, b.a) and np.isclose(a.e, b.e)
             and all(abs(v - round(v)) < 1e-6 for v in ((a.c - b.c) / b.a, (a.f - b.f) / b.e)))
    dst = np.full(ref.shape, np.nan)
    reproject(z, dst, src_transform=a, src_crs=src_crs, dst_transform=b, dst_crs=dst_crs,
              resampling=Resampling.nearest, src_nodata=np.nan, dst_nodata=np.nan)
    return write_heights(out, dst, ref_profile), bool(exact)


def _horizontal(crs):
    """The horizontal part of a CRS (CARS writes UTM + ellipsoidal height as a compound CRS)."""
    import pyproj
    from rasterio.crs import CRS

    parsed = pyproj.CRS.from_wkt(crs.to_wkt())
    if parsed.is_compound:
        parsed = parsed.sub_crs_list[0]
    epsg = parsed.to_epsg()
    return CRS.from_epsg(epsg) if epsg else CRS.from_wkt(parsed.to_wkt())


def mask_to_common(a: Path, b: Path, out_a: Path, out_b: Path) -> tuple[Path, Path]:
    """Two DSMs on one grid, each emptied where the other is empty."""
    za, pa = read_heights(a)
    zb, pb = read_heights(b)
    both = np.isfinite(za) & np.isfinite(zb)
    return (write_heights(out_a, np.where(both, za, np.nan), pa),
            write_heights(out_b, np.where(both, zb, np.nan), pb))
