"""The Score algorithm's log in words: the headline numbers' labels and the field's figures of a ``georay score`` JSON.

Plain Python on dicts (no QGIS, no numpy), so the lines can be checked without running a score.
"""

# The backend's headline numbers (georay.evaluation.score.headline), also given as algorithm outputs.
HEADLINE = {
    "abs_mae_m": "Abs. MAE (m)", "aln_mae_m": "Aln. MAE (m)", "reg": "Alignment accepted (Reg.)",
    "pag_c_2.5_pct": "PAG^c 2.5 m (%)", "pag_c_7.5_pct": "PAG^c 7.5 m (%)", "coverage_pct": "Coverage (%)",
    "rf_pct": "Relief fidelity RF (%)", "edge_mae_m": "MAE on height discontinuities (m)",
    "nll": "Gaussian NLL", "cov68_pct": "Errors inside ±1σ (%)", "cov95_pct": "Errors inside ±1.96σ (%)",
    "cov68_relief_pct": "Errors inside ±1σ, relief frame (%)",
    "cov95_relief_pct": "Errors inside ±1.96σ, relief frame (%)", "ause_m": "AUSE (m)",
    "abs_bias_m": "Abs. bias, mean (m)", "abs_rmse_m": "Abs. RMSE (m)", "abs_nmad_m": "Abs. NMAD (m)",
    "abs_le90_m": "Abs. LE90 (m)", "aln_nmad_m": "Aln. NMAD (m)", "aln_le90_m": "Aln. LE90 (m)",
    "completeness_1_pct": "Completeness at 1 m, aligned (%)", "correctness_1_pct": "Correctness at 1 m, aligned (%)",
    "blunder_regions": "Blunder regions (error > 10 m, ≥ 100 cells)",
    "unflagged_blunder_regions": "Blunder regions that σ leaves unflagged (σ < error / 3)",
}


def headline_lines(metrics, prefix=""):
    """``name: value`` lines of every number in a (nested) metrics dict, for the log."""
    lines = []
    for key, value in (metrics or {}).items():
        name = HEADLINE.get(key, key) if not prefix else f"{prefix}{key}"
        if isinstance(value, dict):
            lines += headline_lines(value, f"{name}.")
        elif isinstance(value, bool) or value is None or isinstance(value, str):
            lines.append(f"{name}: {value}")
        elif isinstance(value, (int, float)):
            lines.append(f"{name}: {value:.4g}")
    return lines


def _number(value):
    """``value`` when it is a number (not a bool), else None."""
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _metres(value, signed=False):
    """``1.31 m``, signed ``−0.12 m`` / ``+0.12 m`` (a true minus sign); ``n/a`` when undefined."""
    value = _number(value)
    if value is None:
        return "n/a"
    if round(value, 2) == 0:
        return "0.00 m"  # neither "−0.00" nor "+0.00"
    return (f"{value:+.2f}" if signed else f"{value:.2f}").replace("-", "−") + " m"


def _percent(value):
    value = _number(value)
    return "n/a" if value is None else f"{value:.0f} %"


def _slope_bin(name):
    """``0-5`` → ``0–5°``, ``45+`` → ``≥ 45°`` (georay.evaluation.strata.SLOPE_BINS)."""
    return f"≥ {name[:-1]}°" if name.endswith("+") else name.replace("-", "–") + "°"


def _frame_line(title, frame, fallback):
    """``Absolute: bias …, RMSE …, NMAD …, LE90 …; completeness at 1 m …, correctness at 1 m …``.

    ``frame``: ``metrics.abs`` or ``metrics.aln``; ``fallback``: headline values for what it lacks.
    """
    def get(key):
        value = _number(frame.get(key))
        return value if value is not None else _number(fallback.get(key))

    completeness = (frame.get("completeness_pct") or {}).get("1", fallback.get("completeness"))
    correctness = (frame.get("correctness_pct") or {}).get("1", fallback.get("correctness"))
    bias = f"bias {_metres(get('bias_mean_m'), signed=True)}"
    if _number(frame.get("bias_median_m")) is not None:
        bias += f" (median {_metres(frame['bias_median_m'], signed=True)})"
    return (f"{title}: {bias}, RMSE {_metres(get('rmse_m'))}, NMAD {_metres(get('nmad_m'))}, "
            f"LE90 {_metres(get('le90_m'))}; completeness at 1 m {_percent(completeness)}, "
            f"correctness at 1 m {_percent(correctness)}")


