"""Classical photo-consistency along RPC rays: the coarse height sweep and the pointing correction.

Both run before the network, from the images and RPCs alone (SatGauge's leakage rule):

- :func:`sweep_bracket` — a plane sweep over the RPC height range at a coarse image scale, then
  again inside the found range at a finer scale, gives the tile's height bracket. The RPC
  height offset of a full-scene product can be hundreds of metres from a crop's terrain.
- :func:`relative_pointing` — tie points between the reference and a source view, matched in
  the reference geometry after resampling the source at the sweep height, give the epipolar
  residual of each tie; a constant + linear image bias across the epipolar direction is
  fitted robustly (as S2P's pointing correction does). The along-epipolar part is a height
  change — the datum gauge — and is left to ground control.

Everything is numpy (scipy for sampling and box filters). Image coordinates are GDAL's
(pixel centre at +0.5); ``image[i, j]`` is the pixel whose centre is (j + 0.5, i + 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from georay.camera.rpc import ImageBias, RPCModel, disparity_rate
from georay.errors import BadInput
from georay.reconstruct.photo import box_filter, downsample, ncc_volume, sample


@dataclass(frozen=True)
class SweepResult:
    """Outcome of the coarse sweep: bracket (metres, RPC frame) and its evidence."""

    lo_m: float
    hi_m: float
    median_m: float
    confident_fraction: float
    step_m: float
    height_map: np.ndarray  # [h, w] best height per coarse pixel (NaN where not confident)
    factor: int  # reference pixels per coarse pixel
    origin: tuple[float, float] = (0.0, 0.0)  # (col, row) of this view's pixel 0 in the swept image
    scale: float = 1.0  # this view's pixels per pixel of the swept image

    def height_at(self, col, row) -> np.ndarray:
        """Sweep height at reference pixel coordinates (nearest coarse pixel; median where unknown)."""
        col = (np.asarray(col) + self.origin[0] * self.scale) / (self.scale * self.factor)
        row = (np.asarray(row) + self.origin[1] * self.scale) / (self.scale * self.factor)
        i = np.clip((row // 1).astype(int), 0, self.height_map.shape[0] - 1)
        j = np.clip((col // 1).astype(int), 0, self.height_map.shape[1] - 1)
        h = self.height_map[i, j]
        return np.where(np.isfinite(h), h, self.median_m)

    def view(self, col0: float, row0: float, scale: float = 1.0) -> SweepResult:
        """The same sweep for a crop at (col0, row0) of an image ``scale`` × this one's size (e.g. a
        full-resolution window of a sweep run on a decimated image)."""
        import dataclasses

        return dataclasses.replace(self, origin=(self.origin[0] + col0 / (scale * self.scale),
                                                 self.origin[1] + row0 / (scale * self.scale)),
                                   scale=self.scale * scale)


def _sweep_once(ref_img, ref, src_imgs, srcs, lo, hi, factor, parallax_step_px, patch, max_k=512):
    ref_s = downsample(ref_img, factor)
    ref_m = ref.scaled(1.0 / factor)
    src_s = [downsample(im, factor) for im in src_imgs]
    src_m = [m.scaled(1.0 / factor) for m in srcs]
    h, w = ref_s.shape
    c, r = w / 2.0, h / 2.0
    rho = max(float(disparity_rate(ref_m, s, c, r, 0.5 * (lo + hi))[0]) for s in src_m)
    step = parallax_step_px / max(rho, 1e-9)
    k = int(np.clip(np.ceil((hi - lo) / step) + 1, 8, max_k))
    heights = np.linspace(lo, hi, k)
    score = np.zeros((k, h, w), dtype=np.float32)
    count = np.zeros((k, h, w), dtype=np.float32)
    for im, m in zip(src_s, src_m):
        v = ncc_volume(ref_s, ref_m, im, m, heights, patch=patch)
        ok = np.isfinite(v)
        score += np.where(ok, v, 0.0)
        count += ok
    with np.errstate(invalid="ignore"):
        mean = np.where(count > 0, score / np.maximum(count, 1), -np.inf)
    best = np.argmax(mean, axis=0)
    peak = np.take_along_axis(mean, best[None], 0)[0]
    # a confident pixel: a clear peak, not at the edge of the sweep, seen by every source view
    # (near the image borders a peak one view alone sees is often a stray match that widens the bracket)
    seen = np.take_along_axis(count, best[None], 0)[0] >= len(src_s)
    confident = (peak > 0.6) & (best > 0) & (best < k - 1) & seen
    return heights, best, confident, heights[1] - heights[0]


COARSE_PX = 128  # stage-1 sweep image size across, px
#: Share (%) of the confident sweep heights left out at each end of a bracket: a few stray matches.
#: It was 2 %, which cut off a tower's roofs or a hill in a tile's corner (held-out L1/L3: up to 7 %
#: of the truth outside the scene bracket, errors of 20–30 m there that σ did not flag).
BRACKET_TRIM_PCT = 0.5
SCENE_MARGIN_FRACTION = 0.2  #: the scene bracket's margin, a share of its trimmed span


def trimmed_range(hs: np.ndarray, margin_fraction: float, min_margin_m: float) -> tuple[float, float, float]:
    """(lo, median, hi) of a bracket from confident sweep heights ``hs`` (m): the range between the
    :data:`BRACKET_TRIM_PCT` percentiles, widened at each end by max(``min_margin_m``,
    ``margin_fraction`` × that range). Heights in, heights out: it shifts exactly with the vertical origin."""
    lo, med, hi = np.percentile(hs, [BRACKET_TRIM_PCT, 50.0, 100.0 - BRACKET_TRIM_PCT])
    margin = max(min_margin_m, margin_fraction * (hi - lo))
    return float(lo - margin), float(med), float(hi + margin)


def sweep_factors(size_px: int, coarse_px: int = COARSE_PX) -> tuple[int, int]:
    """Decimation factors of the two sweep stages for an image ``size_px`` across (the second
    is also the one pass of a sweep ``within`` a known bracket)."""
    first = max(1, int(round(size_px / coarse_px)))
    return first, max(1, first // 2)


def sweep_bracket(ref_img: np.ndarray, ref: RPCModel, src_imgs: list[np.ndarray], srcs: list[RPCModel],
                  coarse_px: int = COARSE_PX, margin_m: float | None = None, patch: int = 7,
                  within: tuple[float, float] | None = None) -> SweepResult:
    """Height bracket of a tile from its images and RPCs alone.

    Stage 1 sweeps the whole RPC height range (h_off ± h_scale of the reference) with the images
    reduced to about ``coarse_px`` pixels across; stage 2 sweeps that result at twice the
    resolution. The bracket is the trimmed range of confident heights plus a margin
    (:func:`trimmed_range`).

    Equivariance: every hypothesis is anchored to the RPC height offset, so shifting every RPC's
    height offset by δ shifts the bracket by exactly δ.
    """
    lo, hi = ref.h_off - ref.h_scale, ref.h_off + ref.h_scale
    factors = sweep_factors(max(ref_img.shape), coarse_px)
    if within is not None:  # a known bracket: one finer pass inside it (local height maps)
        lo, hi = within
        factors = factors[1:]
    result = None
    for factor in factors:
        heights, best, confident, step = _sweep_once(ref_img, ref, src_imgs, srcs, lo, hi, factor, 0.5, patch)
        if confident.mean() < 0.15:  # random texture reaches a few per cent by chance
            raise BadInput(
                "the views do not match anywhere (no photo-consistent height found in the RPC height range): "
                "check that the images overlap and show the same area, and that each carries its own RPC"
            )
        hs = heights[best[confident]]
        if margin_m is None:
            lo, p50, hi = trimmed_range(hs, SCENE_MARGIN_FRACTION, max(4 * step, 5.0))
        else:
            lo, p50, hi = trimmed_range(hs, 0.0, margin_m)
        hmap = np.where(confident, heights[best], np.nan)
        result = SweepResult(lo, hi, p50, float(confident.mean()), float(step), hmap, factor)
    return result


@dataclass(frozen=True)
class PointingResult:
    """Relative pointing correction of one source view."""

    bias: ImageBias
    n_ties: int
    n_inliers: int
    rms_before_px: float
    rms_after_px: float


def _tie_candidates(img: np.ndarray, n: int, border: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to n² well-textured reference points on a regular grid (GDAL coordinates)."""
    h, w = img.shape
    if h <= 2 * border + 2 or w <= 2 * border + 2:
        raise BadInput(f"the reference window ({w} x {h} px) is too small for tie points")
    gx = np.linspace(border, w - border - 1, n).astype(int)
    gy = np.linspace(border, h - border - 1, n).astype(int)
    X, Y = np.meshgrid(gx, gy)
    var = box_filter(img.astype(np.float64) ** 2, 9) - box_filter(img.astype(np.float64), 9) ** 2
    v = var[Y, X]
    keep = v > np.percentile(v, 30)
    return X[keep] + 0.5, Y[keep] + 0.5


