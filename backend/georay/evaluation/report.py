"""Self-contained HTML reports of :mod:`georay.evaluation.score` results, with matplotlib figures inline.

One file, no external resources: figures are base64 PNG ``<img>`` tags, styles are inline. Both
reports open with a plain-language summary (:func:`summary_sentences`), the date, the model and
the inputs, and end with a glossary. A single-DSM report then shows the metric table, the
field's figures in both frames, the alignment and its guard checks, the figures per slope bin and
land-cover class (:mod:`georay.evaluation.report_tables`), the error map, the error histogram, the sparsification curve and
the interval-coverage (reliability) plot; a tile report shows tile means with bootstrap
intervals, the paired comparisons and the per-tile rows.

The error colour scale is :func:`error_range_m`, the same rule as the QGIS plugin's error ramp
(``georay_qgis.styles.error_range_m``); ``georay score`` writes it into the error GeoTIFF as
:data:`ERROR_RANGE_TAG`.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import time

import numpy as np

from georay.evaluation.report_tables import coreg_table, field_table, strata_tables
from georay.evaluation.report_words import GLOSSARY, GUARD_CHECKS, metric, summary_sentences, tile_summary_sentences
from georay.evaluation.report_words import fmt_value as _fmt
from georay.io import write_text
from georay.progress import json_default

MAX_MAP_PX = 800
ERROR_RANGE_TAG = "GEORAY_ERROR_RANGE_M"
ERROR_FLOOR_M, ERROR_PERCENTILE = 1.0, 95.0
NICE_STEPS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222;max-width:1200px}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.fig{display:inline-block;margin:.4em;vertical-align:top}
.ok{color:#1a7f37}.bad{color:#b42318}pre{background:#f6f6f6;padding:.6em;overflow:auto;font-size:.85em}
.summary{background:#f4f8fb;border-left:4px solid #2166ac;padding:.4em 1em}.meta{color:#555}dt{font-weight:600}
"""


# (label, unit, key path in metrics)
METRIC_ROWS = [
    ("Abs. MAE", "m", ("abs", "mae_m")),
    ("Abs. RMSE", "m", ("abs", "rmse_m")),
    ("Abs. median error (bias)", "m", ("abs", "median_m")),
    ("Abs. NMAD", "m", ("abs", "nmad_m")),
    ("Aln. MAE", "m", ("aln", "mae_m")),
    ("Aln. RMSE", "m", ("aln", "rmse_m")),
    ("Reg. (alignment accepted)", "", ("reg",)),
    ("PAG^c 2.5 m (registered)", "%", ("pag_c_pct", "2.5")),
    ("PAG^c 7.5 m (registered)", "%", ("pag_c_pct", "7.5")),
    ("PAG^c 2.5 m (absolute)", "%", ("pag_c_abs_pct", "2.5")),
    ("PAG^c 7.5 m (absolute)", "%", ("pag_c_abs_pct", "7.5")),
    ("Coverage (of the pixels where the reference has a height)", "%", ("coverage_pct",)),
    ("Relief fidelity RF", "%", ("rf_pct",)),
    ("MAE on discontinuities (registered)", "m", ("edges", "edge_mae_m")),
    ("MAE on discontinuities (absolute)", "m", ("edges", "edge_mae_abs_m")),
    ("MAE off discontinuities (registered)", "m", ("edges", "smooth_mae_m")),
    ("Gaussian NLL (absolute)", "nats", ("uncertainty", "abs", "nll")),
    ("Gaussian NLL (relief)", "nats", ("uncertainty", "relief", "nll")),
    ("Interval coverage 68.3 % (absolute)", "%", ("uncertainty", "abs", "interval_coverage_pct", "0.683")),
    ("Interval coverage 95 % (absolute)", "%", ("uncertainty", "abs", "interval_coverage_pct", "0.95")),
    ("Interval coverage 68.3 % (relief)", "%", ("uncertainty", "relief", "interval_coverage_pct", "0.683")),
    ("Interval coverage 95 % (relief)", "%", ("uncertainty", "relief", "interval_coverage_pct", "0.95")),
    ("AUSE (absolute)", "m", ("uncertainty", "abs", "ause_m")),
    ("AUSE (relief)", "m", ("uncertainty", "relief", "ause_m")),
    ("Blunder regions (error > 10 m, at least 100 cells)", "", ("blunders", "regions")),
    ("Blunder regions σ leaves unflagged (σ < error / 3)", "", ("blunders", "unflagged_regions")),
]


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(b64: str, alt: str) -> str:
    return f'<div class="fig"><img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}"></div>'


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def error_range_m(error: np.ndarray) -> float:
    """Half-width of the symmetric error colour scale, metres: max(1 m, P95 |error|) rounded up to
    1, 1.5, 2, 2.5, 3, 4, 5, 6 or 8 × 10^k (NaN ignored). The QGIS error ramp uses the same rule."""
    e = np.abs(np.asarray(error, dtype=np.float64))
    e = e[np.isfinite(e)]
    bound = max(ERROR_FLOOR_M, float(np.percentile(e, ERROR_PERCENTILE)) if e.size else 0.0)
    decade = 10.0 ** math.floor(math.log10(bound))
    return next(step * decade for step in NICE_STEPS if step * decade >= bound * (1 - 1e-9))


