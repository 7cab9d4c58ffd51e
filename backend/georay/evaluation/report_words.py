"""The plain words of the score reports: the summary sentences, the glossary, the guard checks.

:mod:`georay.evaluation.report` puts them on the page; the numbers come from
:attr:`georay.evaluation.score.ScoreResult.metrics` (single DSM) or the tile means of
:func:`georay.evaluation.summary.summarize_tiles`.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np

GLOSSARY = [
    ("Abs. / Aln.", "errors in the absolute frame (the DSM as it is) / after the bounded alignment (a shift of at "
                    "most a few metres east, north and up, used only when its guard checks accept it)"),
    ("MAE, RMSE, NMAD", "mean absolute error, root-mean-square error, and a robust spread (1.4826 × the median "
                        "absolute deviation) of DSM − reference, in metres"),
    ("Bias", "the signed error DSM − reference: its mean and its median; positive means the DSM lies above the "
             "reference"),
    ("LE90, z68, z90", "the 90th (LE90 = z90) and 68th percentiles of the absolute error |DSM − reference|, in metres: "
                       "90 % (68 %) of the scored pixels are off by less"),
    ("Completeness, correctness", "completeness at 0.5, 1 or 3 m: the share of the pixels where the reference has a "
                                  "height for which the DSM has one within that distance (DFC2019 reports it at 1 m); "
                                  "correctness: the share of the DSM's scored pixels within that distance"),
    ("Slope, land cover", "the same figures on the pixels of one terrain-slope bin (computed from the reference, "
                          "0–5, 5–10, 10–25, 25–45, 45° and over) or one land-cover class of the --classes raster"),
    ("Coverage", "the share of the pixels where the reference has a height for which the DSM has one too"),
    ("PAG^c", "percentage of good pixels: pixels within 2.5 m (or 7.5 m) of the reference, as a share of all pixels "
              "where the reference has a height; pixels without a DSM height count as failures"),
    ("RF", "relief fidelity: the DSM's height spread (5th to 95th percentile) as a percentage of the reference's "
           "on the same pixels; 100 % is ideal, below flattens the relief, above exaggerates it"),
    ("σ", "the DSM's own 1-sigma height uncertainty per pixel; if it is right, 68.3 % of the errors fall inside "
          "±1σ and 95 % inside ±1.96σ (interval coverage)"),
    ("NLL", "Gaussian negative log-likelihood of the errors under σ, in nats: lower is better; it punishes σ "
            "that is too small more than σ that is too large"),
    ("AUSE", "area under the sparsification error: how far removing the pixels with the largest σ first falls "
             "short of removing the pixels with the largest error first (metres; 0 is a perfect ranking)"),
]
MIN_STRATUM_PIXELS = 50  # a smaller stratum is in the tables but never named the hardest
GUARD_CHECKS = {
    "overlap": "enough of the predicted pixels stay paired with the reference after the shift",
    "interior": "the best shift lies inside the search window, not on its edge",
    "distinct": "the fit depends clearly on the horizontal shift (x/y is observable)",
    "no_worse": "the shift lowers the error",
}


def fmt_value(v) -> str:
    """A number as the report tables show it: 3 decimals, integers as they are, "–" for undefined."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.3f}" if abs(float(v)) < 1e4 else f"{float(v):.4g}"


def metric(d: dict, path) -> object:
    """``d[path[0]][path[1]]...``, or None where a key is missing."""
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return None
        d = d[key]
    return d


def _times(factor: float) -> str:
    return f"about {factor:.1f} times" if factor < 1.75 else "about twice" if factor < 2.5 else f"about {factor:.0f} times"


def sigma_sentence(cov68_pct) -> str:
    """Whether σ can be trusted, from the share of errors inside ±1σ (68.3 % when σ is right).

    The factor is σ over the σ that would give that share for Gaussian errors.
    """
    if cov68_pct is None:
        return "No σ raster was scored, so nothing is said about the uncertainty."
    factor = NormalDist().inv_cdf((1 + min(max(float(cov68_pct), 0.5), 99.5) / 100) / 2)
    inside = f"{float(cov68_pct):.0f} % of the errors fall inside ±1σ (68 % if σ were right)"
    if 0.8 <= factor <= 1.25:
        return f"σ can be trusted here: {inside}."
    if factor > 1.25:
        return f"σ is {_times(factor)} too cautious here: {inside}; the errors are smaller than σ says."
    return f"σ is too confident here: only {inside}; the errors are {_times(1 / factor)} as large as σ says."


def _relief_sentence(rf) -> str:
    if rf is None:
        return "Relief fidelity is undefined here (the reference is flat)."
    how = "matches" if 90 <= rf <= 110 else "is flattened" if rf < 90 else "is exaggerated"
    return f"The relief {how}: the DSM's height spread is {rf:.0f} % of the reference's on the same pixels."


def _coverage_sentence(coverage, n_val=None) -> str:
    if coverage is None:
        return "Coverage is undefined: the reference has no height on this grid."
    of = f"the {n_val:,} pixels" if n_val is not None else "the pixels"
    return f"The DSM has a height for {coverage:.0f} % of {of} where the reference has one."


