"""Reliability of the shipped σ on held-out tiles: coverage of ±z·σ at every level, per tier (issue 15).

Reads the k = 0 DSMs and σ rasters an evaluation wrote (``georay evaluate --out E``: ``E/rec/<tier>_<seed>/
<method>/dsm.tif`` and ``sigma.tif``, the truth in ``E/tiles/<tier>_<seed>/truth_eval.tif``), σ as the
product wrote it (calibrated), and prints per tier the tile-mean share of |DSM − truth| within ±z·σ at
each level of the reliability diagram (:data:`georay.evaluation.uncertainty.RELIABILITY_LEVELS`) and the
largest distance from nominal, with each level's 95 % tile-bootstrap interval: at k = 0 a tile's coverage
is set mostly by its own datum error (one number per tile), so on ten tiles a tier's coverage is known to
about ±10 points, and the table says at how many levels the nominal share lies inside the interval. Only
scores: nothing is fitted on these tiles.

    .venv/bin/python benchmarks/heldout_reliability.py --eval runs/eval_d_P1 runs/eval_d_P2 --out runs/reliability_d.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def tiles_of(evals: list[Path], method: str):
    """(tier, folder of the tile, DSM, σ) of every held-out tile the evaluations reconstructed."""
    for ev in evals:
        for rec in sorted((ev / "rec").glob("L*_*")):
            out = rec / method
            if (out / "dsm.tif").is_file() and (out / "sigma.tif").is_file():
                yield rec.name.split("_")[0], ev / "tiles" / rec.name, out / "dsm.tif", out / "sigma.tif"


def tier_reliability(errors: list[np.ndarray], sigmas: list[np.ndarray], levels=None) -> dict:
    """Coverage of ±z·σ of one tier's tiles at each level: the tile mean, its 95 % tile-bootstrap interval,
    the largest distance from nominal (points) and the number of levels whose nominal share lies inside
    the interval."""
    from georay.evaluation.calibration import coverage
    from georay.evaluation.summary import bootstrap_mean
    from georay.evaluation.uncertainty import RELIABILITY_LEVELS

    levels = RELIABILITY_LEVELS if levels is None else levels
    per_tile = [coverage([e], [s], 1.0, 0.0, levels=levels) for e, s in zip(errors, sigmas)]
    cov, interval = {}, {}
    for q in levels:
        cov[f"{q:g}"], interval[f"{q:g}"] = bootstrap_mean(np.array([t[f"{q:g}"] for t in per_tile]))
    worst = max(abs(cov[f"{q:g}"] - q) for q in levels)
    inside = sum(interval[f"{q:g}"][0] <= q <= interval[f"{q:g}"][1] for q in levels)
    return {"tiles": len(errors), "coverage": cov, "interval": interval, "worst_points": 100 * worst,
            "levels_inside": int(inside)}


def main(argv=None) -> dict:
    from georay.evaluation.calibration import sample_errors
    from georay.evaluation.uncertainty import RELIABILITY_LEVELS
    from georay.synth.tiers import HELD_OUT_SEED

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--eval", nargs="+", type=Path, required=True, help="folders written by georay evaluate")
    p.add_argument("--method", default="GeoRay", help="method folder in each tile's rec/ (default GeoRay)")
    p.add_argument("--samples", type=int, default=20000, help="pixels sampled per tile (default 20000)")
    p.add_argument("--out", type=Path, help="write the table as JSON here")
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    errors, sigmas, groups = [], [], []
    for tier, tile, dsm, sigma in tiles_of(args.eval, args.method):
        if int(tile.name.split("_")[1]) < HELD_OUT_SEED:
            raise SystemExit(f"{tile}: not a held-out tile (seed below {HELD_OUT_SEED})")
        e, s = sample_errors(dsm, sigma, tile / "truth_eval.tif", rng, args.samples)
        errors.append(e)
        sigmas.append(s)
        groups.append(tier)
    if not errors:
        raise SystemExit(f"no reconstructed tiles under {', '.join(map(str, args.eval))}")
    table = {}
    for tier in sorted(set(groups)):
        part = [(e, s) for e, s, g in zip(errors, sigmas, groups) if g == tier]
        table[tier] = tier_reliability([e for e, _ in part], [s for _, s in part])
        cov, worst = table[tier]["coverage"], table[tier]["worst_points"]
        cells = " ".join(f"{100 * cov[f'{q:g}']:.0f} [{100 * table[tier]['interval'][f'{q:g}'][0]:.0f}, "
                         f"{100 * table[tier]['interval'][f'{q:g}'][1]:.0f}]" for q in (0.1, 0.5, 0.7, 0.9, 0.95, 0.99))
        print(f"{tier} ({len(part)} tiles): at 10/50/70/90/95/99 %: {cells}; worst {worst:.1f} points; nominal "
              f"inside the tile-bootstrap interval at {table[tier]['levels_inside']} of {len(RELIABILITY_LEVELS)} "
              f"levels", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"evals": [str(e) for e in args.eval], "method": args.method,
                                        "levels": list(RELIABILITY_LEVELS), "tiers": table}, indent=1))
    return table


if __name__ == "__main__":
    main()
