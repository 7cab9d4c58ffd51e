"""Compare models on validation tiles (synthetic seeds below 9000 that none of them was trained on).

Reconstructs each validation tile with each model (raw σ, no calibration), scores it at k = 0
against the tile's truth inside the area every view sees (``georay score``), and prints the
tile means — the figures a choice between checkpoints rests on. Seeds ≥ 9000 are refused: they
are held out for the final evaluation and never used to choose.

    .venv/bin/python scripts/compare_models.py --models A.safetensors B.safetensors \\
        --tiles runs/calib_tiles --seeds 8000-8015 [--tier L1 --size 384] [--out runs/validation.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HELD_OUT = 9000
KEYS = ("abs_mae_m", "aln_mae_m", "pag_c_2.5_pct", "rf_pct")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", required=True)
    ap.add_argument("--tiles", required=True, help="folder of <tier>_<seed> tiles (made here when missing)")
    ap.add_argument("--tier", default="L1")
    ap.add_argument("--seeds", default="8000-8015")
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--out", help="JSON with the tile means per model")
    args = ap.parse_args()
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    if max(seeds) >= HELD_OUT:
        sys.exit(f"validation uses seeds below {HELD_OUT} only (held-out seeds are never used to choose)")

    from georay.evaluation import evaluation_reference
    from georay.infer import ReconstructJob, reconstruct
    from georay.progress import Reporter
    from georay.score import headline, score_files
    from georay.synth import make_scene

    results = {}
    for model in args.models:
        rows = []
        for seed in seeds:
            tile = Path(args.tiles) / f"{args.tier}_{seed}"
            if not (tile / "scene.json").is_file():
                make_scene(args.tier, seed, args.size, 3, tile)
            truth = tile / "truth_eval.tif"
            if not truth.is_file():
                evaluation_reference(tile, truth)
            rec = Path(args.tiles) / "rec" / Path(model).stem / tile.name  # one cache per model
            rec.mkdir(parents=True, exist_ok=True)
            if not (rec / "dsm.tif").is_file():
                reconstruct(ReconstructJob(images=sorted(str(p) for p in tile.glob("view_*.tif")),
                                           out_dsm=str(rec / "dsm.tif"), out_sigma=str(rec / "sigma.tif"),
                                           model=model, calibrate_sigma=False), Reporter("quiet"))
            result, _, _ = score_files(rec / "dsm.tif", truth, sigma_path=rec / "sigma.tif", k=0)
            rows.append(headline(result.metrics))
        results[model] = {k: float(np.mean([r[k] for r in rows if r.get(k) is not None])) for k in KEYS}
        print(model, json.dumps({k: round(v, 3) for k, v in results[model].items()}), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"seeds": args.seeds, "tier": args.tier, "means": results}, indent=1))


if __name__ == "__main__":
    main()
