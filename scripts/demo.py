"""The main job, end to end, on data that ships with the project.

Now: the acquisition geometry and the height-datum gauge of the real Pleiades pair in
../shared/data/pleiades-reunion-pair (footprints, incidence angles, disparity rates; how many
control points the datum needs). Outputs go to --out (JSON reports and a GeoJSON of footprints
that QGIS opens).

    .venv/bin/python scripts/demo.py --out demo-output
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAIR = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"


def run(cmd: list[str]) -> dict:
    """Run one georay command in this process; returns its result outputs."""
    import contextlib
    import io

    from georay.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(cmd + ["--progress", "json"])
    events = [json.loads(line) for line in buf.getvalue().splitlines() if line.strip()]
    for e in events:
        if e["event"] == "log" and e["level"] != "debug":
            print("  " + e["message"])
    if code != 0:
        err = next((e for e in events if e["event"] == "error"), {"message": "unknown error"})
        sys.exit(f"georay {cmd[0]} failed: {err['message']}")
    return events[-1]["outputs"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="demo-output")
    ap.add_argument("--height", type=float, default=2320.0,
                    help="terrain height of the pair, metres above the ellipsoid (its RPC offset is 1295 m)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    images = [str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif")]
    if not all(Path(p).is_file() for p in images):
        sys.exit(f"the Pleiades pair is missing: expected {images} (the project's ../shared/data)")

    print(f"== geometry of the Pleiades pair at h = {args.height:.0f} m")
    geo = run(["geometry", "--images", *images, "--height", str(args.height),
               "--out-json", str(out / "geometry.json"), "--out-geojson", str(out / "footprints.geojson")])
    print("== height-datum gauge of the pair")
    gauge = run(["gauge", "--images", *images, "--height", str(args.height), "--out-json", str(out / "gauge.json")])

    pair = geo["pairs"][0]
    print("\nheadline")
    for v in geo["views"]:
        print(f"  {v['name']}: zenith {v['zenith_deg']:.2f} deg, azimuth {v['azimuth_deg']:.1f} deg, "
              f"GSD {v['gsd_col_m']:.3f} m")
    print(f"  convergence {pair['convergence_deg']:.2f} deg, B/H {pair['base_to_height']:.3f}, "
          f"disparity rate {pair['disparity_rate_px_per_m']:.3f} px/m")
    print(f"  datum gauge: constant offset absorbed to {gauge['constant_residual_max_px']:.1e} px, "
          f"plane to {gauge['plane_residual_max_px']:.1e} px, bump leaves {gauge['bump_residual_min_px']:.2f} px")
    print(f"\noutputs in {out}/: geometry.json, footprints.geojson, gauge.json")


if __name__ == "__main__":
    main()
