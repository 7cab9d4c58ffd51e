"""The classical plane sweep on the cascade's search: coarse-to-fine hypotheses in image units.

The same search as the network's (:mod:`georay.model.cascade`): a coarse stage over the
window's bracket at the pyramid level where neighbouring hypotheses are at most
``coarse_spacing_px`` apart in the most oblique view, then refinement stages at the finer levels
with K hypotheses per pixel, ``fine_spacing_px`` apart, around the previous stage's height. The
cost is NCC averaged over the source views that see the pixel, winner-take-all with a parabolic
refinement. So the baseline also keeps K and its work per window fixed whatever the bracket.

Per-pixel hypotheses need the source position of each pixel's ray at its own height: it is
the quadratic (Lagrange) interpolation in h of the exact warps at three heights spanning the
stage's range — an RPC ray's image track is a smooth curve, so over a window's bracket the
interpolation error is far below a thousandth of a pixel (tested).
"""

from __future__ import annotations

import numpy as np

from georay.camera.rpc import RPCModel
from georay.model.cascade import coarse_level, level_view, max_disparity_rate, reduce, refinement_step, stage_levels
from georay.model.config import CascadeConfig
from georay.model.rays import Window
from georay.reconstruct.photo import ncc_at, reference_stats, warp_coordinates


def track_table(ref: RPCModel, src: RPCModel, h_lo: float, h_hi: float, shape: tuple[int, int]):
    """Exact warps of every reference pixel at three heights: (heights [3], cols [3, h, w], rows [3, h, w])."""
    hs = np.array([h_lo, 0.5 * (h_lo + h_hi), h_hi], dtype=np.float64)
    warps = [warp_coordinates(ref, src, float(h), *shape) for h in hs]
    return hs, np.stack([w[0] for w in warps]), np.stack([w[1] for w in warps])


def track_at(table, h: np.ndarray):
    """Source (col, row) of each pixel's ray at its own height h [h, w] (quadratic in h)."""
    hs, qc, qr = table
    l0 = (h - hs[1]) * (h - hs[2]) / ((hs[0] - hs[1]) * (hs[0] - hs[2]))
    l1 = (h - hs[0]) * (h - hs[2]) / ((hs[1] - hs[0]) * (hs[1] - hs[2]))
    l2 = (h - hs[0]) * (h - hs[1]) / ((hs[2] - hs[0]) * (hs[2] - hs[1]))
    return l0 * qc[0] + l1 * qc[1] + l2 * qc[2], l0 * qr[0] + l1 * qr[1] + l2 * qr[2]


def ncc_scorer(ref_img, ref: RPCModel, src_imgs, srcs: list[RPCModel], h_lo: float, h_hi: float, patch: int,
               box=None):
    """heights [h, w] (m, within [h_lo, h_hi]) → NCC [h, w] of each pixel's ray at its own height, averaged
    over the source views that see it (NaN where none does).

    Args:
        box: (row0, row1, col0, col1), the part of the crop to score (NaN elsewhere); None = all of it.
            A pixel's score there is exact when it lies ``patch // 2`` pixels inside the box or at the
            crop's own edge (its NCC window sees only pixels of the box).
    """
    full = np.asarray(ref_img, np.float64)
    r0, r1, c0, c1 = box if box is not None else (0, full.shape[0], 0, full.shape[1])
    r = full[r0:r1, c0:c1]
    tables = []
    for s in srcs:
        hs, qc, qr = track_table(ref, s, h_lo, h_hi, full.shape)
        tables.append((hs, qc[:, r0:r1, c0:c1], qr[:, r0:r1, c0:c1]))
    stats = reference_stats(r, patch)

    def score(h: np.ndarray) -> np.ndarray:
        total, count = np.zeros(r.shape), np.zeros(r.shape)
        for img, table in zip(src_imgs, tables):
            v = ncc_at(r, img, *track_at(table, h[r0:r1, c0:c1]), patch, stats)
            ok = np.isfinite(v)
            total += np.where(ok, v, 0.0)
            count += ok
        out = np.full(full.shape, np.nan)
        out[r0:r1, c0:c1] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        return out

    return score


