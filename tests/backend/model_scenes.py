"""Tiny synthetic scenes for the model and training tests, in the tile format of ``georay synth``.

Cameras are real Pleiades RPCs (``../shared/data/pleiades-reunion-pair``) cropped to small
windows, plus a third camera made from the reference RPC by adding a height-dependent image
shift in another direction (a valid rational-polynomial camera with its own parallax). The
surface is a smooth analytic height field (hills and a rounded block) with a procedural albedo
in ground metres; each view pixel is rendered by intersecting its line of sight with the
surface (damped fixed-point iteration h ← Z(L(p, h))), so images, RPCs and truth agree exactly.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.rpc_readers import load_rpc

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "pleiades-reunion-pair"
GROUND_H_M = 2300.0
#: The tiny network of the model and training tests (K = 12 hypotheses).
TINY_MODEL = {"backbone": {"channels": 16, "width": 16, "stride": 2}, "num_hypotheses": 12, "token_dim": 16,
              "corr_groups": 4, "transformer_layers": 1, "unet_width": 8, "mono": {"width": 8}}


def cameras(size: int) -> tuple[list[RPCModel], tuple[float, float]]:
    """Three RPCs of ``size``-px crops looking at one ground point; returns (rpcs, (lon, lat))."""
    a = load_rpc(DATA / "img_01.tif")
    b = load_rpc(DATA / "img_02.tif")
    lon, lat = a.localize(512.0, 512.0, GROUND_H_M)
    # third camera: the reference plus 0.35 px/m of column and −0.25 px/m of row parallax
    c = replace(a, col_num=a.col_num + np.eye(20)[3] * 0.35 * a.col_den[0] * a.h_scale / a.col_scale,
                row_num=a.row_num - np.eye(20)[3] * 0.25 * a.row_den[0] * a.h_scale / a.row_scale, _cache={})
    rpcs = []
    for r in (a, b, c):
        col, row = r.project(lon, lat, GROUND_H_M)
        rpcs.append(r.crop(float(np.floor(col)) - size // 2, float(np.floor(row)) - size // 2))
    return rpcs, (float(lon), float(lat))


def surface(lon, lat, centre, seed: int):
    """Height (m, RPC frame) and albedo in [0, 1] at (lon, lat) degrees."""
    rng = np.random.default_rng(seed)
    x = (lon - centre[0]) * 111320.0 * np.cos(np.radians(centre[1]))
    y = (lat - centre[1]) * 110570.0
    bx, by = rng.uniform(-6, 6, 2)
    block = 12.0 / (1 + ((x - bx) / 6.0) ** 8) / (1 + ((y - by) / 4.0) ** 8)
    hills = 3.0 * np.sin(x / 9.0 + rng.uniform(0, 6)) * np.cos(y / 11.0 + rng.uniform(0, 6))
    h = GROUND_H_M + hills + block + 0.08 * x
    alb = np.zeros_like(x)
    for _ in range(24):
        th, lam, ph = rng.uniform(0, np.pi), rng.uniform(1.5, 10.0), rng.uniform(0, 2 * np.pi)
        alb += np.sin((x * np.cos(th) + y * np.sin(th)) * 2 * np.pi / lam + ph)
    return h, 0.5 + 0.5 * np.tanh(alb / 4.0)


def render(rpc: RPCModel, size: int, centre, seed: int):
    """(image [size, size] uint16, height seen by each pixel [size, size] float32)."""
    cols, rows = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    h = np.full(cols.shape, GROUND_H_M)
    for _ in range(40):
        lon, lat = rpc.localize(cols, rows, h)
        z, _ = surface(lon, lat, centre, seed)
        h = 0.5 * h + 0.5 * z
    lon, lat = rpc.localize(cols, rows, h)
    z, alb = surface(lon, lat, centre, seed)
    noise = np.random.default_rng(seed + 17).normal(0, 8, alb.shape)
    return np.clip(1500 + 2000 * alb + noise, 0, 65535).astype(np.uint16), z.astype(np.float32)


def rendered_views(size: int, seed: int) -> tuple[list[RPCModel], list[np.ndarray], np.ndarray]:
    """The three cameras of :func:`cameras`, their rendered images and the height each view-0 pixel sees."""
    rpcs, centre = cameras(size)
    images, truths = zip(*(render(r, size, centre, seed) for r in rpcs))
    return rpcs, list(images), truths[0]


def make_tile(out_dir, seed: int = 0, size: int = 96) -> Path:
    """Write a 3-view tile (view_i.tif with RPC tags, truth_view_0.tif, scene.json) to ``out_dir``."""
    import warnings

    from rasterio.errors import NotGeoreferencedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)  # images carry RPCs, truth is on their grid
        return _write_tile(Path(out_dir), seed, size)


def _write_tile(out: Path, seed: int, size: int) -> Path:
    import rasterio

    out.mkdir(parents=True, exist_ok=True)
    rpcs, centre = cameras(size)
    for i, rpc in enumerate(rpcs):
        img, truth = render(rpc, size, centre, seed)
        with rasterio.open(out / f"view_{i}.tif", "w", driver="GTiff", width=size, height=size, count=1,
                           dtype="uint16", rpcs=rpc.to_rasterio()) as ds:
            ds.write(img[None])
        if i == 0:
            with rasterio.open(out / "truth_view_0.tif", "w", driver="GTiff", width=size, height=size, count=1,
                               dtype="float32", nodata=-9999.0) as ds:
                ds.write(truth[None])
    (out / "scene.json").write_text(json.dumps({"seed": seed, "tier": "test", "views": len(rpcs),
                                                "datum_offset_m": 0.0, "centre_lonlat": list(centre)}))
    return out
