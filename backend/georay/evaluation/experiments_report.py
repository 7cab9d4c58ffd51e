"""``experiments.html``: the mechanism experiments in words, tables and figures, from ``experiments.json`` alone.

A short plain-language summary first (what holds, what does not), then one section per
experiment: a table per tile with the pooled row, and its figures (matplotlib, Agg, inline PNG).
"""

from __future__ import annotations

import html

import numpy as np

from georay.evaluation.report import _img, _png, _pyplot, reliability_png, sparsification_png
from georay.evaluation.report_words import fmt_value, sigma_sentence

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222;max-width:1200px}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.fig{display:inline-block;margin:.4em;vertical-align:top}
.ok{color:#1a7f37}.bad{color:#b42318}.summary{background:#f4f8fb;border-left:4px solid #2166ac;padding:.4em 1em}
.meta{color:#555}
"""


def _g(v, digits: int = 3) -> str:
    """A number for the tables: small and large ones in exponent form, "–" when undefined."""
    if v is None or isinstance(v, (bool, int, np.integer)):
        return fmt_value(v)
    v = float(v)
    return f"{v:.{digits}g}" if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e4) else f"{v:.{digits}f}"


def _table(head: list[str], rows: list[list]) -> str:
    cells = "".join("<tr>" + "".join(f'<td{" class=l" if i == 0 else ""}>{html.escape(str(c))}</td>'
                                     for i, c in enumerate(r)) + "</tr>" for r in rows)
    return "<table><tr>" + "".join(f'<th{" class=l" if i == 0 else ""}>{html.escape(h)}</th>'
                                   for i, h in enumerate(head)) + f"</tr>{cells}</table>"


def _holds(check: dict) -> str:
    return "not measured" if check["holds"] is None else "holds" if check["holds"] else "does NOT hold"


def summary_lines(result: dict) -> list[str]:
    """The plain-language summary: one or two sentences per experiment, saying what holds."""
    c, p = result["checks"], result["pooled"]
    tr, p1, cf = p["tracking"], p["proposition_1"], p["counterfactuals"]
    n = len(result["tiles"])
    lines = [f"{n} held-out {result['tier']} tile{'s' if n != 1 else ''} (seeds {result['seed_range']}, "
             f"{result['size_px']} px), model {result['model']}."]
    track_ok = all(c[k]["holds"] for k in ("tracking_slope", "tracking_c_trk_dsm", "tracking_c_trk_network_exact_inputs",
                                           "c_inv") if k in c)
    lines.append(
        f"1. Gauge tracking {'holds' if track_ok else 'does NOT hold'}: moving every camera's height origin by δ "
        f"moved the DSM by δ (slope {_g(tr['slope'], 9)}, intercept {_g(tr['intercept'])} m, C_trk {_g(tr['c_trk_m'])} m on the "
        f"float32 files, whose spacing is {_g(tr['float32_spacing_max_m'])} m; {_g(tr['network_c_trk_max_m'])} m "
        f"in the network's output, whose float32 relief has spacing {_g(tr['network_float32_spacing_max_m'])} m, "
        f"where the shifted cameras changed up to {_g(tr.get('network_inputs_changed_max'))} of a tile's "
        f"{_g(tr.get('network_inputs_total'))} or fewer shift-invariant input numbers by float rounding; "
        f"{_g(tr.get('network_c_trk_exact_inputs_max_m'))} m on the inputs exact arithmetic gives); "
        f"the shift-invariant quantities changed by at most "
        f"{_g(tr['c_inv_max'])} and the monocular relief by {_g(tr['h_mono_max_change_m'])} m.")
    lines.append(
        f"2. Proposition 1 {_holds(c['proposition_1_ratio'])} through the reconstruction: a constant image shift "
        f"(a height change of {result['tiles'][0]['proposition_1']['delta_m'] if n else '–'} m) left "
        f"{_g(p1['constant_residual_rms_m'])} m RMS after the best constant, a tilt of the same size "
        f"{_g(p1['tilt_residual_rms_m'])} m: ratio {_g(p1['ratio_tilt_to_constant'])} (≥ 1000 expected). At the "
        f"camera level (image residuals) the ratio is at least {_g(p1['camera_constant_bump_ratio_min'])}.")
    if not c["proposition_1_ratio"]["holds"] and p1.get("constant_bracket_error_max_m") is not None:
        lines.append(
            f"The network is exact under an exact height shift (experiment 1); under the constant image shift the "
            f"pipeline found its height bracket again from the images, {_g(p1['constant_bracket_error_max_m'])} m "
            f"away from where the shift puts it, and a pointing correction up to "
            f"{_g(p1.get('constant_pointing_change_max_px'))} px different. The cameras carry the gauge (the camera-level "
            "ratio) and the network tracks an exact shift exactly, so the constant-mode residual is the "
            "reconstruction's response to what it re-derives from the images.")
    lines += _gain_lines(result)
    cal = p["calibration"]
    if cal.get("n"):
        lines.append(f"4. Calibration: {sigma_sentence(cal['abs']['interval_coverage_pct']['0.683'])} ±1.96σ holds "
                     f"{_g(cal['abs']['interval_coverage_pct']['0.95'])} % (95 % nominal); in the relief frame "
                     f"{_g(cal['relief']['interval_coverage_pct']['0.683'])} % and "
                     f"{_g(cal['relief']['interval_coverage_pct']['0.95'])} %; mean σ {_g(cal['sigma_mean_m'])} m, "
                     f"AUSE {_g(cal['abs']['ause_m'])} m.")
    perm, swap, drop = cf.get("permute_views", {}), cf.get("swap_rpcs", {}), cf.get("drop_view", {})
    lines.append(
        f"5. Counterfactuals: reversing the source views changed the DSM by at most {_g(perm.get('max_abs_change_m'))} m "
        f"(permutation invariance {_holds(c['permutation_invariance'])}); swapping two views' RPCs "
        f"{'was refused on ' + str(swap.get('failed')) + ' tile(s) and ' if swap.get('failed') else ''}took the Abs. "
        f"MAE from {_g(cf.get('normal_abs_mae_m_mean'))} to {_g(swap.get('abs_mae_m_mean'))} m "
        f"(much worse: {_holds(c['swap_much_worse'])}); with one view fewer it is {_g(drop.get('abs_mae_m_mean'))} m.")
    return lines


def _law_verdict(check: dict, p) -> str:
    """holds / the opposite, significantly / no significant relation."""
    if check["holds"] is None:
        return "not measured"
    if check["holds"]:
        return "holds"
    return "the opposite, significantly" if p is not None and p < 0.05 else "no significant relation"


SERIES_LABEL = {"sigma_mv": "σ_mv", "sigma_mono": "σ_mono", "sigma_ratio": "σ_mv/σ_mono"}


def _gain_lines(result: dict) -> list[str]:
    """The gain law's sentences: where it holds, and where not, the numbers that say why."""
    c, law = result["checks"], result["pooled"]["gain_law"]
    out = []
    for frame, label in (("abs", "absolute"), ("relief", "relief")):
        f = law.get(frame, {})
        parts = [f"{SERIES_LABEL[s]}: ρ = {_g(f.get(s, {}).get('rho'))}, p = {_g(f.get(s, {}).get('p_value'))} "
                 f"({_law_verdict(c[f'gain_law_{frame}_{s}'], f.get(s, {}).get('p_value'))})" for s in SERIES_LABEL]
        out.append(f"3. Gain law, {label} frame (mean gain of the fusion over mv-only {_g(f.get('mean_gain_m'))} m "
                   f"per cell): " + "; ".join(parts) + ".")
    d = law.get("diagnostics")
    if d and not all(c[k]["holds"] for k in c if k.startswith("gain_law_")):
        out.append(f"Where the law does not hold, the numbers behind it: σ_mv ranks the multi-view relief errors with "
                   f"ρ = {_g(d['rho_sigma_mv_vs_err_mv'])} and σ_mono the monocular ones with "
                   f"ρ = {_g(d['rho_sigma_mono_vs_err_mono'])} (1 = σ orders its stream's errors perfectly); the "
                   f"σs give the rays a mean weight w = {_g(d['fusion_weight_mean'])}; the relief MAE is "
                   f"{_g(d['mae_relief_mv_m'])} m for the rays and {_g(d['mae_relief_mono_m'])} m for the monocular "
                   "relief. A finding about this model, not a failure of the run.")
    return out


def _tracking_section(result: dict) -> str:
    rows = [[f"{t['tier']} {t['seed']}", _g(t["tracking"]["slope"], 9), _g(t["tracking"]["intercept"]),
             _g(t["tracking"]["c_trk_m"]), _g(t["tracking"]["float32_spacing_m"]),
             _g(t["network_identities"]["c_trk_m"]), _g(t["network_identities"]["c_inv"]),
             _g(t["network_identities"]["h_mono_max_change_m"]), t["tracking"]["cells"]] for t in result["tiles"]]
    tr = result["pooled"]["tracking"]
    rows.append(["pooled", _g(tr["slope"], 9), _g(tr["intercept"]), _g(tr["c_trk_m"]), _g(tr["float32_spacing_max_m"]),
                 _g(tr["network_c_trk_max_m"]), _g(tr["c_inv_max"]), _g(tr["h_mono_max_change_m"]), tr["cells"]])
    head = ["tile", "slope", "intercept (m)", "C_trk DSM (m)", "float32 spacing (m)", "C_trk network (m)", "C_inv",
            "max |Δh_mono| (m)", "cells × δ"]
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    for t in result["tiles"]:
        d = [r["delta_m"] for r in t["tracking"]["per_delta"]]
        a.plot(d, [r["mean_response_m"] for r in t["tracking"]["per_delta"]], "o-", ms=3, label=str(t["seed"]))
        b.semilogy(d, [max(r["max_abs_residual_m"], 1e-12) for r in t["tracking"]["per_delta"]], "o-", ms=3)
    a.plot(list(result["deltas_m"]), list(result["deltas_m"]), color="0.6", lw=1)
    a.set(xlabel="δ (m)", ylabel="mean H(δ) − H(0) (m)", title="DSM response to a height-origin shift")
    b.set(xlabel="δ (m)", ylabel="max |H(δ) − H(0) − δ| (m)", title="Tracking residual (1e-12 = exact)")
    if len(result["tiles"]) <= 10:
        a.legend(fontsize=7)
    return ("<h2>1. Gauge tracking</h2><p>Every RPC height offset moved by δ; the DSM regressed on δ over "
            "every cell and δ (slope, intercept); C_trk = mean |H(δ) − H(0) − δ|; the network's own output and "
            "its shift-invariant quantities (geometry tokens, z_inv, h_mono) by model.forward on the central "
            "window.</p>" + _table(head, rows) + _img(_png(fig), "tracking"))


def _prop1_section(result: dict) -> str:
    rows = []
    for t in result["tiles"]:
        p = t["proposition_1"]
        rows.append([f"{t['tier']} {t['seed']}", _g(p["largest_shift_px"]), _g(p["tilt_row_drift"]),
                     _g(p["constant"].get("constant_m")), _g(p["constant"].get("residual_rms_m")),
                     _g(p["tilt"].get("constant_m")), _g(p["tilt"].get("residual_rms_m")),
                     _g(p["ratio_tilt_to_constant"]), _g(p["camera_level"]["constant_bump_ratio"])])
    pp = result["pooled"]["proposition_1"]
    rows.append(["pooled", "", "", "", _g(pp["constant_residual_rms_m"]), "", _g(pp["tilt_residual_rms_m"]),
                 _g(pp["ratio_tilt_to_constant"]), _g(pp["camera_constant_bump_ratio_min"])])
    head = ["tile", "largest shift (px)", "tilt ε (px/px)", "constant mode: ΔH constant (m)", "its residual RMS (m)",
            "tilt: ΔH constant (m)", "its residual RMS (m)", "ratio tilt / constant", "camera level ratio"]
    found = [[f"{t['tier']} {t['seed']} {key}", ", ".join(_g(v) for v in t["proposition_1"][key].get("bracket_change_m") or []),
              _g(t["proposition_1"][key].get("pointing_change_max_px"))]
             for t in result["tiles"] for key in ("constant", "tilt")]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = np.arange(len(result["tiles"]))
    for key, label, marker in (("constant", "constant mode", "o"), ("tilt", "tilt", "s")):
        ax.semilogy(x, [max(t["proposition_1"][key].get("residual_rms_m") or 1e-12, 1e-12) for t in result["tiles"]],
                    marker, label=label)
    ax.set_xticks(x, [str(t["seed"]) for t in result["tiles"]])
    ax.set_xlim(-0.5, len(x) - 0.5)
    ax.set(ylabel="residual after the best constant (m RMS)", title="Proposition 1 through the reconstruction")
    ax.legend()
    return ("<h2>2. The gauge of Proposition 1</h2><p>(a) each view shifted by the constant image offset a height "
            "change makes at the tile centre (the datum gauge, to first order); (b) a row tilt of the same largest "
            "displacement in every view. The camera-level ratio is the image-space residual of a bump over that of "
            "a constant datum shift after the best pointing update (georay gauge).</p>"
            + _table(head, rows) + "<p>What the pipeline found differently from the changed views (the constant "
            "mode should move the bracket by δ and leave the pointing correction as it was):</p>"
            + _table(["tile / perturbation", "bracket change lo, hi (m)", "pointing change (px)"], found)
            + _img(_png(fig), "proposition 1"))


def _gain_section(result: dict) -> str:
    law = result["pooled"]["gain_law"]
    rows = []
    for frame in ("abs", "relief"):
        for s in SERIES_LABEL:
            r = law.get(frame, {}).get(s, {})
            q = r.get("null_rho_quantiles") or [None, None, None]
            rows.append([f"{frame}: {SERIES_LABEL[s]}", _g(r.get("rho")), _g(r.get("p_value")), f"[{_g(q[0])}, {_g(q[2])}]",
                         r.get("n_perm"), r.get("n")])
    tiles = [[f"{t['tier']} {t['seed']}", _g(t["gain"]["mae_mv_m"]), _g(t["gain"].get("mae_mono_m")),
              _g(t["gain"]["mae_fused_m"]),
              _g(t["gain"]["mean_gain_abs_m"]), _g(t["gain"]["mean_gain_relief_m"]), t["gain"]["cells"]]
             for t in result["tiles"]]
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), layout="constrained")
    for ax, s in zip(axes, SERIES_LABEL):
        for frame in ("abs", "relief"):
            r = law.get(frame, {}).get(s, {})
            if r.get("bin_mean"):
                ax.plot(np.arange(1, len(r["bin_mean"]) + 1), r["bin_mean"], "o-", ms=3,
                        label=f"{frame} (ρ {_g(r.get('rho'))})")
        ax.axhline(0, color="0.6", lw=1)
        ax.set(xlabel=f"decile of {SERIES_LABEL[s]} (low → high)", ylabel="mean gain |e_mv| − |e_fused| (m)")
        ax.legend(fontsize=7)
    return ("<h2>3. The conditional gain law</h2><p>Gain of the fusion over mv-only per DSM cell, binned by deciles "
            f"of each σ; Spearman ρ between {html.escape(law.get('spearman_between', ''))}; permutation null: "
            f"{html.escape(law.get('permutation', ''))}. σ_mv and H_mv from the mv-only run, H_mono and σ_mono "
            "from the mono-only run (the network's streams do not depend on the fusion mode).</p>"
            + _table(["series", "ρ", "p", "null ρ 95 %", "permutations", "cells"], rows)
            + _table(["diagnostic", "value"], [[k, _g(v) if not isinstance(v, list) else ", ".join(_g(x) for x in v)]
                                               for k, v in (law.get("diagnostics") or {}).items() if k != "about"])
            + _table(["tile", "MAE mv-only (m)", "MAE mono-only (m)", "MAE fused (m)", "mean gain abs (m)",
                      "mean gain relief (m)", "cells"],
                     tiles) + _img(_png(fig), "gain law"))


