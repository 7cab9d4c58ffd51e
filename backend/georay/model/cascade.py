"""Coarse-to-fine height search in image units (DESIGN.md §4.1, :class:`~georay.model.config.CascadeConfig`).

One window's search, whatever its bracket, GSD and convergence, costs about the same: K
hypotheses per ray at every stage.

- **Spacing from the disparity rate.** ρ_max (px/m) is the largest disparity rate of the source
  views at the window centre (Eq. disprate). K hypotheses over a bracket of B metres lie
  ρ_max·B/K px apart in the most oblique view.
- **The coarse stage** runs on the images reduced f times (block means; the RPCs scaled with
  them), f the smallest power of two at which that spacing is at most ``coarse_spacing_px``
  (capped so that the reduced window keeps ``min_level_px`` pixels a side).
- **Refinement stages** at f/2, …, 1 (at least one, at full resolution): each ray gets K
  hypotheses ``fine_spacing_px`` apart at that level (f_j/ρ_max metres; never coarser than
  half the previous stage's step), centred on the previous stage's height, upsampled.
- **What a refinement cannot reach stays in σ.** A refinement searches ±K·step/2 around the
  previous stage's height, so its σ holds only if that height was within reach. With the previous
  stage's error taken as N(0, (γ·σ_mv)²) (γ = ``reach_sigma_factor``), the expected square of the
  part beyond reach, E[(|X| − R)₊²], summed over the refinements where the multi-view stream is
  used, is what the fused height carries w times (w of Eq. fusion): (w·σ_unreached)² is added to
  the variance of the final σ. A coarse stage unsure of a steep corner or a border strip leaves a
  large σ there even when the fine stage is sharp about its narrow range.

Exactness: every hypothesis is the bracket centre plus a relative offset that depends only on
the images and the shift-invariant geometry, so a shift δ of the vertical origin moves the
result by exactly δ, as in one pass (seed Sec. III-D).
"""

from __future__ import annotations

import math

import numpy as np

from georay.camera.rpc import RPCModel, disparity_rate
from georay.model.config import CascadeConfig
from georay.model.rays import Bracket, Window


def max_disparity_rate(ref_rpc: RPCModel, src_rpcs: list[RPCModel], ref_window: Window, h_m: float) -> float:
    """ρ_max: the largest disparity rate (px/m) of the source views at the window centre."""
    c = ref_window.col0 + 0.5 * ref_window.width
    r = ref_window.row0 + 0.5 * ref_window.height
    rates = [float(disparity_rate(ref_rpc, s, c, r, h_m)[0]) for s in src_rpcs]
    rho = max(rates) if rates else 0.0
    return rho if math.isfinite(rho) and rho > 0 else 1e-6


def height_per_disparity_px(ref_rpc: RPCModel, src_rpcs: list[RPCModel], ref_window: Window, h_m: float) -> float:
    """m = 1/√(Σᵢ ρᵢ²): the height (m) that one pixel of disparity along the rays, common to the
    source views, stands for at the window centre (the least-squares height of a pointing error)."""
    c = ref_window.col0 + 0.5 * ref_window.width
    r = ref_window.row0 + 0.5 * ref_window.height
    total = sum(float(disparity_rate(ref_rpc, s, c, r, h_m)[0]) ** 2 for s in src_rpcs)
    return 1.0 / math.sqrt(total) if math.isfinite(total) and total > 0 else 0.0


