"""Does fusion earn its place? Fused against mv-only (and mono-only) per stratum, and two views against three (issue 16).

Reads the output folders of ``georay experiments`` (one per tier): for every tile, its runs
``normal`` (the model's own fusion), ``mv_only``, ``mono_only`` and ``drop_view`` (the last view
left out), all on one cell lattice. With ``--make-missing`` it also reconstructs
``drop_view_mv_only`` (two views, mv-only; cached beside the others) so that the N = 2 stratum
compares fusion with mv-only on the same two views.

Per tile, on the normal DSM's grid and the cells where the normal DSM and the truth both have a
height, every stratum of :mod:`georay.evaluation.view_strata` (views that see a cell, water, low
texture, edge strips) gets the absolute-frame MAE of each run; the gain of fusion is
1 − MAE_fused / MAE_mv. Over tiles: the mean per-tile MAE and the mean gain with its 95 %
tile-bootstrap interval (:func:`georay.evaluation.summary.bootstrap_mean`), over the tiles with at
least :data:`MIN_CELLS` cells of the stratum. ``N = 2`` compares the drop-view runs, and the
row ``2 views / 3 views`` gives the ratio of the two-view to the three-view Abs. MAE.

    .venv/bin/python benchmarks/fusion_strata.py --exp runs/exp_L1 runs/exp_L2 [--make-missing] [--out runs/fusion]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from georay.evaluation.json_number import json_number
from georay.evaluation.summary import bootstrap_mean
from georay.io import write_text

RUNS = ("normal", "mv_only", "mono_only")
MIN_CELLS = 50


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def tile_figures(rec: Path, tile: Path) -> dict:
    """Per stratum: cells and each run's Abs. MAE (m) on one tile; ``N = 2`` from the drop-view runs."""
    from georay.evaluation.experiments_runs import on_grid
    from georay.evaluation.land_cover import read_cover
    from georay.evaluation.reference import read_scoring_inputs
    from georay.evaluation.view_strata import tile_strata

    normal = rec / "normal" / "dsm.tif"
    inputs = read_scoring_inputs(normal, tile / "truth_eval.tif")  # the truth on the DSM's grid
    grid, h = inputs.dsm.grid, inputs.dsm.data
    truth = np.where(np.isfinite(h), inputs.reference, np.nan)  # the cells both have
    cover, _ = read_cover(tile / "truth_classes.tif", grid)
    strata = tile_strata(tile, truth, grid, cover)
    heights = {run: h if run == "normal" else on_grid(normal, rec / run / "dsm.tif") for run in RUNS
               if (rec / run / "dsm.tif").is_file()}
    out = {}
    for name, mask in strata.items():
        out[name] = {"cells": int(mask.sum()), **{run: _mae(hr, truth, mask) for run, hr in heights.items()}}
    two = {run: rec / f"drop_view{'' if run == 'normal' else '_' + run}" / "dsm.tif" for run in ("normal", "mv_only")}
    if two["normal"].is_file():
        h2 = {run: on_grid(normal, p) for run, p in two.items() if p.is_file()}
        mask = strata["all"] & np.isfinite(h2["normal"])
        out["N = 2"] = {"cells": int(mask.sum()), **{run: _mae(hr, truth, mask) for run, hr in h2.items()}}
        out["N = 2"]["three_views"] = _mae(h, truth, mask)
    return out


def _mae(h: np.ndarray, truth: np.ndarray, mask: np.ndarray):
    ok = mask & np.isfinite(h) & np.isfinite(truth)
    return json_number(np.mean(np.abs(h[ok] - truth[ok]))) if ok.sum() >= MIN_CELLS else None


def make_missing(exp: Path, tile: Path, model: str) -> None:
    """The two-view mv-only run of a tile (the drop-view views, ``--fusion mv-only``), made once."""
    from georay.evaluation.experiments_runs import TileRuns

    runs = TileRuns(exp, tile, tile / "truth_eval.tif", model, device="cpu", log=log)
    views = [str(p) for p in runs.views()]
    if len(views) > 2:
        runs.run("drop_view_mv_only", views[:-1], fusion="mv-only")


