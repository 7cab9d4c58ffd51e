"""Experiments 3 and 4 of ``georay experiments``: the conditional gain law and σ calibration, and their statistics.

3. **Gain law.** The fusion's gain over the multi-view stream alone, per DSM cell,
   g = |e_mv| − |e_fused| (m; e = H − H*, positive where fusing helped), binned by deciles of σ_mono,
   of σ_mv and of their ratio σ_mv / σ_mono (which sets the fusion weight w), pooled over tiles.
   Per series: the bins' centres (mean σ of the cells in the bin) and mean gains, Spearman's ρ
   between them, and a permutation null: the cells' σ labels are permuted within each tile (the
   gain of a cell stays with its tile; the bins are re-formed from the permuted labels), ρ is
   recomputed, p = (1 + #{|ρ_perm| ≥ |ρ|}) / (1 + n_perm), two-sided. Neighbouring cells are
   correlated, so this null is optimistic about p; the ρ itself is what the law predicts:
   ρ > 0 for σ_mv and the ratio (the fusion leans on the monocular relief where the rays are
   unsure), ρ < 0 for σ_mono. Both frames: absolute (e as scored) and relief (each stream's e
   less its median over the tile).
4. **Calibration.** The σ a user gets (the model's own fusion, its σ calibration applied) against
   the errors, per tile and pooled: coverage of ±z σ at :data:`georay.evaluation.uncertainty.RELIABILITY_LEVELS`,
   sharpness (mean σ), Gaussian NLL, AUSE with the σ and oracle sparsification curves, in the
   absolute frame and the relief frame (errors less their median, per tile), by
   :func:`georay.evaluation.uncertainty.uncertainty_metrics`.
"""

from __future__ import annotations

import numpy as np

from georay.evaluation.json_number import json_number

N_BINS = 10
SERIES = ("sigma_mono", "sigma_mv", "sigma_ratio")  #: what the gains are binned by
FRAMES = ("abs", "relief")


def spearman(x, y) -> float | None:
    """Spearman's rank correlation of two [N] arrays (average ranks for ties); None if either is constant."""
    from scipy.stats import rankdata

    rx, ry = rankdata(np.asarray(x, float)), rankdata(np.asarray(y, float))
    if rx.size < 2 or np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def rank_bins(values: np.ndarray, n_bins: int = N_BINS) -> np.ndarray:
    """[N] bin index 0..n_bins−1 of each value: equal-count bins by rank (deciles for 10; ties split by position)."""
    order = np.argsort(np.asarray(values, float), kind="stable")
    bins = np.empty(order.size, dtype=np.int64)
    bins[order] = (np.arange(order.size) * n_bins) // max(order.size, 1)
    return bins


