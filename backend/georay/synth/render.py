"""Image formation: lines of sight cast through the DSM, shading, cast shadows and radiometry.

Each pixel's line of sight (rigorous pushbroom model) is intersected with the DSM surface
(bilinear height field on the UTM grid): first hit from above, found by a conservative march over
a block-maximum map, a fine march within candidate segments and bisection of the crossing.
Radiance is Lambertian under direct sun (with cast shadows) plus sky light (with an
openness-based occlusion term); the sensor integrates 2 × 2 sub-pixel rays, blurs with its PSF,
adds path radiance (haze), dark offset and shot/read noise, and quantises to 12-bit counts in
uint16.

DSM grid index coordinates: ``u`` = column (east) and ``v`` = row (south) in cells, with cell
centres at integers (u = (x − x0) / cell − 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from georay.camera.geodesy import lonlat_to_utm
from georay.synth._smooth import wide_gaussian
from georay.synth.sensor import PushbroomCamera

#: DN range of the simulated 12-bit sensor.
DN_MAX = 4095


@dataclass(frozen=True)
class Grid:
    """A north-up UTM grid: west/north edges (m), cell size (m), shape and EPSG code."""

    x0: float
    y0: float
    cell_m: float
    nx: int
    ny: int
    epsg: int

    def to_index(self, x, y):
        """UTM (x, y) m → grid index coordinates (u, v), cell centres at integers."""
        return (np.asarray(x) - self.x0) / self.cell_m - 0.5, (self.y0 - np.asarray(y)) / self.cell_m - 0.5

    def centres(self):
        """([ny, nx] x, [ny, nx] y) UTM coordinates of the cell centres (m)."""
        x = self.x0 + (np.arange(self.nx) + 0.5) * self.cell_m
        y = self.y0 - (np.arange(self.ny) + 0.5) * self.cell_m
        return np.meshgrid(x, y)


# ---------------------------------------------------------------------------------------------
# Lines of sight in grid coordinates
# ---------------------------------------------------------------------------------------------

class RayField:
    """The lines of sight of a camera in grid index space, as quadratics in height.

    For image point (col, row), u(h) = a0 + a1 (h − h_mid) + a2 (h − h_mid)² (same for v): exact
    rigorous localisations at three heights on a node grid every ``step_px`` pixels, interpolated
    bilinearly over the image (the image-to-ground map is affine to ~1e-5 cells over a few
    pixels). The quadratic absorbs Earth curvature along the ray.
    """

    def __init__(self, camera: PushbroomCamera, grid: Grid, h_lo: float, h_hi: float, step_px: int = 8):
        self.h_mid = 0.5 * (h_lo + h_hi)
        dh = 0.5 * (h_hi - h_lo)
        pad = 3 * step_px
        self.c_nodes = np.arange(-pad, camera.width + pad + step_px, step_px, dtype=float)
        self.r_nodes = np.arange(-pad, camera.height + pad + step_px, step_px, dtype=float)
        self.step = float(step_px)
        C, R = np.meshgrid(self.c_nodes, self.r_nodes)
        uv = []
        for h in (h_lo, self.h_mid, h_hi):
            lon, lat = camera.localize(C, R, np.full(C.shape, h))
            x, y = lonlat_to_utm(lon, lat, grid.epsg)
            uv.append(grid.to_index(x, y))
        coefs = []
        for k in range(2):
            lo, mid, hi = uv[0][k], uv[1][k], uv[2][k]
            coefs += [mid, (hi - lo) / (2 * dh), (hi - 2 * mid + lo) / (2 * dh * dh)]
        self._coef = np.ascontiguousarray(np.stack(coefs, axis=-1))  # [nr, nc, 6]

    def coefficients(self, col, row) -> np.ndarray:
        """[6, N] quadratic coefficients (u0, u1, u2, v0, v1, v2) at flat image points."""
        u = (np.ravel(col) - self.c_nodes[0]) / self.step
        v = (np.ravel(row) - self.r_nodes[0]) / self.step
        return np.ascontiguousarray(bilinear_stack(self._coef, u, v).T)

    def at(self, coef: np.ndarray, h):
        dh = np.asarray(h) - self.h_mid
        return coef[0] + dh * (coef[1] + dh * coef[2]), coef[3] + dh * (coef[4] + dh * coef[5])


# ---------------------------------------------------------------------------------------------
# Height-field sampling and ray casting
# ---------------------------------------------------------------------------------------------

def _cell_index(shape, u, v):
    """Flat index of the lower-left cell corner, fractions and in-grid mask for bilinear sampling."""
    ny, nx = shape
    inside = (u >= 0) & (v >= 0) & (u <= nx - 1) & (v <= ny - 1)
    uc = np.clip(u, 0.0, nx - 1.000001)
    vc = np.clip(v, 0.0, ny - 1.000001)
    j = uc.astype(np.intp)
    i = vc.astype(np.intp)
    return i * nx + j, uc - j, vc - i, inside


def bilinear(field: np.ndarray, u, v, outside: float = -np.inf) -> np.ndarray:
    """Bilinear sample of a [ny, nx] field at index coordinates (u, v); ``outside`` beyond it."""
    nx = field.shape[1]
    k, fu, fv, inside = _cell_index(field.shape, np.asarray(u, float), np.asarray(v, float))
    f = field.reshape(-1)
    a = f[k]
    top = a + fu * (f[k + 1] - a)
    c = f[k + nx]
    bot = c + fu * (f[k + nx + 1] - c)
    return np.where(inside, top + fv * (bot - top), outside)


def bilinear_stack(fields: np.ndarray, u, v) -> np.ndarray:
    """Bilinear samples of K fields stored as [ny, nx, K] at (u, v): [..., K] (edge-clamped)."""
    ny, nx, K = fields.shape
    k, fu, fv, _ = _cell_index((ny, nx), np.asarray(u, float), np.asarray(v, float))
    f = fields.reshape(-1, K)
    fu, fv = fu[..., None], fv[..., None]
    a = f[k]
    top = a + fu * (f[k + 1] - a)
    c = f[k + nx]
    bot = c + fu * (f[k + nx + 1] - c)
    return top + fv * (bot - top)


class HeightField:
    """A DSM ready for ray casting: heights plus dilated block-maximum maps at two scales.

    The coarse map (``skip_block`` cells) lets a ray skip empty air in long steps; the fine map
    (``block`` cells) selects the short segments that are searched sample by sample.
    """

    def __init__(self, height_m: np.ndarray, block: int = 6, skip_block: int = 32):
        self.z = np.ascontiguousarray(height_m, dtype=np.float64)
        self.block = block
        self.skip_block = skip_block
        self._maps = {b: self._block_max(b) for b in (block, skip_block)}
        self.z_min = float(self.z.min())
        self.z_max = float(self.z.max())

    def _block_max(self, block: int) -> np.ndarray:
        ny, nx = self.z.shape
        nby, nbx = -(-ny // block), -(-nx // block)
        pad = np.full((nby * block + 1, nbx * block + 1), -np.inf)
        pad[:ny, :nx] = self.z
        # a block's max includes its +1 neighbours (bilinear cells reach one beyond the block)
        m = np.maximum.reduce([pad[a:a + nby * block, b:b + nbx * block] for a in (0, 1) for b in (0, 1)])
        m = m.reshape(nby, block, nbx, block).max(axis=(1, 3))
        return ndimage.maximum_filter(m, size=3, mode="constant", cval=-np.inf)

    def relative32(self, h_ref: float) -> np.ndarray:
        """[ny, nx] float32 heights relative to ``h_ref`` (m), cached for the last ``h_ref``."""
        if getattr(self, "_rel_ref", None) != h_ref:
            self._rel = (self.z - h_ref).astype(np.float32)
            self._rel_ref = h_ref
        return self._rel

    def max_near(self, u, v, block: int | None = None) -> np.ndarray:
        """Upper bound of the surface within ``block − 2`` cells of (u, v) (default: the fine block)."""
        block = block or self.block
        bm = self._maps[block]
        nby, nbx = bm.shape
        bi = np.floor(v / block)
        bj = np.floor(u / block)
        inside = (bi >= 0) & (bj >= 0) & (bi < nby) & (bj < nbx)
        bi = np.clip(bi, 0, nby - 1).astype(np.intp)
        bj = np.clip(bj, 0, nbx - 1).astype(np.intp)
        return np.where(inside, bm[bi, bj], -np.inf)


def _skip_empty_air(field: HeightField, rays: RayField, coef: np.ndarray, speed: np.ndarray,
                    h_top: float, h_bot: float) -> np.ndarray:
    """Per ray, the height where the first coarse segment that may meet the surface begins
    (everything above it is provably empty); ``h_bot`` for rays that never come near it."""
    n = coef.shape[1]
    reach = field.skip_block - 2
    step = np.minimum(reach / np.maximum(speed, 1e-12), 4 * (h_top - h_bot))
    start = np.full(n, h_bot)
    h_cur = np.full(n, h_top)
    active = np.arange(n)
    while active.size:
        hc = h_cur[active]
        hn = np.maximum(hc - step[active], h_bot)
        m = field.max_near(*rays.at(coef[:, active], hc), block=field.skip_block)
        near = hn <= m
        start[active[near]] = hc[near]
        h_cur[active] = hn
        active = active[~near & (hn > h_bot)]
    return start


def cast_rays(field: HeightField, rays: RayField, coef: np.ndarray, refine_steps: int = 6,
              max_step_m: float = 6.0, samples_per_cell: int = 3):
    """First intersection of lines of sight with the DSM surface, from above.

    Args:
        field: the DSM (truth-frame heights, m).
        rays: the camera's ray field.
        coef: [6, N] ray coefficients (see :meth:`RayField.coefficients`).
        refine_steps: bisection steps on the bracketed crossing (then one secant step).
        max_step_m: longest coarse step in height (keeps brackets of steep rays short).
        samples_per_cell: fine-search samples per cell of horizontal travel; features thinner
            than 1/samples_per_cell cell can be grazed unseen.

    Returns:
        (h, u, v): [N] hit height (m, NaN where the ray leaves the grid without a hit) and the
        hit's grid index coordinates.
    """
    n = coef.shape[1]
    h_top, h_bot = field.z_max + 0.5, field.z_min - 0.5
    speed = np.hypot(coef[1], coef[4])  # cells per metre of height
    reach = field.block - 2
    dh_coarse = np.minimum(reach / np.maximum(speed, 1e-12), max_step_m)
    n_fine = samples_per_cell * reach + 2  # samples every 1/samples_per_cell cell (or closer) in a segment
    h_cur = _skip_empty_air(field, rays, coef, speed, h_top, h_bot)
    z_rel = field.relative32(rays.h_mid)
    hit = np.full(n, np.nan)
    lo = np.full(n, np.nan)  # bracket: above the surface
    hi = np.full(n, np.nan)  # bracket: on or below it
    active = np.flatnonzero(h_cur > h_bot)
    while active.size:
        c = coef[:, active]
        hc = h_cur[active]
        hn = np.maximum(hc - dh_coarse[active], h_bot)
        m = field.max_near(*rays.at(c, hc))
        cand = np.flatnonzero(hn <= m)
        found = np.zeros(active.size, bool)
        if cand.size:
            cc = c[:, cand]
            hs = np.minimum(hc[cand], m[cand])
            t = np.linspace(0.0, 1.0, n_fine)
            hk = hs[:, None] - (hs - hn[cand])[:, None] * t[None, :]
            # the sample-by-sample search runs in float32 on heights relative to the ray field's
            # mid height (1e-5 m, 1e-4 cell resolution); the crossing is refined in float64 below
            tk = (hk - rays.h_mid).astype(np.float32)
            c32 = cc.astype(np.float32)[:, :, None]
            uk = c32[0] + tk * (c32[1] + tk * c32[2])
            vk = c32[3] + tk * (c32[4] + tk * c32[5])
            fk = tk - bilinear(z_rel, uk, vk, outside=np.float32(-np.inf))
            below = fk <= 0
            any_b = below.any(axis=1)
            first = np.argmax(below, axis=1)
            sel = np.flatnonzero(any_b)
            if sel.size:
                k = first[sel]
                hi_v = hk[sel, k]
                lo_v = np.where(k > 0, hk[sel, np.maximum(k - 1, 0)], hk[sel, k])
                idx = active[cand[sel]]
                lo[idx], hi[idx] = lo_v, hi_v
                found[cand[sel]] = True
        h_cur[active] = hn
        done = found | (hn <= h_bot)
        active = active[~done]
    ok = np.flatnonzero(np.isfinite(hi))
    if ok.size:
        c = coef[:, ok]
        a, b = lo[ok], hi[ok]
        for _ in range(refine_steps):
            mid = 0.5 * (a + b)
            f = mid - bilinear(field.z, *rays.at(c, mid))
            above = f > 0
            a = np.where(above, mid, a)
            b = np.where(above, b, mid)
        # final secant step inside the last bracket
        fa = a - bilinear(field.z, *rays.at(c, a))
        fb = b - bilinear(field.z, *rays.at(c, b))
        den = fa - fb
        w = np.where(np.abs(den) > 1e-12, fa / np.where(den == 0, 1, den), 0.5)
        hit[ok] = a + np.clip(w, 0.0, 1.0) * (b - a)
    u, v = rays.at(coef, np.where(np.isfinite(hit), hit, h_bot))
    return hit, u, v


# ---------------------------------------------------------------------------------------------
# Illumination
# ---------------------------------------------------------------------------------------------

def sun_vector(azimuth_grid_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards the sun in grid (east, north, up) axes."""
    a, e = np.radians(azimuth_grid_deg), np.radians(elevation_deg)
    return np.array([np.sin(a) * np.cos(e), np.cos(a) * np.cos(e), np.sin(e)])


