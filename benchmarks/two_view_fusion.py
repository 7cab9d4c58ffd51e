"""Fusion against mv-only with two views only, on held-out tiles (issue 16).

Per held-out tile of an evaluation folder (``E/tiles/<tier>_<seed>``, three views), reconstructs from
views 0 and 1 alone with the model's learned fusion and with ``--fusion mv-only``, scores both
against the tile's truth (k = 0) and prints the tile means of Abs. MAE with 95 % tile-bootstrap
intervals, the paired difference fusion − mv-only and, when the three-view row of the same
evaluation is there (``E/results.json``), the two-view / three-view ratio. Reconstructions are kept
in ``--out`` and reused.

    .venv/bin/python benchmarks/two_view_fusion.py --eval runs/eval_d1_P2 --tier L1 --out runs/two_view_L1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    from georay.evaluation.score import headline, score_files
    from georay.evaluation.summary import bootstrap_mean
    from georay.progress import Reporter
    from georay.reconstruct.pipeline import ReconstructJob, reconstruct
    from georay.synth.tiers import HELD_OUT_SEED

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--eval", type=Path, required=True, help="folder written by georay evaluate (its tiles/)")
    p.add_argument("--tier", default="L1")
    p.add_argument("--model", default=None, help="model file (default: the embedded GeoRay model)")
    p.add_argument("--out", type=Path, required=True, help="folder for the two-view reconstructions and results.json")
    args = p.parse_args(argv)
    tiles = sorted(t for t in (args.eval / "tiles").glob(f"{args.tier}_*") if int(t.name.split("_")[1]) >= HELD_OUT_SEED)
    if not tiles:
        raise SystemExit(f"no held-out {args.tier} tiles in {args.eval / 'tiles'}")
    rows = []
    for tile in tiles:
        row = {"tile": tile.name}
        for mode in ("learned", "mv-only"):
            rec = args.out / tile.name / mode
            rec.mkdir(parents=True, exist_ok=True)
            dsm, sig = rec / "dsm.tif", rec / "sigma.tif"
            if not dsm.is_file():
                job = ReconstructJob(images=[str(tile / "view_0.tif"), str(tile / "view_1.tif")], out_dsm=str(dsm),
                                     out_sigma=str(sig), model=args.model, fusion=None if mode == "learned" else mode)
                reconstruct(job, Reporter("quiet"))
            result = score_files(dsm, tile / "truth_eval.tif", sig, k=0)[0]
            row[mode] = headline(result.metrics)["abs_mae_m"]
        rows.append(row)
        print(f"{tile.name}: two views, Abs. MAE fusion {row['learned']:.2f} m, mv-only {row['mv-only']:.2f} m", flush=True)
    fused, mv = np.array([r["learned"] for r in rows]), np.array([r["mv-only"] for r in rows])
    out = {"tier": args.tier, "tiles": rows, "fusion": bootstrap_mean(fused), "mv_only": bootstrap_mean(mv),
           "fusion_minus_mv_only": bootstrap_mean(fused - mv)}
    results = args.eval / "results.json"
    if results.is_file():
        three = {f"{r['tier']}_{r['seed']}": r["abs_mae_m"] for r in json.loads(results.read_text())["rows"]
                 if r["tier"] == args.tier and r["method"] == "GeoRay" and r["k"] == 0 and r.get("abs_mae_m") is not None}
        ratio = np.array([r["learned"] / three[r["tile"]] for r in rows if r["tile"] in three])
        out["two_over_three_views"] = bootstrap_mean(ratio) if ratio.size else None
    for key in ("fusion", "mv_only", "fusion_minus_mv_only", "two_over_three_views"):
        if out.get(key) and out[key][0] is not None:
            mean, (lo, hi) = out[key]
            print(f"{key}: {mean:.3f} [{lo:.3f}, {hi:.3f}]")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
