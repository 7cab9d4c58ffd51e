"""The RPC00B camera model: project, localize, Jacobians, angles, bias and crops.

Conventions (DESIGN.md §3):

- Ground points are (lon, lat) in degrees and h in metres above the WGS84 ellipsoid.
- Image points are (col, row) in GDAL's pixel convention: the centre of the top-left pixel is
  (0.5, 0.5). The RPC00B polynomials themselves put that centre at (0, 0) (the NITF
  convention), so :meth:`RPCModel.project` adds 0.5, exactly as GDAL's RPC transformer
  (``rasterio.transform.RPCTransformer``) does.
- Offsets and scales are stored as in the RPC00B metadata (``LINE_OFF``, ``SAMP_SCALE``, ...),
  so writing a model back to GeoTIFF tags is the identity.

Everything here is pure arithmetic on arrays: numpy arrays (any shape, float64) or torch
tensors (any shape, differentiable, evaluated in float64 on the tensor's device, by
:mod:`~georay.camera.rpc_torch`). The polynomials are in :mod:`~georay.camera.rpc_polynomial`, the
pointing correction in :mod:`~georay.camera.rpc_bias`, GDAL's RPC metadata strings in
:mod:`~georay.camera.rpc_metadata`, file readers in :mod:`~georay.camera.rpc_readers`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from georay.camera.rpc_bias import ImageBias
from georay.camera.rpc_metadata import format_gdal_rpc, parse_gdal_rpc
from georay.camera.rpc_polynomial import (
    CHUNK,
    evaluate,
    fit_inverse,
    is_torch,
    jacobian,
    monomials,
    newton_inverse,
)
from georay.errors import InvalidRPCError

#: GDAL pixel convention: RPC00B puts the first pixel's centre at 0, GDAL at 0.5.
PIXEL_CENTRE = 0.5

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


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

    # ------------------------------------------------------------------ coefficients, normalisation
    def cached(self, key, build):
        """``build()``, computed once per model (models are immutable; replacing a field starts afresh)."""
        value = self._cache.get(key)
        if value is None:
            value = self._cache[key] = build()
        return value

    @property
    def coefficients(self) -> np.ndarray:
        """[4, 20] rows: col_num, col_den, row_num, row_den."""
        return self.cached("C", lambda: np.stack([self.col_num, self.col_den, self.row_num, self.row_den]))

    def normalised_ground(self, lon, lat, h):
        """Normalised (L, P, H) of ground points (lon, lat) degrees, h metres."""
        return ((lon - self.lon_off) / self.lon_scale, (lat - self.lat_off) / self.lat_scale,
                (h - self.h_off) / self.h_scale)

    def pixel_from_normalised(self, ncol, nrow):
        """(col, row) px, GDAL convention, of normalised image coordinates (before the bias)."""
        return (ncol * self.col_scale + self.col_off + PIXEL_CENTRE,
                nrow * self.row_scale + self.row_off + PIXEL_CENTRE)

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
        if is_torch(lon) or is_torch(lat) or is_torch(h):
            from georay.camera import rpc_torch

            return rpc_torch.project(self, lon, lat, h)
        lon, lat, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (lon, lat, h)))
        shape = lon.shape
        L, P, H = self.normalised_ground(lon.reshape(-1), lat.reshape(-1), h.reshape(-1))
        ncol, nrow = evaluate(self.coefficients, L, P, H)
        col, row = self.pixel_from_normalised(ncol, nrow)
        col, row = self.bias.apply(col, row)
        return col.reshape(shape), row.reshape(shape)

    # ------------------------------------------------------------------ Jacobians
    def ground_jacobian(self, lon, lat, h):
        """∂(col, row)/∂(lon, lat, h) at ground points (numpy).

        Returns:
            [..., 2, 3] array: rows (col, row); columns px/deg, px/deg, px/m.
        """
        lon, lat, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (lon, lat, h)))
        shape = lon.shape
        L, P, H = self.normalised_ground(lon.reshape(-1), lat.reshape(-1), h.reshape(-1))
        _, _, d = jacobian(self.coefficients, L, P, H)
        J = np.empty((L.size, 2, 3))
        for j, (var, s) in enumerate((("L", self.lon_scale), ("P", self.lat_scale), ("H", self.h_scale))):
            J[:, 0, j] = d[var][0] * self.col_scale / s
            J[:, 1, j] = d[var][1] * self.row_scale / s
        J = np.einsum("ij,njk->nik", self.bias.matrix(), J)
        return J.reshape(shape + (2, 3))

    def height_jacobian(self, lon, lat, h):
        """∂q/∂h = (∂col/∂h, ∂row/∂h) in px/m at fixed (lon, lat).

        Works for numpy arrays and (differentiably) for torch tensors.
        """
        if is_torch(lon) or is_torch(lat) or is_torch(h):
            from georay.camera import rpc_torch

            return rpc_torch.height_jacobian(self, lon, lat, h)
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
        if is_torch(col) or is_torch(row) or is_torch(h):
            from georay.camera import rpc_torch

            return rpc_torch.localize(self, col, row, h, tol_px, max_iter, return_status)
        col, row, h = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (col, row, h)))
        shape = col.shape
        col, row = self.bias.remove(col.reshape(-1), row.reshape(-1))
        h = h.reshape(-1)
        lon = np.empty(col.size)
        lat = np.empty(col.size)
        ok = np.empty(col.size, dtype=bool)
        for s in range(0, col.size, CHUNK):
            e = min(s + CHUNK, col.size)
            lon[s:e], lat[s:e], ok[s:e] = self._localize_chunk(col[s:e], row[s:e], h[s:e], tol_px, max_iter)
        lon, lat, ok = lon.reshape(shape), lat.reshape(shape), ok.reshape(shape)
        return (lon, lat, ok) if return_status else (lon, lat)

    def _initial_guess(self, ncol, nrow, H):
        """Normalised (L, P) starting point for Newton: the file's inverse model if it has one,
        else a cubic polynomial inverse fitted to this model over its normalisation cube."""
        M = np.stack(monomials(ncol, nrow, H, np.ones_like(ncol)))
        if self.inverse is not None:
            inv = self.inverse
            L = (inv["lon_num"] @ M) / (inv["lon_den"] @ M)
            P = (inv["lat_num"] @ M) / (inv["lat_den"] @ M)
            return L, P
        LP = self.cached("fitted_inverse", lambda: fit_inverse(self.coefficients)) @ M
        return LP[0], LP[1]

    def _localize_chunk(self, col, row, h, tol_px, max_iter):
        """Localise one chunk of bias-free GDAL pixel coordinates (numpy, Newton iterations)."""
        ncol_t = (col - PIXEL_CENTRE - self.col_off) / self.col_scale
        nrow_t = (row - PIXEL_CENTRE - self.row_off) / self.row_scale
        H = (h - self.h_off) / self.h_scale
        L, P = self._initial_guess(ncol_t, nrow_t, H)
        tol_c = tol_px / abs(self.col_scale)
        tol_r = tol_px / abs(self.row_scale)
        L, P, ok = newton_inverse(self.coefficients, ncol_t, nrow_t, H, L, P, tol_c, tol_r, max_iter)
        lon = L * self.lon_scale + self.lon_off
        lat = P * self.lat_scale + self.lat_off
        lon[~ok] = np.nan
        lat[~ok] = np.nan
        return lon, lat, ok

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

    def crop(self, col0: float, row0: float) -> RPCModel:
        """The model of the crop whose top-left pixel corner is (col0, row0) of this image.

        Exact: only the image offsets (and the bias centre) move.
        """
        return self._replace(col_off=self.col_off - col0, row_off=self.row_off - row0,
                             bias=self.bias.cropped(col0, row0))

    def scaled(self, factor: float) -> RPCModel:
        """The model of this image resampled by ``factor`` (0.5 = half the pixels per side)."""
        inverse = None  # its normalisation would change too; Newton does not need it
        c_off = (self.col_off + PIXEL_CENTRE) * factor - PIXEL_CENTRE
        r_off = (self.row_off + PIXEL_CENTRE) * factor - PIXEL_CENTRE
        return self._replace(col_off=c_off, row_off=r_off, col_scale=self.col_scale * factor,
                             row_scale=self.row_scale * factor, inverse=inverse, bias=self.bias.scaled(factor))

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
        return format_gdal_rpc({f.name: getattr(m, f.name) for f in dataclasses.fields(m)})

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
        fields = parse_gdal_rpc(md, source)
        try:
            return cls(**fields)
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

