"""Choosing γ of the σ a refinement cannot reach (``cascade.reach_sigma_factor``) on validation tiles (issues 15, 16).

``collect`` reconstructs each tile with the model, keeping per window every cascade stage's σ_mv
and multi-view mask on its own grid, each stage's hypothesis step, the fused σ before the reach
term, the fusion weight and the error against the tile's first-surface truth of view 0
(``truth_view_0.tif``); one ``.npz`` per window in ``--out``. ``choose`` then applies, for every γ
asked, the cascade's own rule (:func:`georay.model.cascade.unreached_after` stage by stage, then
:func:`georay.model.cascade.with_unreached`), fits a scale and a floor at the two headline levels
(:func:`georay.evaluation.calibration.fit_calibration` without its pointing term, 4 000 sampled
pixels a tile: how ``georay calibrate`` fitted when γ was chosen),
and prints per tier the coverage at 68.3 / 95 %, the worst tier's distance from nominal (the
criterion: smallest wins), the share of cells with |e| > 10 m that σ flags (σ ≥ |e|/3) and the
median σ. Validation seeds only (below 9000): the tiles' seeds are refused otherwise.

    .venv/bin/python benchmarks/reach_sigma.py collect --out runs/reach --tiles runs/val_cmp/L{1,2,3,4,5}_800{0,1,2,3}
    .venv/bin/python benchmarks/reach_sigma.py choose --out runs/reach --gammas 0 1.5 2 2.5 3 4
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from georay.model.cascade import unreached_after, with_unreached
from georay.synth.tiers import HELD_OUT_SEED


def collect(out: Path, tiles: list[Path]) -> None:
    """Reconstruct each tile, saving every window's stage σs and errors (the model's σ before the reach term)."""
    import rasterio

    from georay.progress import Reporter
    from georay.reconstruct import estimators
    from georay.reconstruct.pipeline import ReconstructJob, reconstruct

    out.mkdir(parents=True, exist_ok=True)
    state = {}
    plain = estimators.NetworkEstimator.__call__

    def call(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket, next_view=False):
        stages, run_stage = [], self.model.run_stage

        def record(*a, **k):
            o = run_stage(*a, **k)
            stages.append((o, k.get("ray_step_m")))
            return o

        seen, infer = [], self.model.infer

        def once(*a, **k):  # the estimator's own call below reuses this window's inference
            if not seen:
                seen.append(infer(*a, **k))
            return seen[0]

        self.model.run_stage, self.model.infer = record, once
        try:
            plain_out = plain(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket, next_view)
        finally:
            del self.model.run_stage, self.model.infer
        o = seen[0]
        truth = state["truth"]
        r = np.clip(np.round(o["rows"]).astype(int), 0, truth.shape[0] - 1)
        c = np.clip(np.round(o["cols"]).astype(int), 0, truth.shape[1] - 1)
        sigma = np.sqrt(np.maximum(o["sigma_m"].astype(float) ** 2 - o["sigma_unreached_m"].astype(float) ** 2, 0))
        d = {"e": o["height_m"] - truth[r, c], "sigma": sigma, "valid": o["valid"], "w": o["fusion_weight"],
             "steps": np.array([np.nan if s is None else s for _, s in stages]), "K": self.model.num_hypotheses}
        for j, (st, _) in enumerate(stages):
            d[f"smv{j}"], d[f"mv{j}"] = st["sigma_mv_m"], st["valid"]
        np.savez_compressed(out / f"{state['name']}_{ref_window[0]}_{ref_window[1]}.npz", **d)
        return plain_out

    estimators.NetworkEstimator.__call__ = call
    for tile in tiles:
        seed = json.loads((tile / "scene.json").read_text())["seed"]
        if seed >= HELD_OUT_SEED:
            raise SystemExit(f"{tile}: seed {seed} is held out; choose γ on validation tiles only")
        if list(out.glob(f"{tile.name}_*.npz")):
            continue
        with rasterio.open(tile / "truth_view_0.tif") as ds:
            state["truth"] = ds.read(1).astype(float)
        state["name"] = tile.name
        views = sorted(str(p) for p in tile.glob("view_*.tif"))
        reconstruct(ReconstructJob(images=views, out_dsm=str(out / f"{tile.name}_dsm.tif"),
                                   out_sigma=str(out / f"{tile.name}_sigma.tif"), calibrate_sigma=False,
                                   workers=1),  # one window at a time: the hooks above are the model's
                    Reporter("quiet"))
        print(tile.name, flush=True)


def sigma_with_reach(window: dict, gamma: float) -> np.ndarray:
    """The window's σ with the reach term for γ: the cascade's rule on the saved stages."""
    sigma, k, steps, unreached = window["sigma"], int(window["K"]), window["steps"], None
    for j in range(1, len(steps)):
        prev = {"sigma_mv_m": window[f"smv{j - 1}"], "valid": window[f"mv{j - 1}"]}
        unreached = unreached_after(prev, unreached, window[f"smv{j}"].shape, gamma, 0.5 * k * steps[j])
    return with_unreached(sigma.astype(np.float64), window["w"], unreached)[0]


def read_windows(out: Path) -> dict[str, list[dict]]:
    """The saved windows of ``collect``, by tile name (read once for every γ)."""
    windows = defaultdict(list)
    for f in sorted(glob.glob(str(out / "*_*_*.npz"))):
        windows[Path(f).name.rsplit("_", 2)[0]].append(dict(np.load(f)))
    return dict(sorted(windows.items()))


def tile_samples(windows: dict[str, list[dict]], gamma: float, samples: int = 4000):
    """Per tile: (name, sampled errors, sampled σ, all errors, all σ) over its windows' valid pixels."""
    rng = np.random.default_rng(0)
    for name, ws in windows.items():
        e = np.concatenate([w["e"][w["valid"]] for w in ws])
        s = np.concatenate([sigma_with_reach(w, gamma)[w["valid"]] for w in ws])
        idx = rng.choice(e.size, min(samples, e.size), replace=False)
        yield name, e[idx], s[idx], e, s