def bin_means(bins: np.ndarray, values: np.ndarray, n_bins: int = N_BINS) -> np.ndarray:
    """[n_bins] mean of ``values`` per bin (NaN for an empty bin)."""
    count = np.bincount(bins, minlength=n_bins)
    total = np.bincount(bins, weights=values, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count


class WithinGroups:
    """Random permutations of 0..N−1 that move each index only within its group (a tile)."""

    def __init__(self, groups: np.ndarray, seed: int = 0):
        groups = np.asarray(groups)
        self.size = groups.size
        self.sets = [np.flatnonzero(groups == g) for g in np.unique(groups)]
        self.rng = np.random.default_rng(seed)

    def draw(self) -> np.ndarray:
        perm = np.arange(self.size)
        for idx in self.sets:
            perm[idx] = idx[self.rng.permutation(idx.size)]
        return perm


def binned_correlations(labels: dict, responses: dict, groups=None, n_perm: int = 1000, seed: int = 0,
                        n_bins: int = N_BINS) -> dict:
    """ρ between bin centre and mean response over equal-count bins of each label, with a permutation null.

    Permuting the cells' labels within their groups is the same, in distribution, as permuting
    the responses within them with the bins kept; one permutation of the responses serves every
    label, so all series share the draws.

    Args:
        labels: name → [N] the binned quantity (a σ); responses: name → [N] the quantity averaged
            per bin (a gain); groups: [N] group (tile) of each cell (None: one group).
        n_perm: permutations of the null.

    Returns:
        ``{response: {label: {bin_centre, bin_mean, bin_count, bin_edges, rho, p_value, n_perm,
        null_rho_quantiles (2.5, 50, 97.5 %), n}}}``.
    """
    n = next(iter(labels.values())).size
    perms = WithinGroups(np.zeros(n, np.int64) if groups is None else groups, seed)
    bins = {k: rank_bins(v, n_bins) for k, v in labels.items()}
    centre = {k: bin_means(bins[k], np.asarray(v, float), n_bins) for k, v in labels.items()}
    null = {(r, k): [] for r in responses for k in labels}
    for _ in range(n_perm):
        perm = perms.draw()
        for r, values in responses.items():
            moved = np.asarray(values, float)[perm]
            for k in labels:
                rho = spearman(centre[k], bin_means(bins[k], moved, n_bins))
                null[(r, k)].append(0.0 if rho is None else rho)
    out: dict = {}
    for r, values in responses.items():
        out[r] = {}
        for k, label in labels.items():
            mean = bin_means(bins[k], np.asarray(values, float), n_bins)
            rho, dist = spearman(centre[k], mean), np.asarray(null[(r, k)])
            p = None if rho is None or not n_perm else float((1 + np.sum(np.abs(dist) >= abs(rho) - 1e-12)) / (1 + n_perm))
            out[r][k] = {"bin_centre": [json_number(v) for v in centre[k]], "bin_mean": [json_number(v) for v in mean],
                         "bin_count": np.bincount(bins[k], minlength=n_bins).tolist(),
                         "bin_edges": [float(v) for v in np.quantile(label, np.linspace(0, 1, n_bins + 1))],
                         "rho": rho, "p_value": p, "n_perm": int(n_perm), "n": int(n),
                         "null_rho_quantiles": [float(v) for v in np.quantile(dist, [0.025, 0.5, 0.975])]
                         if n_perm else []}
    return out


def binned_correlation(label, response, groups=None, n_perm: int = 1000, seed: int = 0, n_bins: int = N_BINS) -> dict:
    """:func:`binned_correlations` of one label and one response."""
    return binned_correlations({"x": np.asarray(label, float)}, {"y": np.asarray(response, float)}, groups, n_perm,
                               seed, n_bins)["y"]["x"]


def gain_cells(h_fused, h_mv, h_mono, truth, sigma_mv, sigma_mono) -> dict:
    """The cells of one tile with every input ([N] each): the gains in both frames, the three
    labels, and each stream's relief-frame error (for the diagnostics of :func:`gain_law`)."""
    ok = np.isfinite(h_fused) & np.isfinite(h_mv) & np.isfinite(h_mono) & np.isfinite(truth)
    ok &= np.isfinite(sigma_mv) & np.isfinite(sigma_mono) & (sigma_mv > 0) & (sigma_mono > 0)
    e_f, e_mv, e_mono = (h_fused - truth)[ok], (h_mv - truth)[ok], (h_mono - truth)[ok]

    def relief(e):
        return e - np.median(e) if e.size else e

    s_mv, s_mono = sigma_mv[ok], sigma_mono[ok]
    return {"abs": np.abs(e_mv) - np.abs(e_f), "relief": np.abs(relief(e_mv)) - np.abs(relief(e_f)),
            "sigma_mv": s_mv, "sigma_mono": s_mono, "sigma_ratio": s_mv / s_mono,
            "err_mv": np.abs(relief(e_mv)), "err_mono": np.abs(relief(e_mono)),
            "mae_mv_m": json_number(np.mean(np.abs(e_mv))) if e_mv.size else None,
            "mae_mono_m": json_number(np.mean(np.abs(e_mono))) if e_mono.size else None,
            "mae_fused_m": json_number(np.mean(np.abs(e_f))) if e_f.size else None}


def gain_law(tiles: list[dict], n_perm: int, seed: int = 0) -> dict:
    """Experiment 3 over the tiles' :func:`gain_cells` (module docstring): every series in both frames.

    Returns:
        ``{frame: {"mean_gain_m", series: binned_correlation result}}``, the cells and the method.
    """
    out: dict = {"cells": int(sum(t["abs"].size for t in tiles)), "n_bins": N_BINS,
                 "permutation": "the cells' sigma labels, within each tile",
                 "spearman_between": "bin centre (mean sigma of the bin) and mean gain of the bin"}
    if out["cells"] < N_BINS:
        return {**out, **{frame: {"mean_gain_m": None} for frame in FRAMES}}
    groups = np.concatenate([np.full(t["abs"].size, i) for i, t in enumerate(tiles)])
    labels = {k: np.concatenate([t[k] for t in tiles]) for k in SERIES}
    gains = {f: np.concatenate([t[f] for t in tiles]) for f in FRAMES}
    found = binned_correlations(labels, gains, groups, n_perm, seed)
    for frame in FRAMES:
        out[frame] = {"mean_gain_m": json_number(gains[frame].mean()), **found[frame]}
    out["diagnostics"] = _diagnostics(labels, {k: np.concatenate([t[k] for t in tiles]) for k in ("err_mv", "err_mono")})
    return out


def _diagnostics(labels: dict, errors: dict) -> dict:
    """Why a gain law holds or not: does each σ rank its own stream's errors (relief frame), and how
    much weight the fusion gives the rays (w = σ_mv⁻² / (σ_mv⁻² + σ_mono⁻²), from the σs)."""
    own = binned_correlations({"sigma_mv": labels["sigma_mv"], "sigma_mono": labels["sigma_mono"]}, errors, n_perm=0)
    w = 1.0 / (1.0 + labels["sigma_ratio"] ** 2)
    return {"rho_sigma_mv_vs_err_mv": own["err_mv"]["sigma_mv"]["rho"],
            "rho_sigma_mono_vs_err_mono": own["err_mono"]["sigma_mono"]["rho"],
            "mae_relief_mv_m": json_number(errors["err_mv"].mean()),
            "mae_relief_mono_m": json_number(errors["err_mono"].mean()),
            "fusion_weight_mean": json_number(w.mean()),
            "fusion_weight_quantiles": [float(v) for v in np.quantile(w, [0.1, 0.5, 0.9])],
            "about": "Spearman rho between decile centre of a sigma and the mean |relief error| of its own stream; "
                     "w the multi-view weight the sigmas give"}


def calibration(errors: list[np.ndarray], sigmas: list[np.ndarray]) -> dict:
    """Experiment 4 pooled over tiles: :func:`uncertainty_metrics` of the absolute errors, and its
    absolute frame on the errors less each tile's median (the relief frame, centred per tile).

    Args:
        errors, sigmas: per tile, [N_t] absolute-frame errors H − H* (m) and σ (m) on Ω_σ.
    """
    from georay.evaluation.uncertainty import uncertainty_metrics

    keep = [(e, s) for e, s in zip(errors, sigmas) if e.size]
    if not keep:
        return {"n": 0}
    err = np.concatenate([e for e, _ in keep])
    sig = np.concatenate([s for _, s in keep])
    pooled = uncertainty_metrics(err, sig)
    relief = uncertainty_metrics(np.concatenate([e - np.median(e) for e, _ in keep]), sig)
    pooled["relief"] = relief["abs"]
    pooled["relief_centring"] = "per tile"
    return pooled


def calibration_arrays(error: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (error, σ) pairs of one tile on Ω_σ (both finite, σ > 0), [N] each."""
    ok = np.isfinite(error) & np.isfinite(sigma) & (sigma > 0)
    return error[ok], sigma[ok]
