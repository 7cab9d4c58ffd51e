"""Errors by terrain-slope bin and land-cover group of the held-out tiles of ``georay evaluate`` (issue 15).

Reads the output folder of ``georay evaluate`` (``tiles/<tier>_<seed>/truth_eval.tif`` and
``truth_classes.tif``, ``rec/<tier>_<seed>/<method slug>/dsm.tif``), scores every k = 0 DSM of the
chosen methods with the project's scorer and the tile's land-cover classes
(:func:`georay.evaluation.score.score_files`, as ``georay score --classes``: the class raster is
resampled nearest-neighbour onto the DSM's grid, its convention read from its
``GEORAY_CLASS_CONVENTION`` tag), and writes

- ``stratified.json``: per tile and method the scorer's ``strata`` block (both frames, every
  field metric), and per tier the pooled strata and the paired differences;
- ``stratified.md`` (also printed): per tier one table by slope bin and one by land-cover group.

Pooling. A stratum's figure over the tiles is the mean of the tiles' figures weighted by the
stratum's scored cells in each tile (``n_eval`` of that frame), hence the MAE of all its cells
pooled; the NMAD is pooled the same way (a weighted mean of per-tile NMADs, not the NMAD of the
pooled cells; none for ``all``). The cells share is Σ |Ω_val(s)| / Σ |Ω_val| over the tiles. The row ``all`` pools
every cell the stratification places (slope defined, or class labelled).

Paired difference (first method − second, GeoRay − plane sweep by default): per stratum, the
mean over the tiles where both methods have at least :data:`MIN_PAIRED_CELLS` scored cells of the
stratum of the per-tile MAE difference, with the 95 % tile-bootstrap interval of
:func:`georay.evaluation.summary.bootstrap_mean`.

    .venv/bin/python benchmarks/stratified_tables.py --eval runs/eval --tiers L1 L2 L3 \
        --methods "GeoRay" "plane sweep (classical)" [--out runs/eval/stratified]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from georay.evaluation.benchmark import method_slug
from georay.evaluation.json_number import json_number
from georay.evaluation.summary import bootstrap_mean
from georay.io import write_text

MIN_PAIRED_CELLS = 50
KINDS = {"slope": "terrain slope (°)", "cover": "land cover"}
FRAMES = ("abs", "aln")
ALL = "all"


def log(message: str) -> None:
    """A progress or skip line, on stderr (stdout carries the markdown)."""
    print(message, file=sys.stderr, flush=True)


def tile_folders(out: Path, tier: str) -> list[Path]:
    """The tile folders ``tiles/<tier>_<seed>`` of a tier, by seed."""
    found = [p for p in (out / "tiles").glob(f"{tier}_*") if p.is_dir() and p.name[len(tier) + 1:].isdigit()]
    return sorted(found, key=lambda p: int(p.name[len(tier) + 1:]))


def score_tile(tile: Path, dsm: Path) -> dict:
    """The scorer's ``strata`` block of one k = 0 DSM against its tile's truth and classes, and its headline MAEs."""
    from georay.evaluation.score import score_files

    result, inputs, _ = score_files(dsm, tile / "truth_eval.tif", k=0, classes_path=tile / "truth_classes.tif",
                                    log=lambda m: log(f"  {tile.name}: {m}"))
    m = result.metrics
    return {"dsm": str(dsm), "omega_val": m["counts"]["omega_val"], "abs_mae_m": m["abs"]["mae_m"],
            "aln_mae_m": m["aln"]["mae_m"], "classes": inputs["classes"], "strata": m["strata"]}


def score_tier(out: Path, tier: str, methods: list[str], skipped: list[str]) -> dict:
    """``{tile name: {method: score_tile(...)}}`` over a tier's tiles; each thing missing is logged and skipped."""

    def skip(line: str) -> None:
        skipped.append(line)
        log(f"skipped {line}")

    tiles: dict = {}
    folders = tile_folders(out, tier)
    if not folders:
        skip(f"{tier}: no tile folder {out / 'tiles'}/{tier}_<seed>")
    for tile in folders:
        missing = [n for n in ("truth_eval.tif", "truth_classes.tif") if not (tile / n).is_file()]
        if missing:
            skip(f"{tile.name}: no {' or '.join(missing)}")
            continue
        for method in methods:
            dsm = out / "rec" / tile.name / method_slug(method) / "dsm.tif"
            if not dsm.is_file():
                skip(f"{tile.name} {method}: no k = 0 DSM {dsm}")
                continue
            log(f"scoring {tile.name} {method}")
            tiles.setdefault(tile.name, {})[method] = score_tile(tile, dsm)
    return tiles