def sun_visibility(z: np.ndarray, cell_m: float, azimuth_grid_deg: float, elevation_deg: float) -> np.ndarray:
    """Cast-shadow map: 1 where a DSM cell sees the sun, 0 where the DSM hides it.

    The grid is resampled along the light's direction; a cell is in shadow when some cell
    closer to the sun stands above the sun ray through it, i.e. when the running maximum of
    z + s·tan(elevation) (s: distance along the light) exceeds its own value.

    Args:
        z: [ny, nx] DSM heights (m); cell_m: grid cell (m).
        azimuth_grid_deg: sun azimuth from grid north (deg, clockwise); elevation_deg: degrees.

    Returns:
        [ny, nx] float32 in [0, 1] (fractional along shadow edges).
    """
    ny, nx = z.shape
    a = np.radians(azimuth_grid_deg)
    light = np.array([np.cos(a), -np.sin(a)])  # (row, col) step of travelling sunlight
    perp = np.array([np.sin(a), np.cos(a)])
    centre = np.array([(ny - 1) / 2, (nx - 1) / 2])
    corners = np.array([[0, 0], [0, nx - 1], [ny - 1, 0], [ny - 1, nx - 1]], float) - centre
    s_rng = corners @ light
    p_rng = corners @ perp
    s_ax = np.arange(np.floor(s_rng.min()) - 1, np.ceil(s_rng.max()) + 2)
    p_ax = np.arange(np.floor(p_rng.min()) - 1, np.ceil(p_rng.max()) + 2)
    S, P = np.meshgrid(s_ax, p_ax, indexing="ij")
    rows = centre[0] + S * light[0] + P * perp[0]
    cols = centre[1] + S * light[1] + P * perp[1]
    zr = ndimage.map_coordinates(z, [rows, cols], order=1, mode="nearest")
    outside = (rows < -0.5) | (cols < -0.5) | (rows > ny - 0.5) | (cols > nx - 0.5)
    zr[outside] = -1e6  # beyond the grid nothing casts shadows
    g = zr + S * cell_m * np.tan(np.radians(elevation_deg))
    prev = np.maximum.accumulate(g, axis=0)
    prev = np.vstack([np.full((1, g.shape[1]), -np.inf), prev[:-1]])
    lit_r = (g >= prev - 0.05).astype(np.float32)
    R, C = np.meshgrid(np.arange(ny, dtype=float), np.arange(nx, dtype=float), indexing="ij")
    ds = (R - centre[0]) * light[0] + (C - centre[1]) * light[1] - s_ax[0]
    dp = (R - centre[0]) * perp[0] + (C - centre[1]) * perp[1] - p_ax[0]
    return ndimage.map_coordinates(lit_r, [ds, dp], order=1, mode="nearest").astype(np.float32)


