"""Third-order RPC00B fitting to a rigorous camera, the way vendors make their RPCs.

A 3-D grid spanning the image and the height range is localised with the rigorous model; the
rational polynomials are fitted to it by iteratively reweighted linear least squares (the
denominator of the previous iteration weights the linearised equations, Tao & Hu 2001); the fit
is then checked on a separate grid (cell midpoints in image and height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from georay.camera.rpc import PIXEL_CENTRE, ImageBias, RPCModel
from georay.camera.rpc_polynomial import monomials as _monomials
from georay.synth._threads import single_threaded_blas
from georay.synth.sensor import PushbroomCamera

#: Largest RPC fit error (px) on the check grid that a delivered tile may have.
MAX_FIT_ERROR_PX = 0.01


@dataclass(frozen=True)
class FitReport:
    """Check-grid errors of a fitted RPC, in pixels."""

    max_px: float
    rms_px: float
    n_check: int

    def to_dict(self) -> dict:
        return {"max_px": self.max_px, "rms_px": self.rms_px, "n_check": self.n_check}


def apply_bias(bias: ImageBias | None, col, row):
    """q' = q + a + A (q − c) of an :class:`ImageBias` (identity for ``None``)."""
    if bias is None or bias.is_zero():
        return col, row
    A = np.asarray(bias.A, float)
    c0, r0 = bias.centre
    dc, dr = col - c0, row - r0
    return (col + bias.a_col_px + A[0, 0] * dc + A[0, 1] * dr,
            row + bias.a_row_px + A[1, 0] * dc + A[1, 1] * dr)


def _grid(camera: PushbroomCamera, h_range_m, n_xy: int, n_h: int, midpoints: bool):
    """Image × height grid (truth-frame heights) and its rigorous ground coordinates."""
    def axis(lo, hi, n):
        g = np.linspace(lo, hi, n)
        return 0.5 * (g[1:] + g[:-1]) if midpoints else g

    cols = axis(0.0, camera.width, n_xy)
    rows = axis(0.0, camera.height, n_xy)
    hs = axis(h_range_m[0], h_range_m[1], n_h)
    C, R, H = (v.reshape(-1) for v in np.meshgrid(cols, rows, hs, indexing="ij"))
    lon, lat = camera.localize(C, R, H)
    return C, R, H, lon, lat


def _solve_rational(M: np.ndarray, y: np.ndarray, iterations: int = 4):
    """Fit y ≈ (M a) / (M b), b[0] = 1, by reweighted linear least squares.

    Args:
        M: [n, 20] monomials of the normalised ground coordinates.
        y: [n] normalised image coordinate.

    Returns:
        (num [20], den [20]).
    """
    w = np.ones_like(y)
    den = np.zeros(20)
    den[0] = 1.0
    num = np.zeros(20)
    for _ in range(iterations):
        A = np.hstack([M, -y[:, None] * M[:, 1:]]) * w[:, None]
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        sol = np.linalg.lstsq(A / scale, y * w, rcond=1e-15)[0] / scale
        num = sol[:20]
        den = np.concatenate([[1.0], sol[20:]])
        w = 1.0 / np.abs(M @ den)
    return num, den


def fit_rpc(camera: PushbroomCamera, h_range_m: tuple[float, float], datum_offset_m: float = 0.0,
            bias: ImageBias | None = None, n_xy: int = 21, n_h: int = 11) -> tuple[RPCModel, FitReport]:
    """Fit an RPC00B model to a rigorous camera (optionally biased in image space).

    Args:
        camera: the rigorous pushbroom model (truth frame).
        h_range_m: (min, max) truth-frame heights (m above the ellipsoid) the RPC must span.
        datum_offset_m: RPC-frame minus truth-frame height (m): the RPC sees h + offset.
        bias: image-space pointing bias q' = q + a + A (q − c) baked into the fitted RPC (the
            delivered product); ``None`` for the true camera.
        n_xy, n_h: fit grid nodes per image axis and in height.

    Returns:
        (model, report): the bias-free RPCModel (its polynomials carry the bias) and its
        check-grid errors against the biased rigorous model, in px.
    """
    with single_threaded_blas():
        return _fit(camera, h_range_m, datum_offset_m, bias, n_xy, n_h)


def _fit(camera, h_range_m, datum_offset_m, bias, n_xy, n_h):
    C, R, H, lon, lat = _grid(camera, h_range_m, n_xy, n_h, midpoints=False)
    C, R = apply_bias(bias, C, R)
    h_rpc = H + datum_offset_m
    lon_off, lat_off = 0.5 * (lon.min() + lon.max()), 0.5 * (lat.min() + lat.max())
    lon_scale = 0.5 * (lon.max() - lon.min())
    lat_scale = 0.5 * (lat.max() - lat.min())
    h_off = 0.5 * (h_rpc.min() + h_rpc.max())
    h_scale = 0.5 * (h_rpc.max() - h_rpc.min())
    col_off, row_off = camera.width / 2 - PIXEL_CENTRE, camera.height / 2 - PIXEL_CENTRE
    col_scale, row_scale = camera.width / 2, camera.height / 2
    L, P, Hn = (lon - lon_off) / lon_scale, (lat - lat_off) / lat_scale, (h_rpc - h_off) / h_scale
    M = np.stack(_monomials(L, P, Hn, np.ones_like(L)), axis=1)
    col_num, col_den = _solve_rational(M, (C - PIXEL_CENTRE - col_off) / col_scale)
    row_num, row_den = _solve_rational(M, (R - PIXEL_CENTRE - row_off) / row_scale)
    model = RPCModel(row_num=row_num, row_den=row_den, col_num=col_num, col_den=col_den,
                     row_off=row_off, row_scale=row_scale, col_off=col_off, col_scale=col_scale,
                     lat_off=lat_off, lat_scale=lat_scale, lon_off=lon_off, lon_scale=lon_scale,
                     h_off=h_off, h_scale=h_scale)
    return model, check_rpc(model, camera, h_range_m, datum_offset_m, bias, n_xy, n_h)


def check_rpc(model: RPCModel, camera: PushbroomCamera, h_range_m, datum_offset_m: float = 0.0,
              bias: ImageBias | None = None, n_xy: int = 21, n_h: int = 11) -> FitReport:
    """Errors (px) of ``model`` against the (biased) rigorous camera on the check grid: the
    midpoints of the fit grid's cells in image and height, so no check point was fitted."""
    C, R, H, lon, lat = _grid(camera, h_range_m, n_xy, n_h, midpoints=True)
    C, R = apply_bias(bias, C, R)
    pc, pr = model.project(lon, lat, H + datum_offset_m)
    err = np.hypot(pc - C, pr - R)
    return FitReport(float(err.max()), float(np.sqrt(np.mean(err ** 2))), int(err.size))