@dataclass
class Ties:
    """Tie points: reference pixels (ref_c, ref_r), their matches (q_c, q_r) in the source, and
    the sweep height used to match them (metres); all [n], GDAL pixel coordinates."""

    ref_c: np.ndarray
    ref_r: np.ndarray
    q_c: np.ndarray
    q_r: np.ndarray
    h: np.ndarray

    def shifted(self, ref_offset: tuple[float, float], src_offset: tuple[float, float]) -> Ties:
        """The same ties in other pixel frames (e.g. from crops to full images)."""
        return Ties(self.ref_c + ref_offset[0], self.ref_r + ref_offset[1], self.q_c + src_offset[0],
                    self.q_r + src_offset[1], self.h)

    @staticmethod
    def concat(items: list[Ties]) -> Ties:
        return Ties(*(np.concatenate([getattr(t, f) for t in items]) for f in ("ref_c", "ref_r", "q_c", "q_r", "h")))


def match_ties(ref_img: np.ndarray, ref: RPCModel, src_img: np.ndarray, src: RPCModel, sweep: SweepResult,
               grid: int = 20, patch: int = 15, search_px: int = 6) -> Ties:
    """Tie points between two images, matched in the reference geometry.

    Around each well-textured reference point the source is resampled onto the reference
    pixels at the point's sweep height (so rotation, scale and the bulk of the parallax are
    removed), the best NCC offset is searched within ``search_px`` and refined to sub-pixel.

    Args:
        ref_img, src_img: images (or crops matching their RPCs), float.
        sweep: a sweep of this reference image; each tie is matched at its own sweep height.
        grid: tie points per side before texture selection.
        patch: correlation window side, px; search_px: search radius in the reference geometry.
    """
    from numpy.lib.stride_tricks import sliding_window_view

    half = patch // 2
    pc, pr = _tie_candidates(ref_img, grid, half + search_px + 2)
    offs = np.arange(-half, half + 1)
    search = np.arange(-search_px, search_px + 1)
    oc, orr = np.meshgrid(offs, offs)
    span = np.arange(-half - search_px, half + search_px + 1)
    sc, sr = np.meshgrid(span, span)
    out = {k: [] for k in ("ref_c", "ref_r", "q_c", "q_r", "h")}
    for c0, r0, height_m in zip(pc, pr, sweep.height_at(pc, pr)):
        rpatch = sample(ref_img, c0 + oc, r0 + orr)
        lon, lat = ref.localize(c0 + sc, r0 + sr, np.full(sc.shape, height_m))
        qc, qr = src.project(lon, lat, np.full(sc.shape, height_m))
        warped = sample(src_img, qc, qr)
        if not np.isfinite(warped).all() or not np.isfinite(rpatch).all():
            continue
        win = sliding_window_view(warped, (patch, patch))  # [2s+1, 2s+1, p, p]
        a = rpatch - rpatch.mean()
        b = win - win.mean(axis=(-1, -2), keepdims=True)
        ncc = (b * a).sum(axis=(-1, -2)) / np.sqrt((b * b).sum(axis=(-1, -2)) * (a * a).sum() + 1e-12)
        i, j = np.unravel_index(np.argmax(ncc), ncc.shape)
        if ncc[i, j] < 0.7 or i in (0, ncc.shape[0] - 1) or j in (0, ncc.shape[1] - 1):
            continue
        dr = search[i] + _parabola(ncc[i - 1, j], ncc[i, j], ncc[i + 1, j])
        dc = search[j] + _parabola(ncc[i, j - 1], ncc[i, j], ncc[i, j + 1])
        lon, lat = ref.localize(c0 + dc, r0 + dr, height_m)
        mc, mr = src.project(lon, lat, height_m)
        for key, value in (("ref_c", c0), ("ref_r", r0), ("q_c", mc), ("q_r", mr), ("h", height_m)):
            out[key].append(float(value))
    return Ties(**{k: np.array(v, dtype=np.float64) for k, v in out.items()})