def sky_openness(z: np.ndarray, cell_m: float) -> np.ndarray:
    """Sky-light factor in (0, 1]: lower in streets, courtyards and pits than on roofs and hills."""
    out = np.ones_like(z, dtype=np.float64)
    for radius_m, depth_m in ((2.0, 5.0), (8.0, 16.0), (25.0, 45.0)):
        blur = wide_gaussian(z, radius_m / cell_m)
        out *= 1.0 / (1.0 + np.maximum(blur - z, 0.0) / depth_m)
    return out.astype(np.float32)


def surface_normals(z: np.ndarray, cell_m: float) -> np.ndarray:
    """[3, ny, nx] unit normals (east, north, up) of the DSM."""
    d_row, d_col = np.gradient(z, cell_m)
    n = np.stack([-d_col, d_row, np.ones_like(z)])  # d/dnorth = −d/drow
    return (n / np.linalg.norm(n, axis=0)).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Radiometry and rendering
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Radiometry:
    """Sensor and atmosphere of one view: DN = gain · L + path + dark, plus noise.

    Attributes:
        gain_dn: counts per unit of (albedo × irradiance) radiance.
        dark_dn: dark-signal offset (counts).
        haze_dn: path radiance at nadir (counts), growing with the airmass of the view.
        sky_fraction: diffuse sky irradiance relative to direct sun on a level surface.
        shot_noise: counts² of shot-noise variance per count of signal.
        read_noise_dn: read-noise standard deviation (counts).
        psf_sigma_px: Gaussian point-spread function (px).
        restoration: strength of the ground segment's MTF restoration (an unsharp mask of
            1 px radius applied to the noisy counts, as in Pleiades/WorldView products).
    """

    gain_dn: float
    dark_dn: float
    haze_dn: float
    sky_fraction: float
    shot_noise: float
    read_noise_dn: float
    psf_sigma_px: float
    restoration: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def draw_radiometry(rng: np.random.Generator, n_views: int, same_pass: bool) -> list[Radiometry]:
    """Per-view radiometry: a tile-wide sensor and atmosphere, varied a little per view (more
    between dates than within one pass)."""
    gain = rng.uniform(900, 1500)
    haze = rng.uniform(50, 130)
    sky = rng.uniform(0.28, 0.45)  # diffuse sky (and neighbour-reflected) light over direct sun
    spread = 0.03 if same_pass else 0.12
    out = []
    for _ in range(n_views):
        out.append(Radiometry(
            gain_dn=float(gain * rng.uniform(1 - spread, 1 + spread)),
            dark_dn=float(rng.uniform(35, 60)),
            haze_dn=float(haze * rng.uniform(1 - 2 * spread, 1 + 2 * spread)),
            sky_fraction=float(np.clip(sky * rng.uniform(1 - spread, 1 + spread), 0.05, 0.4)),
            shot_noise=float(rng.uniform(0.02, 0.06)),  # SNR ~100 at mid radiance, as VHR pan bands
            read_noise_dn=float(rng.uniform(1.0, 2.0)),
            psf_sigma_px=float(rng.uniform(0.45, 0.65)),  # MTF at Nyquist ~0.1-0.25, as in VHR optics
            restoration=float(rng.uniform(0.5, 1.0)),
        ))
    return out