def tile_strata(record: dict, kind: str) -> dict | None:
    """One tile's figures per stratum of ``kind`` plus :data:`ALL`: n_val, and per frame n, MAE, NMAD."""
    block = record["strata"].get(kind)
    if block is None:
        return None
    out = {}
    for name in block["abs"]:
        out[name] = {"n_val": block["abs"][name]["n_val"],
                     **{f: {key: block[f][name][key] for key in ("n", "mae_m", "nmad_m")} for f in FRAMES}}
    # NMADs do not combine across strata (a weighted mean of them is not the NMAD of all): none for ``all``
    out[ALL] = {"n_val": sum(s["n_val"] for s in out.values()),
                **{f: {**_combined([s[f] for s in out.values()]), "nmad_m": None} for f in FRAMES}}
    return out


def _combined(figures: list[dict]) -> dict:
    """Cell-weighted MAE and NMAD of several cell sets' ``{"n", "mae_m", "nmad_m"}`` (their total n)."""
    n = np.array([f["n"] for f in figures], float)
    out = {"n": int(n.sum())}
    for key in ("mae_m", "nmad_m"):
        v = np.array([np.nan if f[key] is None else f[key] for f in figures], float)
        ok = np.isfinite(v) & (n > 0)
        out[key] = json_number(np.average(v[ok], weights=n[ok])) if ok.any() else None
    return out


def pool(records: list[dict], kind: str) -> dict | None:
    """Strata of ``kind`` pooled over one method's tiles (module docstring): share, MAEs, NMADs, tiles, cells."""
    per_tile = [(r["omega_val"], s) for r in records if (s := tile_strata(r, kind)) is not None]
    if not per_tile:
        return None
    omega = sum(o for o, _ in per_tile)
    out = {}
    for name in per_tile[0][1]:
        cells = [s[name] for _, s in per_tile]
        n_val = sum(c["n_val"] for c in cells)
        frames = {f: _combined([c[f] for c in cells]) for f in FRAMES}
        out[name] = {"share_pct": json_number(100.0 * n_val / omega) if omega else None, "n_val": n_val,
                     "n_tiles": sum(c["n_val"] > 0 for c in cells), **frames}
    return out


def paired(tiles: dict, a: str, b: str, kind: str) -> dict:
    """Per stratum and frame, a − b of the MAE: mean over tiles both cover with ≥ MIN_PAIRED_CELLS, 95 % CI."""
    pairs = [(tile_strata(m[a], kind), tile_strata(m[b], kind)) for m in tiles.values() if a in m and b in m]
    pairs = [(sa, sb) for sa, sb in pairs if sa is not None and sb is not None]
    out: dict = {}
    for name in pairs[0][0] if pairs else ():
        out[name] = {}
        for f in FRAMES:
            d = [sa[name][f]["mae_m"] - sb[name][f]["mae_m"] for sa, sb in pairs
                 if min(sa[name][f]["n"], sb[name][f]["n"]) >= MIN_PAIRED_CELLS]
            mean, ci = bootstrap_mean(np.array(d, float))
            out[name][f] = {"mean_diff_m": mean, "ci95": ci, "n_tiles": len(d)}
    return out


def summarize_tier(tiles: dict, methods: list[str]) -> dict:
    """Pooled strata per method and kind, and the paired differences of the first two methods present."""
    present = [m for m in methods if any(m in t for t in tiles.values())]
    out = {"methods": present, "pooled": {}, "paired": None}
    for m in present:
        records = [t[m] for t in tiles.values() if m in t]
        out["pooled"][m] = {"n_tiles": len(records), **{kind: pool(records, kind) for kind in KINDS}}
    if len(present) >= 2:
        a, b = present[:2]
        out["paired"] = {"a": a, "b": b, "min_cells": MIN_PAIRED_CELLS,
                         **{kind: paired(tiles, a, b, kind) for kind in KINDS}}
    return out