def pool(tiles: dict) -> dict:
    """Per stratum over tiles: cells, mean MAE per run, the mean gain of fusion over mv-only and its interval."""
    names = list(next(iter(tiles.values()))) if tiles else []
    names += [n for t in tiles.values() for n in t if n not in names]
    out = {}
    for name in names:
        rows = [t[name] for t in tiles.values() if name in t]
        entry = {"tiles": len(rows), "cells": sum(r["cells"] for r in rows)}
        for run in RUNS + ("three_views",):
            vals = np.array([np.nan if r.get(run) is None else r[run] for r in rows], float)
            entry[f"mae_{run}_m"] = json_number(np.nanmean(vals)) if np.isfinite(vals).any() else None
        gain = np.array([1.0 - r["normal"] / r["mv_only"] if r.get("normal") is not None and r.get("mv_only")
                         else np.nan for r in rows], float)
        mean, ci = bootstrap_mean(100.0 * gain)
        entry["gain_pct"], entry["gain_ci95"], entry["gain_tiles"] = mean, ci, int(np.isfinite(gain).sum())
        if name == "N = 2":
            ratio = np.array([r["normal"] / r["three_views"] if r.get("normal") and r.get("three_views") else np.nan
                              for r in rows], float)
            entry["two_over_three"], entry["two_over_three_ci95"] = bootstrap_mean(ratio)
        out[name] = entry
    return out


def render(pooled: dict) -> str:
    lines = []
    for tier, strata in pooled.items():
        lines += [f"### {tier}", "", "| stratum | tiles | cells | Abs. MAE fused m | mv-only m | mono-only m | "
                  "gain of fusion over mv-only % [95 % CI] |", "|---|---|---|---|---|---|---|"]
        for name, e in strata.items():
            g = "–" if e["gain_pct"] is None else f"{e['gain_pct']:+.1f} [{e['gain_ci95'][0]:+.1f}, {e['gain_ci95'][1]:+.1f}]"
            f = ["–" if e[k] is None else f"{e[k]:.2f}" for k in ("mae_normal_m", "mae_mv_only_m", "mae_mono_only_m")]
            lines.append(f"| {name} | {e['tiles']} | {e['cells']} | {' | '.join(f)} | {g} |")
        two = strata.get("N = 2")
        if two and two.get("two_over_three") is not None:
            lo, hi = two["two_over_three_ci95"]
            lines += ["", f"Two views against three (same tiles, same cells): Abs. MAE {two['mae_normal_m']:.2f} m "
                      f"against {two['mae_three_views_m']:.2f} m, ratio {two['two_over_three']:.2f} [{lo:.2f}, {hi:.2f}]."]
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> str:
    from georay.embedded import default_model_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exp", nargs="+", required=True, type=Path, help="output folders of georay experiments")
    ap.add_argument("--model", default=str(default_model_path()), help="the model the experiments ran")
    ap.add_argument("--make-missing", action="store_true", help="reconstruct the two-view mv-only runs")
    ap.add_argument("--out", type=Path, default=Path("runs/fusion_strata"))
    args = ap.parse_args(argv)
    per_tile, pooled = {}, {}
    for exp in args.exp:
        rec_root = exp / "rec" / Path(args.model).stem
        for rec in sorted(p for p in rec_root.glob("*_*") if (p / "normal" / "dsm.tif").is_file()):
            tile = exp / "tiles" / rec.name
            if args.make_missing:
                make_missing(exp, tile, args.model)
            log(f"strata of {rec.name}")
            per_tile.setdefault(rec.name.split("_")[0], {})[rec.name] = tile_figures(rec, tile)
    for tier, tiles in per_tile.items():
        pooled[tier] = pool(tiles)
    md = render(pooled)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text(args.out / "fusion_strata.json", json.dumps({"min_cells": MIN_CELLS, "tiles": per_tile,
                                                            "pooled": pooled}, indent=1))
    write_text(args.out / "fusion_strata.md", md)
    print(md)
    return md


if __name__ == "__main__":
    main()
