"""The held-out evaluation table (``georay evaluate``): SatGauge-synth tiles, method rows, control budgets.

For every tier and held-out seed: make the tile (cached), reconstruct it with each method row of
the seed paper's ablation table, correct the datum with k = 0, 1, 10 ground control points taken
from the tile's truth DSM (well spread, on smooth ground: :func:`georay.evaluation.protocol.pick_control_points`,
applied by :func:`georay.evaluation.control.control_dsm`), and score against the truth DSM with the
project's own scorer (:mod:`georay.evaluation.score`). Tile means are unweighted, with
tile-bootstrap 95 % intervals and paired comparisons (``summarize_tiles``).

Layout of the output folder: ``tiles/<tier>_<seed>/`` (the synthetic tiles),
``rec/<tier>_<seed>/<method slug>/`` (DSM, σ, control points and corrected DSMs, each made once),
``results.json`` (every tile row and the summary) and ``results.md`` (the tables).
"""

from __future__ import annotations

import json
from pathlib import Path

from georay.io import write_text

#: method rows: name → (estimator, fusion, datum) of :class:`georay.reconstruct.pipeline.ReconstructJob`
METHODS = {
    "GeoRay": ("network", None, None),
    "mv-only": ("network", "mv-only", None),
    "mono-only": ("network", "mono-only", None),
    "fixed w=0.5": ("network", "fixed:0.5", None),
    "anchor-only datum": ("network", None, "anchor-only"),
    "no datum head": ("network", None, "none"),
    "plane sweep (classical)": ("sweep", None, None),
}
#: control budgets k: ground control points applied before scoring
BUDGETS = (0, 1, 10)

#: columns of the per-budget tables: headline key → heading
COLUMNS = [("abs_mae_m", "Abs. MAE (m)"), ("aln_mae_m", "Aln. MAE (m)"), ("reg", "Reg."),
           ("pag_c_2.5_pct", "PAG^c 2.5 (%)"), ("pag_c_7.5_pct", "PAG^c 7.5 (%)"), ("coverage_pct", "Cov. (%)"),
           ("rf_pct", "RF (%)"), ("edge_mae_m", "Edge MAE (m)"), ("cov68_pct", "IC68 (%)"), ("cov95_pct", "IC95 (%)"),
           ("cov68_relief_pct", "IC68 relief (%)"), ("cov95_relief_pct", "IC95 relief (%)"),
           ("nll", "NLL"), ("ause_m", "AUSE (m)")]
#: columns of the headline table
COMPACT = [("abs_mae_m", "Abs. MAE m"), ("aln_mae_m", "Aln. MAE m"), ("pag_c_2.5_pct", "PAG^c 2.5 %"),
           ("coverage_pct", "Cov. %"), ("rf_pct", "RF %"), ("edge_mae_m", "Edge MAE m"),
           ("cov68_pct", "IC68/95 abs %"), ("cov68_relief_pct", "IC68/95 relief %"), ("ause_m", "AUSE m")]


def method_slug(name: str) -> str:
    """The folder name of a method row (``plane sweep (classical)`` → ``plane_sweep_classical``)."""
    return name.replace(" ", "_").replace("=", "").replace("(", "").replace(")", "")


