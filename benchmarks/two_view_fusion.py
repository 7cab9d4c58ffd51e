"""Fusion against mv-only with two views only, on held-out tiles (issue 16).

Per held-out tile of an evaluation folder (``E/tiles/<tier>_<seed>``, three views), reconstructs from
views 0 and 1 alone with the model's learned fusion and with ``--fusion mv-only``, scores both
against the tile's truth (k = 0) and prints the tile means of Abs. MAE with 95 % tile-bootstrap
intervals, the paired difference fusion − mv-only and, when the three-view row of the same
evaluation is there (``E/results.json``), the two-view / three-view ratio. Per stratum (issue 16's
weak strata), the tile means of Abs. MAE of both: the land-cover groups of the scorer (the tile's
``truth_classes.tif``) and the strip of cells the reference view sees and the other view does not
(near the tile edge: no pair there), each over the tiles with at least 100 such cells.
Reconstructions are kept in ``--out`` and reused.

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
            result = score_files(dsm, tile / "truth_eval.tif", sig, k=0, classes_path=tile / "truth_classes.tif")[0]
            row[mode] = headline(result.metrics)["abs_mae_m"]
            row[f"{mode} strata"] = strata_mae(result.metrics, dsm, tile)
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
    out["strata"] = strata_table(rows)
    for name, st in out["strata"].items():
        print(f"{name} ({st['tiles']} tiles): fusion {st['learned']:.3f} m, mv-only {st['mv-only']:.3f} m, "
              f"{st['change_pct']:+.1f} %")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(out, indent=1))
    return out


MIN_CELLS = 100  # a stratum counts on a tile with at least this many scored cells


def strata_mae(metrics: dict, dsm: Path, tile: Path) -> dict:
    """Abs. MAE (m) per land-cover group of the scorer and on the strip only the reference view sees."""
    out = {g: v["mae_m"] for g, v in metrics["strata"]["cover"]["abs"].items() if v["n_eval"] >= MIN_CELLS}
    err, seen = reference_only_strip(dsm, tile)
    if seen.sum() >= MIN_CELLS:
        out["seen by the reference alone"] = float(np.mean(err[seen]))
    return out


def reference_only_strip(dsm: Path, tile: Path) -> tuple[np.ndarray, np.ndarray]:
    """(|DSM − truth| on the DSM's grid, mask of the scored cells view 0 sees and view 1 does not)."""
    import rasterio
    from pyproj import Transformer

    from georay.camera.rpc_readers import load_rpc
    from georay.evaluation.reference import read_raster, warp_raster

    dem = read_raster(dsm, "DSM")  # the heights and the grid, read once
    truth, _ = warp_raster(tile / "truth_eval.tif", dem.grid)
    x, y = dem.grid.centres()
    lon, lat = Transformer.from_crs(dem.grid.crs, "EPSG:4326", always_xy=True).transform(x, y)
    z = np.where(np.isfinite(truth), truth, np.nanmedian(truth))
    seen = []
    for view in ("view_0.tif", "view_1.tif"):
        with rasterio.open(tile / view) as ds:
            width, height = ds.width, ds.height
        col, row = load_rpc(tile / view).project(lon, lat, z)
        seen.append((col >= 0) & (col < width) & (row >= 0) & (row < height))
    err = np.abs(dem.data - truth)
    return err, np.isfinite(err) & seen[0] & ~seen[1]


def strata_table(rows: list[dict]) -> dict:
    """Per stratum: tiles, tile-mean Abs. MAE of fusion and mv-only over the tiles having it, change %."""
    names = dict.fromkeys(k for r in rows for k in r["learned strata"])
    out = {}
    for name in names:
        pairs = [(r["learned strata"][name], r["mv-only strata"][name]) for r in rows
                 if name in r["learned strata"] and name in r["mv-only strata"]]
        fused, mv = float(np.mean([a for a, _ in pairs])), float(np.mean([b for _, b in pairs]))
        out[name] = {"tiles": len(pairs), "learned": fused, "mv-only": mv, "change_pct": 100 * (fused / mv - 1)}
    return out


if __name__ == "__main__":
    main()
