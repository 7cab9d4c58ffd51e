"""Would another view help? The expected reduction of σ (m) per pixel if one more view were added.

Pure numpy: arrays in, arrays out, one estimator output window at a time. The added view is
taken as one more like the present source views (their geometry, a view of the median disparity
rate), so the only change is the number of views that see a pixel:

- multi-view matching information grows with the number ``n`` of independent source views that
  see the pixel: ``σ_mv' = σ_mv · √(n / (n + 1))`` where the model fused its multi-view stream
  (``n ≥ 0.5``, ``σ_mv`` not NaN);
- where no source sees the pixel, the new view would make it a two-view pixel: ``σ_mv'`` is the
  σ of a single pair in the window, the median over the seen pixels of ``σ_mv · √n``;
- fused as the model fuses (inverse variance, DESIGN.md §4, Eq. fusion):
  ``σ' = (σ_mv'⁻² + σ_mono⁻²)^(−1/2)``;
- both σ and σ' through the model's σ calibration ``σ_cal = √((a·σ)² + b²)``; the gain is
  ``σ_cal(σ) − σ_cal(σ')``, never below 0.

The plane sweep has no monocular stream and no per-pixel visibility: its σ is a matching σ over
all S sources, so ``gain = σ · (1 − √(S / (S + 1)))`` (:func:`sweep_next_view_gain_m`).
"""

from __future__ import annotations

import numpy as np

SEEN_VIEWS = 0.5  # fewer source views than this see a pixel: no multi-view stream there


def pair_sigma_m(sigma_mv_m: np.ndarray, n_views: np.ndarray) -> float:
    """σ_mv of a single pair in a window: the median over seen pixels of ``σ_mv · √n`` (m); NaN if none.

    Args:
        sigma_mv_m: [H, W] multi-view σ (m), NaN where the stream is not used.
        n_views: [H, W] number of source views that see each pixel.
    """
    sigma_mv_m, n_views = np.asarray(sigma_mv_m, np.float64), np.asarray(n_views, np.float64)
    seen = _seen(sigma_mv_m, n_views) & np.isfinite(sigma_mv_m) & (sigma_mv_m > 0)
    if not seen.any():
        return float("nan")
    return float(np.median(sigma_mv_m[seen] * np.sqrt(n_views[seen])))


def sigma_with_one_more_view(sigma_mv_m: np.ndarray, sigma_mono_m: np.ndarray, n_views: np.ndarray) -> np.ndarray:
    """Fused σ' (m) the model would give with one more source view like the present ones.

    Args:
        sigma_mv_m: [H, W] multi-view σ (m); NaN where the model did not use the stream (inf: no
            information in it).
        sigma_mono_m: [H, W] monocular σ (m); inf = no monocular stream.
        n_views: [H, W] number of source views that see each pixel (visible fraction × S).

    Returns:
        [H, W] float64 σ' (m): ``(σ_mv'⁻² + σ_mono⁻²)^(−1/2)`` (module docstring).
    """
    mv = np.asarray(sigma_mv_m, np.float64)
    n = np.asarray(n_views, np.float64)
    seen = _seen(mv, n)
    pair = pair_sigma_m(mv, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        mv_next = np.where(seen, mv * np.sqrt(n / (n + 1.0)), pair)
        inv = _inverse_variance(mv_next) + _inverse_variance(np.asarray(sigma_mono_m, np.float64))
        return 1.0 / np.sqrt(inv)


def next_view_gain_m(sigma_m: np.ndarray, sigma_next_m: np.ndarray, scale: float = 1.0,
                     floor_m: float = 0.0) -> np.ndarray:
    """Calibrated σ now minus calibrated σ with one more view (m), clipped at ≥ 0 (finite where σ is).

    Args:
        sigma_m: [H, W] today's σ (m), before calibration.
        sigma_next_m: [H, W] σ' (m) with one more view, before calibration.
        scale, floor_m: the model's σ calibration ``σ_cal = √((scale·σ)² + floor_m²)``.
    """
    now = np.hypot(scale * np.asarray(sigma_m, np.float64), floor_m)
    later = np.hypot(scale * np.asarray(sigma_next_m, np.float64), floor_m)
    with np.errstate(invalid="ignore"):
        return np.where(now > later, now - later, 0.0)  # 0 where σ' is not smaller (or not defined)


def sweep_next_view_gain_m(sigma_m: np.ndarray, n_sources: int) -> np.ndarray:
    """The plane sweep's gain (m): ``σ · (1 − √(S / (S + 1)))``, S = ``n_sources`` (no calibration)."""
    sigma = np.asarray(sigma_m, np.float64)
    return next_view_gain_m(sigma, sigma * np.sqrt(n_sources / (n_sources + 1.0)))


def network_streams(out: dict, n_sources: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(σ_mv, σ_mono, n) of one window from the network's ``infer`` outputs.

    Args:
        out: ``sigma_mv_m``, ``sigma_mono_m``, ``visible_fraction`` (the mean over the source
            views of the fraction of each ray's hypotheses inside that view) and ``valid`` [H, W].
        n_sources: S, the number of source views; n = visible fraction × S.
    """
    valid = np.asarray(out["valid"], bool)
    mv = np.asarray(out["sigma_mv_m"], np.float64)
    mono = np.asarray(out["sigma_mono_m"], np.float64)
    n = np.asarray(out["visible_fraction"], np.float64) * n_sources
    return np.where(valid, mv, np.nan), mono, np.where(valid, n, 0.0)


def _seen(sigma_mv_m: np.ndarray, n_views: np.ndarray) -> np.ndarray:
    """Pixels some source sees and whose multi-view stream the model used (σ_mv not NaN)."""
    return ~np.isnan(sigma_mv_m) & (n_views >= SEEN_VIEWS)


def _inverse_variance(sigma_m: np.ndarray) -> np.ndarray:
    """σ⁻², 0 where σ is NaN or inf (no such stream)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.square(sigma_m)
    return np.where(np.isfinite(sigma_m) & (sigma_m > 0), inv, 0.0)