@dataclass
class ShadingMaps:
    """Per-cell inputs of the radiance model on the DSM grid."""

    albedo: np.ndarray        # [ny, nx] float32 reflectance
    texture_amp: np.ndarray   # [ny, nx] float32 relative amplitude of sub-cell texture
    normals: np.ndarray       # [3, ny, nx] float32
    openness: np.ndarray      # [ny, nx] float32
    fine_texture: np.ndarray  # [T, T] float32, zero-mean, unit-std, periodic

    def stacked(self, lit: np.ndarray) -> np.ndarray:
        """[ny, nx, 7] albedo, texture amplitude, normal (3), openness and sun visibility."""
        key = id(lit)
        if getattr(self, "_stack_key", None) != key:
            self._stack = np.ascontiguousarray(np.stack(
                [self.albedo, self.texture_amp, *self.normals, self.openness, lit], axis=-1).astype(np.float32))
            self._stack_key = key
        return self._stack


def fine_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A periodic, zero-mean, unit-variance noise texture with a 1/f spectrum (sub-cell detail)."""
    w = rng.standard_normal((size, size))
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(size), np.fft.fftfreq(size)))
    k[0, 0] = 1.0
    f = np.real(np.fft.ifft2(np.fft.fft2(w) / k ** 0.6))
    f -= f.mean()
    return (f / f.std()).astype(np.float32)


def render_view(camera: PushbroomCamera, grid: Grid, field: HeightField, maps: ShadingMaps,
                lit: np.ndarray, sun_enu: np.ndarray, view_zenith_deg: float, radiometry: Radiometry,
                rng: np.random.Generator, chunk_rows: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Render one view of the scene.

    Args:
        camera: the view's rigorous model; grid, field: the truth DSM; maps: shading inputs.
        lit: [ny, nx] sun visibility for this view's sun; sun_enu: unit vector to the sun.
        view_zenith_deg: zenith angle of the view at the scene centre (for the haze airmass).
        radiometry: the view's sensor and atmosphere; rng: noise generator.

    Returns:
        (image [H, W] uint16 counts, truth_view [H, W] float32 truth-frame height of the first
        surface hit by each pixel centre's line of sight, NaN where undefined).
    """
    w, h = camera.width, camera.height
    rays = RayField(camera, grid, field.z_min - 1.0, field.z_max + 1.0)
    radiance = np.zeros((h, w))
    truth = np.full((h, w), np.nan, dtype=np.float32)
    sub = (0.25, 0.75)
    for r0 in range(0, h, chunk_rows):
        r1 = min(h, r0 + chunk_rows)
        rr, cc = np.meshgrid(np.arange(r0, r1, dtype=float), np.arange(w, dtype=float), indexing="ij")
        pts_c = [cc + 0.5] + [cc + dc for dc in sub for _ in sub]
        pts_r = [rr + 0.5] + [rr + dr for _ in sub for dr in sub]
        col = np.concatenate([p.ravel() for p in pts_c])
        row = np.concatenate([p.ravel() for p in pts_r])
        coef = rays.coefficients(col, row)
        hit, u, v = cast_rays(field, rays, coef)
        n = rr.size
        truth[r0:r1] = hit[:n].reshape(rr.shape)
        L = _radiance(maps, lit, sun_enu, radiometry, hit[n:], u[n:], v[n:])
        radiance[r0:r1] = L.reshape(4, *rr.shape).mean(axis=0)
    radiance = ndimage.gaussian_filter(radiance, radiometry.psf_sigma_px, mode="nearest")
    airmass = 1.0 / np.cos(np.radians(view_zenith_deg))
    signal = radiometry.gain_dn * radiance + radiometry.haze_dn * airmass
    noise_sd = np.sqrt(radiometry.shot_noise * np.maximum(signal, 0) + radiometry.read_noise_dn ** 2)
    dn = signal + radiometry.dark_dn + noise_sd * rng.standard_normal(signal.shape)
    dn = dn + radiometry.restoration * (dn - ndimage.gaussian_filter(dn, 1.0, mode="nearest"))
    image = np.clip(np.rint(dn), 1, DN_MAX).astype(np.uint16)
    return image, truth


