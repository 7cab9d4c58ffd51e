"""Would another view help? The predicted next-view gain against the gain one more view really gives.

On held-out synthetic tiles (seeds ≥ 9000) made with N + 1 views (view 0 the reference), each tile
is reconstructed twice by the same model: from views 0..N−1 with ``--out-next-view`` (the
prediction), and from views 0..N at the first run's cell size: output grids are snapped to
multiples of the cell size, so the second DSM moves onto the first grid by whole cells, exactly
(``on_grid``, no resampling). The truth (the area every one of the N + 1 views sees) is brought
onto the first grid by the project's scorer (``read_scoring_inputs``) and both errors
e = H − H* come from ``score_arrays`` at k = 0.

Measured gain per cell = |e_N| − |e_{N+1}|, in the absolute frame and after removing each DSM's
median signed error (the aligned frame). Cells are binned into deciles of predicted gain (equal
counts), pooled over a tier's tiles and within each tile; the mean measured gain per decile is
compared with the mean predicted one, with Spearman's ρ over the deciles. The prediction is a
reduction of σ; for Gaussian errors E|e| = √(2/π)·σ ≈ 0.80 σ, so a well-calibrated σ puts the
points near y = 0.8 x (drawn dashed beside y = x).

Writes ``results.json`` and ``next_view.png`` into ``--out`` (with the tiles and reconstructions,
each made once, so a rerun only redoes what is missing) and prints markdown tables for BENCHMARKS.md.

    .venv/bin/python benchmarks/next_view.py --out runs/next_view [--tiers L1 L2] [--seeds 9000-9009] \\
        [--views 3] [--size 384] [--model PATH] [--device auto]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from georay.synth.tiers import seed_range

DECILES = 10
GAUSSIAN_ABS = float(np.sqrt(2.0 / np.pi))  # E|e| / σ for a Gaussian error
FRAMES = ("aligned", "absolute")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tiers", nargs="+", default=["L1", "L2"])
    p.add_argument("--seeds", default="9000-9009", help="held-out seed range A-B (≥ 9000)")
    p.add_argument("--views", type=int, default=3, help="N: views of the predicting run (the other has N + 1)")
    p.add_argument("--size", type=int, default=384, help="image side, pixels")
    p.add_argument("--model", default=None, help="model file (default: the embedded model)")
    p.add_argument("--device", default="auto")
    p.add_argument("--out", required=True, help="output folder")
    return p.parse_args(argv)


def make_tile(folder: Path, tier: str, seed: int, size: int, n_views: int) -> Path:
    """A synthetic tile with ``n_views`` views and its evaluation truth (made once); returns the truth."""
    from georay.evaluation.protocol import evaluation_reference
    from georay.synth import make_scene

    if not (folder / "scene.json").is_file():
        make_scene(tier, seed, size, n_views, folder)
    truth = folder / "truth_eval.tif"
    if not truth.is_file():
        evaluation_reference(folder, truth)
    return truth


def reconstruct_once(images: list[str], rec: Path, next_view: bool, **job) -> dict:
    """One reconstruction into ``rec`` (dsm.tif, sigma.tif and gain.tif with ``next_view``), made once."""
    from georay.progress import Reporter
    from georay.reconstruct import ReconstructJob, reconstruct

    rec.mkdir(parents=True, exist_ok=True)
    done = rec / "reconstruct.json"
    if done.is_file():
        return json.loads(done.read_text())
    gain = str(rec / "gain.tif") if next_view else None
    info = reconstruct(ReconstructJob(images=images, out_dsm=str(rec / "dsm.tif"), out_sigma=str(rec / "sigma.tif"),
                                      out_next_view=gain, **job), Reporter("quiet"))
    done.write_text(json.dumps(info, indent=1, default=str))
    return info


def tile_cells(out: Path, tier: str, seed: int, args) -> dict:
    """Predicted and measured gains of one tile's cells (both frames) and its runs' Abs. MAE."""
    from georay.evaluation.experiments_runs import on_grid, read_dsm
    from georay.evaluation.reference import read_scoring_inputs
    from georay.evaluation.score import score_arrays

    n = args.views
    name = f"{tier}_{seed}_v{n + 1}"
    truth = make_tile(out / "tiles" / name, tier, seed, args.size, n + 1)
    views = sorted(str(p) for p in truth.parent.glob("view_*.tif"))
    job = {"model": args.model, "device": args.device}
    t0 = time.monotonic()
    first = reconstruct_once(views[:n], out / "rec" / name / f"views_{n}", True, **job)
    reconstruct_once(views[:n + 1], out / "rec" / name / f"views_{n + 1}", False, resolution_m=first["resolution_m"],
                     **job)
    base = out / "rec" / name / f"views_{n}"
    inputs = read_scoring_inputs(base / "dsm.tif", truth)
    px = inputs.dsm.grid.pixel_size_m
    h_next = on_grid(base / "dsm.tif", out / "rec" / name / f"views_{n + 1}" / "dsm.tif")
    now = score_arrays(inputs.dsm.data, inputs.reference, px, k=0)
    later = score_arrays(h_next, inputs.reference, px, k=0)
    predicted = read_dsm(base / "gain.tif")[0]
    ok = np.isfinite(now.error) & np.isfinite(later.error) & np.isfinite(predicted)
    e0, e1 = now.error[ok], later.error[ok]
    return {"tile": name, "predicted": predicted[ok],
            "measured": {"absolute": np.abs(e0) - np.abs(e1),
                         "aligned": np.abs(e0 - np.median(e0)) - np.abs(e1 - np.median(e1))},
            "abs_mae_m": [now.metrics["abs"]["mae_m"], later.metrics["abs"]["mae_m"]],
            "seconds": round(time.monotonic() - t0, 1)}


def spearman(x, y) -> float | None:
    """Spearman's rank correlation of two sequences (None when either is constant or too short)."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).statistic)


