"""Photometric refinement: the network's heights polished to sub-pixel precision by NCC along their rays.

The network finds the right surface almost everywhere (few blunders, full coverage), but its
sub-pixel precision is a fifth of a pixel or so, and it varies from window to window: on the
Pleiades pair (0.3 px of disparity per metre) two window layouts of the network differ by an NMAD
of 0.82 m, where the plane sweep's differ by 0.15 m (BENCHMARKS.md). Around each full-resolution
pixel's network height, a short classical search recovers that precision: ``K`` hypotheses
``step_px`` apart along the pixel's own ray (in pixels of the most oblique view's track), NCC
over a ``patch`` × ``patch`` window averaged over the source views, winner-take-all with a
parabolic fit (:func:`georay.reconstruct.sweep_cascade.sweep_stage`). The refined height is
taken where the correlation peak is clear (> 0.3, inside the ladder) and within ``gate_px`` of the
network's; elsewhere — water, shadows, occlusions, where the photometry has nothing to say — the
network's height stays. The heights are then averaged back onto the network's output grid.

The search moves with a vertical-origin shift (the ladder is built around the network's heights,
which follow the shift exactly), so the equivariance of DESIGN.md §4 holds. σ is not changed.
"""

from __future__ import annotations

import numpy as np

from georay.reconstruct import propagation

#: hypotheses of the search (odd: one at the network's height)
K = 7
#: their spacing, pixels of the most oblique view's track
STEP_PX = 0.25
#: the largest move the refinement may make, pixels of track
GATE_PX = 0.75
#: NCC window side, pixels
PATCH = 7


def refine_heights(height_m: np.ndarray, stride: int, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window,
                   src_windows, rho_px_per_m: float, sigma_m: np.ndarray | None = None) -> np.ndarray:
    """The network's heights refined photometrically (module docstring).

    Args:
        height_m: [H, W] the network's heights (m, RPC frame) on its output grid, NaN = none.
        stride: reference pixels per output pixel.
        ref_img, src_imgs: the window's crops (full resolution).
        ref_rpc, src_rpcs: full-image cameras; ref_window, src_windows: their windows (col0, row0, w, h).
        rho_px_per_m: the largest disparity rate among the sources (px/m) at the window's height.
        sigma_m: [H, W] σ (m) of ``height_m``; where given, the uncertain heights first try their
            neighbours' (:mod:`georay.reconstruct.propagation`).

    Returns:
        [H, W] float64 heights (m), NaN where ``height_m`` is NaN.
    """
    from georay.model.cascade import level_view
    from georay.model.rays import Window
    from georay.reconstruct.sweep_cascade import ncc_scorer, sweep_stage, upsample_nearest

    h = np.asarray(height_m, np.float64)
    ok = np.isfinite(h)
    if not ok.any() or rho_px_per_m <= 0:
        return h.copy()
    rows, cols = ref_img.shape
    full = upsample_nearest(h, (rows, cols))
    seen = np.isfinite(full)
    centre = np.where(seen, full, float(np.median(h[ok])))
    ref_cam = level_view(ref_rpc, Window.of(ref_window), 1)[0]
    src_cams = [level_view(r, Window.of(w), 1)[0] for r, w in zip(src_rpcs, src_windows)]
    if sigma_m is not None:
        sig = upsample_nearest(np.asarray(sigma_m, np.float64), (rows, cols))
        may = seen & np.isfinite(sig) & (sig * rho_px_per_m > propagation.SIGMA_TRACK_PX)
        if may.any():
            # only the uncertain pixels' scores count: those of their box (with the NCC window's margin)
            lo, hi = float(centre.min()), float(centre.max())
            pad = max(1.0, 0.01 * (hi - lo))  # the candidates are heights of this window
            score = ncc_scorer(ref_img, ref_cam, src_imgs, src_cams, lo - pad, hi + pad, propagation.PATCH,
                               box_around(may, propagation.PATCH // 2))
            centre = propagation.propagate(centre, may, score)
    found, _, good = sweep_stage(np.asarray(ref_img, np.float64), ref_cam, src_imgs, src_cams, centre,
                                 STEP_PX / rho_px_per_m, K, PATCH)
    take = good & seen & (np.abs(found - centre) <= GATE_PX / rho_px_per_m)
    refined = np.where(take, found, centre)
    oh, ow = h.shape
    refined = np.pad(refined, ((0, max(0, oh * stride - rows)), (0, max(0, ow * stride - cols))), mode="edge")
    blocks = refined[:oh * stride, :ow * stride].reshape(oh, stride, ow, stride).mean(axis=(1, 3))
    return np.where(ok, blocks, np.nan)


def box_around(mask: np.ndarray, margin: int) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1) of the pixels of ``mask``, widened by ``margin`` and kept inside the array."""
    rows, cols = np.nonzero(mask)
    h, w = mask.shape
    return (max(int(rows.min()) - margin, 0), min(int(rows.max()) + 1 + margin, h),
            max(int(cols.min()) - margin, 0), min(int(cols.max()) + 1 + margin, w))
