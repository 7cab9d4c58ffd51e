"""Scores of a predicted height uncertainty σ: Gaussian NLL, interval coverage, sparsification, AUSE.

On Ω_σ = Ω_eval ∩ {σ finite, σ > 0} (σ is the 1-sigma height uncertainty, metres): the
absolute-frame residual r = e = H − H*; the relief-frame residual r̃ = e − median(e).

- Gaussian NLL = mean of ½ ln(2π σ²) + r²/(2σ²) in nats (both frames).
- Interval coverage at level q = 100 · fraction of |r| ≤ z_q σ with z_q = Φ⁻¹((1 + q)/2),
  q ∈ {0.683, 0.95} (both frames), and a reliability curve over q = 0.05 … 0.95, 0.99.
- Sparsification: remove the fraction f ∈ {0, 0.01, …, 0.99} of pixels with the largest σ and
  take the MAE of |r| of the rest; the oracle removes the largest |r| first.
  AUSE = ∫₀^0.99 (MAE_σ(f) − MAE_oracle(f)) df (trapezoid), metres, absolute frame (``ause_m``)
  and relief frame. 0 means σ orders errors perfectly.
"""

from __future__ import annotations

import numpy as np

from georay.evaluation.json_number import json_number

INTERVAL_LEVELS = (0.683, 0.95)
RELIABILITY_LEVELS = tuple(np.round(np.arange(0.05, 0.951, 0.05), 2).tolist()) + (0.99,)
SPARSIFICATION_FRACTIONS = np.round(np.arange(0.0, 0.991, 0.01), 2)


def sparsification(abs_err: np.ndarray, order: np.ndarray, fractions=SPARSIFICATION_FRACTIONS) -> np.ndarray:
    """MAE of the pixels left after removing the fraction f ranked first by ``order``.

    Args:
        abs_err: [N] absolute errors (metres).
        order: [N] permutation ranking the pixels, first removed first (largest σ first, or
            largest |error| first for the oracle).
        fractions: removed fractions in [0, 1).

    Returns:
        [len(fractions)] MAE in metres.
    """
    e = np.asarray(abs_err, float)[order]
    n = e.size
    tail = np.concatenate([np.cumsum(e[::-1])[::-1], [0.0]])  # tail[i] = sum of e[i:]
    removed = np.minimum(np.floor(np.asarray(fractions) * n).astype(int), n - 1)
    return tail[removed] / (n - removed)


def ause(abs_err: np.ndarray, sigma: np.ndarray, fractions=SPARSIFICATION_FRACTIONS,
         sigma_order: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Area under the sparsification error: (AUSE in metres, σ curve, oracle curve).

    Args:
        abs_err: [N] absolute errors (metres); sigma: [N] predicted σ (metres).
        sigma_order: optional precomputed ``argsort(-sigma, stable)``.
    """
    if sigma_order is None:
        sigma_order = np.argsort(-np.asarray(sigma, float), kind="stable")
    by_sigma = sparsification(abs_err, sigma_order, fractions)
    oracle = sparsification(np.sort(abs_err)[::-1], np.arange(abs_err.size), fractions)
    gap = by_sigma - oracle
    area = float(np.sum(0.5 * (gap[1:] + gap[:-1]) * np.diff(fractions)))
    return area, by_sigma, oracle


def interval_coverage(residual: np.ndarray, sigma: np.ndarray, levels) -> dict:
    """Empirical coverage in % of the central Gaussian intervals ±z_q σ, for each level q."""
    from scipy.special import ndtri

    a = np.abs(residual)
    return {f"{q:g}": json_number(100.0 * np.mean(a <= ndtri(0.5 + q / 2.0) * sigma)) for q in levels}


def gaussian_nll(residual: np.ndarray, sigma: np.ndarray) -> float | None:
    """Mean Gaussian negative log-likelihood (nats) of residuals (m) under N(0, σ²)."""
    return json_number(np.mean(0.5 * np.log(2 * np.pi * sigma**2) + residual**2 / (2 * sigma**2)))


def uncertainty_metrics(err: np.ndarray, sigma: np.ndarray) -> dict:
    """NLL, interval coverage, reliability and sparsification of σ, in both frames.

    Args:
        err: [N] absolute-frame errors H − H* (metres) on Ω_σ.
        sigma: [N] predicted 1-sigma (metres), finite and > 0.
    """
    relief = err - np.median(err)
    out = {"n": int(err.size), "sigma_mean_m": json_number(np.mean(sigma))}
    order = np.argsort(-sigma, kind="stable")
    for frame, r in (("abs", err), ("relief", relief)):
        area, curve, oracle = ause(np.abs(r), sigma, sigma_order=order)
        out[frame] = {
            "nll": gaussian_nll(r, sigma),
            "interval_coverage_pct": interval_coverage(r, sigma, INTERVAL_LEVELS),
            "reliability_pct": interval_coverage(r, sigma, RELIABILITY_LEVELS),
            "z_rms": json_number(np.sqrt(np.mean((r / sigma) ** 2))),
            "ause_m": json_number(area),
            "sparsification_mae_m": [float(v) for v in curve],
            "oracle_mae_m": [float(v) for v in oracle],
        }
    out["fractions"] = [float(f) for f in SPARSIFICATION_FRACTIONS]
    out["reliability_levels"] = list(RELIABILITY_LEVELS)
    return out