def error_map_png(error: np.ndarray, title: str) -> str:
    """Error map (DSM − reference, metres), diverging colours over ±:func:`error_range_m`."""
    plt = _pyplot()
    step = max(1, int(np.ceil(max(error.shape) / MAX_MAP_PX)))
    shown = error[::step, ::step]
    lim = error_range_m(error)
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    im = ax.imshow(np.ma.masked_invalid(shown), cmap="RdBu_r", vmin=-lim, vmax=lim, interpolation="nearest")
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.colorbar(im, ax=ax, label="DSM − reference (m)")
    return _png(fig)


def histogram_png(error: np.ndarray, error_reg: np.ndarray) -> str:
    """Histogram of errors (metres): absolute frame and after the accepted registration."""
    plt = _pyplot()
    e = error[np.isfinite(error)]
    r = error_reg[np.isfinite(error_reg)]
    both = np.concatenate([e, r])
    lo, hi = (np.percentile(both, [0.5, 99.5]) if both.size else (-1.0, 1.0))
    if hi <= lo:
        lo, hi = lo - 1.0, hi + 1.0
    bins = np.linspace(lo, hi, 81)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for values, label in ((e, "absolute (H − H*)"), (r, "registered (H_reg − H*)")):
        ax.stairs(np.histogram(values, bins=bins)[0], bins, fill=True, alpha=0.5, label=label)
    ax.set_xlabel("error (m)")
    ax.set_ylabel("pixels")
    ax.legend()
    ax.set_title("Error histogram")
    return _png(fig)


def sparsification_png(unc: dict) -> str:
    """Sparsification curves (MAE of remaining pixels vs fraction removed) by σ and by the oracle."""
    plt = _pyplot()
    f = np.asarray(unc["fractions"])
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for frame, style in (("abs", "-"), ("relief", "--")):
        ax.plot(f, unc[frame]["sparsification_mae_m"], style, color="C0", label=f"by σ ({frame})")
        ax.plot(f, unc[frame]["oracle_mae_m"], style, color="C2", label=f"oracle ({frame})")
    ax.set_xlabel("fraction of pixels removed (largest first)")
    ax.set_ylabel("MAE of remaining pixels (m)")
    ax.set_title(f"Sparsification (AUSE abs {_fmt(unc['abs']['ause_m'])} m)")
    ax.legend(fontsize=8)
    return _png(fig)


def reliability_png(unc: dict) -> str:
    """Empirical coverage of ±z_q σ intervals against the nominal level q, both frames."""
    plt = _pyplot()
    q = 100 * np.asarray(unc["reliability_levels"])
    fig, ax = plt.subplots(figsize=(4.5, 4.2))
    ax.plot([0, 100], [0, 100], color="0.6", lw=1, label="ideal")
    for frame, marker in (("abs", "o"), ("relief", "s")):
        ax.plot(q, list(unc[frame]["reliability_pct"].values()), marker=marker, ms=3, label=frame)
    ax.set_xlabel("nominal interval level (%)")
    ax.set_ylabel("empirical coverage (%)")
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 100)
    ax.set_title("Interval coverage (reliability)")
    ax.legend()
    return _png(fig)