def sweep_stage(ref_img, ref: RPCModel, src_imgs, srcs: list[RPCModel], centre: np.ndarray, step: float,
                k: int, patch: int):
    """One stage: K hypotheses per pixel ``step`` apart around ``centre`` [h, w] (m).

    Returns:
        (height [h, w] m, σ [h, w] m, good [h, w] bool): winner-take-all with parabolic
        refinement, σ = step / √(cost curvature), good = a clear peak (> 0.3) not at an end.
    """
    ladder = (np.arange(k) + 0.5 - 0.5 * k) * step
    lo, hi = float(np.min(centre)) + ladder[0], float(np.max(centre)) + ladder[-1]
    score_of = ncc_scorer(ref_img, ref, src_imgs, srcs, lo - step, hi + step, patch)
    mean = np.stack([np.nan_to_num(score_of(centre + off), nan=-1.0) for off in ladder])
    best = np.argmax(mean, axis=0)
    kk = np.clip(best, 1, k - 2)
    a, b, c = (np.take_along_axis(mean, (kk + d)[None], 0)[0] for d in (-1, 0, 1))
    den = a - 2 * b + c
    frac = np.where(den < -1e-9, np.clip(0.5 * (a - c) / np.where(den < -1e-9, den, -1.0), -0.5, 0.5), 0.0)
    height = centre + ladder[kk] + frac * step
    peak = np.take_along_axis(mean, best[None], 0)[0]
    good = (peak > 0.3) & (best > 0) & (best < k - 1)
    return height, step / np.sqrt(np.maximum(-den, 1e-3)), good


def upsample_nearest(h: np.ndarray, shape) -> np.ndarray:
    """Nearest-neighbour upsampling of a level's heights onto the next level's pixels."""
    ri = np.minimum((np.arange(shape[0]) * h.shape[0]) // shape[0], h.shape[0] - 1)
    ci = np.minimum((np.arange(shape[1]) * h.shape[1]) // shape[1], h.shape[1] - 1)
    return h[np.ix_(ri, ci)]


def _fill(h: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Heights where the match is weak replaced by the median of the good ones (a next-stage centre)."""
    if good.any():
        return np.where(good, h, np.median(h[good]))
    return h


def cascade_sweep(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket, k: int,
                  cfg: CascadeConfig, patch: int = 7):
    """Heights (m, RPC frame, NaN where weak) and σ (m) [H, W] of one window by the cascade's search."""
    ref_window = Window.of(ref_window)
    src_windows = [Window.of(w) for w in src_windows]
    lo, hi = float(bracket[0]), float(bracket[1])
    rho = max_disparity_rate(ref_rpc, src_rpcs, ref_window, 0.5 * (lo + hi))
    f = coarse_level(rho, hi - lo, k, min(ref_window.width, ref_window.height), cfg, 1)
    step = (hi - lo) / k
    height = sigma = good = None
    for j, level in enumerate(stage_levels(f)):
        ref_l, win_l = level_view(ref_rpc, ref_window, level)
        img_l = reduce(ref_img, level)[:win_l.height, :win_l.width]
        srcs = [level_view(r, w, level)[0] for r, w in zip(src_rpcs, src_windows)]
        imgs = [reduce(im, level) for im in src_imgs]
        if j == 0:
            centre = np.full(img_l.shape, 0.5 * (lo + hi))
        else:
            step = refinement_step(level, rho, step, cfg)
            centre = _fill(upsample_nearest(height, img_l.shape), upsample_nearest(good, img_l.shape))
        height, sigma, good = sweep_stage(img_l, ref_l, imgs, srcs, centre, step, k, patch)
    return np.where(good, height, np.nan), sigma
