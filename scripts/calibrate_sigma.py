"""Calibrate a model's σ on synthetic calibration tiles (seeds below 9000 that it was not trained on).

The network's σ is the spread it expects in the relief; at k = 0 a DSM's error also holds the
datum error, which is one number per tile. This fits the two numbers of

    σ' = √((a·σ)² + b²)

so that the absolute-frame intervals ±σ' and ±1.96σ' hold 68.3 % and 95 % of the errors over the
calibration tiles (each tile weighted alike; a grid search over a and b), and writes them into
the model file's information (``sigma_calibration``), which ``georay reconstruct`` applies.
Seeds ≥ 9000 are refused: they are held out for evaluation.

    .venv/bin/python scripts/calibrate_sigma.py --model M.safetensors --tier L1 --seeds 8000-8015 \\
        --out runs/calib [--write CALIBRATED.safetensors]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LEVELS = (0.683, 0.95)


def z_of(q: float) -> float:
    from scipy.special import ndtri

    return float(ndtri(0.5 + q / 2))


def coverage_gap(errors: list[np.ndarray], sigmas: list[np.ndarray], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Σ over the two levels of (tile-mean coverage − level)², for every (a, b) of the grids."""
    gap = np.zeros(np.broadcast(a, b).shape)
    for q in LEVELS:
        z = z_of(q)
        cover = np.mean([np.mean(np.abs(e)[None, None, :] <= z * np.sqrt((a[..., None] * s) ** 2 + b[..., None] ** 2),
                                 axis=-1) for e, s in zip(errors, sigmas)], axis=0)
        gap += (cover - q) ** 2
    return gap


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "resources" / "models" / "georay_default.safetensors"))
    ap.add_argument("--tier", default="L1")
    ap.add_argument("--seeds", default="8000-8015")
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--out", default=str(ROOT / "runs" / "calib"))
    ap.add_argument("--write", help="write the calibrated model here (default: only print the fit)")
    ap.add_argument("--samples", type=int, default=4000, help="pixels sampled per tile")
    args = ap.parse_args()

    import rasterio

    from georay.errors import BadInput
    from georay.evaluation.protocol import reconstruct_once, seed_range, synthetic_tile
    from georay.evaluation.reference import read_raster, warp_raster
    from georay.model.checkpoint import save_model

    try:
        seeds = seed_range(args.seeds, held_out=False)
    except BadInput as exc:
        sys.exit(str(exc))
    out = Path(args.out)
    errors, sigmas = [], []
    rng = np.random.default_rng(0)
    for seed in seeds:
        tile = out / f"{args.tier}_{seed}"
        truth = synthetic_tile(tile, args.tier, seed, args.size)
        # one cache per model: a cached DSM is this model's, with its raw σ
        dsm, sig, _ = reconstruct_once(tile, out / "rec" / Path(args.model).stem / tile.name, model=args.model,
                                       calibrate_sigma=False)
        grid = read_raster(dsm, "DSM").grid
        ref, _ = warp_raster(truth, grid)
        with rasterio.open(dsm) as d, rasterio.open(sig) as s:
            h = d.read(1, masked=True).filled(np.nan)
            sg = s.read(1, masked=True).filled(np.nan)
        ok = np.isfinite(h) & np.isfinite(sg) & np.isfinite(ref) & (sg > 0)
        idx = np.flatnonzero(ok)
        idx = rng.choice(idx, min(args.samples, idx.size), replace=False)
        errors.append((h.ravel() - ref.ravel())[idx])
        sigmas.append(sg.ravel()[idx])
        print(f"{tile.name}: median |e| {np.median(np.abs(errors[-1])):.2f} m, median σ {np.median(sigmas[-1]):.2f} m",
              flush=True)

    a = np.geomspace(0.5, 8.0, 49)[:, None]
    b = np.linspace(0.0, 4.0, 81)[None, :]
    gap = coverage_gap(errors, sigmas, a, b)
    i, j = np.unravel_index(np.argmin(gap), gap.shape)
    fit = {"scale": float(a[i, 0]), "datum_m": float(b[0, j]), "tier": args.tier, "seeds": args.seeds,
           "size_px": args.size, "rule": "sigma' = sqrt((scale*sigma)^2 + datum_m^2), absolute frame at k = 0"}
    before = {f"{q:g}": float(np.mean([np.mean(np.abs(e) <= z_of(q) * s) for e, s in zip(errors, sigmas)]))
              for q in LEVELS}
    after = {f"{q:g}": float(np.mean([np.mean(np.abs(e) <= z_of(q) * np.hypot(fit["scale"] * s, fit["datum_m"]))
                                      for e, s in zip(errors, sigmas)])) for q in LEVELS}
    fit["coverage_before"], fit["coverage_after"] = before, after
    print(json.dumps(fit, indent=1))
    if args.write:
        from georay.model.checkpoint import load_model

        model, info = load_model(args.model)
        info = dict(info, sigma_calibration=fit)
        save_model(model, args.write, info)
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