def tiles_png(rows: list[dict]) -> str:
    """Per-tile Abs. and Aln. MAE by method (strip chart)."""
    plt = _pyplot()
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for i, m in enumerate(methods):
        for j, (key, label) in enumerate((("abs_mae_m", "Abs. MAE"), ("aln_mae_m", "Aln. MAE"))):
            vals = [r[key] for r in rows if r["method"] == m and r.get(key) is not None]
            ax.plot(np.full(len(vals), i + 0.15 * (2 * j - 1)), vals, "o", color=f"C{j}", alpha=0.7,
                    label=label if i == 0 else None)
    ax.set_xticks(range(len(methods)), methods)
    ax.set_ylabel("MAE (m)")
    ax.set_title("Per-tile MAE")
    ax.legend()
    return _png(fig)


def _metric_table(metrics: dict) -> str:
    rows = []
    for label, unit, path in METRIC_ROWS:
        v = metric(metrics, path)
        if v is None and path[0] == "uncertainty":
            continue
        rows.append(f'<tr><td class="l">{html.escape(label)}</td><td>{_fmt(v)}</td><td class="l">{unit}</td></tr>')
    return '<table><tr><th class="l">metric</th><th>value</th><th class="l">unit</th></tr>' + "".join(rows) + "</table>"


def _checks_html(checks: dict) -> str:
    marks = {True: '<span class="ok">passed</span>', False: '<span class="bad">failed</span>', None: "does not apply"}
    return "<ul>" + "".join(f"<li>{html.escape(GUARD_CHECKS.get(name, name))}: {marks[ok]}</li>"
                            for name, ok in checks.items()) + "</ul>"


def _alignment_html(al: dict | None) -> str:
    if not al:
        return "<p>No alignment (no predicted pixel).</p>"
    verdict = '<span class="ok">accepted</span>' if al["accepted"] else f'<span class="bad">rejected</span>: {html.escape(al["reason"])}'
    s = al["shift_m"]
    return (
        f"<p>Translation of the DSM relative to the reference: east {_fmt(s['east'])} m, north {_fmt(s['north'])} m, "
        f"up {_fmt(s['up'])} m (search window ±{_fmt(al['max_shift_m'])} m) — {verdict}.</p>"
        f"<p>Guard checks (all must pass for the alignment to be used):</p>{_checks_html(al['checks'])}"
        f"{coreg_table(al)}"
    )


def _dsm_tags(path) -> dict:
    try:
        import rasterio

        with rasterio.open(path) as src:
            return dict(src.tags())
    except (ImportError, OSError):  # the header never stops a report
        return {}


def _meta_html(dsm_paths) -> str:
    from georay import __version__

    models = sorted({_dsm_tags(p).get("GEORAY_MODEL") or "not recorded in the DSM" for p in dsm_paths})
    return (f'<p class="meta">{time.strftime("%Y-%m-%d %H:%M")} · scored with GeoRay {html.escape(__version__)} · '
            f"model: {html.escape(', '.join(models))}</p>")


def _summary_html(lines) -> str:
    return '<div class="summary"><h2>In short</h2>' + "".join(f"<p>{html.escape(line)}</p>" for line in lines) + "</div>"


def _glossary_html() -> str:
    return "<h2>Glossary</h2><dl>" + "".join(f"<dt>{html.escape(t)}</dt><dd>{html.escape(d)}</dd>" for t, d in GLOSSARY) + "</dl>"


def _inputs_html(inputs: dict) -> str:
    rows = []
    for role in ("dsm", "sigma", "reference"):
        item = inputs.get(role)
        if isinstance(item, dict):
            details = "; ".join(f"{key.replace('_', ' ')}: {value}" for key, value in item.items() if key != "path")
            rows.append(f'<tr><td class="l">{role}</td><td class="l">{html.escape(str(item.get("path")))}</td>'
                        f'<td class="l">{html.escape(details)}</td></tr>')
    table = ('<table><tr><th class="l">input</th><th class="l">file</th><th class="l">datum, CRS, resampling</th></tr>'
             + "".join(rows) + "</table>") if rows else ""
    return table + "<details><summary>All inputs (JSON)</summary><pre>" + html.escape(json.dumps(inputs, indent=2, default=str)) + "</pre></details>"


def _page(title: str, body: str) -> str:
    return (
        f'<!DOCTYPE html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>{body}{_glossary_html()}</body></html>"
    )


