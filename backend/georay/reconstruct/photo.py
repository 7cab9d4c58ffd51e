"""Photo-consistency along RPC rays: bilinear sampling, image pyramids, ray warps and NCC.

The primitives of the coarse sweep and pointing correction (:mod:`georay.reconstruct.matching`)
and of the plane-sweep baseline (:mod:`georay.reconstruct.sweep_cascade`). Image coordinates are
GDAL's (pixel centre at +0.5); ``image[i, j]`` is the pixel whose centre is (j + 0.5, i + 0.5).
"""

from __future__ import annotations

import functools

import numpy as np

from georay.camera.rpc import RPCModel


def sample(image: np.ndarray, col, row) -> np.ndarray:
    """Bilinear samples of ``image`` at GDAL pixel coordinates; NaN outside the image."""
    from scipy.ndimage import map_coordinates

    col = np.asarray(col, dtype=np.float64)
    row = np.asarray(row, dtype=np.float64)
    out = map_coordinates(image.astype(np.float32, copy=False), [row.reshape(-1) - 0.5, col.reshape(-1) - 0.5],
                          order=1, mode="constant", cval=np.nan, prefilter=False)
    h, w = image.shape
    inside = (col >= 0.5) & (col <= w - 0.5) & (row >= 0.5) & (row <= h - 0.5)
    out = out.reshape(col.shape)
    out[~inside] = np.nan
    return out


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Block mean by an integer factor (the image is cropped to a multiple of it)."""
    if factor == 1:
        return image.astype(np.float32)
    h, w = (image.shape[0] // factor) * factor, (image.shape[1] // factor) * factor
    return image[:h, :w].reshape(h // factor, factor, w // factor, factor).mean(axis=(1, 3)).astype(np.float32)


def box_filter(a: np.ndarray, size: int) -> np.ndarray:
    from scipy.ndimage import uniform_filter

    return uniform_filter(a, size=size, mode="nearest")


def warp_coordinates(ref: RPCModel, src: RPCModel, height_m: float, h: int, w: int, knot_px: int = 8):
    """Source pixel coordinates of every reference pixel's ray at one height, [h, w] each.

    The rays are traced exactly (localise, then project) on knots every ``knot_px`` pixels and
    interpolated bilinearly in between: the RPC warp is smooth (polynomial in the normalised
    coordinates), so over 8 px the interpolation error is far below a thousandth of a pixel,
    at 1/64 of the cost of tracing every pixel.
    """
    if min(h, w) < 2 * knot_px:  # too small to be worth knots: trace every pixel
        cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        lon, lat = ref.localize(cols, rows, np.full(cols.shape, height_m))
        return src.project(lon, lat, np.full(cols.shape, height_m))
    kc, ac = _knots(w, knot_px)
    kr, ar = _knots(h, knot_px)
    C, R = np.meshgrid(kc + 0.5, kr + 0.5)
    lon, lat = ref.localize(C, R, np.full(C.shape, height_m))
    qc, qr = src.project(lon, lat, np.full(C.shape, height_m))
    # separable linear interpolation: [h, nr] @ knots [nr, nc] @ [nc, w]
    return ar @ qc @ ac.T, ar @ qr @ ac.T


@functools.lru_cache(maxsize=16)
def _knots(n: int, spacing: int) -> tuple[np.ndarray, np.ndarray]:
    """Knot indices along an axis of n pixels (every ``spacing``, and the last pixel) and the
    [n, knots] matrix of linear-interpolation weights of every pixel."""
    knots = np.unique(np.append(np.arange(0, n, spacing), n - 1)).astype(np.float64)
    x = np.arange(n)
    i = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, knots.size - 2)
    t = (x - knots[i]) / (knots[i + 1] - knots[i])
    m = np.zeros((x.size, knots.size))
    m[np.arange(x.size), i] = 1.0 - t
    m[np.arange(x.size), i + 1] = t
    knots.flags.writeable = False
    m.flags.writeable = False
    return knots, m


def reference_stats(r: np.ndarray, patch: int) -> tuple[np.ndarray, np.ndarray]:
    """Box mean and variance of a (float64) reference image over ``patch`` × ``patch``."""
    mr = box_filter(r, patch)
    return mr, np.maximum(box_filter(r * r, patch) - mr * mr, 0.0)


def ncc_at(ref_img: np.ndarray, src_img: np.ndarray, qc: np.ndarray, qr: np.ndarray, patch: int,
           ref_stats=None) -> np.ndarray:
    """NCC [h, w] of the reference with the source sampled at (qc, qr) per pixel; NaN where the
    source does not cover the patch or either side has no texture.

    Args:
        ref_stats: :func:`reference_stats` of the reference (computed when None).
    """
    r = ref_img.astype(np.float64)
    mr, vr = ref_stats if ref_stats is not None else reference_stats(r, patch)
    s = sample(src_img, qc, qr).astype(np.float64)
    valid = np.isfinite(s)
    s = np.where(valid, s, 0.0)
    ms = box_filter(s, patch)
    vs = np.maximum(box_filter(s * s, patch) - ms * ms, 0.0)
    cov = box_filter(r * s, patch) - mr * ms
    with np.errstate(invalid="ignore", divide="ignore"):
        ncc = cov / np.sqrt(vr * vs + 1e-12)
    cover = box_filter(valid.astype(np.float64), patch) > 0.999
    return np.where(cover & (vr > 1e-6) & (vs > 1e-6), ncc, np.nan)


def ncc_volume(ref_img: np.ndarray, ref: RPCModel, src_img: np.ndarray, src: RPCModel,
               heights: np.ndarray, patch: int = 5) -> np.ndarray:
    """Normalised cross-correlation of the reference with the source warped at each height.

    Args:
        ref_img, src_img: [h, w] float images whose RPCs are ``ref`` and ``src``.
        heights: [K] hypotheses, metres (RPC frame).
        patch: side of the correlation window, pixels.

    Returns:
        [K, h, w] NCC in [-1, 1]; NaN where the source does not cover the ray.
    """
    h, w = ref_img.shape
    stats = reference_stats(ref_img.astype(np.float64), patch)
    out = np.full((len(heights), h, w), np.nan, dtype=np.float32)
    for k, hk in enumerate(heights):
        out[k] = ncc_at(ref_img, src_img, *warp_coordinates(ref, src, hk, h, w), patch, stats)
    return out