def deciles(predicted: np.ndarray, measured: dict) -> dict:
    """Mean predicted and measured gain (m) per decile of predicted gain (equal counts), and ρ over them."""
    order = np.argsort(predicted, kind="stable")
    groups = [g for g in np.array_split(order, DECILES) if g.size]
    rows = [{"cells": int(g.size), "predicted_m": float(predicted[g].mean()),
             **{f"measured_{f}_m": float(measured[f][g].mean()) for f in FRAMES}} for g in groups]
    rho = {f: spearman([r["predicted_m"] for r in rows], [r[f"measured_{f}_m"] for r in rows]) for f in FRAMES}
    return {"deciles": rows, "spearman_rho": rho}


def tier_summary(tiles: list[dict]) -> dict:
    """Pooled deciles of a tier and each tile's own deciles, ρ and Abs. MAE."""
    pred = np.concatenate([t["predicted"] for t in tiles])
    meas = {f: np.concatenate([t["measured"][f] for t in tiles]) for f in FRAMES}
    per_tile = []
    for t in tiles:
        own = deciles(t["predicted"], t["measured"])
        per_tile.append({"tile": t["tile"], "cells": int(t["predicted"].size), "spearman_rho": own["spearman_rho"],
                         "mean_predicted_m": float(t["predicted"].mean()),
                         **{f"mean_measured_{f}_m": float(t["measured"][f].mean()) for f in FRAMES},
                         "abs_mae_m_n_views": t["abs_mae_m"][0], "abs_mae_m_n_plus_1_views": t["abs_mae_m"][1],
                         "seconds": t["seconds"]})
    return {"tiles": len(tiles), "cells": int(pred.size), "mean_predicted_m": float(pred.mean()),
            **{f"mean_measured_{f}_m": float(meas[f].mean()) for f in FRAMES}, **deciles(pred, meas),
            "per_tile": per_tile}