def _num(v, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _diff_cell(d: dict) -> str:
    if d["mean_diff_m"] is None:
        return "–"
    lo, hi = d["ci95"]
    return f"{d['mean_diff_m']:+.2f} [{lo:+.2f}, {hi:+.2f}] ({d['n_tiles']})"


def render_table(summary: dict, kind: str) -> list[str]:
    """One markdown table: a row per stratum of ``kind`` (and ``all``), the methods' columns, the paired difference."""
    methods = summary["methods"]
    pooled = {m: summary["pooled"][m][kind] for m in methods}
    names = next((list(p) for p in pooled.values() if p), [])
    cols = ["cells %", "Abs. MAE m", "Aln. MAE m", "Aln. NMAD m", "tiles"]
    head = ["stratum"] + [f"{m}: {c}" for m in methods for c in cols]
    pair = summary["paired"]
    if pair:
        head += [f"Δ Abs. MAE m ({pair['a']} − {pair['b']})", "Δ Aln. MAE m"]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for name in names:
        cells = [name + ("°" if kind == "slope" and name != ALL else "")]
        for m in methods:
            s = (pooled[m] or {}).get(name)
            cells += ["–"] * len(cols) if s is None else [
                _num(s["share_pct"], 1), _num(s["abs"]["mae_m"]), _num(s["aln"]["mae_m"]), _num(s["aln"]["nmad_m"]),
                f"{s['n_tiles']}"]
        if pair:
            cells += [_diff_cell(pair[kind][name][f]) if name in pair[kind] else "–" for f in FRAMES]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def render_markdown(summaries: dict, skipped: list[str]) -> str:
    """``stratified.md``: per tier a table by slope bin and one by land-cover group, then what was skipped."""
    caption = ("Pooled over the tiles as cell-weighted means (each tile weighted by the stratum's scored cells in "
               "that frame; NMAD: the weighted mean of per-tile NMADs); cells % = the stratum's share of the "
               "reference-valid cells; tiles = tiles with the stratum. k = 0.")
    lines = []
    for tier, s in summaries.items():
        n_tiles = {m: s["pooled"][m]["n_tiles"] for m in s["methods"]}
        lines += [f"## {tier}", "", f"Tiles scored: {', '.join(f'{m} {n}' for m, n in n_tiles.items()) or 'none'}.",
                  caption]
        if s["paired"]:
            lines.append(f"Δ = {s['paired']['a']} − {s['paired']['b']}: mean of per-tile MAE differences over "
                         f"the tiles where both have ≥ {MIN_PAIRED_CELLS} scored cells of the stratum, 95 % "
                         "tile-bootstrap interval, (tiles).")
        for kind, title in KINDS.items():
            if not any(s["pooled"][m][kind] for m in s["methods"]):
                continue
            lines += ["", f"### {tier}: by {title}", ""] + render_table(s, kind)
        lines.append("")
    if skipped:
        lines += ["Skipped: " + "; ".join(skipped), ""]
    return "\n".join(lines)


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", required=True, type=Path, help="output folder of georay evaluate")
    ap.add_argument("--tiers", nargs="+", default=["L1", "L2", "L3"])
    ap.add_argument("--methods", nargs="+", default=["GeoRay", "plane sweep (classical)"],
                    help="method rows of georay evaluate; the paired difference is the first minus the second")
    ap.add_argument("--out", type=Path, help="folder for stratified.json and stratified.md (default EVAL/stratified)")
    args = ap.parse_args(argv)
    out = args.out or args.eval / "stratified"
    skipped: list[str] = []
    tiles = {tier: score_tier(args.eval, tier, args.methods, skipped) for tier in args.tiers}
    summaries = {tier: summarize_tier(t, args.methods) for tier, t in tiles.items()}
    md = render_markdown(summaries, skipped)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"eval": str(args.eval), "k": 0, "methods": args.methods, "min_paired_cells": MIN_PAIRED_CELLS,
           "pooling": "cell-weighted means over tiles (weights: the stratum's scored cells per frame)",
           "tiles": tiles, "summary": summaries, "skipped": skipped}
    write_text(out / "stratified.json", json.dumps(doc, indent=1))
    write_text(out / "stratified.md", md)
    print(md)
    return md


if __name__ == "__main__":
    main()
