"""Speed of ``georay score`` on a 1 Mpx DSM with σ: reading, alignment, every metric, the report.

Builds a synthetic 1000 × 1000 px scene at 0.5 m (terrain, box buildings with 0.3 m walls), a DSM that is the
truth moved (1.3, −0.6) px, raised 1.7 m and noisy with a known heteroscedastic σ, writes the
DSM, σ and reference as GeoTIFFs in a temporary folder, then times the whole command
(``georay score --dsm --sigma --reference --out-json --out-html --out-error``, default ±10 m
alignment window) and prints the seconds (target ≤ 5 s on 2 cores) with the recovered shift,
so a fast wrong answer is visible.

    .venv/bin/python benchmarks/score_speed.py [--size 1000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import from_origin

from georay.cli import main as georay_main

SHIFT_PX = (1.3, -0.6)  # east, north
OFFSET_M = 1.7


def scene(size: int, gsd: float, east_px: float = 0.0, north_px: float = 0.0) -> np.ndarray:
    """Heights (m) of the synthetic surface sampled with the grid moved (east_px, north_px)."""
    rows, cols = np.mgrid[0:size, 0:size].astype(float)
    c = (cols - east_px) * gsd
    r = (rows + north_px) * gsd
    z = 30 + 12 * np.sin(c / 40.0) * np.cos(r / 55.0) + 0.02 * c
    def box(u, lo, hi):  # walls 0.3 m wide (logistic), as a DSM at 0.5 m resolves them
        return 1 / (1 + np.exp(-(u - lo) / 0.15)) * (1 / (1 + np.exp((u - hi) / 0.15)))

    return z + box(c % 37, 8, 26) * box(r % 41, 10, 30) * (9.0 + 3 * np.sin(c / 90.0))


def write(path: Path, data: np.ndarray, gsd: float) -> str:
    with rasterio.open(path, "w", driver="GTiff", width=data.shape[1], height=data.shape[0], count=1, dtype="float32",
                       crs="EPSG:32740", transform=from_origin(340_000.0, 7_660_000.0, gsd, gsd), nodata=-9999.0,
                       tiled=True, blockxsize=256, blockysize=256, compress="deflate") as dst:
        dst.write(data.astype(np.float32), 1)
    return str(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1000, help="DSM side in pixels (default 1000: 1 Mpx)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    gsd = 0.5
    rng = np.random.default_rng(0)
    truth = scene(args.size, gsd)
    sigma = rng.uniform(0.3, 1.5, truth.shape)
    dsm = scene(args.size, gsd, *SHIFT_PX) + OFFSET_M + rng.normal(0.0, 1.0, truth.shape) * sigma
    dsm[: args.size // 10, : args.size // 10] = np.nan
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = {"dsm": write(tmp / "dsm.tif", dsm, gsd), "sigma": write(tmp / "sigma.tif", sigma, gsd),
                 "reference": write(tmp / "ref.tif", truth, gsd)}
        argv = ["score", "--progress", "quiet", "--dsm", paths["dsm"], "--sigma", paths["sigma"], "--reference",
                paths["reference"], "--out-json", str(tmp / "s.json"), "--out-html", str(tmp / "s.html"),
                "--out-error", str(tmp / "e.tif")]
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                code = georay_main(argv)
            times.append(time.perf_counter() - t0)
            if code != 0:
                raise SystemExit(f"georay score failed with exit code {code}")
        doc = json.loads((tmp / "s.json").read_text())
        html_kb = os.path.getsize(tmp / "s.html") / 1024
    m = doc["metrics"]
    al = m["alignment"]
    print(f"georay score, {args.size}x{args.size} px ({args.size**2 / 1e6:.2f} Mpx) with σ, alignment ±10 m, HTML report")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"seconds: best {min(times):.2f}, all {', '.join(f'{t:.2f}' for t in times)} (target ≤ 5 s on 2 cores)")
    print(f"alignment: accepted={al['accepted']}, east {al['shift_m']['east']:.3f} m, north {al['shift_m']['north']:.3f} m, "
          f"up {al['shift_m']['up']:.3f} m (true {SHIFT_PX[0] * gsd:.3f}, {SHIFT_PX[1] * gsd:.3f}, {OFFSET_M:.3f})")
    print(f"Abs. MAE {m['abs']['mae_m']:.3f} m, Aln. MAE {m['aln']['mae_m']:.3f} m, coverage {m['coverage_pct']:.1f} %, "
          f"68.3 % coverage (relief) {m['uncertainty']['relief']['interval_coverage_pct']['0.683']:.1f} %, "
          f"AUSE {m['uncertainty']['abs']['ause_m']:.3f} m, HTML {html_kb:.0f} KiB")


if __name__ == "__main__":
    main()
