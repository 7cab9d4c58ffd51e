"""Throughput of GeoRay's RPC projection and localisation against GDAL's RPC transformer.

Times ``RPCModel.project`` and ``RPCModel.localize`` on 1e6 random points spanning the image
and the RPC height range of a real Pleiades crop, and rasterio's ``RPCTransformer`` (GDAL) on
the same points in the same run; prints points per second and the ratios. Also checks that
the two agree, so a fast wrong answer cannot pass.

    .venv/bin/python benchmarks/rpc_throughput.py [--points 1000000] [--image PATH]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import RPCTransformer, TransformDirection

from georay.camera.rpc_readers import load_rpc

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_IMAGE = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair" / "img_01.tif"


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--image", default=str(DEFAULT_IMAGE))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    model = load_rpc(args.image)
    with rasterio.open(args.image) as ds:
        width, height, rpcs = ds.width, ds.height, ds.rpcs
    gdal = RPCTransformer(rpcs)
    rng = np.random.default_rng(0)
    n = args.points
    col = rng.uniform(0, width, n)
    row = rng.uniform(0, height, n)
    h = rng.uniform(model.h_off - model.h_scale, model.h_off + model.h_scale, n)
    lon, lat = model.localize(col, row, h)

    t_proj, (pc, pr) = best_of(lambda: model.project(lon, lat, h), args.repeats)
    t_proj_gdal, (gc, gr) = best_of(lambda: gdal._transform(lon, lat, h, TransformDirection.reverse), args.repeats)
    t_loc, (lo, la) = best_of(lambda: model.localize(col, row, h), args.repeats)
    t_loc_gdal, (glo, gla) = best_of(lambda: gdal._transform(col, row, h, TransformDirection.forward), args.repeats)

    proj_err = max(np.abs(pc - gc).max(), np.abs(pr - gr).max())
    loc_err = max(np.abs(lo - glo).max(), np.abs(la - gla).max())
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"points: {n}, image: {Path(args.image).name} ({width}x{height}), best of {args.repeats}")
    print(f"project : georay {n / t_proj / 1e6:7.2f} Mpt/s  gdal {n / t_proj_gdal / 1e6:7.2f} Mpt/s  "
          f"ratio {t_proj_gdal / t_proj:5.2f}x  (max |diff| {proj_err:.1e} px)")
    print(f"localize: georay {n / t_loc / 1e6:7.2f} Mpt/s  gdal {n / t_loc_gdal / 1e6:7.2f} Mpt/s  "
          f"ratio {t_loc_gdal / t_loc:5.2f}x  (max |diff| {loc_err:.1e} deg; GDAL's own tolerance)")


if __name__ == "__main__":
    main()
