"""A spatial prior for two views: heights the matching could not fix, filled from their confident neighbours.

With two views every height rests on a single pair: where it cannot match (water and other
textureless ground, the strips next to buildings that one view sees and the other does not, the
tile edge seen by the reference alone) there is no third view to fall back on, and the network's
σ there is large (on validation L1 with two views, the cells off by more than 3 m are 8 % of the
cells and 45 % of the absolute error, with a median σ of 5.7 m against 1.0 m over all cells).
There the surface is better told by its confident neighbours. This is normalized convolution
(Knutsson & Westin, 1993) with the network's inverse variances as the certainty, fused into the
pixel's own estimate by inverse variance:

- at each scale s (a Gaussian of s reference pixels), the neighbours' estimate
  ``H_s = G_s ∗ (c·H) / G_s ∗ c``, ``c = 1/max(σ, σ_min)²``, and its variance
  ``v_s = κ·var_s + 1 / G_s ∗ c``, ``var_s`` the certainty-weighted spread of H about ``H_s`` (the
  local relief the smoothing would flatten: a building edge makes a neighbourhood estimate poor);
- the pixel's own estimate keeps its weight ``1/σ²``; each scale's estimate enters with
  ``g(σ)/v_s``, where the gate ``g(σ) = 1 / (1 + (σ_gate / σ)⁴)`` lets only the uncertain pixels
  take their neighbours' heights (a confident one keeps its own: g(σ_gate / 2) ≈ 0.06).

σ is left as the network gave it: the neighbours' estimate comes from the same heights, and on the
cells it changes the error is still as large as the network's σ says more often than not.

With three or more views the prior is not used: on validation it made L1 worse (the third view
resolves the edges it would blur). The constants were chosen on validation tiles (seeds
8000–8009, L1 and L2, the shipped model; BENCHMARKS.md); held-out tiles only measured them.
"""

from __future__ import annotations

import numpy as np

#: scales of the neighbours' estimates, reference pixels (Gaussian standard deviations)
SCALES_PX = (2.0, 8.0, 32.0)
#: weight of the local relief in a neighbourhood estimate's variance
KAPPA = 4.0
#: σ (m) above which a pixel takes its neighbours' heights (the gate's half point)
SIGMA_GATE_M = 3.0
#: the smallest σ (m) a certainty is taken from (a near-zero σ would own its whole neighbourhood)
SIGMA_MIN_M = 0.2
#: the prior is used with this many source views or fewer
MAX_SOURCES = 1


def applies(n_sources: int) -> bool:
    """Whether a window with ``n_sources`` source views gets the spatial prior."""
    return n_sources <= MAX_SOURCES


def fill_from_neighbours(height_m: np.ndarray, sigma_m: np.ndarray, stride: int = 1,
                         scales_px=SCALES_PX, kappa: float = KAPPA, sigma_gate_m: float = SIGMA_GATE_M,
                         sigma_min_m: float = SIGMA_MIN_M) -> np.ndarray:
    """Heights with the uncertain pixels fused with their confident neighbours' estimates (module docstring).

    Args:
        height_m, sigma_m: [H, W] heights and σ (m) of one window's output pixels; NaN = none.
        stride: reference pixels per output pixel (the scales are in reference pixels).

    Returns:
        [H, W] float64 heights (m); NaN where ``height_m`` or ``sigma_m`` is NaN or σ ≤ 0.
    """
    from scipy.ndimage import gaussian_filter

    h = np.asarray(height_m, np.float64)
    s = np.asarray(sigma_m, np.float64)
    ok = np.isfinite(h) & np.isfinite(s) & (s > 0)
    if not ok.any():
        return np.where(ok, h, np.nan)
    centre = float(np.median(h[ok]))  # heights about the window's median: the spread stays exact in float64
    hz = np.where(ok, h - centre, 0.0)
    c = np.where(ok, 1.0 / np.maximum(s, sigma_min_m) ** 2, 0.0)
    own = np.where(ok, 1.0 / np.where(ok, s, 1.0) ** 2, 0.0)
    gate = np.where(ok, 1.0 / (1.0 + (sigma_gate_m / np.where(ok, s, 1.0)) ** 4), 0.0)
    num, den = own * hz, own.copy()
    for scale in scales_px:
        sd = scale / stride
        wsum = np.maximum(gaussian_filter(c, sd, mode="constant"), 1e-300)
        h_s = gaussian_filter(c * hz, sd, mode="constant") / wsum
        spread = np.maximum(gaussian_filter(c * hz * hz, sd, mode="constant") / wsum - h_s * h_s, 0.0)
        w_s = gate / (kappa * spread + 1.0 / wsum)
        num += w_s * h_s
        den += w_s
    return np.where(ok, centre + num / np.where(ok, den, 1.0), np.nan)