def summary_sentences(metrics: dict) -> list[str]:
    """The report's plain-language summary of one DSM's metrics: absolute height, the offset the
    alignment takes out, relief, coverage (and its denominator), and whether σ can be trusted."""
    lines = []
    mae, bias, al = metric(metrics, ("abs", "mae_m")), metric(metrics, ("abs", "median_m")), metrics.get("alignment")
    if mae is not None:
        lean = f"; overall the DSM lies {abs(bias):.2f} m {'above' if bias > 0 else 'below'} the reference (median error)" \
            if bias is not None and abs(bias) >= 0.05 else ""
        lines.append(f"Absolute heights are off by {mae:.2f} m on average{lean}.")
    if al and al["accepted"] and metric(metrics, ("aln", "mae_m")) is not None:
        s = al["shift_m"]
        lines.append(f"Shifted by {s['east']:+.2f} m east, {s['north']:+.2f} m north and {s['up']:+.2f} m up (alignment "
                     f"accepted), it is off by {metrics['aln']['mae_m']:.2f} m: the rest is the shape, not an offset.")
    elif al:
        lines.append(f"No alignment was accepted ({al['reason']}), so the registered figures are the absolute ones.")
    pag = metric(metrics, ("pag_c_pct", "2.5"))
    if pag is not None:
        lines.append(f"{pag:.0f} % of the reference's pixels have a DSM height within 2.5 m of it after the alignment "
                     "(PAG^c; pixels without a DSM height count as misses).")
    lines.extend(field_sentences(metrics))
    lines.append(_relief_sentence(metrics.get("rf_pct")))
    lines.append(_coverage_sentence(metrics.get("coverage_pct"), metric(metrics, ("counts", "omega_val"))))
    lines.append(sigma_sentence(metric(metrics, ("uncertainty", "abs", "interval_coverage_pct", "0.683"))))
    if metrics.get("blunders"):
        lines.append(blunder_sentence(metrics["blunders"]))
    if metric(metrics, ("water_mask", "applied")):
        lines.append(f"Water was left out of every figure ({metrics['water_mask']['excluded_cells']:,} pixels of the "
                     "class raster's water class, the Sat-NeRF protocol).")
    return lines


def blunder_sentence(b: dict) -> str:
    """The regional blunders in words (:func:`georay.evaluation.blunders.blunder_regions`'s block)."""
    size = f"{b['min_cells']} pixels or more off by more than {b['threshold_m']:g} m"
    if not b["regions"]:
        return f"No region of {size}."
    some = f"{b['regions']} region{'s' if b['regions'] > 1 else ''} of {size} ({b['region_cells']:,} pixels)"
    if not b["sigma"]:
        return f"{some}; no σ raster was scored to say whether σ warns of them."
    if not b["unflagged_regions"]:
        return f"{some}; σ flags them (at least a third of the error there)."
    return (f"{some}; in {b['unflagged_regions']} area{'s' if b['unflagged_regions'] > 1 else ''} of "
            f"{b['unflagged_cells']:,} pixels σ is under a third of the error, so σ does not warn of them: "
            "look at the error map there.")


def field_sentences(metrics: dict) -> list[str]:
    """The figures the field quotes (aligned frame): NMAD, LE90, completeness at 1 m, and the
    slope bin and land-cover class with the largest NMAD."""
    aln = metrics.get("aln") or {}
    if aln.get("le90_m") is None:
        return []
    lines = [f"In the figures the field quotes (after the alignment): NMAD {aln['nmad_m']:.2f} m, LE90 "
             f"{aln['le90_m']:.2f} m, RMSE {aln['rmse_m']:.2f} m; {aln['completeness_pct']['1']:.0f} % of the "
             f"reference's pixels have a DSM height within 1 m (completeness), {aln['correctness_pct']['1']:.0f} % "
             "of the DSM's scored pixels are within 1 m (correctness)."]
    for key, what in (("slope", "slope bin"), ("cover", "land-cover class")):
        strata = metric(metrics, ("strata", key, "aln")) or {}
        scored = {name: m["nmad_m"] for name, m in strata.items()
                  if m["nmad_m"] is not None and m["n_eval"] >= MIN_STRATUM_PIXELS}
        if len(scored) > 1:
            worst = max(scored, key=scored.get)
            label = worst if key != "slope" else worst.replace("+", "° and steeper") if "+" in worst else f"{worst}°"
            lines.append(f"The hardest {what} is {label.replace('-', '–')}: NMAD {scored[worst]:.2f} m on its "
                         f"{strata[worst]['n_eval']:,} pixels (the table by {what} is below).")
    return lines


def tile_summary_sentences(method: str, n_tiles: int, means: dict) -> list[str]:
    """The plain-language summary of one method's tile means (headline keys, e.g. ``abs_mae_m``)."""
    mean = {key: value["mean"] for key, value in means.items()}
    lines = [f"{method} ({n_tiles} tiles): absolute heights are off by {mean['abs_mae_m']:.2f} m on average per tile."] \
        if mean.get("abs_mae_m") is not None else [f"{method} ({n_tiles} tiles):"]
    if mean.get("aln_nmad_m") is not None and mean.get("aln_le90_m") is not None:
        lines.append(f"After the alignment: NMAD {mean['aln_nmad_m']:.2f} m and LE90 {mean['aln_le90_m']:.2f} m per tile"
                     + (f"; {mean['completeness_1_pct']:.0f} % of the reference's pixels within 1 m (completeness)."
                        if mean.get("completeness_1_pct") is not None else "."))
    lines.append(_relief_sentence(mean.get("rf_pct")))
    lines.append(_coverage_sentence(mean.get("coverage_pct")))
    lines.append(sigma_sentence(mean.get("cov68_pct")))
    return lines