def coarse_level(rho_max: float, bracket_m: float, k: int, window_px: int, cfg: CascadeConfig, stride: int) -> int:
    """The pyramid level f (a power of two) of the coarse stage.

    Args:
        rho_max: px/m at full resolution; bracket_m: the bracket's height span (m); k: K.
        window_px: the window's smaller side (full-resolution px); stride: the model's.
    """
    spacing = rho_max * bracket_m / k  # px at full resolution
    need = max(1.0, spacing / cfg.coarse_spacing_px)
    f = max(2 ** math.ceil(math.log2(need) - 1e-9), cfg.min_coarse_level)
    cap = max(1, window_px // max(cfg.min_level_px, stride))
    cap = 2 ** int(math.floor(math.log2(cap)))
    return int(min(f, cap))


def stage_levels(f: int) -> list[int]:
    """The levels of the stages: f (coarse), then f/2, …, 1, and at least one refinement at 1."""
    levels = [f]
    while levels[-1] > 1:
        levels.append(levels[-1] // 2)
    if len(levels) == 1:
        levels.append(1)
    return levels


def refinement_step(level: int, rho_max: float, previous_step_m: float, cfg: CascadeConfig) -> float:
    """Hypothesis step (m) of a refinement stage at ``level``: ``fine_spacing_px`` at that level,
    at most half the previous stage's step."""
    return float(min(cfg.fine_spacing_px * level / rho_max, 0.5 * previous_step_m))


def reduce(image: np.ndarray, f: int) -> np.ndarray:
    """Block mean by f (the image is cropped to a multiple of it), float32."""
    image = np.asarray(image, dtype=np.float32)
    if f == 1:
        return image
    h, w = (image.shape[0] // f) * f, (image.shape[1] // f) * f
    return image[:h, :w].reshape(h // f, f, w // f, f).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def level_view(rpc: RPCModel, window: Window, f: int) -> tuple[RPCModel, Window]:
    """The camera and window of a crop at level f: crop coordinates, the image reduced f times."""
    rpc = rpc.crop(window.col0, window.row0)
    if f > 1:
        rpc = rpc.scaled(1.0 / f)
    return rpc, Window(0, 0, window.width // f, window.height // f)


def unreached_variance_m2(sigma_m: np.ndarray, reach_m: float) -> np.ndarray:
    """E[(|X| − R)₊²] (m²) for X ~ N(0, σ²), R = ``reach_m``: the mean square of an error beyond ±R.

    ``2·((σ² + R²)·Φ(−R/σ) − R·σ·φ(R/σ))``; 0 where σ is 0 (or not finite).
    """
    from scipy.special import ndtr

    sigma = np.asarray(sigma_m, np.float64)
    ok = np.isfinite(sigma) & (sigma > 0)
    s = np.where(ok, sigma, 1.0)
    t = reach_m / s
    v = 2.0 * ((s * s + reach_m * reach_m) * ndtr(-t) - reach_m * s * np.exp(-0.5 * t * t) / math.sqrt(2 * math.pi))
    return np.where(ok, np.maximum(v, 0.0), 0.0)


def upsample_to(h_rel: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Relative heights [ho, wo] → ``shape`` by bilinear interpolation between pixel centres
    (``align_corners=False``), float64. The previous stage's output grid and the next one
    cover the same window."""
    import torch
    import torch.nn.functional as F

    if h_rel.shape == tuple(shape):
        return h_rel.astype(np.float64)
    t = torch.as_tensor(h_rel, dtype=torch.float64)[None, None]
    return F.interpolate(t, size=tuple(shape), mode="bilinear", align_corners=False)[0, 0].numpy()


def infer_cascade(model, ref_image, src_images, ref_rpc, src_rpcs, ref_window: Window, src_windows, sizes,
                  bracket: Bracket, fusion, datum, device) -> tuple[dict, list[dict]]:
    """The stages of one window's search; see the module docstring.

    Args:
        model: :class:`georay.model.network.GeoRayModel` (its ``cfg.cascade``, ``stride`` and
            ``run_stage``).
        ref_image, src_images: crops at full resolution (sources already of one size).
        ref_rpc, src_rpcs: full-image cameras; ref_window, src_windows: their windows.
        sizes: each source crop's own (height, width) before padding to the common size.
        bracket: the window's bracket.

    Returns:
        (the last stage's outputs, as ``run_stage`` gives them, with ``sigma_m`` holding what
        the refinements could not reach and that part alone, w·σ_unreached, in
        ``sigma_unreached_m``; a record
        of every stage: level, step (m), K, output shape).
    """
    cfg, k, stride = model.cfg.cascade, model.num_hypotheses, model.stride
    rho = max_disparity_rate(ref_rpc, src_rpcs, ref_window, bracket.centre_m)
    f = coarse_level(rho, bracket.hi_m - bracket.lo_m, k, min(ref_window.width, ref_window.height), cfg, stride)
    record, out, step, centre, unreached = [], None, bracket.step_m(k), None, None
    caches: dict[int, dict] = {}  # backbone features and monocular relief, once per level
    for j, level in enumerate(stage_levels(f)):
        ref_l, ref_w = level_view(ref_rpc, ref_window, level)
        srcs = [level_view(r, w, level) for r, w in zip(src_rpcs, src_windows)]
        src_sizes = [(h // level, w // level) for h, w in sizes]
        imgs = [reduce(im, level) for im in src_images]
        k_j = k if j == 0 else (cfg.refine_hypotheses or k)
        if j > 0:
            step = refinement_step(level, rho, step, cfg)
            ho, wo = ref_w.height // stride, ref_w.width // stride
            centre = upsample_to(out["h_mv_rel_m"], (ho, wo))  # the previous stage's RPC-frame height
            unreached = unreached_after(out, unreached, (ho, wo), cfg.reach_sigma_factor, 0.5 * k_j * step)
        out = model.run_stage(reduce(ref_image, level), imgs, ref_l, [s[0] for s in srcs], ref_w,
                              [s[1] for s in srcs], src_sizes, bracket, fusion, datum, device,
                              ray_centre_m=centre, ray_step_m=step if j > 0 else None,
                              image_cache=caches.setdefault(level, {}), num_hypotheses=k_j)
        record.append({"level": level, "step_m": float(step), "hypotheses": k_j,
                       "shape": list(out["height_rel_m"].shape)})
    out["sigma_m"], out["sigma_unreached_m"] = with_unreached(out["sigma_m"], out["fusion_weight"], unreached)
    # the last stage's rays are full-image pixels
    out["cols"] = out["cols"] + ref_window.col0
    out["rows"] = out["rows"] + ref_window.row0
    return out, record


def unreached_after(prev: dict, unreached, shape, factor: float, reach_m: float) -> np.ndarray:
    """Variance (m², on the next stage's grid ``shape``) that the refinements up to the next one cannot reach.

    ``unreached`` (the earlier refinements', on the previous grid, or None) plus, where the
    previous stage used its multi-view stream, :func:`unreached_variance_m2` of γ·σ_mv beyond ±``reach_m``.
    """
    var = np.zeros(prev["sigma_mv_m"].shape) if unreached is None else unreached
    if factor > 0:
        sigma = np.where(prev["valid"], factor * prev["sigma_mv_m"].astype(np.float64), 0.0)
        var = var + unreached_variance_m2(sigma, reach_m)
    return upsample_to(var, shape)


def with_unreached(sigma_m: np.ndarray, weight: np.ndarray, unreached) -> tuple[np.ndarray, np.ndarray]:
    """(σ with the unreached part, that part w·σ_unreached), both of ``sigma_m``'s dtype.

    The fused height carries w times the multi-view error the refinements could not reach;
    ``unreached``: its variance (m²) on σ's grid, or None (no refinement).
    """
    unreached_m = np.zeros(sigma_m.shape) if unreached is None else np.sqrt(unreached)
    part = (weight * unreached_m).astype(sigma_m.dtype)
    return np.hypot(sigma_m, part), part