def draw(results: dict, path: Path) -> None:
    """Mean measured against mean predicted gain per decile, one line per tier, both frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), sharex=True, sharey=True)
    top = max([r["predicted_m"] for t in results["tiers"].values() for r in t["deciles"]] + [1e-3])
    for ax, frame in zip(axes, FRAMES):
        for tier, t in results["tiers"].items():
            x = [r["predicted_m"] for r in t["deciles"]]
            y = [r[f"measured_{frame}_m"] for r in t["deciles"]]
            rho = t["spearman_rho"][frame]
            ax.plot(x, y, "o-", label=f"{tier} (ρ = {rho:.2f})" if rho is not None else tier)
        ax.plot([0, top], [0, top], "k-", lw=0.8, label="y = x")
        ax.plot([0, top], [0, GAUSSIAN_ABS * top], "k--", lw=0.8, label="y = 0.8 x (Gaussian E|e| = 0.8 σ)")
        ax.axhline(0, color="grey", lw=0.5)
        ax.set_title(f"{frame} frame")
        ax.set_xlabel("predicted σ reduction, decile mean (m)")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("measured |e_N| − |e_N+1|, decile mean (m)")
    n = results["config"]["views"]
    fig.suptitle(f"Would another view help? {n} → {n + 1} views, held-out tiles, k = 0")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(results: dict) -> str:
    """The summary table and each tier's decile table, for BENCHMARKS.md."""
    cfg = results["config"]
    fmt = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    lines = [f"Next-view gain, {cfg['views']} → {cfg['views'] + 1} views, seeds {cfg['seeds']}, {cfg['size']} px, "
             f"model {cfg['model'] or 'embedded default'}, k = 0 (predicted: σ reduction; measured: |e| reduction)", "",
             "| Tier | Tiles | Cells | Mean predicted (m) | Mean measured, aligned (m) | Mean measured, abs. (m) | "
             "ρ deciles, aligned | ρ deciles, abs. | median ρ per tile, aligned |",
             "|---|---|---|---|---|---|---|---|---|"]
    for tier, t in results["tiers"].items():
        per = [p["spearman_rho"]["aligned"] for p in t["per_tile"] if p["spearman_rho"]["aligned"] is not None]
        lines.append(f"| {tier} | {t['tiles']} | {t['cells']} | {t['mean_predicted_m']:.3f} | "
                     f"{t['mean_measured_aligned_m']:.3f} | {t['mean_measured_absolute_m']:.3f} | "
                     f"{fmt(t['spearman_rho']['aligned'])} | {fmt(t['spearman_rho']['absolute'])} | "
                     f"{fmt(float(np.median(per)) if per else None)} |")
    for tier, t in results["tiers"].items():
        lines += ["", f"{tier}, per decile of predicted gain:", "",
                  "| Decile | Cells | Predicted (m) | Measured, aligned (m) | Measured, abs. (m) |", "|---|---|---|---|---|"]
        lines += [f"| {i + 1} | {r['cells']} | {r['predicted_m']:.3f} | {r['measured_aligned_m']:.3f} | "
                  f"{r['measured_absolute_m']:.3f} |" for i, r in enumerate(t["deciles"])]
    return "\n".join(lines)


def main(argv=None) -> dict:
    args = parse_args(argv)
    seeds = seed_range(args.seeds, held_out=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    results = {"config": {"tiers": args.tiers, "seeds": args.seeds, "views": args.views, "size": args.size,
                          "model": args.model, "device": args.device, "machine": platform.node()}, "tiers": {}}
    for tier in args.tiers:
        tiles = []
        for seed in seeds:
            tiles.append(tile_cells(out, tier, seed, args))
            print(f"{tiles[-1]['tile']}: {tiles[-1]['predicted'].size} cells, {tiles[-1]['seconds']} s", flush=True)
        results["tiers"][tier] = tier_summary(tiles)
    results["seconds"] = round(time.monotonic() - t0, 1)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    draw(results, out / "next_view.png")
    print(markdown(results))
    print(f"\n{results['seconds']} s; {out / 'results.json'}, {out / 'next_view.png'}")
    return results


if __name__ == "__main__":
    main()
