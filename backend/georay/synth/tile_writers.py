"""Writers of a synthetic tile's files: view images with their RPC tags, truth views, scene.json.

Each file is written atomically (:func:`georay.io.atomic_output`): a reader sees it complete or
not at all. The folder's contract is in :mod:`georay.synth.scene`.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.io import NODATA, atomic_output, write_geotiff


def write_view(path: Path, image: np.ndarray, rpc: RPCModel) -> None:
    """A view's uint16 counts [H, W], no geotransform, its delivered RPC in the GeoTIFF RPC tags."""
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    h, w = image.shape
    profile = dict(driver="GTiff", width=w, height=h, count=1, dtype="uint16", compress="deflate",
                   predictor=2)
    if w >= 256 and h >= 256:
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with atomic_output(path) as tmp:
            with rasterio.open(tmp, "w", **profile) as dst:
                dst.write(image, 1)
                dst.update_tags(ns="RPC", **rpc.to_gdal_dict())
                dst.set_band_description(1, "panchromatic counts (12-bit)")


def write_truth_view(path: Path, truth: np.ndarray) -> None:
    """A truth view [H, W] (truth-frame height of the first surface hit, m; NaN → nodata), no CRS."""
    from rasterio.errors import NotGeoreferencedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        write_geotiff(path, truth.astype(np.float32), crs=None, transform=None, nodata=NODATA,
                      overviews=False, units="metre",
                      band_descriptions=["truth-frame height of the first surface hit (m above WGS84 ellipsoid)"])


def write_json(path: Path, obj: dict) -> None:
    """``obj`` as indented JSON (no NaN), written atomically (complete or absent)."""
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n", encoding="utf-8")
