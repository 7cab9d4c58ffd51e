"""Held-out evaluation of a GeoRay model on SatGauge-synth (seeds ≥ 9000 only).

For every tier and held-out seed: make the tile (cached), reconstruct it with each method row
of the seed's ablation table, correct the datum with k = 0, 1, 10 ground control points taken
from the tile's truth DSM (well spread, on smooth ground, through ``georay.evaluation.control``), and score
against the truth DSM with the project's own scorer (``georay.evaluation.score``). Tile means are
unweighted, with tile-bootstrap 95 % intervals and paired comparisons (``summarize_tiles``).

    .venv/bin/python scripts/evaluate.py --model resources/models/georay_default.safetensors \\
        --tiers L1 L2 L3 --seeds 9000-9009 --out runs/eval

Writes ``results.json`` (every tile row and summary) and ``results.md`` (the tables).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: method rows: name → (estimator, fusion, datum)
METHODS = {
    "GeoRay": ("network", None, None),
    "mv-only": ("network", "mv-only", None),
    "mono-only": ("network", "mono-only", None),
    "fixed w=0.5": ("network", "fixed:0.5", None),
    "anchor-only datum": ("network", None, "anchor-only"),
    "no datum head": ("network", None, "none"),
    "plane sweep (classical)": ("sweep", None, None),
}
BUDGETS = (0, 1, 10)
def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "resources" / "models" / "georay_default.safetensors"))
    ap.add_argument("--tiers", nargs="+", default=["L1", "L2", "L3"])
    ap.add_argument("--seeds", default="9000-9009")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), help="subset of the method rows")
    ap.add_argument("--out", default=str(ROOT / "runs" / "eval"))
    ap.add_argument("--device", default="auto")
    ap.add_argument("--render-only", action="store_true", help="only rewrite OUT/results.md from OUT/results.json")
    args = ap.parse_args()
    if args.render_only:
        saved = json.loads((Path(args.out) / "results.json").read_text())
        args.seeds, args.size, args.model = saved["seeds"], saved["size"], saved["model"]
        md = render_markdown(saved["summary"], args, saved["rows"])
        (Path(args.out) / "results.md").write_text(md)
        print(md)
        return

    from georay.errors import BadInput
    from georay.evaluation.control import control_dsm
    from georay.evaluation.protocol import (
        pick_control_points,
        reconstruct_once,
        seed_range,
        synthetic_tile,
        write_points_csv,
    )
    from georay.evaluation.score import headline, score_files, summarize_tiles

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        seeds = seed_range(args.seeds, held_out=True)
    except BadInput as exc:
        sys.exit(str(exc))
    rows = []
    t0 = time.monotonic()
    for tier in args.tiers:
        for seed in seeds:
            tile = out / "tiles" / f"{tier}_{seed}"
            truth = synthetic_tile(tile, tier, seed, args.size)
            for name in args.methods:
                estimator, fusion, datum = METHODS[name]
                slug = name.replace(" ", "_").replace("=", "").replace("(", "").replace(")", "")
                rec = out / "rec" / f"{tier}_{seed}" / slug
                try:
                    dsm, sig, info = reconstruct_once(tile, rec, model=args.model, device=args.device, fusion=fusion,
                                                      datum=datum, estimator=estimator)
                except Exception as exc:  # a failed tile is a result: record it, go on
                    rows.append({"tier": tier, "seed": seed, "method": name, "k": 0, "error": str(exc)})
                    print(f"{tier} {seed} {name}: FAILED {exc}", flush=True)
                    continue
                if info is not None:
                    (rec / "reconstruct.json").write_text(json.dumps(info, indent=1))
                for k in BUDGETS:
                    scored = dsm
                    if k:
                        points, crs = pick_control_points(truth, k, seed * 31 + k)
                        gcps = write_points_csv(points, rec / f"gcps_k{k}.csv")
                        scored = rec / f"dsm_k{k}.tif"
                        try:
                            control_dsm(dsm, gcps, "height_m", scored, mode="auto", gcps_crs=crs)
                        except BadInput as exc:  # e.g. the one control point fell on a hole of the DSM
                            rows.append({"tier": tier, "seed": seed, "method": name, "k": k, "error": str(exc)})
                            print(f"{tier} {seed} {name} k={k}: control failed: {exc}", flush=True)
                            continue
                    result, _, _ = score_files(scored, truth, sigma_path=sig, k=k)
                    row = {"tier": tier, "seed": seed, "method": name, "k": k, **headline(result.metrics)}
                    rows.append(row)
                print(f"{tier} {seed} {name}: k0 abs {rows[-3].get('abs_mae_m')}, k1 abs "
                      f"{rows[-2].get('abs_mae_m')}, aln {rows[-3].get('aln_mae_m')}  "
                      f"({time.monotonic() - t0:.0f} s)", flush=True)

    summary = {}
    for tier in args.tiers:
        for k in BUDGETS:
            sel = [{key: v for key, v in dict(r, tile=f"{r['tier']}_{r['seed']}").items()
                    if key not in ("tier", "seed")}
                   for r in rows if r["tier"] == tier and r["k"] == k and "error" not in r]
            if sel:
                summary[f"{tier}/k={k}"] = summarize_tiles(sel)
    (out / "results.json").write_text(json.dumps({"rows": rows, "summary": summary, "model": args.model,
                                                  "seeds": args.seeds, "size": args.size}, indent=1))
    md = render_markdown(summary, args, rows)
    (out / "results.md").write_text(md)
    print(md)


COLUMNS = [("abs_mae_m", "Abs. MAE (m)"), ("aln_mae_m", "Aln. MAE (m)"), ("reg", "Reg."),
           ("pag_c_2.5_pct", "PAG^c 2.5 (%)"), ("pag_c_7.5_pct", "PAG^c 7.5 (%)"), ("coverage_pct", "Cov. (%)"),
           ("rf_pct", "RF (%)"), ("edge_mae_m", "Edge MAE (m)"), ("cov68_pct", "IC68 (%)"), ("cov95_pct", "IC95 (%)"),
           ("cov68_relief_pct", "IC68 relief (%)"), ("cov95_relief_pct", "IC95 relief (%)"),
           ("nll", "NLL"), ("ause_m", "AUSE (m)")]


COMPACT = [("abs_mae_m", "Abs. MAE m"), ("aln_mae_m", "Aln. MAE m"), ("pag_c_2.5_pct", "PAG^c 2.5 %"),
           ("coverage_pct", "Cov. %"), ("rf_pct", "RF %"), ("edge_mae_m", "Edge MAE m"),
           ("cov68_pct", "IC68/95 abs %"), ("cov68_relief_pct", "IC68/95 relief %"), ("ause_m", "AUSE m")]


def render_compact(summary: dict) -> str:
    """One table, a row per tier, method and k: the headline figures (bootstrap CIs on the MAEs)."""
    lines = ["| tier | method | k | n | " + " | ".join(n for _, n in COMPACT) + " |", "|---" * (4 + len(COMPACT)) + "|"]
    for key, s in summary.items():
        tier, k = key.split("/k=")
        for method, m in s["methods"].items():
            means = m["means"]
            val = {col: means.get(col, {}).get("mean") for col in means}.get
            cells = []
            for col, _ in COMPACT:
                v = val(col)
                if col in ("cov68_pct", "cov68_relief_pct"):
                    hi = val(col.replace("68", "95"))
                    cells.append("–" if v is None or hi is None else f"{v:.0f} / {hi:.0f}")
                elif v is None:
                    cells.append("–")
                elif col in ("abs_mae_m", "aln_mae_m") and means[col].get("ci95", [None])[0] is not None:
                    lo, hi = means[col]["ci95"]
                    cells.append(f"{v:.2f} [{lo:.2f}, {hi:.2f}]")
                else:
                    cells.append(f"{v:.2f}" if col.endswith("_m") else f"{v:.1f}")
            lines.append(f"| {tier} | {method} | {k} | {m['n_tiles']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render_markdown(summary: dict, args, rows) -> str:
    lines = [f"Held-out SatGauge-synth, seeds {args.seeds}, {args.size} px tiles, 3 views; model `{Path(args.model).name}`.",
             "Tile means (95 % bootstrap interval over tiles).", "", "### Headline", "", render_compact(summary)]
    for key, s in summary.items():
        lines += [f"### {key}", "", "| method | n | " + " | ".join(c[1] for c in COLUMNS) + " |",
                  "|---|---|" + "---|" * len(COLUMNS)]
        for method, m in s["methods"].items():
            cells = []
            for col, _ in COLUMNS:
                v = m["means"].get(col, {})
                mean, ci = v.get("mean"), v.get("ci95", [None, None])
                cells.append("–" if mean is None else f"{mean:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"
                             if ci and ci[0] is not None else f"{mean:.2f}")
            lines.append(f"| {method} | {m['n_tiles']} | " + " | ".join(cells) + " |")
        lines.append("")
    failed = [r for r in rows if "error" in r]
    if failed:
        lines.append(f"{len(failed)} tile rows failed (reconstruction, or control at that k): " + "; ".join(
            f"{r['tier']}_{r['seed']} {r['method']}: {r['error'][:80]}" for r in failed))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
