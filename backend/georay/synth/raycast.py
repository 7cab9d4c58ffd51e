"""Lines of sight cast through a DSM: the first surface hit of every ray, from above.

Each pixel's line of sight (rigorous pushbroom model) is intersected with the DSM surface
(bilinear height field on the UTM grid): first hit from above, found by a conservative march over
a block-maximum map, a fine march within candidate segments and bisection of the crossing.

DSM grid index coordinates: ``u`` = column (east) and ``v`` = row (south) in cells, with cell
centres at integers (u = (x − west) / cell − 0.5, v = (north − y) / cell − 0.5), on a north-up
:class:`georay.grid.Grid`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from georay.camera.geodesy import lonlat_to_utm
from georay.grid import Grid
from georay.synth.sensor import PushbroomCamera


def grid_index(grid: Grid, x, y):
    """UTM (x, y) m → DSM grid index coordinates (u, v) of a north-up grid, cell centres at integers.

    The renderer's arithmetic (not :meth:`Grid.rowcol`'s inverse affine, which can differ in the
    last bit): scenes stay bit-identical.
    """
    x0, y0, cell = grid.west_m, grid.north_m, grid.resolution_m
    return (np.asarray(x) - x0) / cell - 0.5, (y0 - np.asarray(y)) / cell - 0.5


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
            uv.append(grid_index(grid, x, y))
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