def _calibration_section(result: dict) -> str:
    cal = result["pooled"]["calibration"]
    rows = []
    for t in result["tiles"] + [{"tier": "pooled", "seed": "", "calibration": cal}]:
        u = t["calibration"] or {}
        for frame in ("abs", "relief"):
            f = u.get(frame) or {}
            cov = f.get("interval_coverage_pct", {})
            rows.append([f"{t['tier']} {t['seed']} {frame}", _g(cov.get("0.683")), _g(cov.get("0.95")),
                         _g(u.get("sigma_mean_m")), _g(f.get("nll")), _g(f.get("ause_m")), _g(f.get("z_rms"))])
    figs = _img(reliability_png(cal), "reliability") + _img(sparsification_png(cal), "sparsification") if cal.get("n") else ""
    return ("<h2>4. Calibration of σ</h2><p>The σ a user gets (the model's own fusion and σ calibration); relief "
            "frame: errors less their median per tile.</p>"
            + _table(["tile / frame", "IC68 (%)", "IC95 (%)", "mean σ (m)", "NLL", "AUSE (m)", "z RMS"], rows) + figs)


def _counterfactual_section(result: dict) -> str:
    rows = []
    for t in result["tiles"]:
        cf = t["counterfactuals"]
        for name, e in cf["variants"].items():
            ch = e.get("change", {})
            rows.append([f"{t['tier']} {t['seed']} {name}", e["what"], _g(cf["normal_abs_mae_m"]),
                         _g(e["score"].get("abs_mae_m")) if "error" not in e["score"] else "refused",
                         _g(e.get("abs_mae_ratio")), _g(ch.get("mean_abs_m")), _g(ch.get("max_abs_m"))])
    pooled = result["pooled"]["counterfactuals"]
    names = [k for k in pooled if isinstance(pooled[k], dict)]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    vals = [pooled["normal_abs_mae_m_mean"]] + [pooled[k]["abs_mae_m_mean"] for k in names]
    ax.bar(range(len(vals)), [v if v is not None else 0 for v in vals])
    ax.set_xticks(range(len(vals)), ["normal"] + names)
    ax.set(ylabel="Abs. MAE, tile mean (m)", title="Counterfactuals on the views")
    return ("<h2>5. Counterfactuals on the views</h2>"
            + _table(["tile / variant", "what", "normal Abs. MAE (m)", "Abs. MAE (m)", "× normal", "mean |ΔH| (m)",
                      "max |ΔH| (m)"], rows) + _img(_png(fig), "counterfactuals"))


def render_html(result: dict) -> str:
    """The page: summary, the five sections, then what was run."""
    summary = "".join(f"<p>{html.escape(line)}</p>" for line in summary_lines(result))
    checks = [[k, v["criterion"], _g(v["value"]), _holds(v)] for k, v in result["checks"].items()]
    meta = (f'<p class="meta">{html.escape(result["date"])} · model {html.escape(result["model"])} · tier '
            f'{html.escape(result["tier"])} · seeds {html.escape(result["seed_range"])} · {result["size_px"]} px · '
            f'δ = {", ".join(_g(d) for d in result["deltas_m"])} m · {result["permutations"]} permutations. '
            "Every number is in experiments.json.</p>")
    body = (meta + f'<div class="summary"><h2>In short</h2>{summary}</div><h2>Checks</h2>'
            + _table(["check", "criterion", "value", "verdict"], checks) + _tracking_section(result)
            + _prop1_section(result) + _gain_section(result) + _calibration_section(result)
            + _counterfactual_section(result))
    return (f'<!DOCTYPE html><html><head><meta charset="utf-8"><title>GeoRay mechanism experiments</title>'
            f"<style>{_CSS}</style></head><body><h1>GeoRay mechanism experiments</h1>{body}</body></html>")
