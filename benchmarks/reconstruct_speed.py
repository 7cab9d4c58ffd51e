"""Reconstruct speed and memory (issue 5): a 700 × 700 px three-view area, and 4× that area.

Makes synthetic L1 scenes of 700² and 1400² px (three views), reconstructs each with the
embedded model in a fresh process (``georay reconstruct``, in-process scheduler), and prints
wall time, peak RSS and the stages' share. Target on this 2-core machine: ≤ 30 s for 700² px
(S2P: about 65 s), and 4× the area at ≤ 1.2× the peak RSS.

    .venv/bin/python benchmarks/reconstruct_speed.py [--model PATH] [--device auto]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "peers"))

from measure import reconstruct_measured  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--sides", type=int, nargs="+", default=[700, 1400])
    ap.add_argument("--workdir", default=str(ROOT / "runs" / "bench_reconstruct"))
    args = ap.parse_args()

    from georay.synth import make_scene

    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores")
    rows = []
    for side in args.sides:
        scene = work / f"L1_{side}"
        if not (scene / "scene.json").is_file():
            make_scene("L1", 9700, side, 3, scene)
        spec = dict(images=[str(scene / f"view_{i}.tif") for i in range(3)], out_dsm=str(scene / "dsm.tif"),
                    out_sigma=str(scene / "sigma.tif"), model=args.model, device=args.device)
        res = reconstruct_measured(spec, scene / "log.txt")
        rows.append({"side_px": side, "wall_s": res["wall_s"], "process_s": res["process_s"],
                     "peak_rss_mb": res["peak_rss_mb"], "windows": res["windows"],
                     "s_per_window": res["window_seconds_median"], "device": res["device"]})
        print(json.dumps(rows[-1]), flush=True)
    print("\n| area px | wall s (reconstruct) | process s (with start-up) | peak RSS MB | windows | s / window | device |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['side_px']}² | {r['wall_s']:.1f} | {r['process_s']:.1f} | {r['peak_rss_mb']:.0f} | {r['windows']} | "
              f"{r['s_per_window']:.2f} | {r['device']} |")
    if len(rows) >= 2:
        print(f"\npeak RSS ratio {rows[1]['side_px']}² / {rows[0]['side_px']}²: "
              f"{rows[1]['peak_rss_mb'] / rows[0]['peak_rss_mb']:.2f} (target ≤ 1.2 for 4x the area)")


if __name__ == "__main__":
    main()
