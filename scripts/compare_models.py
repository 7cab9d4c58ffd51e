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

    from georay.errors import BadInput
    from georay.evaluation.protocol import reconstruct_once, seed_range, synthetic_tile
    from georay.evaluation.score import headline, score_files

    try:
        seeds = seed_range(args.seeds, held_out=False)
    except BadInput as exc:
        sys.exit(str(exc))
    results = {}
    for model in args.models:
        rows = []
        for seed in seeds:
            tile = Path(args.tiles) / f"{args.tier}_{seed}"
            truth = synthetic_tile(tile, args.tier, seed, args.size)
            # one cache per model (shared with scripts/calibrate_sigma.py), raw σ
            dsm, sig, _ = reconstruct_once(tile, Path(args.tiles) / "rec" / Path(model).stem / tile.name,
                                           model=model, calibrate_sigma=False)
            result, _, _ = score_files(dsm, truth, sigma_path=sig, k=0)
            rows.append(headline(result.metrics))
        results[model] = {k: float(np.mean([r[k] for r in rows if r.get(k) is not None])) for k in KEYS}
        print(model, json.dumps({k: round(v, 3) for k, v in results[model].items()}), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"seeds": args.seeds, "tier": args.tier, "means": results}, indent=1))


if __name__ == "__main__":
    main()
