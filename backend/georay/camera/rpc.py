"""The RPC00B camera model: parse, project, localize, Jacobians, angles, bias and crops.

Conventions (DESIGN.md §3):

- Ground points are (lon, lat) in degrees and h in metres above the WGS84 ellipsoid.
- Image points are (col, row) in GDAL's pixel convention: the centre of the top-left pixel is
  (0.5, 0.5). The RPC00B polynomials themselves put that centre at (0, 0) (the NITF
  convention), so :meth:`RPCModel.project` adds 0.5, exactly as GDAL's RPC transformer
  (``rasterio.transform.RPCTransformer``) does.
- Offsets and scales are stored as in the RPC00B metadata (``LINE_OFF``, ``SAMP_SCALE``, ...),
  so writing a model back to GeoTIFF tags is the identity.

Everything here is pure arithmetic on arrays: numpy arrays (any shape, float64) or torch
tensors (any shape, differentiable, evaluated in float64 on the tensor's device). File readers
live in :mod:`georay.camera.rpc_readers`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from georay.errors import InvalidRPCError

#: GDAL pixel convention: RPC00B puts the first pixel's centre at 0, GDAL at 0.5.
PIXEL_CENTRE = 0.5

#: Chunk of points evaluated at once on the numpy path (keeps the monomials in cache).
_CHUNK = 8192

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


# ---------------------------------------------------------------------------------------------
# Polynomial algebra (RPC00B term order), generic over numpy arrays and torch tensors
# ---------------------------------------------------------------------------------------------

def _monomials(L, P, H, one):
    """The 20 RPC00B terms of normalised (L = lon, P = lat, H = height), in RPC00B order."""
    LP, LH, PH = L * P, L * H, P * H
    LL, PP, HH = L * L, P * P, H * H
    return [one, L, P, H, LP, LH, PH, LL, PP, HH,
            P * LH, L * LL, L * PP, L * HH, LL * P, P * PP, P * HH, LL * H, PP * H, H * HH]


def _monomials_dL(L, P, H, one, zero):
    """∂/∂L of :func:`_monomials`."""
    return [zero, one, zero, zero, P, H, zero, 2 * L, zero, zero,
            P * H, 3 * L * L, P * P, H * H, 2 * L * P, zero, zero, 2 * L * H, zero, zero]


def _monomials_dP(L, P, H, one, zero):
    """∂/∂P of :func:`_monomials`."""
    return [zero, zero, one, zero, L, zero, H, zero, 2 * P, zero,
            L * H, zero, 2 * L * P, zero, L * L, 3 * P * P, H * H, zero, 2 * P * H, zero]


def _monomials_dH(L, P, H, one, zero):
    """∂/∂H of :func:`_monomials`."""
    return [zero, zero, zero, one, zero, L, P, zero, zero, 2 * H,
            L * P, zero, zero, 2 * L * H, zero, zero, 2 * P * H, L * L, P * P, 3 * H * H]


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


@dataclass(frozen=True)
class ImageBias:
    """Image-space pointing correction (seed Eq. obsmodel): q' = q + a + A (q − c).

    ``a`` = (a_col, a_row) px is the constant part; ``A`` (2×2, px/px) the linear drift about
    the reference point ``c`` = (col, row) (usually the image centre), so ``a`` keeps its
    meaning as the bias at the centre.
    """

    a_col_px: float = 0.0
    a_row_px: float = 0.0
    A: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    centre: tuple[float, float] = (0.0, 0.0)

    def is_zero(self) -> bool:
        return self.a_col_px == 0 and self.a_row_px == 0 and not np.any(np.asarray(self.A))

    def compose(self, other: ImageBias) -> ImageBias:
        """The bias ``other`` applied after ``self`` (as one affine map about self's centre)."""
        A1 = np.asarray(self.A, float)
        A2 = np.asarray(other.A, float)
        c1 = np.asarray(self.centre, float)
        c2 = np.asarray(other.centre, float)
        a1 = np.array([self.a_col_px, self.a_row_px])
        a2 = np.array([other.a_col_px, other.a_row_px])
        # q2 = q1 + a2 + A2 (q1 - c2), q1 = q + a1 + A1 (q - c1)
        M = (np.eye(2) + A2) @ (np.eye(2) + A1) - np.eye(2)
        t = a1 + a2 + A2 @ (a1 + c1 - c2)
        return ImageBias(float(t[0]), float(t[1]), tuple(map(tuple, M.tolist())), tuple(c1.tolist()))

    def to_dict(self) -> dict:
        return {"a_col_px": self.a_col_px, "a_row_px": self.a_row_px,
                "A": [list(r) for r in self.A], "centre": list(self.centre)}

    @classmethod
    def from_dict(cls, d: dict) -> ImageBias:
        return cls(float(d["a_col_px"]), float(d["a_row_px"]),
                   tuple(tuple(float(v) for v in r) for r in d["A"]), tuple(float(v) for v in d["centre"]))


@dataclass(frozen=True)
class RPCModel:
    """An RPC00B camera: ground (lon, lat, h) → image (col, row), and back.

    Attributes:
        row_num, row_den, col_num, col_den: 20 RPC00B coefficients each (LINE/SAMP NUM/DEN).
        row_off, row_scale, col_off, col_scale: image normalisation, RPC00B convention (px).
        lat_off, lat_scale, lon_off, lon_scale: ground normalisation (degrees).
        h_off, h_scale: height normalisation (metres above the ellipsoid).
        inverse: optional inverse (localisation) coefficients ``{"lon_num", "lon_den", "lat_num",
            "lat_den"}`` in normalised (col, row, h), as DIMAP files carry them; used only as the
            starting point of the Newton iterations.
        bias: image-space correction applied after the polynomials (seed Eq. obsmodel).
        err_bias, err_rand: the file's stated errors in metres (−1 when unknown).
    """

    row_num: np.ndarray
    row_den: np.ndarray
    col_num: np.ndarray
    col_den: np.ndarray
    row_off: float
    row_scale: float
    col_off: float
    col_scale: float
    lat_off: float
    lat_scale: float
    lon_off: float
    lon_scale: float
    h_off: float
    h_scale: float
    inverse: dict | None = None
    bias: ImageBias = field(default_factory=ImageBias)
    err_bias: float = -1.0
    err_rand: float = -1.0
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        for name in ("row_num", "row_den", "col_num", "col_den"):
            arr = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.size != 20:
                raise InvalidRPCError(f"{name.upper()} has {arr.size} coefficients; RPC00B needs 20")
            if not np.all(np.isfinite(arr)):
                raise InvalidRPCError(f"{name.upper()} has a non-finite (NaN or inf) coefficient")
            object.__setattr__(self, name, arr)
        for name in ("row_off", "row_scale", "col_off", "col_scale", "lat_off", "lat_scale",
                     "lon_off", "lon_scale", "h_off", "h_scale"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise InvalidRPCError(f"{name} is not finite ({value})")
            if name.endswith("scale") and value == 0.0:
                raise InvalidRPCError(f"{name} is zero: the RPC cannot be normalised")
            object.__setattr__(self, name, value)
        if not np.any(self.row_den) or not np.any(self.col_den):
            raise InvalidRPCError("an RPC denominator is identically zero")
        if self.inverse is not None:
            inv = {k: np.asarray(v, dtype=np.float64).reshape(20) for k, v in self.inverse.items()}
            if not all(np.all(np.isfinite(v)) for v in inv.values()):
                inv = None  # a broken inverse model is only a starting point: drop it
            object.__setattr__(self, "inverse", inv)

    # ------------------------------------------------------------------ coefficient matrices
    @property
    def _C(self) -> np.ndarray:
        """[4, 20] rows: col_num, col_den, row_num, row_den."""
        c = self._cache.get("C")
        if c is None:
            c = np.stack([self.col_num, self.col_den, self.row_num, self.row_den])
            self._cache["C"] = c
        return c

    def _torch_C(self, like):
        import torch

        key = ("torchC", like.device)
        c = self._cache.get(key)
        if c is None:
            c = torch.as_tensor(self._C, dtype=torch.float64, device=like.device)
            self._cache[key] = c
        return c

    # ------------------------------------------------------------------ normalisation
    def _norm_ground(self, lon, lat, h):
        return ((lon - self.lon_off) / self.lon_scale, (lat - self.lat_off) / self.lat_scale,
                (h - self.h_off) / self.h_scale)

    def _denorm_image(self, ncol, nrow):
        return (ncol * self.col_scale + self.col_off + PIXEL_CENTRE,
                nrow * self.row_scale + self.row_off + PIXEL_CENTRE)

    # ------------------------------------------------------------------ bias
    def _bias_terms(self):
        b = self.bias
        return (b.a_col_px, b.a_row_px, np.asarray(b.A, float), b.centre)

    def _apply_bias(self, col, row):
        if self.bias.is_zero():
            return col, row
        a_c, a_r, A, (c0, r0) = self._bias_terms()
        dc, dr = col - c0, row - r0
        return (col + a_c + A[0, 0] * dc + A[0, 1] * dr, row + a_r + A[1, 0] * dc + A[1, 1] * dr)

    def _remove_bias(self, col, row):
        if self.bias.is_zero():
            return col, row
        a_c, a_r, A, (c0, r0) = self._bias_terms()
        M = np.eye(2) + A
        Mi = np.linalg.inv(M)
        # q' = M q + a - A c  =>  q = M^-1 (q' - a + A c)
        t_c = col - a_c + A[0, 0] * c0 + A[0, 1] * r0
        t_r = row - a_r + A[1, 0] * c0 + A[1, 1] * r0
        return Mi[0, 0] * t_c + Mi[0, 1] * t_r, Mi[1, 0] * t_c + Mi[1, 1] * t_r

    # ------------------------------------------------------------------ projection
    def project(self, lon, lat, h):
        """Project ground points into the image.

        Args:
            lon, lat: degrees (arrays or tensors of one broadcastable shape).
            h: metres above the WGS84 ellipsoid.

        Returns:
            (col, row) in GDAL's pixel convention, the shape of the broadcast inputs; float64
            numpy arrays, or float64 torch tensors (differentiable) for tensor inputs.
        """
        if _is_torch(lon) or _is_torch(lat) or _is_torch(h):
            return self._project_torch(lon, lat, h)
        lon, lat, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (lon, lat, h)))
        shape = lon.shape
        L, P, H = self._norm_ground(lon.reshape(-1), lat.reshape(-1), h.reshape(-1))
        ncol, nrow = self._eval_normalised(L, P, H)
        col, row = self._denorm_image(ncol, nrow)
        col, row = self._apply_bias(col, row)
        return col.reshape(shape), row.reshape(shape)

    def _eval_normalised(self, L, P, H):
        """Normalised (ncol, nrow) for flat float64 arrays, evaluated chunk by chunk."""
        n = L.size
        ncol = np.empty(n)
        nrow = np.empty(n)
        C = self._C
        buf = np.empty((20, min(n, _CHUNK)))  # reused: no page faults per chunk
        for s in range(0, n, _CHUNK):
            e = min(s + _CHUNK, n)
            l, p, hh = L[s:e], P[s:e], H[s:e]
            M = np.stack(_monomials(l, p, hh, 1.0 + 0.0 * l), out=buf[:, : e - s])
            v = C @ M
            np.divide(v[0], v[1], out=ncol[s:e])
            np.divide(v[2], v[3], out=nrow[s:e])
        return ncol, nrow

    def _project_torch(self, lon, lat, h):
        import torch

        ref = next(v for v in (lon, lat, h) if _is_torch(v))
        lon, lat, h = (torch.as_tensor(v, dtype=torch.float64, device=ref.device) for v in (lon, lat, h))
        lon, lat, h = torch.broadcast_tensors(lon, lat, h)
        L, P, H = self._norm_ground(lon, lat, h)
        M = torch.stack(_monomials(L, P, H, torch.ones_like(L)), dim=-1)
        v = M @ self._torch_C(ref).T
        col, row = self._denorm_image(v[..., 0] / v[..., 1], v[..., 2] / v[..., 3])
        return self._apply_bias(col, row)

    # ------------------------------------------------------------------ Jacobians
    def _jacobian_normalised(self, L, P, H, wrt="LPH"):
        """Values and partial derivatives of (ncol, nrow) in normalised coordinates (numpy).

        Returns (ncol, nrow, {var: (dncol, dnrow)}) for var in ``wrt``.
        """
        one = np.ones_like(L)
        zero = np.zeros_like(L)
        C = self._C
        blocks = [_monomials(L, P, H, one)]
        fns = {"L": _monomials_dL, "P": _monomials_dP, "H": _monomials_dH}
        for var in wrt:
            blocks.append(fns[var](L, P, H, one, zero))
        vals = [C @ np.stack(b) for b in blocks]
        v = vals[0]
        ncol, nrow = v[0] / v[1], v[2] / v[3]
        derivs = {}
        for var, d in zip(wrt, vals[1:]):
            derivs[var] = ((d[0] * v[1] - v[0] * d[1]) / (v[1] * v[1]),
                           (d[2] * v[3] - v[2] * d[3]) / (v[3] * v[3]))
        return ncol, nrow, derivs

    def _bias_matrix(self):
        return np.eye(2) + np.asarray(self.bias.A, float)

    def ground_jacobian(self, lon, lat, h):
        """∂(col, row)/∂(lon, lat, h) at ground points (numpy).

        Returns:
            [..., 2, 3] array: rows (col, row); columns px/deg, px/deg, px/m.
        """
        lon, lat, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (lon, lat, h)))
        shape = lon.shape
        L, P, H = self._norm_ground(lon.reshape(-1), lat.reshape(-1), h.reshape(-1))
        _, _, d = self._jacobian_normalised(L, P, H)
        J = np.empty((L.size, 2, 3))
        for j, (var, s) in enumerate((("L", self.lon_scale), ("P", self.lat_scale), ("H", self.h_scale))):
            J[:, 0, j] = d[var][0] * self.col_scale / s
            J[:, 1, j] = d[var][1] * self.row_scale / s
        J = np.einsum("ij,njk->nik", self._bias_matrix(), J)
        return J.reshape(shape + (2, 3))

    def height_jacobian(self, lon, lat, h):
        """∂q/∂h = (∂col/∂h, ∂row/∂h) in px/m at fixed (lon, lat).

        Works for numpy arrays and (differentiably) for torch tensors.
        """
        if _is_torch(lon) or _is_torch(lat) or _is_torch(h):
            import torch

            ref = next(v for v in (lon, lat, h) if _is_torch(v))
            lon, lat, h = (torch.as_tensor(v, dtype=torch.float64, device=ref.device) for v in (lon, lat, h))
            lon, lat, h = torch.broadcast_tensors(lon, lat, h)
            L, P, H = self._norm_ground(lon, lat, h)
            one, zero = torch.ones_like(L), torch.zeros_like(L)
            C = self._torch_C(ref)
            v = torch.stack(_monomials(L, P, H, one), -1) @ C.T
            d = torch.stack(_monomials_dH(L, P, H, one, zero), -1) @ C.T
            dcol = (d[..., 0] * v[..., 1] - v[..., 0] * d[..., 1]) / v[..., 1] ** 2 * self.col_scale / self.h_scale
            drow = (d[..., 2] * v[..., 3] - v[..., 2] * d[..., 3]) / v[..., 3] ** 2 * self.row_scale / self.h_scale
            M = self._bias_matrix()
            return M[0, 0] * dcol + M[0, 1] * drow, M[1, 0] * dcol + M[1, 1] * drow
        J = self.ground_jacobian(lon, lat, h)
        return J[..., 0, 2], J[..., 1, 2]

    # ------------------------------------------------------------------ localisation
    def localize(self, col, row, h, *, tol_px: float = 1e-9, max_iter: int = 20, return_status: bool = False):
        """Ground point (lon, lat) seen at image point (col, row) at height h.

        Newton iterations on the analytic Jacobian of the projection, started from the inverse
        coefficients when the file has them and from an affine fit of the model otherwise.
        A point converges when its reprojection residual is below ``tol_px`` pixels; points
        that do not converge within ``max_iter`` iterations come back as NaN and are flagged.

        Args:
            col, row: GDAL pixel coordinates (arrays or tensors of one broadcastable shape).
            h: metres above the ellipsoid.
            return_status: also return a boolean array, True where the point converged.

        Returns:
            (lon, lat) degrees [, converged]. Torch inputs give float64 tensors whose gradient
            flows through the converged solution (implicit function theorem).
        """
        if _is_torch(col) or _is_torch(row) or _is_torch(h):
            return self._localize_torch(col, row, h, tol_px=tol_px, max_iter=max_iter, return_status=return_status)
        col, row, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (col, row, h)))
        shape = col.shape
        col, row = self._remove_bias(col.reshape(-1), row.reshape(-1))
        h = h.reshape(-1)
        lon = np.empty(col.size)
        lat = np.empty(col.size)
        ok = np.empty(col.size, dtype=bool)
        for s in range(0, col.size, _CHUNK):
            e = min(s + _CHUNK, col.size)
            lon[s:e], lat[s:e], ok[s:e] = self._localize_chunk(col[s:e], row[s:e], h[s:e], tol_px, max_iter)
        lon, lat, ok = lon.reshape(shape), lat.reshape(shape), ok.reshape(shape)
        return (lon, lat, ok) if return_status else (lon, lat)

    def _initial_guess(self, ncol, nrow, H):
        """Normalised (L, P) starting point for Newton: the file's inverse model if it has one,
        else a cubic polynomial inverse fitted to this model over its normalisation cube."""
        M = np.stack(_monomials(ncol, nrow, H, np.ones_like(ncol)))
        if self.inverse is not None:
            inv = self.inverse
            L = (inv["lon_num"] @ M) / (inv["lon_den"] @ M)
            P = (inv["lat_num"] @ M) / (inv["lat_den"] @ M)
            return L, P
        LP = self._fitted_inverse() @ M
        return LP[0], LP[1]

    def _fitted_inverse(self) -> np.ndarray:
        """[2, 20] least-squares cubic map of normalised (ncol, nrow, H) → (L, P)."""
        A = self._cache.get("fitted_inverse")
        if A is None:
            g = np.linspace(-1.0, 1.0, 9)
            L, P, H = (v.reshape(-1) for v in np.meshgrid(g, g, g, indexing="ij"))
            ncol, nrow = self._eval_normalised(L, P, H)
            X = np.stack(_monomials(ncol, nrow, H, np.ones_like(L)), axis=1)
            A = np.linalg.lstsq(X, np.stack([L, P], axis=1), rcond=None)[0].T
            self._cache["fitted_inverse"] = A
        return A

    def _localize_chunk(self, col, row, h, tol_px, max_iter):
        """Newton iterations for one chunk of bias-free GDAL pixel coordinates (numpy).

        Each iteration evaluates the residual first and the Jacobian only if some point has
        not converged; converged points stay where they are.
        """
        ncol_t = (col - PIXEL_CENTRE - self.col_off) / self.col_scale
        nrow_t = (row - PIXEL_CENTRE - self.row_off) / self.row_scale
        H = (h - self.h_off) / self.h_scale
        L, P = self._initial_guess(ncol_t, nrow_t, H)
        tol_c = tol_px / abs(self.col_scale)
        tol_r = tol_px / abs(self.row_scale)
        one = np.ones_like(L)
        zero = np.zeros_like(L)
        C = self._C
        ok = np.zeros(col.size, dtype=bool)
        for it in range(max_iter + 1):
            v = C @ np.stack(_monomials(L, P, H, one))
            rc = ncol_t - v[0] / v[1]
            rr = nrow_t - v[2] / v[3]
            ok = (np.abs(rc) <= tol_c) & (np.abs(rr) <= tol_r)
            if ok.all() or it == max_iter:
                break
            dL = C @ np.stack(_monomials_dL(L, P, H, one, zero))
            dP = C @ np.stack(_monomials_dP(L, P, H, one, zero))
            a = (dL[0] * v[1] - v[0] * dL[1]) / (v[1] * v[1])
            b = (dP[0] * v[1] - v[0] * dP[1]) / (v[1] * v[1])
            c = (dL[2] * v[3] - v[2] * dL[3]) / (v[3] * v[3])
            e = (dP[2] * v[3] - v[2] * dP[3]) / (v[3] * v[3])
            det = a * e - b * c
            with np.errstate(invalid="ignore", divide="ignore"):
                L = np.where(ok, L, L + (e * rc - b * rr) / det)
                P = np.where(ok, P, P + (a * rr - c * rc) / det)
        lon = L * self.lon_scale + self.lon_off
        lat = P * self.lat_scale + self.lat_off
        lon[~ok] = np.nan
        lat[~ok] = np.nan
        return lon, lat, ok

    def _localize_torch(self, col, row, h, tol_px, max_iter, return_status):
        """Localise in numpy (no gradient), then one Newton step in torch carries the gradient.

        At the converged root the step is zero, so the value is unchanged while its derivative
        is exactly the implicit-function derivative −J⁻¹ ∂F/∂(col, row, h).
        """
        import torch

        ref = next(v for v in (col, row, h) if _is_torch(v))
        col, row, h = (torch.as_tensor(v, dtype=torch.float64, device=ref.device) for v in (col, row, h))
        col, row, h = torch.broadcast_tensors(col, row, h)
        lon0, lat0, ok = self.localize(col.detach().cpu().numpy(), row.detach().cpu().numpy(),
                                       h.detach().cpu().numpy(), tol_px=tol_px, max_iter=max_iter,
                                       return_status=True)
        lon0 = torch.as_tensor(lon0, device=ref.device)
        lat0 = torch.as_tensor(lat0, device=ref.device)
        lon_s = torch.where(torch.isfinite(lon0), lon0, torch.zeros_like(lon0) + self.lon_off)
        lat_s = torch.where(torch.isfinite(lat0), lat0, torch.zeros_like(lat0) + self.lat_off)
        if not (col.requires_grad or row.requires_grad or h.requires_grad):
            out = (lon0, lat0)
        else:
            J = torch.as_tensor(self.ground_jacobian(lon_s.cpu().numpy(), lat_s.cpu().numpy(),
                                                     h.detach().cpu().numpy()), device=ref.device)
            pc, pr = self._project_torch(lon_s, lat_s, h)
            rc, rr = col - pc, row - pr  # zero in value, carries d/d(col,row,h)
            a, b, c, d = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
            det = a * d - b * c
            lon = lon_s + (d * rc - b * rr) / det
            lat = lat_s + (a * rr - c * rc) / det
            nan = torch.full_like(lon, float("nan"))
            okt = torch.as_tensor(ok, device=ref.device)
            out = (torch.where(okt, lon, nan), torch.where(okt, lat, nan))
        if return_status:
            return out + (torch.as_tensor(ok, device=ref.device),)
        return out

    # ------------------------------------------------------------------ derived geometry
    def ray_height_derivative(self, col, row, h):
        """d(lon, lat)/dh along the line of sight through (col, row): ([...], [...]) deg/m."""
        lon, lat = self.localize(col, row, h)
        J = self.ground_jacobian(lon, lat, h)
        Jll = J[..., :, :2]
        Jh = J[..., :, 2:]
        d = -np.linalg.solve(Jll, Jh)[..., 0]
        return d[..., 0], d[..., 1]

    def incidence_angles(self, col, row, h):
        """Viewing angles of the line of sight at image point (col, row), height h.

        Returns:
            (zenith_deg, azimuth_deg): the satellite's zenith angle seen from the ground point
            and its azimuth, clockwise from north (the direction from ground to satellite).
        """
        col, row, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (col, row, h)))
        lon, lat = self.localize(col, row, h)
        dlon, dlat = self.ray_height_derivative(col, row, h)
        # one metre up the ray, expressed in local east/north/up metres
        lat_r = np.radians(lat)
        s = np.sin(lat_r)
        n_rad = WGS84_A / np.sqrt(1 - WGS84_E2 * s * s)
        m_rad = n_rad * (1 - WGS84_E2) / (1 - WGS84_E2 * s * s)
        east = np.radians(dlon) * (n_rad + h) * np.cos(lat_r)
        north = np.radians(dlat) * (m_rad + h)
        horiz = np.hypot(east, north)
        zenith = np.degrees(np.arctan2(horiz, 1.0))
        azimuth = np.degrees(np.arctan2(east, north)) % 360.0
        return zenith, azimuth

    def footprint(self, width: int, height: int, h: float, n_per_side: int = 16):
        """Ground polygon of the image border at height h.

        Args:
            width, height: image size in pixels.
            h: metres above the ellipsoid.
            n_per_side: vertices per side (the border of an RPC image is not straight on
                the ground).

        Returns:
            [N + 1, 2] array of (lon, lat) degrees, counter-clockwise, closed.
        """
        t = np.linspace(0.0, 1.0, n_per_side, endpoint=False)
        cols = np.concatenate([t * width, np.full_like(t, width), (1 - t) * width, np.zeros_like(t)])
        rows = np.concatenate([np.zeros_like(t), t * height, np.full_like(t, height), (1 - t) * height])
        lon, lat = self.localize(cols, rows, np.full_like(cols, h))
        ring = np.stack([lon, lat], axis=1)
        x, y = ring[:, 0], ring[:, 1]
        if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
            ring = ring[::-1]
        return np.vstack([ring, ring[:1]])

    # ------------------------------------------------------------------ new models
    def with_bias(self, bias: ImageBias, compose: bool = True) -> RPCModel:
        """This model with an image-space bias (seed Eq. obsmodel) applied after it."""
        new = bias if (not compose or self.bias.is_zero()) else self.bias.compose(bias)
        return self._replace(bias=new)

    def without_bias(self) -> RPCModel:
        return self._replace(bias=ImageBias())

    def crop(self, col0: float, row0: float) -> RPCModel:
        """The model of the crop whose top-left pixel corner is (col0, row0) of this image.

        Exact: only the image offsets (and the bias centre) move.
        """
        b = self.bias
        bias = dataclasses.replace(b, centre=(b.centre[0] - col0, b.centre[1] - row0))
        return self._replace(col_off=self.col_off - col0, row_off=self.row_off - row0, bias=bias)

    def scaled(self, factor: float) -> RPCModel:
        """The model of this image resampled by ``factor`` (0.5 = half the pixels per side)."""
        inverse = None  # its normalisation would change too; Newton does not need it
        c_off = (self.col_off + PIXEL_CENTRE) * factor - PIXEL_CENTRE
        r_off = (self.row_off + PIXEL_CENTRE) * factor - PIXEL_CENTRE
        b = self.bias
        bias = ImageBias(b.a_col_px * factor, b.a_row_px * factor, b.A,
                         (b.centre[0] * factor, b.centre[1] * factor))
        return self._replace(col_off=c_off, row_off=r_off, col_scale=self.col_scale * factor,
                             row_scale=self.row_scale * factor, inverse=inverse, bias=bias)

    def shifted_height(self, delta_m: float) -> RPCModel:
        """The model with its height origin moved by ``delta_m``: h' = h + δ sees what h did.

        This is the vertical-origin shift of the seed's equivariance tests (Sec. III-D).
        """
        return self._replace(h_off=self.h_off + delta_m)

    def _replace(self, **changes) -> RPCModel:
        return dataclasses.replace(self, _cache={}, **changes)

    # ------------------------------------------------------------------ (de)serialisation
    def to_gdal_dict(self) -> dict[str, str]:
        """RPC metadata-domain strings, as GDAL writes them in GeoTIFF RPC tags.

        Only a bias-free model (or one with a constant bias, folded into the offsets exactly)
        can be written; a linear drift has no exact RPC00B form.
        """
        m = self
        if not self.bias.is_zero():
            if np.any(np.asarray(self.bias.A)):
                raise InvalidRPCError("a linear image-space drift cannot be written as RPC00B tags; refit the RPC")
            m = self._replace(col_off=self.col_off + self.bias.a_col_px, row_off=self.row_off + self.bias.a_row_px,
                              bias=ImageBias())

        def coeffs(a):
            return " ".join(repr(float(v)) for v in a)

        return {
            "LINE_OFF": repr(m.row_off), "SAMP_OFF": repr(m.col_off), "LAT_OFF": repr(m.lat_off),
            "LONG_OFF": repr(m.lon_off), "HEIGHT_OFF": repr(m.h_off), "LINE_SCALE": repr(m.row_scale),
            "SAMP_SCALE": repr(m.col_scale), "LAT_SCALE": repr(m.lat_scale), "LONG_SCALE": repr(m.lon_scale),
            "HEIGHT_SCALE": repr(m.h_scale), "LINE_NUM_COEFF": coeffs(m.row_num),
            "LINE_DEN_COEFF": coeffs(m.row_den), "SAMP_NUM_COEFF": coeffs(m.col_num),
            "SAMP_DEN_COEFF": coeffs(m.col_den), "ERR_BIAS": repr(m.err_bias), "ERR_RAND": repr(m.err_rand),
        }

    def to_rasterio(self):
        """A ``rasterio.rpc.RPC`` of this (bias-free or constant-bias) model."""
        from rasterio.rpc import RPC

        return RPC.from_gdal(self.to_gdal_dict())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (full precision), the inverse of :meth:`from_dict`."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("_cache",)}
        for k in ("row_num", "row_den", "col_num", "col_den"):
            d[k] = d[k].tolist()
        d["inverse"] = None if self.inverse is None else {k: v.tolist() for k, v in self.inverse.items()}
        d["bias"] = self.bias.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RPCModel:
        d = dict(d)
        d["bias"] = ImageBias.from_dict(d["bias"]) if d.get("bias") else ImageBias()
        d.pop("_cache", None)
        return cls(**d)

    @classmethod
    def from_gdal_dict(cls, md: dict, source: str = "RPC metadata") -> RPCModel:
        """Build from GDAL RPC metadata-domain strings (``LINE_OFF``, ``LINE_NUM_COEFF``, ...)."""
        md = {k.upper(): v for k, v in md.items()}

        def num(key):
            if key not in md:
                raise InvalidRPCError(f"{source}: {key} is missing (truncated or incomplete RPC)")
            try:
                return float(str(md[key]).split()[0])
            except (ValueError, IndexError):
                raise InvalidRPCError(f"{source}: {key} = {md[key]!r} is not a number") from None

        def coeffs(key):
            if key not in md:
                raise InvalidRPCError(f"{source}: {key} is missing (truncated or incomplete RPC)")
            value = md[key]
            try:
                arr = np.array([float(v) for v in (value.split() if isinstance(value, str) else value)])
            except ValueError:
                raise InvalidRPCError(f"{source}: {key} holds a value that is not a number") from None
            if arr.size != 20:
                raise InvalidRPCError(f"{source}: {key} has {arr.size} coefficients, RPC00B needs 20")
            return arr

        try:
            return cls(
                row_num=coeffs("LINE_NUM_COEFF"), row_den=coeffs("LINE_DEN_COEFF"),
                col_num=coeffs("SAMP_NUM_COEFF"), col_den=coeffs("SAMP_DEN_COEFF"),
                row_off=num("LINE_OFF"), row_scale=num("LINE_SCALE"),
                col_off=num("SAMP_OFF"), col_scale=num("SAMP_SCALE"),
                lat_off=num("LAT_OFF"), lat_scale=num("LAT_SCALE"),
                lon_off=num("LONG_OFF"), lon_scale=num("LONG_SCALE"),
                h_off=num("HEIGHT_OFF"), h_scale=num("HEIGHT_SCALE"),
                err_bias=float(md["ERR_BIAS"].split()[0]) if "ERR_BIAS" in md else -1.0,
                err_rand=float(md["ERR_RAND"].split()[0]) if "ERR_RAND" in md else -1.0,
            )
        except InvalidRPCError as exc:
            msg = str(exc)
            if not msg.startswith(source):
                msg = f"{source}: {msg}"
            raise InvalidRPCError(msg) from None


def disparity_rate(ref: RPCModel, src: RPCModel, col, row, h):
    """Disparity rate ρ = ||∂q_src/∂h|| in px/m along the reference ray (seed Eq. disprate).

    q_src(h) = P_src(L_ref(col, row, h)): the source-image track of the reference pixel
    (col, row) as the height hypothesis h moves. Analytic chain rule, numpy.

    Returns:
        (rho, dq_dh) with rho [...] px/m and dq_dh [..., 2] (dcol/dh, drow/dh) px/m.
    """
    col, row, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (col, row, h)))
    lon, lat = ref.localize(col, row, h)
    dlon, dlat = ref.ray_height_derivative(col, row, h)
    J = src.ground_jacobian(lon, lat, h)
    dq = J[..., :, 0] * dlon[..., None] + J[..., :, 1] * dlat[..., None] + J[..., :, 2]
    return np.linalg.norm(dq, axis=-1), dq

