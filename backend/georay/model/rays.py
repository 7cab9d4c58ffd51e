"""RPC height rays and disparity rates: the geometry GeoRay samples features along.

Seed equations (DESIGN.md §4.1):

- **Eq. ray**: for reference pixel p and height hypothesis h, ``x = L_r(p, h)`` (localisation
  with the reference RPC) and ``q_i = P_i(x)`` (projection with source RPC i).
- **Eq. disprate**: the disparity rate ``ρ_i = ||∂q_i/∂h||`` in px/m along the reference ray.

Everything here is float64 numpy; the network only ever sees quantities that are invariant to
a shift of the vertical origin: normalised sampling positions, hypotheses *relative to the
bracket centre*, ρ, viewing angles and GSDs. Shifting every RPC's height offset and the bracket
by δ (:meth:`georay.camera.rpc.RPCModel.shifted_height`) leaves every array of :class:`RayGeometry`
unchanged except ``h_centre_m``, which moves by exactly δ.

Windows are in full-image GDAL pixel coordinates: a window ``(col0, row0, width, height)`` covers
pixels ``col0 .. col0 + width - 1``; its pixel j spans ``[col0 + j, col0 + j + 1)``, centre
``col0 + j + 0.5``. Normalised coordinates follow ``torch.nn.functional.grid_sample`` with
``align_corners=False``: -1 and +1 are the outer edges of the window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from georay.camera.lattice import localize_rays
from georay.camera.rpc import WGS84_A, WGS84_E2, RPCModel, disparity_rate
from georay.errors import BadInput


@dataclass(frozen=True)
class Window:
    """A pixel window of an image: top-left corner (col0, row0) and size, in pixels."""

    col0: int
    row0: int
    width: int
    height: int

    @classmethod
    def of(cls, value) -> Window:
        if isinstance(value, Window):
            return value
        col0, row0, width, height = (int(v) for v in value)
        if width <= 0 or height <= 0:
            raise BadInput(f"window {tuple(value)} has no pixels")
        return cls(col0, row0, width, height)


@dataclass(frozen=True)
class Bracket:
    """A height bracket [lo_m, hi_m] in metres, RPC frame, and its K hypotheses.

    Hypotheses are the centres of K equal bins: ``h_k = lo + (k + 0.5)·step``, step = (hi − lo)/K.
    """

    lo_m: float
    hi_m: float

    def __post_init__(self):
        if not (math.isfinite(self.lo_m) and math.isfinite(self.hi_m)) or self.hi_m <= self.lo_m:
            raise BadInput(f"height bracket [{self.lo_m}, {self.hi_m}] m is empty or not finite")

    @property
    def centre_m(self) -> float:
        return 0.5 * (self.lo_m + self.hi_m)

    def step_m(self, k: int) -> float:
        return (self.hi_m - self.lo_m) / k

    def offsets_m(self, k: int) -> np.ndarray:
        """[K] hypotheses relative to the bracket centre, metres (shift-invariant)."""
        step = self.step_m(k)
        return (np.arange(k, dtype=np.float64) + 0.5 - 0.5 * k) * step

    def hypotheses_m(self, k: int) -> np.ndarray:
        """[K] absolute hypotheses h_k, metres (RPC frame, float64)."""
        return self.centre_m + self.offsets_m(k)

    def shifted(self, delta_m: float) -> Bracket:
        return Bracket(self.lo_m + delta_m, self.hi_m + delta_m)


@dataclass
class RayGeometry:
    """Ray geometry of one reference window against S = N − 1 source windows.

    Attributes:
        grid: [S, K, Ho, Wo, 2] float64, (x, y) = (col, row) of q_i(p, h_k) normalised to the
            source window, for ``grid_sample(align_corners=False)``.
        grid_valid: [S, K, Ho, Wo] bool, the localisation converged and q_i lies in the window.
        rho_px_per_m: [S, Ho, Wo] float64, ρ_i at the bracket centre (Eq. disprate).
        angle_deg: [S] convergence angle between the reference and each source line of sight at
            the window centre, degrees.
        gsd_m: [N] ground sample distance of each view at its window centre, m/px (view 0 = ref).
        offsets_m: [K] hypotheses relative to the bracket centre, metres, the same for every ray;
            or [K, Ho, Wo], each ray's own (a refinement stage of the cascade).
        step_m: hypothesis step, metres.
        centre_m: None, or [Ho, Wo] the middle of each ray's own hypotheses relative to the
            bracket centre (with per-ray ``offsets_m``).
        h_centre_m: the bracket centre, metres (RPC frame): the only non-invariant quantity.
        ref_cols, ref_rows: [Ho, Wo] reference pixel coordinates (full image) of the rays.
    """

    grid: np.ndarray
    grid_valid: np.ndarray
    rho_px_per_m: np.ndarray
    angle_deg: np.ndarray
    gsd_m: np.ndarray
    offsets_m: np.ndarray
    step_m: float
    h_centre_m: float
    ref_cols: np.ndarray
    ref_rows: np.ndarray
    centre_m: np.ndarray | None = None


def ray_hypotheses(centre_m: np.ndarray, step_m: float, k: int) -> np.ndarray:
    """[K, Ho, Wo] per-ray hypotheses: K offsets ``step_m`` apart, centred on each ray's
    ``centre_m`` [Ho, Wo] (all relative to the bracket centre, so shift-invariant)."""
    ladder = (np.arange(k, dtype=np.float64) + 0.5 - 0.5 * k) * float(step_m)
    return np.asarray(centre_m, dtype=np.float64)[None] + ladder[:, None, None]


def reference_pixels(window: Window, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres of the stride × stride blocks of a reference window (full-image px).

    Returns:
        (cols, rows), each [height // stride, width // stride] float64.
    """
    ho, wo = window.height // stride, window.width // stride
    if ho == 0 or wo == 0:
        raise BadInput(f"reference window {window} is smaller than the model stride {stride}")
    cols = window.col0 + stride * (np.arange(wo, dtype=np.float64) + 0.5)
    rows = window.row0 + stride * (np.arange(ho, dtype=np.float64) + 0.5)
    return np.meshgrid(cols, rows)  # xy indexing: [Ho, Wo]


