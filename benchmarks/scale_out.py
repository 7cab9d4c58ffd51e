"""Scale-out benchmark (issue 7): peak memory against area, wall time against workers.

Makes synthetic L1 scenes of 1×, 4× and 16× a base area (two views), reconstructs each in a
fresh process and on a Dask LocalCluster of 1 and 2 workers, and prints, per run: wall time,
peak RSS of the process that ran the windows (the in-process run) or of each worker, the number
of windows and the median seconds per window — the figure that lets a reader estimate a
20 000² px scene on N workers (windows × seconds per window / N).

    .venv/bin/python benchmarks/scale_out.py [--base 512] [--factors 1 4 16] [--estimator network|sweep]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "peers"))

from measure import high_water_kb, reconstruct_measured  # noqa: E402


def worker_peaks(address: str) -> list[float]:
    """Each worker process's own peak RSS (MB)."""
    from distributed import Client

    with Client(address) as client:
        peaks = client.run(high_water_kb)  # workers are spawned with this process's sys.path: measure imports
    return sorted(v / 1024 for v in peaks.values())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=int, default=512, help="side of the 1x scene, px")
    ap.add_argument("--factors", type=int, nargs="+", default=[1, 4, 16], help="area factors")
    ap.add_argument("--estimator", default="network", choices=("network", "sweep"),
                    help="network: the embedded default (default); sweep: the classical baseline")
    ap.add_argument("--model", default=None)
    ap.add_argument("--modes", nargs="+", default=["in-process", "1", "2"],
                    help="runs per area: in-process and/or LocalClusters of N workers")
    ap.add_argument("--workdir", default=str(ROOT / "runs" / "bench_scale"))
    args = ap.parse_args()

    from georay.reconstruct.scheduler import local_cluster
    from georay.synth import make_scene

    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; estimator {args.estimator}")
    rows = []
    for f in args.factors:
        side = int(round(args.base * math.sqrt(f)))
        scene = work / f"scene_{side}"
        if not (scene / "scene.json").is_file():
            t0 = time.monotonic()
            make_scene("L1", 4242, side, 2, scene)
            print(f"made {side} x {side} px scene in {time.monotonic() - t0:.0f} s", flush=True)
        spec = dict(images=[str(scene / "view_0.tif"), str(scene / "view_1.tif")],
                    out_dsm=str(scene / "dsm.tif"), out_sigma=str(scene / "sigma.tif"), estimator=args.estimator,
                    model=args.model, sweep_steps=24, device="cpu")
        if "in-process" in args.modes:
            res = reconstruct_measured(spec, scene / "log.txt")
            rows.append({"area": f, "side_px": side, "workers": "in-process", "wall_s": res["wall_s"],
                         "peak_rss_mb": [res["peak_rss_mb"]], "windows": res["windows"],
                         "s_per_window": res["window_seconds_median"]})
            print(json.dumps(rows[-1]), flush=True)
        for n in [int(m) for m in args.modes if m != "in-process"]:
            cluster = local_cluster(n)  # as `georay reconstruct --scheduler local` starts it
            try:
                res = reconstruct_measured(dict(spec, scheduler=cluster.scheduler_address), scene / "log.txt")
                peaks = worker_peaks(cluster.scheduler_address)
            finally:
                cluster.close()
            rows.append({"area": f, "side_px": side, "workers": n, "wall_s": res["wall_s"],
                         "peak_rss_mb": peaks, "main_rss_mb": res["peak_rss_mb"], "windows": res["windows"],
                         "s_per_window": res["window_seconds_median"]})
            print(json.dumps(rows[-1]), flush=True)

    print("\n| area | scene px | workers | wall s | peak RSS per worker MB | windows | s / window |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        peaks = ", ".join(f"{p:.0f}" for p in r["peak_rss_mb"])
        print(f"| {r['area']}x | {r['side_px']}² | {r['workers']} | {r['wall_s']:.1f} | {peaks} | {r['windows']} | "
              f"{r['s_per_window']:.2f} |")
    one = [r for r in rows if r["workers"] == 1] or [r for r in rows if r["workers"] != "in-process"]
    if one:
        from georay.reconstruct.job import job_default
        from georay.reconstruct.plan import tile_starts

        window_px = job_default("window_px")
        starts, _ = tile_starts(20000, window_px, job_default("overlap_px"), 2)
        n_win = len(starts) ** 2
        per = one[-1]["s_per_window"]  # one single-threaded worker, largest scene
        print(f"\nestimate for one 20000² px reference view: {n_win} windows of {window_px} px x {per:.2f} s "
              f"(one single-threaded worker) = {n_win * per / 3600:.1f} worker-hours: "
              + ", ".join(f"{n_win * per / 3600 / n:.1f} h on {n} workers" for n in (2, 8, 32))
              + " (plus the pre-pass: sweep on a decimated view and the pointing samples)")

if __name__ == "__main__":
    main()
