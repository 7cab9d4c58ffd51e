"""Seconds to make one SatGauge-synth tile (default 512 × 512 px, 3 views) per tier.

Times :func:`georay.synth.make_scene` end to end (planning, scene, ray-cast rendering, RPC fits,
GeoTIFF and JSON writing) in this process, best of ``--repeats``, wall clock and CPU time, and
checks the tile it made (RPC fit error, every truth-view pixel defined), so a fast broken tile
cannot pass. Target: ≤ 30 s per 512 px 3-view tile on 2 cores.

    .venv/bin/python benchmarks/synth_speed.py [--size 512] [--views 3] [--tiers L1 L2 L3] [--repeats 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import rasterio

from georay.synth import make_scene

TARGET_S = 30.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--tiers", nargs="+", default=["L1", "L2", "L3"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    print(f"georay synth speed: {args.size} x {args.size} px, {args.views} views, seed {args.seed}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible, "
          f"load average {os.getloadavg()[0]:.1f}")
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for tier in args.tiers:
            walls, cpus = [], []
            for r in range(args.repeats):
                out = Path(tmp) / f"{tier}_{r}"
                t0, c0 = time.perf_counter(), time.process_time()
                scene = make_scene(tier, args.seed, args.size, args.views, out)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
            fit = max(v["rpc_fit"]["delivered"]["max_px"] for v in scene["views"])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                valid = min(float(np.mean(rasterio.open(out / v["truth"]).read(1) > -9999)) for v in scene["views"])
            assert fit <= 0.01 and valid == 1.0, (fit, valid)
            wall, cpu = min(walls), min(cpus)
            worst = max(worst, wall)
            print(f"{tier}: {wall:6.1f} s wall, {cpu:6.1f} s CPU per tile (DSM {scene['dsm']['width']} x "
                  f"{scene['dsm']['height']} cells, RPC fit max {fit:.1e} px)")
    print(f"slowest tier: {worst:.1f} s per tile ({'within' if worst <= TARGET_S else 'over'} the {TARGET_S:.0f} s target)")


if __name__ == "__main__":
    main()