def _radiance(maps: ShadingMaps, lit: np.ndarray, sun: np.ndarray, rad: Radiometry, hit, u, v) -> np.ndarray:
    """At-surface radiance (albedo × irradiance, direct sun = 1) of hit points."""
    stack = maps.stacked(lit)
    s = bilinear_stack(stack, u, v)
    albedo, amp, nx_, ny_, nz_, sky_open, sun_lit = (s[:, k] for k in range(7))
    t = maps.fine_texture
    tex = ndimage.map_coordinates(t, [v * 4.0, u * 4.0], order=1, mode="grid-wrap")
    tex2 = ndimage.map_coordinates(t, [u * 1.37 + 17.0, v * 1.37 + 5.0], order=1, mode="grid-wrap")
    albedo = albedo * np.clip(1.0 + amp * (0.7 * tex + 0.5 * tex2), 0.2, 2.5)
    norm = np.sqrt(nx_ ** 2 + ny_ ** 2 + nz_ ** 2) + 1e-12
    cos_i = np.maximum((nx_ * sun[0] + ny_ * sun[1] + nz_ * sun[2]) / norm, 0.0)
    sky = sky_open * (0.5 + 0.5 * nz_ / norm)
    out = albedo * (cos_i * sun_lit + rad.sky_fraction * sky)
    return np.where(np.isfinite(hit), out, 0.0)