def single_report(metrics: dict, inputs: dict, error: np.ndarray, error_reg: np.ndarray) -> str:
    """The HTML page for one DSM.

    Args:
        metrics: :attr:`georay.evaluation.score.ScoreResult.metrics`.
        inputs: files, CRSs and vertical datums used (``inputs["dsm"]["path"]``: its tags name the model).
        error, error_reg: [H, W] absolute and registered error rasters (metres, NaN outside Ω_eval).
    """
    figs = [_img(error_map_png(error, "Error map (absolute frame)"), "error map"),
            _img(histogram_png(error, error_reg), "error histogram")]
    unc = metrics.get("uncertainty")
    if unc:
        figs += [_img(sparsification_png(unc), "sparsification curve"), _img(reliability_png(unc), "reliability plot")]
    body = (
        f"{_meta_html([metric(inputs, ('dsm', 'path'))])}{_summary_html(summary_sentences(metrics))}"
        f"<h2>Inputs and datums</h2>{_inputs_html(inputs)}"
        f"<p>Control budget k = {metrics['k']}. Scored in the absolute frame; registered metrics use the "
        f"bounded 3-DoF alignment only when its guard accepts it.</p>"
        f"<h2>Metrics</h2>{_metric_table(metrics)}{field_table(metrics)}"
        f"<h2>Alignment</h2>{_alignment_html(metrics.get('alignment'))}{strata_tables(metrics)}"
        f"<h2>Figures</h2>{''.join(figs)}"
    )
    return _page("GeoRay score", body)


def tiles_report(rows: list[dict], summary: dict, inputs: dict, k: int) -> str:
    """The HTML page for many tiles: per-tile rows, means with 95 % bootstrap intervals, comparisons."""
    keys = [key for key in dict.fromkeys(key for r in rows for key in r) if key not in ("method", "tile", "k")]
    head = "".join(f"<th>{html.escape(key)}</th>" for key in keys)
    per_tile = "".join(
        f'<tr><td class="l">{html.escape(str(r["method"]))}</td><td class="l">{html.escape(str(r["tile"]))}</td>'
        + "".join(f"<td>{_fmt(r.get(key))}</td>" for key in keys) + "</tr>"
        for r in rows
    )
    means = ""
    for method, s in summary["methods"].items():
        cells = "".join(
            f"<td>{_fmt(s['means'][key]['mean'])}<br><small>[{_fmt(s['means'][key]['ci95'][0])}, "
            f"{_fmt(s['means'][key]['ci95'][1])}]</small></td>" for key in keys
        )
        means += f'<tr><td class="l">{html.escape(method)}</td><td>{s["n_tiles"]}</td>{cells}</tr>'
    paired = ""
    for p in summary["paired"]:
        cells = "".join(
            f"<td>{_fmt(p['metrics'][key]['mean_diff'])}<br><small>[{_fmt(p['metrics'][key]['ci95'][0])}, "
            f"{_fmt(p['metrics'][key]['ci95'][1])}] p={_fmt(p['metrics'][key]['p_value'])}</small></td>" for key in keys
        )
        paired += f'<tr><td class="l">{html.escape(p["a"])} − {html.escape(p["b"])}</td><td>{p["n_tiles"]}</td>{cells}</tr>'
    summary_lines = [line for method, m in summary["methods"].items()
                     for line in tile_summary_sentences(method, m["n_tiles"], m["means"])]
    body = (
        f"{_meta_html([t.get('dsm', {}).get('path') for t in inputs.get('per_tile', [])])}{_summary_html(summary_lines)}"
        f"<p>Control budget k = {k}. Tile means are unweighted; intervals are 95 % percentile bootstraps over tiles; "
        "Reg. is the fraction of tiles whose alignment was accepted.</p>"
        f'<h2>Tile means</h2><table><tr><th class="l">method</th><th>tiles</th>{head}</tr>{means}</table>'
        + (f'<h2>Paired comparison (a − b, same tiles)</h2><table><tr><th class="l">pair</th><th>tiles</th>{head}</tr>{paired}</table>'
           if paired else "")
        + f'<h2>Per tile</h2><table><tr><th class="l">method</th><th class="l">tile</th>{head}</tr>{per_tile}</table>'
        f"<h2>Figures</h2>{_img(tiles_png(rows), 'per-tile MAE')}<h2>Inputs and datums</h2>{_inputs_html(inputs)}"
    )
    return _page("GeoRay score — tiles", body)


def write_json(path: str | os.PathLike, payload) -> None:
    """Write ``payload`` as indented JSON atomically (NaN is refused: undefined numbers are null)."""
    write_text(path, json.dumps(payload, indent=2, allow_nan=False, default=json_default))