def evaluate_held_out(out, tiers, seeds: str, size: int, methods, model: str, device: str = "auto",
                      log=print, progress=None) -> list[dict]:
    """Every tile row: one per (tier, seed, method, k), its headline numbers or an ``error``.

    Args:
        out: the output folder (tiles and reconstructions are cached there).
        tiers: tier names; seeds: ``A-B`` text of held-out seeds; size: tile size in px.
        methods: names of :data:`METHODS` rows; model: the model file; device: torch device or ``auto``.
        log: called with one line per method and tile.
        progress: called with (fraction done, stage) before each method and tile.

    Raises:
        BadInput: a malformed seed range, or one reaching below the held-out line.
    """
    import time

    from georay.evaluation.protocol import synthetic_tile
    from georay.synth.tiers import seed_range

    seed_list = seed_range(seeds, held_out=True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    t0 = time.monotonic()
    n_steps, done = len(tiers) * len(seed_list) * len(methods), 0
    for tier in tiers:
        for seed in seed_list:
            truth = synthetic_tile(out / "tiles" / f"{tier}_{seed}", tier, seed, size)
            for name in methods:
                if progress is not None:
                    progress(done / n_steps, f"{tier} {seed} {name}")
                new = _method_rows(out, tier, seed, name, truth, model, device, log)
                rows += new
                done += 1
                k0 = new[0]
                if "error" not in k0:
                    log(f"{tier} {seed} {name}: k0 abs {k0.get('abs_mae_m')}, aln {k0.get('aln_mae_m')}  "
                        f"({time.monotonic() - t0:.0f} s)")
    return rows


def _method_rows(out: Path, tier: str, seed: int, name: str, truth: Path, model, device, log) -> list[dict]:
    """The rows of one method on one tile: k = 0, 1, 10, or the reason it failed."""
    from georay.errors import BadInput
    from georay.evaluation.control import control_dsm
    from georay.evaluation.protocol import pick_control_points, reconstruct_once, write_points_csv
    from georay.evaluation.score import headline, score_files

    estimator, fusion, datum = METHODS[name]
    tile, rec = out / "tiles" / f"{tier}_{seed}", out / "rec" / f"{tier}_{seed}" / method_slug(name)
    label = {"tier": tier, "seed": seed, "method": name}
    try:
        dsm, sig, info = reconstruct_once(tile, rec, model=model, device=device, fusion=fusion, datum=datum,
                                          estimator=estimator)
    except Exception as exc:  # a failed tile is a result: record it, go on
        log(f"{tier} {seed} {name}: FAILED {exc}")
        return [{**label, "k": 0, "error": str(exc)}]
    if info is not None:
        write_text(rec / "reconstruct.json", json.dumps(info, indent=1))
    rows = []
    for k in BUDGETS:
        scored = dsm
        if k:
            points, crs = pick_control_points(truth, k, seed * 31 + k)
            gcps = write_points_csv(points, rec / f"gcps_k{k}.csv")
            scored = rec / f"dsm_k{k}.tif"
            try:
                control_dsm(dsm, gcps, "height_m", scored, mode="auto", gcps_crs=crs)
            except BadInput as exc:  # e.g. the one control point fell on a hole of the DSM
                rows.append({**label, "k": k, "error": str(exc)})
                log(f"{tier} {seed} {name} k={k}: control failed: {exc}")
                continue
        result, _, _ = score_files(scored, truth, sigma_path=sig, k=k)
        rows.append({**label, "k": k, **headline(result.metrics)})
    return rows


def summarize(rows: list[dict], tiers) -> dict:
    """``{"<tier>/k=<k>": summarize_tiles(...)}`` over the rows that scored (tiles named ``<tier>_<seed>``)."""
    from georay.evaluation.summary import summarize_tiles

    summary = {}
    for tier in tiers:
        for k in BUDGETS:
            sel = [{key: v for key, v in dict(r, tile=f"{r['tier']}_{r['seed']}").items()
                    if key not in ("tier", "seed")}
                   for r in rows if r["tier"] == tier and r["k"] == k and "error" not in r]
            if sel:
                summary[f"{tier}/k={k}"] = summarize_tiles(sel)
    return summary


def write_results(out, rows: list[dict], summary: dict, model: str, seeds: str, size: int) -> str:
    """Write ``results.json`` and ``results.md`` into ``out``; returns the markdown."""
    out = Path(out)
    write_text(out / "results.json", json.dumps({"rows": rows, "summary": summary, "model": model,
                                                  "seeds": seeds, "size": size}, indent=1))
    md = render_markdown(summary, seeds, size, model, rows)
    write_text(out / "results.md", md)
    return md


def rerender(out) -> str:
    """Rewrite ``out/results.md`` from ``out/results.json`` (after a change of the tables' layout)."""
    saved = json.loads((Path(out) / "results.json").read_text())
    md = render_markdown(saved["summary"], saved["seeds"], saved["size"], saved["model"], saved["rows"])
    write_text(Path(out) / "results.md", md)
    return md


def _compact_cells(means: dict) -> list[str]:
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
    return cells


def render_compact(summary: dict) -> str:
    """One table, a row per tier, method and k: the headline figures (bootstrap CIs on the MAEs)."""
    lines = ["| tier | method | k | n | " + " | ".join(n for _, n in COMPACT) + " |", "|---" * (4 + len(COMPACT)) + "|"]
    for key, s in summary.items():
        tier, k = key.split("/k=")
        for method, m in s["methods"].items():
            lines.append(f"| {tier} | {method} | {k} | {m['n_tiles']} | " + " | ".join(_compact_cells(m["means"])) + " |")
    return "\n".join(lines) + "\n"


def _full_cells(means: dict) -> list[str]:
    cells = []
    for col, _ in COLUMNS:
        v = means.get(col, {})
        mean, ci = v.get("mean"), v.get("ci95", [None, None])
        cells.append("–" if mean is None else f"{mean:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"
                     if ci and ci[0] is not None else f"{mean:.2f}")
    return cells


def render_markdown(summary: dict, seeds: str, size: int, model: str, rows: list[dict]) -> str:
    """``results.md``: the headline table, one full table per tier and budget, the failed rows."""
    lines = [f"Held-out SatGauge-synth, seeds {seeds}, {size} px tiles, 3 views; model `{Path(model).name}`.",
             "Tile means (95 % bootstrap interval over tiles).", "", "### Headline", "", render_compact(summary)]
    for key, s in summary.items():
        lines += [f"### {key}", "", "| method | n | " + " | ".join(c[1] for c in COLUMNS) + " |",
                  "|---|---|" + "---|" * len(COLUMNS)]
        for method, m in s["methods"].items():
            lines.append(f"| {method} | {m['n_tiles']} | " + " | ".join(_full_cells(m["means"])) + " |")
        lines.append("")
    failed = [r for r in rows if "error" in r]
    if failed:
        lines.append(f"{len(failed)} tile rows failed (reconstruction, or control at that k): " + "; ".join(
            f"{r['tier']}_{r['seed']} {r['method']}: {r['error'][:80]}" for r in failed))
    return "\n".join(lines) + "\n"
