"""The RPC00B rational polynomials in normalised coordinates: terms, values, derivatives, inverse.

A camera's four polynomials are the rows of one coefficient matrix ``C`` [4, 20] (col_num,
col_den, row_num, row_den); normalised ground (L = lon, P = lat, H = height) maps to normalised
image (ncol, nrow) = (C[0]·m / C[1]·m, C[2]·m / C[3]·m) with m the 20 terms of :func:`monomials`.
Normalisation, the GDAL pixel convention and the pointing bias belong to
:class:`georay.camera.rpc.RPCModel`. Pure arithmetic on numpy arrays (float64); the term lists
also take torch tensors.
"""

from __future__ import annotations

import numpy as np

#: Chunk of points evaluated at once on the numpy path (keeps the monomials in cache).
CHUNK = 8192


def monomials(L, P, H, one):
    """The 20 RPC00B terms of normalised (L = lon, P = lat, H = height), in RPC00B order."""
    LP, LH, PH = L * P, L * H, P * H
    LL, PP, HH = L * L, P * P, H * H
    return [one, L, P, H, LP, LH, PH, LL, PP, HH,
            P * LH, L * LL, L * PP, L * HH, LL * P, P * PP, P * HH, LL * H, PP * H, H * HH]


def monomials_dL(L, P, H, one, zero):
    """∂/∂L of :func:`monomials`."""
    return [zero, one, zero, zero, P, H, zero, 2 * L, zero, zero,
            P * H, 3 * L * L, P * P, H * H, 2 * L * P, zero, zero, 2 * L * H, zero, zero]


def monomials_dP(L, P, H, one, zero):
    """∂/∂P of :func:`monomials`."""
    return [zero, zero, one, zero, L, zero, H, zero, 2 * P, zero,
            L * H, zero, 2 * L * P, zero, L * L, 3 * P * P, H * H, zero, 2 * P * H, zero]


def monomials_dH(L, P, H, one, zero):
    """∂/∂H of :func:`monomials`."""
    return [zero, zero, zero, one, zero, L, P, zero, zero, 2 * H,
            L * P, zero, zero, 2 * L * H, zero, zero, 2 * P * H, L * L, P * P, 3 * H * H]


def is_torch(x) -> bool:
    """True for a torch tensor (checked without importing torch)."""
    return type(x).__module__.startswith("torch")


def evaluate(C: np.ndarray, L: np.ndarray, P: np.ndarray, H: np.ndarray):
    """Normalised (ncol, nrow) [N] of flat float64 arrays [N], evaluated chunk by chunk."""
    n = L.size
    ncol = np.empty(n)
    nrow = np.empty(n)
    buf = np.empty((20, min(n, CHUNK)))  # reused: no page faults per chunk
    for s in range(0, n, CHUNK):
        e = min(s + CHUNK, n)
        l, p, hh = L[s:e], P[s:e], H[s:e]
        M = np.stack(monomials(l, p, hh, 1.0 + 0.0 * l), out=buf[:, : e - s])
        v = C @ M
        np.divide(v[0], v[1], out=ncol[s:e])
        np.divide(v[2], v[3], out=nrow[s:e])
    return ncol, nrow


def quotient_derivative(v, d, num: int):
    """∂(v[num] / v[num + 1]) from the values ``v`` and derivatives ``d`` of the polynomials."""
    den = num + 1
    return (d[num] * v[den] - v[num] * d[den]) / (v[den] * v[den])


def jacobian(C: np.ndarray, L, P, H, wrt: str = "LPH"):
    """Values and partial derivatives of (ncol, nrow) at normalised ground points.

    Returns:
        (ncol, nrow, {var: (dncol, dnrow)}) for each var of ``wrt`` (``"L"``, ``"P"``, ``"H"``).
    """
    one = np.ones_like(L)
    zero = np.zeros_like(L)
    blocks = [monomials(L, P, H, one)]
    fns = {"L": monomials_dL, "P": monomials_dP, "H": monomials_dH}
    for var in wrt:
        blocks.append(fns[var](L, P, H, one, zero))
    vals = [C @ np.stack(b) for b in blocks]
    v = vals[0]
    ncol, nrow = v[0] / v[1], v[2] / v[3]
    derivs = {var: (quotient_derivative(v, d, 0), quotient_derivative(v, d, 2)) for var, d in zip(wrt, vals[1:])}
    return ncol, nrow, derivs


def fit_inverse(C: np.ndarray) -> np.ndarray:
    """[2, 20] least-squares cubic map of normalised (ncol, nrow, H) → (L, P) over the unit cube."""
    g = np.linspace(-1.0, 1.0, 9)
    L, P, H = (v.reshape(-1) for v in np.meshgrid(g, g, g, indexing="ij"))
    ncol, nrow = evaluate(C, L, P, H)
    X = np.stack(monomials(ncol, nrow, H, np.ones_like(L)), axis=1)
    return np.linalg.lstsq(X, np.stack([L, P], axis=1), rcond=None)[0].T


def newton_inverse(C: np.ndarray, ncol_t, nrow_t, H, L, P, tol_c: float, tol_r: float, max_iter: int):
    """Newton iterations for (L, P) with the polynomials at (L, P, H) = (ncol_t, nrow_t), normalised.

    Each iteration evaluates the residual first and the Jacobian only if some point has not
    converged; converged points stay where they are.

    Args:
        C: [4, 20] coefficients; ncol_t, nrow_t, H: [N] normalised targets and heights.
        L, P: [N] starting point; tol_c, tol_r: convergence tolerances (normalised image units).
        max_iter: most Newton steps.

    Returns:
        (L, P, converged) [N].
    """
    one = np.ones_like(L)
    zero = np.zeros_like(L)
    ok = np.zeros(L.size, dtype=bool)
    for it in range(max_iter + 1):
        v = C @ np.stack(monomials(L, P, H, one))
        rc = ncol_t - v[0] / v[1]
        rr = nrow_t - v[2] / v[3]
        ok = (np.abs(rc) <= tol_c) & (np.abs(rr) <= tol_r)
        if ok.all() or it == max_iter:
            break
        dL = C @ np.stack(monomials_dL(L, P, H, one, zero))
        dP = C @ np.stack(monomials_dP(L, P, H, one, zero))
        a, c = quotient_derivative(v, dL, 0), quotient_derivative(v, dL, 2)
        b, e = quotient_derivative(v, dP, 0), quotient_derivative(v, dP, 2)
        det = a * e - b * c
        with np.errstate(invalid="ignore", divide="ignore"):
            L = np.where(ok, L, L + (e * rc - b * rr) / det)
            P = np.where(ok, P, P + (a * rr - c * rc) / det)
    return L, P, ok
