"""Regional blunders of the held-out tiles of ``georay evaluate``, and whether σ flags them (issue 16).

Scores every k = 0 DSM (with its σ) of the chosen methods in a ``georay evaluate`` output folder
(``tiles/<tier>_<seed>/truth_eval.tif``, ``rec/<tier>_<seed>/<method slug>/{dsm,sigma}.tif``) with
the project's scorer and reads its ``blunders`` block (:mod:`georay.evaluation.blunders`): regions
of at least 100 cells with error > 10 m, and those where σ is under a third of the error (unflagged).
The issue's target: no unflagged region on held-out L1 / L2.

Writes ``blunders.json`` and ``blunders.md`` (also printed) in ``--out`` (default EVAL/blunders):

    .venv/bin/python benchmarks/blunder_regions.py --eval runs/eval --tiers L1 L2 \
        --methods "GeoRay" "plane sweep (classical)"
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stratified_tables import tile_folders

from georay.evaluation.benchmark import method_slug
from georay.io import write_text


def score_blunders(tile: Path, rec: Path) -> dict:
    """The scorer's ``blunders`` block of one k = 0 DSM and σ against its tile's truth, with the cell size."""
    from georay.evaluation.score import score_files

    sigma = rec / "sigma.tif"
    result, inputs, grid = score_files(rec / "dsm.tif", tile / "truth_eval.tif", sigma if sigma.is_file() else None,
                                       k=0, log=lambda m: print(f"  {tile.name}: {m}", file=sys.stderr))
    return {"cell_m": abs(float(grid.transform.a)), "abs_mae_m": result.metrics["abs"]["mae_m"],
            **result.metrics["blunders"]}


def render(rows: list[dict]) -> str:
    """A markdown table: per tier and method the tiles, regions, unflagged regions, their cells, the worst tiles."""
    lines = ["| tier | method | tiles | regions (> 10 m, ≥ 100 cells) | cells in them | unflagged regions | "
             "unflagged cells | tiles with an unflagged region |", "|---|---|---|---|---|---|---|---|"]
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["tier"], r["method"]), []).append(r)
    for (tier, method), rs in groups.items():
        bad = [f"{r['tile']} ({r['unflagged_regions']}: {r['unflagged_cells']} cells)" for r in rs if r["unflagged_regions"]]
        lines.append(f"| {tier} | {method} | {len(rs)} | {sum(r['regions'] for r in rs)} | "
                     f"{sum(r['region_cells'] for r in rs)} | {sum(r['unflagged_regions'] for r in rs)} | "
                     f"{sum(r['unflagged_cells'] for r in rs)} | {', '.join(bad) or 'none'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", required=True, type=Path, help="output folder of georay evaluate")
    ap.add_argument("--tiers", nargs="+", default=["L1", "L2"])
    ap.add_argument("--methods", nargs="+", default=["GeoRay", "plane sweep (classical)"])
    ap.add_argument("--out", type=Path, help="folder for blunders.json and blunders.md (default EVAL/blunders)")
    args = ap.parse_args(argv)
    rows, skipped = [], []
    for tier in args.tiers:
        for tile in tile_folders(args.eval, tier):
            for method in args.methods:
                rec = args.eval / "rec" / tile.name / method_slug(method)
                if not (rec / "dsm.tif").is_file() or not (tile / "truth_eval.tif").is_file():
                    skipped.append(f"{tile.name} {method}")
                    continue
                rows.append({"tier": tier, "tile": tile.name, "method": method, **score_blunders(tile, rec)})
    md = render(rows) + (f"\nSkipped (no DSM or truth): {'; '.join(skipped)}\n" if skipped else "")
    out = args.out or args.eval / "blunders"
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "blunders.json", json.dumps({"eval": str(args.eval), "k": 0, "rows": rows, "skipped": skipped},
                                                 indent=1))
    write_text(out / "blunders.md", md)
    print(md)
    return md


if __name__ == "__main__":
    main()
