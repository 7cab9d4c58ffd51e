"""A window's rays through a smooth camera map, interpolated from the map's values at a few nodes.

A reconstruction window asks its reference camera where each of ~10⁵ rays (a regular lattice of
reference pixels, each at its own height) meets the ground: an RPC inverse by Newton iterations per
point (``RPCModel.localize``), then, for the output grid, a map projection (PROJ). Over one window,
(col, row, h) → (lon, lat) or (easting, northing) is smooth, nearly affine, so :class:`RayLattice`
takes the exact map at Chebyshev–Lobatto nodes (4 × 4 × 4, else 6 × 6 × 6) and interpolates: a
polynomial in the height per node column, its coefficients interpolated across the pixel lattice.

It is exact only where it can show it: ``fit`` compares the interpolant with the exact map at points
between the nodes and gives up (returns None) unless every output is within ``tol_px`` (10⁻⁶) of one
reference pixel's change of that output, or when the map has no value at a node (a ray that does not
converge). :func:`on_lattice` then falls back to the exact map everywhere. :func:`localize_rays`, the
reference camera's rays on the ground, also sees every interpolated point again through the camera and
localises by Newton each ray whose point does not land within ``tol_px`` of its pixel. On the RPCs of
the Pleiades pair and of SatGauge-synth the interpolant is typically within ~10⁻⁸ px of Newton; near a
fold of an RPC far outside its height normalisation (a validation L3 tile, ±150 m around a 62 m height
scale) a few hundred rays of a window are off by up to 0.02 px and go to Newton. The network's float32
sampling grids resolve ~10⁻⁵ px.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

NODES = (4, 6)  #: Chebyshev–Lobatto nodes along each of col, row and height: tried in turn
TOL_PX = 1e-6  #: the largest interpolation error allowed, in reference pixels' worth of each output
CHECKS = 3  #: check points per axis (Chebyshev–Gauss points, between the nodes)

Map = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple]


def lobatto(lo: float, hi: float, n: int) -> np.ndarray:
    """``n`` Chebyshev–Lobatto points on [lo, hi], ascending (both ends included)."""
    x = -np.cos(np.pi * np.arange(n) / (n - 1))
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * x


def gauss(lo: float, hi: float, n: int) -> np.ndarray:
    """``n`` Chebyshev–Gauss points on [lo, hi], ascending (inside it, between Lobatto points)."""
    x = -np.cos(np.pi * (np.arange(n) + 0.5) / n)
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * x


def lagrange_matrix(nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """[len(x), len(nodes)] Lagrange basis of ``nodes`` at ``x`` (barycentric form; exact at a node).

    Not SciPy's ``BarycentricInterpolator``: it permutes the nodes at random for its weights, so its
    float rounding differs from call to call, and a vertical shift would no longer give the same bits.
    """
    nodes, x = np.asarray(nodes, np.float64), np.asarray(x, np.float64)
    diff = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(diff, 1.0)
    w = 1.0 / diff.prod(axis=1)
    d = x[:, None] - nodes[None, :]
    at = d == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        m = w / d
        m /= m.sum(axis=1, keepdims=True)
    rows = at.any(axis=1)
    m[rows] = at[rows].astype(np.float64)
    return m


@dataclasses.dataclass(frozen=True)
class RayLattice:
    """A map (col, row, h) → outputs over a box, as polynomials in h across a lattice of nodes.

    Attributes:
        col_nodes, row_nodes: [n] node pixel coordinates.
        h_mid, h_half: the box's height centre and half-span (m); t = (h − h_mid) / h_half.
        coef: [outputs, degree + 1, n_rows, n_cols] power-series coefficients in t, constant first.
    """

    col_nodes: np.ndarray
    row_nodes: np.ndarray
    h_mid: float
    h_half: float
    coef: np.ndarray

    @classmethod
    def fit(cls, fn: Map, cols, rows, h_lo: float, h_hi: float, nodes: int = NODES[0],
            tol_px: float = TOL_PX) -> RayLattice | None:
        """The interpolant of ``fn`` over [cols] × [rows] × [h_lo, h_hi], or None where it is not exact.

        Args:
            fn: the exact map: (col, row, h) arrays of one shape → tuple of arrays of that shape.
            cols, rows: the pixel coordinates it will be evaluated at (only their range is used).
            h_lo, h_hi: the heights it will be evaluated at lie in [h_lo, h_hi] (m).
        """
        c_lo, c_hi, r_lo, r_hi = float(np.min(cols)), float(np.max(cols)), float(np.min(rows)), float(np.max(rows))
        h_lo, h_hi = float(h_lo), float(h_hi)
        if not (np.isfinite([c_lo, c_hi, r_lo, r_hi, h_lo, h_hi]).all() and c_hi > c_lo and r_hi > r_lo):
            return None
        if h_hi - h_lo < 1e-3:  # one height: any span around it will do
            h_lo, h_hi = h_lo - 0.5, h_hi + 0.5
        cn, rn, hn = lobatto(c_lo, c_hi, nodes), lobatto(r_lo, r_hi, nodes), lobatto(h_lo, h_hi, nodes)
        hh, rr, cc = np.meshgrid(hn, rn, cn, indexing="ij")  # [n_h, n_r, n_c]
        values = np.stack([np.asarray(v, np.float64) for v in fn(cc, rr, hh)])  # [outputs, n_h, n_r, n_c]
        if not np.isfinite(values).all():
            return None
        h_mid, h_half = 0.5 * (h_lo + h_hi), 0.5 * (h_hi - h_lo)
        vander = np.vander((hn - h_mid) / h_half, nodes, increasing=True)  # [n_h, degree + 1]
        coef = np.einsum("dj,ojrc->odrc", np.linalg.inv(vander), values)
        lattice = cls(cn, rn, h_mid, h_half, coef)
        return lattice if lattice._holds(fn, values, (c_lo, c_hi, r_lo, r_hi, h_lo, h_hi), tol_px) else None

    def _holds(self, fn: Map, values: np.ndarray, box, tol_px: float) -> bool:
        """Whether the interpolant is within ``tol_px`` reference pixels' worth of ``fn`` between the nodes."""
        c_lo, c_hi, r_lo, r_hi, h_lo, h_hi = box
        gc, gr, gh = gauss(c_lo, c_hi, CHECKS), gauss(r_lo, r_hi, CHECKS), gauss(h_lo, h_hi, CHECKS)
        hh, rr, cc = np.meshgrid(gh, gr, gc, indexing="ij")  # [h, row, col]
        exact = np.stack([np.asarray(v, np.float64) for v in fn(cc, rr, hh)])
        got = np.stack(self(gc, gr, hh))
        # each output's change across one pixel of the lattice: its scale in pixels
        per_px = np.maximum(np.abs(values[..., -1] - values[..., 0]).max(axis=(1, 2)) / (c_hi - c_lo),
                            np.abs(values[:, :, -1] - values[:, :, 0]).max(axis=(1, 2)) / (r_hi - r_lo))
        err = np.abs(got - exact).reshape(len(values), -1).max(axis=1)
        return bool(np.isfinite(err).all() and (err <= tol_px * per_px).all())

    def __call__(self, cols, rows, h) -> tuple[np.ndarray, ...]:
        """The outputs at cols [W] × rows [H] (1-D, inside the fitted box) and heights h [..., H, W]."""
        bc = lagrange_matrix(self.col_nodes, cols)  # [W, n_c]
        br = lagrange_matrix(self.row_nodes, rows)  # [H, n_r]
        fields = br @ self.coef @ bc.T  # [outputs, degree + 1, H, W]
        t = (np.asarray(h, np.float64) - self.h_mid) / self.h_half
        out = []
        for f in fields:
            acc = np.array(np.broadcast_to(f[-1], np.broadcast_shapes(f[-1].shape, t.shape)))
            for a in f[-2::-1]:  # Horner
                acc *= t
                acc += a
            out.append(acc)
        return tuple(out)