def choose(out: Path, gammas: list[float]) -> list[dict]:
    """One row per γ: calibration, per-tier coverage, the worst tier's distance, flagged share, median σ."""
    from georay.evaluation.calibration import coverage_by_group, fit_calibration

    rows, windows = [], read_windows(out)
    for gamma in gammas:
        tiles = list(tile_samples(windows, gamma))
        errors, sigmas = [t[1] for t in tiles], [t[2] for t in tiles]
        a, b, _ = fit_calibration(errors, sigmas, levels=(0.683, 0.95), min_scale=0.5)
        by_tier = coverage_by_group(errors, sigmas, [t[0].split("_")[0] for t in tiles], a, b)
        tiers, worst = dict(sorted(by_tier["groups"].items())), by_tier["worst_points"] / 100
        e = np.concatenate([t[3] for t in tiles])
        s = np.hypot(a * np.concatenate([t[4] for t in tiles]), b)
        big = np.abs(e) > 10.0
        rows.append({"gamma": gamma, "scale": a, "datum_m": b, "coverage": tiers, "worst_points": 100 * worst,
                     "flagged_pct": 100 * float(np.mean(s[big] >= np.abs(e[big]) / 3)) if big.any() else None,
                     "median_sigma_m": float(np.median(s))})
        cells = " ".join(f"{t} {100 * c['0.683']:.0f}/{100 * c['0.95']:.0f}" for t, c in tiers.items())
        flagged = "–" if rows[-1]["flagged_pct"] is None else f"{rows[-1]['flagged_pct']:.1f}"
        print(f"γ {gamma:g}: a {a:.2f} b {b:.2f} | {cells} | worst {100 * worst:.1f} points | "
              f"|e| > 10 m flagged {flagged} % | median σ {rows[-1]['median_sigma_m']:.2f} m", flush=True)
    best = min(rows, key=lambda r: r["worst_points"])
    print(f"chosen: γ = {best['gamma']:g} (smallest worst-tier distance from nominal)")
    (out / "choice.json").write_text(json.dumps({"rows": rows, "chosen": best["gamma"]}, indent=1))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    co = sub.add_parser("collect", help="reconstruct validation tiles, saving every window's stage σs")
    co.add_argument("--out", required=True, type=Path)
    co.add_argument("--tiles", nargs="+", required=True, type=Path, help="tile folders (seeds below 9000)")
    ch = sub.add_parser("choose", help="apply each γ, calibrate, and print the table")
    ch.add_argument("--out", required=True, type=Path)
    ch.add_argument("--gammas", nargs="+", type=float, default=[0.0, 1.5, 2.0, 2.5, 3.0, 4.0])
    args = ap.parse_args(argv)
    if args.command == "collect":
        collect(args.out, args.tiles)
    else:
        choose(args.out, args.gammas)


if __name__ == "__main__":
    sys.exit(main())
