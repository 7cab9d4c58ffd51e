"""The score report's tables of the field's figures: the whole tile in both frames, and per stratum.

:mod:`georay.evaluation.report` places them on the single-DSM page; the numbers are those of
:mod:`georay.evaluation.error_metrics` (``metrics["abs"]``, ``metrics["aln"]``) and
:mod:`georay.evaluation.strata` (``metrics["strata"]``).
"""

from __future__ import annotations

import html

from georay.evaluation.error_metrics import FIELD_THRESHOLDS_M
from georay.evaluation.report_words import fmt_value, metric

THRESHOLD_KEYS = tuple(f"{t:g}" for t in FIELD_THRESHOLDS_M)
# (label, unit, key path inside one frame's or one stratum's figures)
FIELD_ROWS = [
    ("Bias: mean error", "m", ("bias_mean_m",)),
    ("Bias: median error", "m", ("bias_median_m",)),
    ("RMSE", "m", ("rmse_m",)),
    ("NMAD (1.4826 × median |e − median e|)", "m", ("nmad_m",)),
    ("LE90 = z90 (90th percentile of |e|)", "m", ("le90_m",)),
    ("z68 (68th percentile of |e|)", "m", ("z68_m",)),
    *[(f"Completeness within {t} m (of the reference's pixels)", "%", ("completeness_pct", t)) for t in THRESHOLD_KEYS],
    *[(f"Correctness within {t} m (of the DSM's scored pixels)", "%", ("correctness_pct", t)) for t in THRESHOLD_KEYS],
]
STRATUM_COLUMNS = [
    ("reference pixels", ("n_val",)), ("scored", ("n_eval",)), ("coverage %", ("coverage_pct",)),
    ("bias mean m", ("bias_mean_m",)), ("bias median m", ("bias_median_m",)), ("RMSE m", ("rmse_m",)),
    ("NMAD m", ("nmad_m",)), ("LE90 m", ("le90_m",)), ("z68 m", ("z68_m",)),
    *[(f"compl. {t} m %", ("completeness_pct", t)) for t in THRESHOLD_KEYS],
    *[(f"corr. {t} m %", ("correctness_pct", t)) for t in THRESHOLD_KEYS],
]
STRATA_TITLES = {"slope": "By terrain slope (degrees, from the reference)", "cover": "By land cover (--classes)"}


def field_table(metrics: dict) -> str:
    """The field's figures of the whole tile, absolute and aligned frames side by side ("" when absent)."""
    if metric(metrics, ("abs", "le90_m")) is None and metric(metrics, ("aln", "le90_m")) is None:
        return ""
    rows = "".join(
        f'<tr><td class="l">{html.escape(label)}</td><td>{fmt_value(metric(metrics, ("abs", *path)))}</td>'
        f'<td>{fmt_value(metric(metrics, ("aln", *path)))}</td><td class="l">{unit}</td></tr>'
        for label, unit, path in FIELD_ROWS
    )
    return ('<h3>What the field reports</h3><table><tr><th class="l">metric</th><th>absolute</th>'
            f'<th>aligned</th><th class="l">unit</th></tr>{rows}</table>')


def strata_tables(metrics: dict) -> str:
    """Per-slope-bin and per-land-cover tables in both frames, with the water-mask note."""
    strata = metrics.get("strata") or {}
    parts = []
    for key, title in STRATA_TITLES.items():
        block = strata.get(key)
        if not block:
            continue
        head = '<tr><th class="l">stratum</th>' + "".join(f"<th>{html.escape(c)}</th>" for c, _ in STRATUM_COLUMNS) + "</tr>"
        for frame, frame_name in (("abs", "absolute"), ("aln", "aligned")):
            rows = "".join(
                f'<tr><td class="l">{html.escape(name)}</td>'
                + "".join(f"<td>{fmt_value(metric(figures, path))}</td>" for _, path in STRATUM_COLUMNS) + "</tr>"
                for name, figures in block[frame].items()
            )
            parts.append(f"<h3>{html.escape(title)}, {frame_name} frame</h3><table>{head}{rows}</table>")
        unplaced = block.get("undefined_cells", block.get("unlabelled_cells"))
        if unplaced:
            why = "slope undefined (next to a reference hole)" if key == "slope" else "unlabelled or outside the class raster"
            parts.append(f"<p>{unplaced:,} reference pixels are in no {key} stratum ({why}).</p>")
    if not parts:
        return ""
    water = metrics.get("water_mask") or {}
    note = (f"<p>Water masked (Sat-NeRF protocol): {water['excluded_cells']:,} water pixels of the class raster are left "
            "out of every figure on this page.</p>" if water.get("applied") else "")
    return "<h2>By slope and land cover</h2>" + note + "".join(parts)


def coreg_table(al: dict) -> str:
    """The bounded search's shift beside Nuth & Kääb's (``--coreg nuth-kaab``), one row each ("" without it)."""
    nk = al.get("nuth_kaab")
    if not nk:
        return ""
    if nk["reason"]:
        return f"<p>Nuth &amp; Kääb (2011, xDEM): {html.escape(nk['reason'])}.</p>"

    def row(name: str, shift: dict, mae) -> str:
        cells = "".join(f"<td>{fmt_value(shift[key])}</td>" for key in ("east", "north", "up"))
        return f'<tr><td class="l">{html.escape(name)}</td>{cells}<td>{fmt_value(mae)}</td></tr>'

    return ('<table><tr><th class="l">coregistration (same convention)</th><th>east m</th><th>north m</th><th>up m</th>'
            "<th>MAE after it m</th></tr>"
            + row(f"bounded 3-DoF search (±{al['max_shift_m']:g} m)", al["shift_m"], al["candidate_mae_m"])
            + row(f"Nuth & Kääb 2011 (xDEM {nk['xdem_version']}, {nk['iterations']} iterations)", nk["shift_m"],
                  nk["aligned_mae_m"]) + "</table>")