def _worst_stratum(strata, what, label=str):
    """``Worst <what> by NMAD (aligned frame): …`` of ``strata.slope`` / ``strata.cover``, or None.

    The aligned frame when it has the strata (else the absolute one); strata without an NMAD
    (no scored cells) are left out; with one left the line says it is the only one scored.
    """
    frame, frames = "aligned", strata or {}
    bins = frames.get("aln")
    if not isinstance(bins, dict) or not bins:
        frame, bins = "absolute", frames.get("abs")
    scored = [(name, values) for name, values in (bins or {}).items()
              if isinstance(values, dict) and _number(values.get("nmad_m")) is not None]
    if not scored:
        return None
    name, values = max(scored, key=lambda item: item[1]["nmad_m"])
    cells = _number(values.get("n_eval", values.get("n")))
    counted = f", {int(cells)} cells" if cells is not None else ""
    title = f"Worst {what} by NMAD" if len(scored) > 1 else f"Only {what} scored"
    return (f"{title} ({frame} frame): {label(name)} — NMAD {_metres(values['nmad_m'])}, "
            f"LE90 {_metres(values.get('le90_m'))}{counted}")


def field_lines(document):
    """Readable lines of the field's figures in a ``georay score`` JSON, for the log.

    ``document``: the whole JSON (``metrics`` and ``headline``). The absolute and aligned frames'
    bias, RMSE, NMAD, LE90 and completeness / correctness at 1 m, the worst slope bin and land-cover
    group by NMAD, and the water mask when applied. Empty when the JSON has none of these figures
    (an older backend).
    """
    document = document if isinstance(document, dict) else {}
    metrics = document.get("metrics") if isinstance(document.get("metrics"), dict) else {}
    headline = document.get("headline") if isinstance(document.get("headline"), dict) else {}
    absolute = metrics.get("abs") if isinstance(metrics.get("abs"), dict) else {}
    aligned = metrics.get("aln") if isinstance(metrics.get("aln"), dict) else {}
    field_keys = ("bias_mean_m", "nmad_m", "le90_m")
    headline_keys = ("abs_bias_m", "abs_nmad_m", "abs_le90_m", "aln_nmad_m", "aln_le90_m")
    if not any(k in absolute or k in aligned for k in field_keys) and not any(k in headline for k in headline_keys):
        return []
    lines = [
        _frame_line("Absolute", absolute, {"bias_mean_m": headline.get("abs_bias_m"), "rmse_m": headline.get("abs_rmse_m"),
                                           "nmad_m": headline.get("abs_nmad_m"), "le90_m": headline.get("abs_le90_m")}),
        _frame_line("Aligned", aligned, {"nmad_m": headline.get("aln_nmad_m"), "le90_m": headline.get("aln_le90_m"),
                                         "completeness": headline.get("completeness_1_pct"),
                                         "correctness": headline.get("correctness_1_pct")}),
    ]
    alignment = metrics.get("alignment")
    if isinstance(alignment, dict) and alignment.get("accepted") is False:
        reason = alignment.get("reason") or "rejected"
        lines[-1] += f" (alignment not accepted: {reason}; the aligned frame is the absolute one)"
    strata = metrics.get("strata") if isinstance(metrics.get("strata"), dict) else {}
    for key, what, label in (("slope", "slope bin", _slope_bin), ("cover", "land-cover class", str)):
        line = _worst_stratum(strata.get(key), what, label)
        if line:
            lines.append(line)
    water = metrics.get("water_mask")
    if isinstance(water, dict) and water.get("applied"):
        lines.append(f"Water left out of every metric (Sat-NeRF protocol): {int(_number(water.get('excluded_cells')) or 0)} cells")
    blunders = metrics.get("blunders")
    if isinstance(blunders, dict) and _number(blunders.get("regions")) is not None:
        lines.append(_blunder_line(blunders))
    return lines


def _blunder_line(b):
    """``Regional blunders (error > 10 m, ≥ 100 cells): …`` and how many σ leaves unflagged."""
    line = f"Regional blunders (error > {b.get('threshold_m', 10):g} m, ≥ {b.get('min_cells', 100)} cells): "
    if not b["regions"]:
        return line + "none"
    line += f"{b['regions']} ({b.get('region_cells', 0)} cells); "
    return line + ("no σ given to say whether it warns of them" if not b.get("sigma") else
                   "σ flags all of them (σ ≥ a third of the error)" if not b.get("unflagged_regions") else
                   f"σ leaves {b['unflagged_regions']} area(s) of {b.get('unflagged_cells', 0)} cells unflagged "
                   "(σ under a third of the error): look at the error layer there")
