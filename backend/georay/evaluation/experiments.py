"""The seed paper's mechanism measurements on held-out synthetic tiles (``georay experiments``).

For each held-out seed (≥ 9000 only) of one tier, a tile is made (cached) and reconstructed by
``georay reconstruct``'s pipeline with the model, normally and in the variants each experiment
needs (:mod:`georay.evaluation.experiments_runs`); every DSM is scored by the project's scorer
(:mod:`georay.evaluation.score`, k = 0). The experiments:

1. gauge tracking: every RPC height offset moved by δ ∈ [−10, 10] m; slope, intercept, C_trk,
   C_inv, the monocular relief (:mod:`georay.evaluation.experiments_gauge`);
2. the gauge of Proposition 1: a constant-mode image shift against a tilt of the same size;
   the residual after the best constant, and their ratio (same module, and the camera-level
   residuals of :func:`georay.camera.gauge.gauge_report` beside them);
3. the conditional gain law: the fusion's gain over mv-only by deciles of σ_mono, σ_mv and
   their ratio, Spearman ρ and a permutation null (:mod:`georay.evaluation.experiments_stats`);
4. calibration of σ: reliability, sharpness, NLL, AUSE, both frames (same module);
5. counterfactuals on the views: drop, swap RPCs, permute (:mod:`georay.evaluation.experiments_views`).

What each must show is in :func:`checks`; ``experiments.json`` holds every number,
``experiments.html`` (:mod:`georay.evaluation.experiments_report`) the summary, tables and figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from georay.evaluation import experiments_gauge as gauge
from georay.evaluation import experiments_stats as stats
from georay.evaluation.experiments_runs import NORMAL, TileRuns, on_grid, read_dsm, score_run
from georay.evaluation.experiments_views import PERMUTATION_TOLERANCE_M, counterfactuals

FORMAT = "georay-experiments/1"
SLOPE_TOLERANCE = 1e-6
NETWORK_C_TRK_MAX_M = 1e-6
#: the float64 rounding of a height centre of thousands of metres plus δ, with room
NETWORK_EXACT_C_TRK_MAX_M = 1e-9
C_INV_MAX = 1e-6
PROP1_RATIO_MIN = 1e3
P_MAX = 0.05
SWAP_WORSE_FACTOR = 2.0  #: a swap of two views' RPCs must at least double the Abs. MAE (or be refused)
SIGMA_FACTOR_OK = (0.8, 1.25)  #: σ "can be trusted" (georay.evaluation.report_words.sigma_sentence)


def run_experiments(out, tier: str, seeds: str, size: int, model: str, deltas: int = 9, permutations: int = 1000,
                    device: str = "auto", log=print, progress=None) -> dict:
    """Every experiment on every tile, pooled; the JSON-ready result (see the module docstring).

    Args:
        out: the output folder (tiles, variants and reconstructions are cached there).
        tier: a tier name; seeds: ``A-B`` of held-out seeds; size: tile side (px).
        model: the model file; deltas: values of δ over [−10, 10] m (δ = 0 is the normal run).
        permutations: draws of the gain law's permutation null; device: torch device or ``auto``.
        log: called with one line per run and tile; progress: called with (fraction, stage).

    Raises:
        BadInput: a seed range that is malformed or reaches below the held-out line.
    """
    import datetime

    from georay.evaluation.protocol import synthetic_tile
    from georay.synth.tiers import seed_range

    seed_list = seed_range(seeds, held_out=True)
    out = Path(out)
    shifts = gauge.tracking_deltas(deltas)
    tiles, gains, errors, sigmas = [], [], [], []
    for n, seed in enumerate(seed_list):
        if progress is not None:
            progress(n / len(seed_list), f"{tier} {seed}")
        tile = out / "tiles" / f"{tier}_{seed}"
        runs = TileRuns(out, tile, synthetic_tile(tile, tier, seed, size), model, device, log)
        row, cells, (err, sig) = tile_experiments(runs, shifts, device)
        tiles.append({"tier": tier, "seed": seed, **row})
        gains.append(cells)
        errors.append(err)
        sigmas.append(sig)
        log(f"{tier} {seed}: tracking slope {row['tracking']['slope']}, Prop. 1 ratio "
            f"{row['proposition_1']['ratio_tilt_to_constant']}, Abs. MAE {row['score']['abs_mae_m']}")
    if progress is not None:
        progress(0.97, "pooling")
    result = {"format": FORMAT, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "model": Path(model).name, "model_path": str(model), "tier": tier, "seeds": seed_list,
              "seed_range": seeds, "size_px": size, "deltas_m": shifts, "permutations": permutations,
              "tiles": tiles, "pooled": pool(tiles, gains, errors, sigmas, permutations)}
    result["checks"] = checks(result["pooled"])
    return result


def tile_experiments(runs: TileRuns, shifts: list[float], device: str):
    """The five experiments on one tile.

    Returns:
        (the tile's JSON-ready row, its gain-law cells, its (errors, σ) on Ω_σ).
    """
    from georay.evaluation.score import headline

    normal = runs.run(NORMAL)
    scored = score_run(runs, normal)
    row = {"score": headline(scored.metrics), "bracket_m": normal.info.get("bracket_m"),
           "resolution_m": normal.info.get("resolution_m"), "pointing": normal.info.get("pointing")}
    row["tracking"] = gauge.tracking(runs, shifts)
    row["network_identities"] = gauge.network_identities(runs, shifts, device)
    row["proposition_1"] = {**gauge.proposition_one(runs), "camera_level": _camera_gauge(runs, row["bracket_m"])}
    cells = _gain_cells(runs, scored.error)
    row["gain"] = {"cells": int(cells["abs"].size), "mae_mv_m": cells["mae_mv_m"], "mae_mono_m": cells["mae_mono_m"],
                   "mae_fused_m": cells["mae_fused_m"],
                   "mean_gain_abs_m": float(cells["abs"].mean()) if cells["abs"].size else None,
                   "mean_gain_relief_m": float(cells["relief"].mean()) if cells["relief"].size else None}
    err, sig = stats.calibration_arrays(scored.error, read_dsm(normal.sigma)[0])
    row["calibration"] = scored.metrics.get("uncertainty")
    row["counterfactuals"] = counterfactuals(runs, row["score"])
    return row, cells, (err, sig)


def _gain_cells(runs: TileRuns, error: np.ndarray) -> dict:
    """The gain law's cells of one tile, on the normal run's grid (:func:`experiments_stats.gain_cells`).

    Exact per network ray: the datum d, the streams H̃_mv and H̃_mono, their σs and the cascade do
    not depend on the fusion mode, so ``mv-only`` gives the normal run's H_mv and σ_mv and
    ``mono-only`` its H_mono and σ_mono. Per cell, each run keeps the highest of the cell's rays, which
    may be another ray where the runs' heights differ.
    """
    normal = runs.run(NORMAL)
    mv, mono = runs.run("mv_only", fusion="mv-only"), runs.run("mono_only", fusion="mono-only")
    h_fused = read_dsm(normal.dsm)[0]
    truth = h_fused - error
    if mv.error or mono.error:
        empty = np.zeros(0)
        return stats.gain_cells(empty, empty, empty, empty, empty, empty)
    return stats.gain_cells(h_fused, on_grid(normal.dsm, mv.dsm), on_grid(normal.dsm, mono.dsm), truth,
                            on_grid(normal.dsm, mv.sigma), on_grid(normal.dsm, mono.sigma))


def _camera_gauge(runs: TileRuns, bracket_m) -> dict:
    """Proposition 1 at the camera level (:func:`georay.camera.gauge.gauge_report`): image residuals, px."""
    from georay.camera.gauge import gauge_report
    from georay.camera.views import View

    views = [View.open(str(p)) for p in runs.views()]
    rep = gauge_report([v.rpc for v in views], [(v.width, v.height) for v in views], 0.5 * sum(bracket_m))
    keys = ("constant_residual_max_px", "bump_residual_min_px", "constant_bump_ratio", "plane_residual_max_px",
            "plane_bump_ratio", "displacement_max_px")
    return {k: rep[k] for k in keys}


def _pooled_rms(rows: list[dict]) -> float | None:
    """RMS over every cell of per-tile residual RMS values (weighted by cells)."""
    rows = [r for r in rows if "error" not in r and r.get("cells")]
    n = sum(r["cells"] for r in rows)
    return float(np.sqrt(sum(r["residual_rms_m"] ** 2 * r["cells"] for r in rows) / n)) if n else None


def pool(tiles: list[dict], gains: list[dict], errors, sigmas, permutations: int) -> dict:
    """Every experiment over the tiles (tile means unweighted, cells pooled where a law is over cells)."""
    def tile_values(path):
        vals = []
        for t in tiles:
            v = t
            for key in path:
                v = v.get(key) if isinstance(v, dict) else None
            vals.append(v)
        return vals

    def finite(vals):
        return [float(v) for v in vals if v is not None and np.isfinite(v)]

    tracking = {**gauge.pooled_tracking([t["tracking"] for t in tiles]),
                "float32_spacing_max_m": max(finite(tile_values(("tracking", "float32_spacing_m"))), default=None),
                "c_trk_dsm_max_m": max(finite(tile_values(("tracking", "c_trk_m"))), default=None),
                "network_c_trk_max_m": max(finite(tile_values(("network_identities", "c_trk_max_m"))), default=None),
                "network_float32_spacing_max_m": max(finite(tile_values(("network_identities", "float32_spacing_m"))),
                                                     default=None),
                "network_c_trk_exact_inputs_max_m": max(finite(tile_values(("network_identities",
                                                                            "c_trk_exact_inputs_max_m"))), default=None),
                "network_inputs_changed_max": max((int(v) for v in finite(tile_values(("network_identities",
                                                                                       "inputs_changed_max")))),
                                                  default=None),
                "network_inputs_total": max((int(v) for v in finite(tile_values(("network_identities", "inputs_total")))),
                                            default=None),
                "c_inv_max": max(finite(tile_values(("network_identities", "c_inv"))), default=None),
                "h_mono_max_change_m": max(finite(tile_values(("network_identities", "h_mono_max_change_m"))),
                                           default=None),
                "failed_runs": sum(len(t["tracking"]["failed"]) for t in tiles)}
    const = _pooled_rms([t["proposition_1"]["constant"] for t in tiles])
    tilt = _pooled_rms([t["proposition_1"]["tilt"] for t in tiles])
    ratios = finite(tile_values(("proposition_1", "ratio_tilt_to_constant")))
    found = [(t["proposition_1"]["delta_m"], t["proposition_1"]["constant"]) for t in tiles]
    bracket_off = [abs(c - d) for d, a in found for c in a.get("bracket_change_m", [])]
    pointing = finite([a.get("pointing_change_max_px") for _, a in found])
    prop1 = {"constant_residual_rms_m": const, "tilt_residual_rms_m": tilt,
             "ratio_tilt_to_constant": tilt / const if const and tilt is not None else None,
             "ratio_per_tile_min": min(ratios, default=None), "ratio_per_tile_median": _median(ratios),
             "constant_bracket_error_max_m": max(bracket_off, default=None),
             "constant_pointing_change_max_px": max(pointing, default=None),
             "camera_constant_bump_ratio_min": min(finite(tile_values(("proposition_1", "camera_level",
                                                                      "constant_bump_ratio"))), default=None)}
    return {"tracking": tracking, "proposition_1": prop1, "gain_law": stats.gain_law(gains, permutations),
            "calibration": stats.calibration(errors, sigmas), "counterfactuals": _pooled_counterfactuals(tiles),
            "abs_mae_m_mean": _mean(finite(tile_values(("score", "abs_mae_m"))))}


def _mean(vals):
    return float(np.mean(vals)) if vals else None


def _median(vals):
    return float(np.median(vals)) if vals else None


def _pooled_counterfactuals(tiles: list[dict]) -> dict:
    """Per variant over tiles: mean Abs. MAE, how many failed, the largest change of the DSM."""
    names = list(dict.fromkeys(n for t in tiles for n in t["counterfactuals"]["variants"]))
    out = {"normal_abs_mae_m_mean": _mean([t["score"]["abs_mae_m"] for t in tiles
                                           if t["score"]["abs_mae_m"] is not None])}
    for name in names:
        entries = [t["counterfactuals"]["variants"][name] for t in tiles if name in t["counterfactuals"]["variants"]]
        ok = [e for e in entries if "change" in e]
        maes = [e["score"]["abs_mae_m"] for e in ok if e["score"].get("abs_mae_m") is not None]
        ratios = [e["abs_mae_ratio"] for e in ok if e.get("abs_mae_ratio") is not None]
        out[name] = {"tiles": len(entries), "failed": len(entries) - len(ok), "abs_mae_m_mean": _mean(maes),
                     "abs_mae_ratio_min": min(ratios, default=None), "abs_mae_ratio_mean": _mean(ratios),
                     "max_abs_change_m": max((e["change"]["max_abs_m"] for e in ok
                                              if e["change"]["max_abs_m"] is not None), default=None),
                     "mean_abs_change_m": _mean([e["change"]["mean_abs_m"] for e in ok
                                                 if e["change"]["mean_abs_m"] is not None])}
    return out


def sigma_factor(coverage_pct: float, level: float) -> float:
    """How many σ the errors' ``level`` quantile is, over the z of that level: 1 for a right σ, > 1 too cautious."""
    from statistics import NormalDist

    z = NormalDist().inv_cdf
    c = min(max(float(coverage_pct), 0.5), 99.5) / 100
    return z((1 + c) / 2) / z((1 + level) / 2)


def checks(pooled: dict) -> dict:
    """What must hold, each as {holds (True/False/None when unmeasured), value, criterion}."""
    tr, p1, cf = pooled["tracking"], pooled["proposition_1"], pooled["counterfactuals"]

    def check(value, ok, criterion):
        return {"holds": None if value is None else bool(ok(value)), "value": value, "criterion": criterion}

    out = {
        "tracking_slope": check(tr["slope"], lambda v: abs(v - 1) <= SLOPE_TOLERANCE, f"|slope − 1| ≤ {SLOPE_TOLERANCE:g}"),
        "tracking_c_trk_dsm": check(tr["c_trk_dsm_max_m"], lambda v: v <= (tr["float32_spacing_max_m"] or 0),
                                    "C_trk on the DSM files ≤ the float32 spacing at the tiles' heights"),
        "tracking_c_trk_network": check(tr["network_c_trk_max_m"],
                                        lambda v: v <= max(NETWORK_C_TRK_MAX_M, tr["network_float32_spacing_max_m"] or 0),
                                        f"network C_trk ≤ {NETWORK_C_TRK_MAX_M:g} m or the float32 spacing at its "
                                        "largest relative height (one rounding step of its float32 relief)"),
        "tracking_c_trk_network_exact_inputs": check(
            tr.get("network_c_trk_exact_inputs_max_m"), lambda v: v <= NETWORK_EXACT_C_TRK_MAX_M,
            f"network C_trk ≤ {NETWORK_EXACT_C_TRK_MAX_M:g} m on the inputs exact arithmetic gives (the unshifted "
            "batch, its height centre moved by δ): the network's own arithmetic"),
        "c_inv": check(tr["c_inv_max"], lambda v: v <= C_INV_MAX, f"C_inv ≤ {C_INV_MAX:g}"),
        "mono_relief_unchanged": check(tr["h_mono_max_change_m"], lambda v: v <= C_INV_MAX,
                                       f"max |Δ h_mono| ≤ {C_INV_MAX:g} m"),
        "proposition_1_ratio": check(p1["ratio_tilt_to_constant"], lambda v: v >= PROP1_RATIO_MIN,
                                     f"tilt / constant-mode residual ≥ {PROP1_RATIO_MIN:g}"),
    }
    signs = {"sigma_mv": 1, "sigma_ratio": 1, "sigma_mono": -1}
    for frame in stats.FRAMES:
        for series, sign in signs.items():
            law = pooled["gain_law"].get(frame, {}).get(series, {})
            rho, p = law.get("rho"), law.get("p_value")
            out[f"gain_law_{frame}_{series}"] = check(
                None if rho is None or p is None else rho, lambda v, p=p, s=sign: s * v > 0 and p < P_MAX,
                f"ρ {'>' if sign > 0 else '<'} 0 with permutation p < {P_MAX:g}")
    cal = pooled["calibration"].get("abs", {}).get("interval_coverage_pct", {})
    for level, key in ((0.683, "calibration_68"), (0.95, "calibration_95")):
        out[key] = check(cal.get(f"{level:g}"), lambda v, q=level: SIGMA_FACTOR_OK[0] <= sigma_factor(v, q)
                         <= SIGMA_FACTOR_OK[1], f"the σ scale the {100 * level:g} % interval coverage implies "
                         f"is {SIGMA_FACTOR_OK[0]:g}–{SIGMA_FACTOR_OK[1]:g} (as the score report's σ sentence)")
    perm, swap = cf.get("permute_views", {}), cf.get("swap_rpcs", {})
    out["permutation_invariance"] = check(perm.get("max_abs_change_m"), lambda v: v <= PERMUTATION_TOLERANCE_M,
                                          f"max |ΔH| ≤ {PERMUTATION_TOLERANCE_M:g} m")
    worse = None if not swap else (swap["failed"] == swap["tiles"] or (swap["abs_mae_ratio_min"] or 0) >= SWAP_WORSE_FACTOR)
    out["swap_much_worse"] = {"holds": worse, "value": swap.get("abs_mae_ratio_min"), "refused": swap.get("failed"),
                              "criterion": f"Abs. MAE × ≥ {SWAP_WORSE_FACTOR:g} on every tile, or refused"}
    return out


def write_results(out, result: dict) -> dict:
    """``experiments.json`` (every number) and ``experiments.html`` in ``out``, each written atomically."""
    from georay.evaluation.experiments_report import render_html
    from georay.evaluation.report import write_json
    from georay.io import write_text

    out = Path(out)
    paths = {"json": out / "experiments.json", "html": out / "experiments.html"}
    write_json(paths["json"], result)
    write_text(paths["html"], render_html(result))
    return {k: str(v) for k, v in paths.items()}