def _metres_per_degree(lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(east, north) metres per degree of (lon, lat) on the ellipsoid surface.

    Heights are left out on purpose (≤ 0.15 % at 9 km): the metric then does not depend on the
    vertical origin, so angles and GSDs stay exactly shift-invariant.
    """
    lat = np.radians(lat_deg)
    s2 = np.sin(lat) ** 2
    n_rad = WGS84_A / np.sqrt(1 - WGS84_E2 * s2)
    m_rad = n_rad * (1 - WGS84_E2) / (1 - WGS84_E2 * s2)
    return np.radians(1.0) * n_rad * np.cos(lat), np.radians(1.0) * m_rad


def line_of_sight(rpc: RPCModel, col, row, h) -> np.ndarray:
    """Unit vector (east, north, up) pointing from the ground towards the sensor.

    Args:
        rpc: the view's camera.
        col, row: GDAL pixel coordinates; h: metres (RPC frame).

    Returns:
        [..., 3] unit vectors (local ENU).
    """
    dlon, dlat = rpc.ray_height_derivative(col, row, h)
    lon, lat = rpc.localize(col, row, h)
    me, mn = _metres_per_degree(lat)
    # moving up the ray by 1 m shifts the ground point by (dlon, dlat); the sensor lies the other way
    v = np.stack([-dlon * me, -dlat * mn, np.ones_like(dlon)], axis=-1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ground_sample_distance(rpc: RPCModel, lon, lat, h) -> np.ndarray:
    """Ground sample distance at a ground point: sqrt(ground area of one pixel), m/px."""
    J = rpc.ground_jacobian(lon, lat, h)[..., :2]  # px/deg
    me, mn = _metres_per_degree(np.asarray(lat, dtype=np.float64))
    Jm = J / np.stack([me, mn], axis=-1)[..., None, :]  # px/m
    return 1.0 / np.sqrt(np.abs(np.linalg.det(Jm)))


def normalise_to_window(cols: np.ndarray, rows: np.ndarray, window: Window) -> np.ndarray:
    """Full-image pixel coordinates → [..., 2] grid_sample coordinates of ``window``."""
    x = 2.0 * (cols - window.col0) / window.width - 1.0
    y = 2.0 * (rows - window.row0) / window.height - 1.0
    return np.stack([x, y], axis=-1)


def compute_ray_geometry(
    ref_rpc: RPCModel,
    src_rpcs: list[RPCModel],
    ref_window,
    src_windows: list,
    bracket: Bracket,
    num_hypotheses: int,
    stride: int,
    ray_centre_m: np.ndarray | None = None,
    ray_step_m: float | None = None,
) -> RayGeometry:
    """Sampling grids, disparity rates and view geometry of one window (Eqs. ray, disprate).

    Args:
        ref_rpc: reference camera (full-image pixel coordinates).
        src_rpcs: S source cameras.
        ref_window: reference crop (col0, row0, width, height), px.
        src_windows: S source crops, each (col0, row0, width, height), px of that source image.
        bracket: height bracket, metres, RPC frame.
        num_hypotheses: K.
        stride: reference pixels per output pixel (the network's feature stride).
        ray_centre_m, ray_step_m: a refinement stage: K hypotheses ``ray_step_m`` apart around
            each ray's ``ray_centre_m`` [Ho, Wo] (metres relative to the bracket centre) instead
            of K spread over the bracket.

    Returns:
        :class:`RayGeometry` with Ho = height // stride, Wo = width // stride.
    """
    if len(src_rpcs) != len(src_windows) or not src_rpcs:
        raise BadInput(f"need one window per source view and at least one source view "
                       f"({len(src_rpcs)} RPCs, {len(src_windows)} windows)")
    ref_window = Window.of(ref_window)
    src_windows = [Window.of(w) for w in src_windows]
    k = int(num_hypotheses)
    cols, rows = reference_pixels(ref_window, stride)
    if ray_centre_m is None:
        offsets, step = bracket.offsets_m(k), bracket.step_m(k)
        h = bracket.hypotheses_m(k)[:, None, None] + np.zeros_like(cols)  # [K, Ho, Wo]
    else:
        if np.shape(ray_centre_m) != cols.shape or not (ray_step_m and ray_step_m > 0):
            raise ValueError(f"ray centres of shape {np.shape(ray_centre_m)} for an output grid {cols.shape}, "
                             f"step {ray_step_m}")
        offsets, step = ray_hypotheses(ray_centre_m, ray_step_m, k), float(ray_step_m)
        h = bracket.centre_m + offsets
    # each ray on the ground: the lattice interpolant where it is exact (georay.camera.lattice), Newton else
    lon, lat = localize_rays(ref_rpc, cols[0], rows[:, 0], h)
    ok = np.isfinite(lon) & np.isfinite(lat)
    grids, valids, rhos, angles = [], [], [], []
    c_col = ref_window.col0 + 0.5 * ref_window.width
    c_row = ref_window.row0 + 0.5 * ref_window.height
    h_c = bracket.centre_m
    los_ref = line_of_sight(ref_rpc, c_col, c_row, h_c)
    clon, clat = ref_rpc.localize(c_col, c_row, h_c)
    gsds = [ground_sample_distance(ref_rpc, clon, clat, h_c)]
    for rpc, win in zip(src_rpcs, src_windows):
        with np.errstate(invalid="ignore"):
            qc, qr = rpc.project(np.where(ok, lon, rpc.lon_off), np.where(ok, lat, rpc.lat_off), h)
        g = normalise_to_window(qc, qr, win)
        valid = ok & np.all(np.isfinite(g), axis=-1) & np.all(np.abs(g) <= 1.0, axis=-1)
        grids.append(np.where(valid[..., None], g, 2.0))  # outside: zero padding in grid_sample
        valids.append(valid)
        rho, _ = disparity_rate(ref_rpc, rpc, cols, rows, np.full_like(cols, h_c))
        rhos.append(rho)
        scol, srow = rpc.project(clon, clat, h_c)
        los_src = line_of_sight(rpc, scol, srow, h_c)
        angles.append(np.degrees(np.arccos(np.clip(np.dot(los_ref, los_src), -1.0, 1.0))))
        gsds.append(ground_sample_distance(rpc, clon, clat, h_c))
    return RayGeometry(
        grid=np.stack(grids), grid_valid=np.stack(valids), rho_px_per_m=np.stack(rhos),
        angle_deg=np.array(angles, dtype=np.float64), gsd_m=np.array(gsds, dtype=np.float64),
        offsets_m=offsets, step_m=step, h_centre_m=h_c, ref_cols=cols, ref_rows=rows,
        centre_m=None if ray_centre_m is None else np.asarray(ray_centre_m, dtype=np.float64),
    )
