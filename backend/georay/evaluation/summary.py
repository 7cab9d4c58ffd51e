"""Tile means with bootstrap intervals and paired comparisons of methods over the same tiles.

Each row is the :func:`georay.evaluation.score.headline` of one (method, tile). Tile means are
unweighted; intervals are 95 % percentile bootstraps over tiles; paired differences a − b are
tested with a two-sided sign-flip permutation test. A method is "better" on a tile when its
figure is lower (errors, spreads, NLL, AUSE), nearer zero (bias), or higher (the rest).
"""

from __future__ import annotations

import math

import numpy as np

from georay.evaluation.json_number import json_number

LOWER_IS_BETTER = {"abs_mae_m", "aln_mae_m", "edge_mae_m", "nll", "ause_m", "abs_rmse_m", "abs_nmad_m", "abs_le90_m",
                   "aln_nmad_m", "aln_le90_m"}
NEARER_ZERO_IS_BETTER = {"abs_bias_m"}


def bootstrap_mean(values: np.ndarray, n_boot: int = 2000, seed: int = 0) -> tuple[float | None, list]:
    """Unweighted mean over tiles and its 95 % percentile bootstrap interval (tiles resampled).

    Args:
        values: [T] one number per tile (NaN: undefined for that tile, left out).

    Returns:
        (mean, [low, high]); None entries when no tile has a value.
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return None, [None, None]
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    return json_number(v.mean()), [json_number(np.percentile(means, 2.5)), json_number(np.percentile(means, 97.5))]


def summarize_tiles(rows: list[dict], n_boot: int = 2000, seed: int = 0) -> dict:
    """Per-method tile means with bootstrap intervals, and paired comparisons of methods.

    Args:
        rows: one dict per (method, tile) with keys ``method``, ``tile`` and the
            :func:`georay.evaluation.score.headline` keys.

    Returns:
        ``{"methods": {method: {"n_tiles", "means": {key: {"mean", "ci95", "n"}}}},
        "paired": [{"a", "b", "n_tiles", "metrics": {key: {"mean_diff", "ci95", "p_value",
        "a_better", "n"}}}]}``; differences are a − b over the tiles both scored; the p-value is
        a two-sided paired sign-flip permutation test (exact up to 2^12 tiles' sign patterns,
        else 20 000 random flips).
    """
    methods = list(dict.fromkeys(r["method"] for r in rows))
    keys = [k for k in dict.fromkeys(k for r in rows for k in r) if k not in ("method", "tile", "k")]
    out = {"methods": {}, "paired": []}
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        out["methods"][m] = {"n_tiles": len(mine), "means": _means(mine, keys, n_boot, seed)}
    for i, a in enumerate(methods):
        for b in methods[i + 1 :]:
            out["paired"].append(_paired(rows, a, b, keys, n_boot, seed))
    return out


def _means(rows: list[dict], keys: list[str], n_boot: int, seed: int) -> dict:
    """key → {"mean", "ci95", "n"} over the rows of one method."""
    means = {}
    for key in keys:
        vals = np.array([_nan(r.get(key)) for r in rows])
        mean, ci = bootstrap_mean(vals, n_boot, seed)
        means[key] = {"mean": mean, "ci95": ci, "n": int(np.isfinite(vals).sum())}
    return means


def _paired(rows: list[dict], a: str, b: str, keys: list[str], n_boot: int, seed: int) -> dict:
    """The paired comparison a − b over the tiles both methods scored."""
    ra = {r["tile"]: r for r in rows if r["method"] == a}
    rb = {r["tile"]: r for r in rows if r["method"] == b}
    tiles = [t for t in ra if t in rb]
    comp = {}
    for key in keys:
        va = np.array([_nan(ra[t].get(key)) for t in tiles])
        vb = np.array([_nan(rb[t].get(key)) for t in tiles])
        both = np.isfinite(va) & np.isfinite(vb)
        d = (va - vb)[both]
        mean, ci = bootstrap_mean(d, n_boot, seed)
        if key in NEARER_ZERO_IS_BETTER:
            better = np.abs(va[both]) < np.abs(vb[both])
        else:
            better = (d < 0) if key in LOWER_IS_BETTER else (d > 0)
        comp[key] = {
            "mean_diff": mean,
            "ci95": ci,
            "p_value": json_number(sign_flip_p(d, seed)) if d.size else None,
            "a_better": int(better.sum()),
            "n": int(d.size),
        }
    return {"a": a, "b": b, "n_tiles": len(tiles), "metrics": comp}


def _nan(v) -> float:
    return math.nan if v is None else float(v)


def sign_flip_p(d: np.ndarray, seed: int = 0) -> float:
    """Two-sided p-value of a paired sign-flip permutation test of mean(d) = 0."""
    d = np.asarray(d, float)
    n = d.size
    observed = abs(d.mean())
    if n <= 12:
        signs = 1 - 2 * ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1)
    else:
        signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(20_000, n))
    stats = np.abs((signs * d[None, :]).mean(axis=1))
    return float(np.mean(stats >= observed - 1e-12))
