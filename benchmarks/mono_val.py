"""The monocular branch alone on validation tiles: its relief error and σ_mono's coverage (issue 16).

For each model and tier, every validation tile (``--tiles``: folders ``<tier>_<seed>`` with
``view_0.tif`` and ``truth_view_0.tif``, seeds 8000–8999, e.g. the tiles `georay compare-models`
wrote) is cut into the windows inference would use (``--window`` px, 160, ``--overlap`` 48: the window plan's
:func:`georay.reconstruct.plan.tile_starts`), and
the monocular branch (``GeoRayModel.monocular``, the numbers the full model fuses) is run on each:
MAE of H_mono against the median-centred truth of the window (m), the same for a flat relief (0:
what a branch that knows nothing gets), and the share of truth cells inside ±σ_mono and ±1.96σ_mono.
Tile means, per tier, printed as a table and written to ``--json``. Held-out seeds are refused:
this script is for the choices of the monocular stage.

    .venv/bin/python benchmarks/mono_val.py --tiles runs/val_cmp --tiers L1 L2 L3 L4 L5 \\
        --models backend/georay/embedded/georay_default.safetensors runs/train/transfer_stage_m/model.safetensors
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def tile_scores(model, tile, window: int, overlap: int) -> dict:
    """MAE of H_mono and of a flat relief (m), ±1σ / ±1.96σ coverage of one tile's windows."""
    import torch

    from georay.reconstruct.plan import tile_starts
    from georay.training.mono import reference_crop

    err, flat, in1, in2, n = 0.0, 0.0, 0, 0, 0
    hh, ww = tile.truth_view0.shape
    rows, th = tile_starts(hh, window, overlap, model.stride)
    cols, tw = tile_starts(ww, window, overlap, model.stride)
    size = min(th, tw)  # square windows, as the tiles are
    for r0 in rows:
        for c0 in cols:
            image, gsd, t = reference_crop(tile, c0, r0, size, model.stride)
            ok = np.isfinite(t)
            if ok.mean() < 0.5:
                continue
            with torch.no_grad():
                hm, sm, _, _ = model.monocular(torch.as_tensor(image)[None, None], torch.tensor([gsd]))
            e, s = hm[0].numpy()[ok] - t[ok], sm[0].numpy()[ok]
            err += float(np.abs(e).sum())
            flat += float(np.abs(t[ok]).sum())
            in1 += int((np.abs(e) <= s).sum())
            in2 += int((np.abs(e) <= 1.96 * s).sum())
            n += int(ok.sum())
    return {"mae_m": err / n, "flat_mae_m": flat / n, "cov68": 100 * in1 / n, "cov95": 100 * in2 / n}


def main(argv=None) -> dict:
    from georay.model import load_model
    from georay.synth.tiers import HELD_OUT_SEED
    from georay.training.tiles import load_tile, tile_seed

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tiles", type=Path, required=True)
    p.add_argument("--tiers", nargs="+", default=["L1", "L2", "L3", "L4", "L5"])
    p.add_argument("--models", nargs="+", required=True)
    p.add_argument("--window", type=int, default=160)
    p.add_argument("--overlap", type=int, default=48)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    results = {}
    for path in args.models:
        model, _ = load_model(path)
        for tier in args.tiers:
            folders = sorted(args.tiles.glob(f"{tier}_*"))
            if any(tile_seed(f) >= HELD_OUT_SEED for f in folders):
                raise SystemExit(f"{args.tiles}: held-out tiles (seeds ≥ {HELD_OUT_SEED}); validate on seeds below")
            rows = [tile_scores(model, load_tile(f), args.window, args.overlap) for f in folders]
            if not rows:
                raise SystemExit(f"no {tier} tiles in {args.tiles}")
            results[f"{path}|{tier}"] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"n": len(rows)}
    print("| model | tier | n | H_mono MAE m | flat relief MAE m | ±σ / ±1.96σ coverage % |")
    print("|---|---|---|---|---|---|")
    for key, r in results.items():
        path, tier = key.split("|")
        print(f"| {Path(path).name} | {tier} | {r['n']} | {r['mae_m']:.2f} | {r['flat_mae_m']:.2f} | "
              f"{r['cov68']:.0f} / {r['cov95']:.0f} |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