def fit_pointing(ref: RPCModel, src: RPCModel, ties: Ties) -> PointingResult:
    """Robust constant + linear bias of ``src`` across its epipolar curves, from tie points.

    Each tie's epipolar residual is its distance to the closest point of the source epipolar
    curve of its reference pixel (Gauss-Newton in h). Only the component across the curves is
    observable; the part along them is a height change (the datum gauge) and stays zero.

    Returns:
        :class:`PointingResult` whose ``bias`` turns ``src`` into ``src.with_bias(bias)``.
    """
    n = len(ties.ref_c)
    if n < 6:
        raise BadInput(
            f"only {n} tie points matched between the views: the images may not overlap, may be too different "
            "(season, clouds), or the RPCs may be off by more than the search range"
        )
    ref_c, ref_r = ties.ref_c, ties.ref_r
    q = np.stack([ties.q_c, ties.q_r], axis=1)
    h = ties.h.copy()
    for _ in range(5):
        lon, lat = ref.localize(ref_c, ref_r, h)
        pred = np.stack(src.project(lon, lat, h), axis=1)
        _, dq = disparity_rate(ref, src, ref_c, ref_r, h)
        h = h + np.sum((q - pred) * dq, axis=1) / np.sum(dq * dq, axis=1)
    lon, lat = ref.localize(ref_c, ref_r, h)
    pred = np.stack(src.project(lon, lat, h), axis=1)
    res = q - pred
    _, dq = disparity_rate(ref, src, ref_c, ref_r, h)
    e = dq / np.linalg.norm(dq, axis=1, keepdims=True)
    normal = np.stack([-e[:, 1], e[:, 0]], axis=1)
    # ties whose epipolar search left the cameras' domain (localisation flagged them) are dropped
    keep = np.isfinite(res).all(axis=1) & np.isfinite(normal).all(axis=1)
    if keep.sum() < 6:
        raise BadInput(f"only {int(keep.sum())} usable tie points between the views: the pointing correction "
                       "cannot be estimated")
    q, res, normal, n = q[keep], res[keep], normal[keep], int(keep.sum())
    nbar = normal.mean(axis=0)
    nbar /= np.linalg.norm(nbar)
    d = res @ nbar  # signed distance across the epipolar curves, px
    centre = q.mean(axis=0)
    X = np.stack([np.ones(n), (q[:, 0] - centre[0]) / 1000.0, (q[:, 1] - centre[1]) / 1000.0], axis=1)
    inl = np.ones(n, dtype=bool)
    coef = np.zeros(3)
    for _ in range(5):  # robust: refit on points within 3 MAD of the fit
        coef, *_ = np.linalg.lstsq(X[inl], d[inl], rcond=None)
        r = d - X @ coef
        mad = 1.4826 * np.median(np.abs(r[inl] - np.median(r[inl]))) + 1e-3
        inl = np.abs(r) < 3 * mad
        if inl.sum() < 6:
            inl = np.abs(r) <= np.sort(np.abs(r))[5]
    a = nbar * coef[0]
    A = np.outer(nbar, coef[1:] / 1000.0)
    bias = ImageBias(float(a[0]), float(a[1]), tuple(map(tuple, A.tolist())), (float(centre[0]), float(centre[1])))
    after = d - X @ coef
    return PointingResult(bias, n, int(inl.sum()), float(np.sqrt(np.mean(d[inl] ** 2))),
                          float(np.sqrt(np.mean(after[inl] ** 2))))


def relative_pointing(ref_img: np.ndarray, ref: RPCModel, src_img: np.ndarray, src: RPCModel,
                      sweep: SweepResult, **kwargs) -> PointingResult:
    """:func:`match_ties` then :func:`fit_pointing` for one pair of images (or crops)."""
    return fit_pointing(ref, src, match_ties(ref_img, ref, src_img, src, sweep, **kwargs))


def _parabola(a: float, b: float, c: float) -> float:
    den = a - 2 * b + c
    return 0.0 if abs(den) < 1e-12 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