def on_lattice(fn: Map, cols, rows, h, nodes: tuple[int, ...] = NODES) -> tuple[tuple[np.ndarray, ...], bool]:
    """``fn`` at cols [W] × rows [H] and heights h [..., H, W]: interpolated where that is exact, else exact.

    Each node count of ``nodes`` is tried in turn (a bracket far outside the RPC's height
    normalisation needs more than 4: its polynomials are extrapolated there).

    Returns:
        (outputs, interpolated): each output [..., H, W]; whether the lattice gave them.
    """
    cols, rows, h = np.asarray(cols, np.float64), np.asarray(rows, np.float64), np.asarray(h, np.float64)
    finite = h[np.isfinite(h)]
    if finite.size and cols.size > 1 and rows.size > 1:
        for n in nodes:
            lattice = RayLattice.fit(fn, cols, rows, finite.min(), finite.max(), n)
            if lattice is not None:
                return lattice(cols, rows, h), True
    cc, rr = np.meshgrid(cols, rows)
    shape = np.broadcast_shapes(cc.shape, h.shape)
    return tuple(fn(np.broadcast_to(cc, shape), np.broadcast_to(rr, shape), np.broadcast_to(h, shape))), False


def localize_rays(rpc, cols, rows, h, epsg: int | None = None) -> tuple[np.ndarray, ...]:
    """Ground points of the rays through cols [W] × rows [H] at heights h [..., H, W]: (lon, lat[, x, y]).

    Through the lattice where it is exact, and then every ray is seen again by the camera: a ray whose
    point does not project back within ``TOL_PX`` (near a fold of an RPC far outside its height
    normalisation, where the inverse is not smooth) is localised by Newton, as is every ray where
    the lattice does not hold. Newton's NaN (no convergence) stays NaN.

    Args:
        rpc: the reference :class:`georay.camera.rpc.RPCModel`.
        epsg: also easting and northing (m) in this CRS (PROJ at the nodes).
    """
    from georay.camera.geodesy import lonlat_to_utm

    def exact(c, r, hh):
        lon, lat = rpc.localize(c, r, hh)
        return (lon, lat) if epsg is None else (lon, lat, *lonlat_to_utm(lon, lat, epsg))

    out, interpolated = on_lattice(exact, cols, rows, h)
    if not interpolated:
        return out
    back_c, back_r = rpc.project(out[0], out[1], h)
    cc, rr = np.meshgrid(np.asarray(cols, np.float64), np.asarray(rows, np.float64))
    cc, rr = np.broadcast_to(cc, back_c.shape), np.broadcast_to(rr, back_c.shape)
    with np.errstate(invalid="ignore"):
        off = ~((np.abs(back_c - cc) <= TOL_PX) & (np.abs(back_r - rr) <= TOL_PX))
    if off.any():
        hh = np.broadcast_to(np.asarray(h, np.float64), off.shape)
        for o, v in zip(out, exact(cc[off], rr[off], hh[off])):
            o[off] = v
    return out
