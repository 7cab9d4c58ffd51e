"""Image formation: shading, cast shadows and radiometry of lines of sight cast through the DSM.

Lines of sight are cast by :mod:`georay.synth.raycast`. Radiance is Lambertian under direct sun
(with cast shadows) plus sky light (with an openness-based occlusion term); the sensor integrates
2 × 2 sub-pixel rays, blurs with its PSF, adds path radiance (haze), dark offset and shot/read
noise, and quantises to 12-bit counts in uint16.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from georay.grid import Grid
from georay.synth._smooth import wide_gaussian
from georay.synth.raycast import HeightField, RayField, bilinear_stack, cast_rays
from georay.synth.sensor import PushbroomCamera

#: DN range of the simulated 12-bit sensor.
DN_MAX = 4095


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
