"""Scene content on the truth grid: terrain, quarries, water, roads, fields, buildings, trees.

Everything is drawn from the tile's random generator, so a seed gives one scene. Three styles:

- ``periurban`` (L1): rolling hills, an open-pit quarry with benches on some tiles, curving
  asphalt roads, field parcels and vineyards (repetitive rows), houses with gable and hip tiled
  roofs (rectangular and L-shaped), flat industrial sheds with parking lots, tree clusters, ponds.
- ``arid`` (L2): rugged terrain with ridges and dry gullies (bright sand), terraced fields on
  slopes, dirt roads, flat-roofed adobe compounds with courtyards, sparse shrubs, solar farms,
  quarries.
- ``city`` (L3): gentle terrain, a rotated street grid, dense blocks of flat-roofed towers up to
  the tier's maximum with parapets and rooftop plant, some pitched low-rise roofs, L-shaped
  buildings, canals or rivers with quay walls, parks, street trees and parking lots.

Heights are metres above the WGS84 ellipsoid in the truth frame; albedo is a panchromatic
reflectance; ``texture_amp`` scales the sub-cell texture the renderer adds (near zero on uniform
roofs and water: the hard cases for matching).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from georay.synth._smooth import wide_gaussian

# surface classes (the ``label`` raster)
SOIL, GRASS, CROP, TREE, ROAD, ROOF, WATER, ROCK, CAR, PANEL, MARKER, PAVED = range(1, 13)
CLASS_NAMES = {SOIL: "soil", GRASS: "grass", CROP: "crop", TREE: "tree", ROAD: "road", ROOF: "roof",
               WATER: "water", ROCK: "rock", CAR: "car", PANEL: "panel", MARKER: "marker", PAVED: "paved"}


@dataclass
class Surface:
    """The truth scene on the DSM grid.

    Attributes:
        height_m: [ny, nx] surface heights (m above the ellipsoid, truth frame).
        ground_m: [ny, nx] bare-earth heights under buildings, trees and cars (m).
        albedo: [ny, nx] float32 panchromatic reflectance.
        texture_amp: [ny, nx] float32 relative amplitude of sub-cell texture.
        label: [ny, nx] uint8 surface class (see ``CLASS_NAMES``).
        counts: number of buildings, trees, cars, ... (for scene.json).
        markers: list of marker dicts (x, y UTM offsets from the centre in m and ground height).
    """

    height_m: np.ndarray
    ground_m: np.ndarray
    albedo: np.ndarray
    texture_amp: np.ndarray
    label: np.ndarray
    counts: dict = field(default_factory=dict)
    markers: list = field(default_factory=list)


class _Canvas:
    """Mutable rasters while a scene is built, with the grid's metric coordinates."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, cell_m: float, ground: np.ndarray):
        self.X, self.Y, self.cell = X, Y, cell_m
        self.ny, self.nx = X.shape
        self.ground = ground
        self.objects = np.full(X.shape, -np.inf)  # heights of buildings, trees, cars (absolute)
        self.albedo = np.full(X.shape, 0.25, np.float32)
        self.tex = np.full(X.shape, 0.15, np.float32)
        self.label = np.full(X.shape, SOIL, np.uint8)
        self.busy = np.zeros(X.shape, bool)  # where no new object may go
        self.counts = {"buildings": 0, "trees": 0, "cars": 0}

    @property
    def extent(self):
        return float(self.X.min()), float(self.X.max()), float(self.Y.min()), float(self.Y.max())

    def window(self, cx, cy, radius_m):
        """Index slices of the cells within ``radius_m`` (square) of (cx, cy)."""
        x0, y_top = self.X[0, 0], self.Y[0, 0]
        j0 = int(np.floor((cx - radius_m - x0) / self.cell))
        j1 = int(np.ceil((cx + radius_m - x0) / self.cell)) + 1
        i0 = int(np.floor((y_top - cy - radius_m) / self.cell))
        i1 = int(np.ceil((y_top - cy + radius_m) / self.cell)) + 1
        i0, j0 = max(i0, 0), max(j0, 0)
        i1, j1 = min(i1, self.ny), min(j1, self.nx)
        if i0 >= i1 or j0 >= j1:
            return None
        return slice(i0, i1), slice(j0, j1)

    def paint(self, mask, albedo, tex, label, win=None):
        sl = win if win is not None else (slice(None), slice(None))
        self.albedo[sl] = np.where(mask, albedo, self.albedo[sl])
        self.tex[sl] = np.where(mask, tex, self.tex[sl])
        self.label[sl] = np.where(mask, label, self.label[sl])


# ---------------------------------------------------------------------------------------------
# Noise
# ---------------------------------------------------------------------------------------------

def spectral_noise(rng: np.random.Generator, shape, cell_m: float, beta: float, min_wavelength_m: float,
                   max_wavelength_m: float | None = None) -> np.ndarray:
    """Zero-mean, unit-std Gaussian random field with a k^(−β) power spectrum between the two
    wavelengths (m), by spectral synthesis on the grid."""
    white = rng.standard_normal(shape)
    ky = np.fft.fftfreq(shape[0], d=cell_m)[:, None]
    kx = np.fft.rfftfreq(shape[1], d=cell_m)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = np.inf
    amp = k ** (-beta / 2) * np.exp(-(k * min_wavelength_m / 2) ** 2)
    if max_wavelength_m:
        amp *= 1.0 - np.exp(-(k * max_wavelength_m) ** 2)
    amp[0, 0] = 0.0
    f = np.fft.irfft2(np.fft.rfft2(white) * amp, s=shape)
    sd = f.std()
    return f / sd if sd > 0 else f


# ---------------------------------------------------------------------------------------------
# Terrain
# ---------------------------------------------------------------------------------------------

def _terrain(rng, X, Y, cell, style, relief_scale: float = 1.0) -> np.ndarray:
    shape = X.shape
    big = spectral_noise(rng, shape, cell, 3.6, 60.0)
    mid = spectral_noise(rng, shape, cell, 2.6, 8.0, 80.0)
    micro = spectral_noise(rng, shape, cell, 2.0, 1.0, 10.0)
    big = relief_scale * big
    az = rng.uniform(0, 2 * np.pi)
    dirx, diry = relief_scale * np.cos(az), relief_scale * np.sin(az)
    if style == "periurban":
        z = rng.uniform(4, 11) * big + 0.5 * mid + 0.08 * micro + rng.uniform(0.0, 0.08) * (dirx * X + diry * Y)
    elif style == "arid":
        ridged = 1.0 - np.abs(spectral_noise(rng, shape, cell, 3.2, 20.0))
        z = rng.uniform(6, 14) * big + rng.uniform(3, 7) * ridged + 0.6 * mid + 0.2 * micro
        z += rng.uniform(0.02, 0.12) * (dirx * X + diry * Y)
    else:  # city
        z = rng.uniform(0.5, 2.0) * big + 0.05 * micro + rng.uniform(0.0, 0.02) * (dirx * X + diry * Y)
    return z - np.median(z)


def _quarry(rng, cv: _Canvas, radius_m: float) -> None:
    """An open-pit quarry: horizontal benches cut into the terrain, steep faces, rock albedo."""
    x0, x1, y0, y1 = cv.extent
    cx = rng.uniform(0.6 * x0, 0.6 * x1)
    cy = rng.uniform(0.6 * y0, 0.6 * y1)
    th = rng.uniform(0, np.pi)
    lx = (cv.X - cx) * np.cos(th) + (cv.Y - cy) * np.sin(th)
    ly = -(cv.X - cx) * np.sin(th) + (cv.Y - cy) * np.cos(th)
    a, b = radius_m, radius_m * rng.uniform(0.6, 1.0)
    wobble = 1.0 + 0.08 * spectral_noise(rng, cv.X.shape, cv.cell, 3.0, 0.3 * radius_m)
    r = ((np.abs(lx) / a) ** 2.5 + (np.abs(ly) / b) ** 2.5) ** (1 / 2.5) * wobble
    bench_h = float(np.clip(rng.uniform(4.0, 9.0), 1.5, 0.12 * radius_m))
    bench_w = max(2.0, rng.uniform(0.8, 1.6) * bench_h)
    face_w = bench_h / np.tan(np.radians(rng.uniform(55, 75)))
    pitch = bench_w + face_w
    n_benches = int(np.clip(round(rng.uniform(0.55, 0.85) * radius_m / pitch), 2, 12))
    n_benches = max(2, min(n_benches, int(45.0 / bench_h)))  # pits stay within ~45 m depth
    rim = np.median(cv.ground[(r > 0.95) & (r < 1.05)]) if np.any((r > 0.95) & (r < 1.05)) else np.median(cv.ground)
    s = (1.0 - r) * radius_m  # inward distance from the rim (m); negative outside
    k = np.floor(s / pitch)
    f = s - k * pitch
    depth = bench_h * (k + np.clip(f / face_w, 0.0, 1.0))
    depth = np.minimum(depth, n_benches * bench_h)
    cut = rim - depth
    zone = r < 1.5  # the cut ends in a final wall on the uphill side
    new = np.where(zone, np.minimum(cv.ground, cut), cv.ground)
    inside = zone & (new < cv.ground - 0.3)
    cv.ground = new
    rock = rng.uniform(0.32, 0.48)
    bench_tone = 1.0 + 0.12 * np.sin(k * 1.7 + rng.uniform(0, 6))
    alb = np.clip(rock * bench_tone * np.where(f < face_w, 0.9, 1.05), 0.05, 0.8)
    cv.paint(inside, alb.astype(np.float32), 0.25, ROCK)
    cv.busy |= r < 1.15
    floor = inside & (depth >= n_benches * bench_h - 1e-6)
    if rng.uniform() < 0.35 and floor.any():  # rain water on the pit floor
        cv.paint(floor, rng.uniform(0.03, 0.06), 0.02, WATER)


def _pond(rng, cv: _Canvas, radius_m: float) -> None:
    """A pond or small reservoir: flat water below gentle banks."""
    x0, x1, y0, y1 = cv.extent
    cx, cy = rng.uniform(0.7 * x0, 0.7 * x1), rng.uniform(0.7 * y0, 0.7 * y1)
    d = np.hypot(cv.X - cx, cv.Y - cy) / radius_m + 0.25 * spectral_noise(rng, cv.X.shape, cv.cell, 3.0, radius_m)
    mask = (d < 1.0) & ~cv.busy
    if mask.sum() < 20:
        return
    level = float(np.percentile(cv.ground[mask], 15))
    dist = ndimage.distance_transform_edt(~mask) * cv.cell
    cv.ground = np.where(mask, level, np.minimum(cv.ground, level + 0.4 + 0.25 * dist))
    cv.paint(mask, rng.uniform(0.025, 0.05), 0.02, WATER)
    cv.busy |= ndimage.binary_dilation(mask, iterations=max(1, int(3 / cv.cell)))


def _curve(rng, cv: _Canvas, wiggle: float, n_ctrl: int = 5) -> np.ndarray:
    """A smooth curve across the grid: [M, 2] points (x, y) spaced below half a cell."""
    x0, x1, y0, y1 = cv.extent
    span = max(x1 - x0, y1 - y0)
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    nrm = np.array([-d[1], d[0]])
    off = rng.uniform(-0.35, 0.35) * span
    t = np.linspace(-0.8 * span, 0.8 * span, n_ctrl)
    side = off + wiggle * span * rng.uniform(-1, 1, n_ctrl)
    ctrl = t[:, None] * d + side[:, None] * nrm
    tt = np.linspace(0, n_ctrl - 1, int(3.2 * span / cv.cell))
    from scipy.interpolate import CubicSpline

    cs = CubicSpline(np.arange(n_ctrl), ctrl, axis=0)
    return cs(tt)


def _distance_to(cv: _Canvas, pts: np.ndarray) -> np.ndarray:
    """Distance (m) from every cell to a densely sampled curve."""
    j = np.rint((pts[:, 0] - cv.X[0, 0]) / cv.cell).astype(int)
    i = np.rint((cv.Y[0, 0] - pts[:, 1]) / cv.cell).astype(int)
    ok = (i >= 0) & (j >= 0) & (i < cv.ny) & (j < cv.nx)
    seed = np.ones(cv.X.shape, bool)
    seed[i[ok], j[ok]] = False
    if seed.all():
        return np.full(cv.X.shape, np.inf)
    return ndimage.distance_transform_edt(seed) * cv.cell


def _road(cv: _Canvas, dist: np.ndarray, width_m: float, asphalt: bool, rng) -> None:
    mask = dist < width_m / 2
    if not mask.any():
        return
    smooth = wide_gaussian(cv.ground, 6.0 / cv.cell)
    blend = np.clip(1.5 - dist / (width_m / 2 + 2.0), 0.0, 1.0)
    cv.ground = cv.ground + blend * (smooth - cv.ground)
    if asphalt:
        alb = np.full(cv.X.shape, rng.uniform(0.07, 0.12), np.float32)
        stripe = (dist < 0.08 + cv.cell * 0.3) & (np.sin(_arc(cv, dist) * 2 * np.pi / 9.0) > 0)
        alb[stripe] = 0.55
        cv.paint(mask, alb, 0.08, ROAD)
        cv.paint(mask & (dist > width_m / 2 - 0.3), 0.3, 0.05, ROAD)  # edge lines / kerbs
    else:
        cv.paint(mask, rng.uniform(0.3, 0.42), 0.2, ROAD)
    cv.busy |= dist < width_m / 2 + 1.5


def _arc(cv: _Canvas, dist):
    """A coordinate that runs along roads (for dashed centre lines): projection on a diagonal."""
    return cv.X * 0.7071 + cv.Y * 0.7071


# ---------------------------------------------------------------------------------------------
# Buildings
# ---------------------------------------------------------------------------------------------

@dataclass
class Box:
    """A rectangle of a footprint: centre (m), half sizes along and across its axis (m)."""

    cx: float
    cy: float
    half_l: float
    half_w: float


def _stamp_building(cv: _Canvas, boxes: list[Box], theta: float, eave_m: float, roof: str, ridge_m: float,
                    albedo: float, tex: float, rng, courtyard: float = 0.0) -> bool:
    """Rasterise a building (union of boxes sharing an axis) if its site is free.

    Roofs: ``flat`` (parapet when tall), ``gable`` (ridge along each box's long axis), ``hip``.
    Returns False (and draws nothing) when the footprint touches a busy cell or leaves the grid.
    """
    reach = max(np.hypot(b.cx - boxes[0].cx, b.cy - boxes[0].cy) + np.hypot(b.half_l, b.half_w) for b in boxes)
    win = cv.window(boxes[0].cx, boxes[0].cy, reach + cv.cell)
    if win is None:
        return False
    X, Y = cv.X[win], cv.Y[win]
    c, s = np.cos(theta), np.sin(theta)
    foot = np.zeros(X.shape, bool)
    roof_z = np.full(X.shape, -np.inf)
    edge = np.full(X.shape, np.inf)
    for b in boxes:
        lx = (X - b.cx) * c + (Y - b.cy) * s
        ly = -(X - b.cx) * s + (Y - b.cy) * c
        m = (np.abs(lx) <= b.half_l) & (np.abs(ly) <= b.half_w)
        hl, hw = (b.half_l, b.half_w) if b.half_l >= b.half_w else (b.half_w, b.half_l)
        ax, ay = (lx, ly) if b.half_l >= b.half_w else (ly, lx)
        if roof == "gable":
            z = ridge_m * (1.0 - np.abs(ay) / hw)
        elif roof == "hip":
            z = ridge_m * np.minimum(1.0 - np.abs(ay) / hw, (hl - np.abs(ax)) / hw)
        else:
            z = np.zeros_like(lx)
        roof_z = np.where(m, np.maximum(roof_z, np.maximum(z, 0.0)), roof_z)
        edge = np.where(m, np.minimum(edge, np.minimum(b.half_l - np.abs(lx), b.half_w - np.abs(ly))), edge)
        foot |= m
        if courtyard > 0:
            inner = (np.abs(lx) <= b.half_l * courtyard) & (np.abs(ly) <= b.half_w * courtyard)
            foot &= ~inner
    if foot.sum() < 4:
        return False
    i0, j0 = win[0].start, win[1].start
    touches_border = (i0 == 0 or j0 == 0 or win[0].stop == cv.ny or win[1].stop == cv.nx) and (
        foot[0].any() or foot[-1].any() or foot[:, 0].any() or foot[:, -1].any())
    if touches_border or np.any(cv.busy[win] & ndimage.binary_dilation(foot, iterations=1)):
        return False
    base = float(cv.ground[win][foot].min())
    z = base + eave_m + roof_z
    if roof == "flat" and eave_m >= 8.0:
        z = z + np.where(edge < 0.6, 0.8, 0.0)  # parapet
    z = np.where(foot, z, -np.inf)
    cv.objects[win] = np.maximum(cv.objects[win], z)
    tone = np.full(X.shape, albedo, np.float32)
    if roof != "flat":  # tile courses: a faint stripe pattern along the slope
        stripe = np.sin((X * c + Y * s) * 2 * np.pi / 0.9 + rng.uniform(0, 6)) * 0.04
        tone = tone * (1 + stripe).astype(np.float32)
    cv.paint(foot, tone, tex, ROOF, win)
    cv.busy[win] |= ndimage.binary_dilation(foot, iterations=max(1, int(1.5 / cv.cell)))
    cv.counts["buildings"] += 1
    if roof == "flat" and eave_m >= 10.0:  # rooftop plant: a few boxes on the roof
        for _ in range(int(rng.integers(0, 4))):
            b = boxes[0]
            px = b.cx + rng.uniform(-0.6, 0.6) * b.half_l * c - rng.uniform(-0.6, 0.6) * b.half_w * s
            py = b.cy + rng.uniform(-0.6, 0.6) * b.half_l * s + rng.uniform(-0.6, 0.6) * b.half_w * c
            _stamp_box_object(cv, px, py, theta, rng.uniform(1.0, 3.0), rng.uniform(1.0, 2.5),
                              base + eave_m + rng.uniform(1.2, 3.0), rng.uniform(0.35, 0.6), ROOF, within=foot, win=win)
    return True


def _local_frame(cv: _Canvas, cx, cy, theta, radius_m):
    """Window around (cx, cy) and its cells' coordinates (lx, ly) in the frame rotated by
    ``theta``; None when the window misses the grid."""
    win = cv.window(cx, cy, radius_m)
    if win is None:
        return None
    c, s = np.cos(theta), np.sin(theta)
    dx, dy = cv.X[win] - cx, cv.Y[win] - cy
    return win, dx * c + dy * s, -dx * s + dy * c


def _stamp_box_object(cv, cx, cy, theta, half_l, half_w, top_abs, albedo, label, within=None, win=None):
    """A small box (car, rooftop unit, panel block) with an absolute top height."""
    frame = _local_frame(cv, cx, cy, theta, np.hypot(half_l, half_w) + cv.cell)
    if frame is None:
        return
    w2, lx, ly = frame
    m = (np.abs(lx) <= half_l) & (np.abs(ly) <= half_w)
    if within is not None and win is not None:
        full = np.zeros(cv.X.shape, bool)
        full[win] = within
        m &= full[w2]
    if not m.any():
        return
    cv.objects[w2] = np.where(m, np.maximum(cv.objects[w2], top_abs), cv.objects[w2])
    cv.paint(m, albedo, 0.03, label, w2)


def _free_point(rng, cv: _Canvas, margin_m: float, tries: int = 30):
    x0, x1, y0, y1 = cv.extent
    if x1 - x0 <= 2 * margin_m or y1 - y0 <= 2 * margin_m:
        return None
    for _ in range(tries):
        x, y = rng.uniform(x0 + margin_m, x1 - margin_m), rng.uniform(y0 + margin_m, y1 - margin_m)
        i = int((cv.Y[0, 0] - y) / cv.cell)
        j = int((x - cv.X[0, 0]) / cv.cell)
        if 0 <= i < cv.ny and 0 <= j < cv.nx and not cv.busy[i, j]:
            return x, y
    return None


def _footprint(rng, cx, cy, theta, length, width, l_shape: bool) -> list[Box]:
    boxes = [Box(cx, cy, length / 2, width / 2)]
    if l_shape:
        wl = width * rng.uniform(0.8, 1.6)
        ww = length * rng.uniform(0.25, 0.45)
        sgn = 1 if rng.uniform() < 0.5 else -1
        # wing at one end of the main box, perpendicular to it
        ex = cx + np.cos(theta) * sgn * (length / 2 - ww / 2)
        ey = cy + np.sin(theta) * sgn * (length / 2 - ww / 2)
        off = width / 2 + wl / 2 - 0.01
        side = 1 if rng.uniform() < 0.5 else -1
        boxes.append(Box(ex - np.sin(theta) * side * off, ey + np.cos(theta) * side * off, ww / 2, wl / 2))
    return boxes


def _houses(rng, cv: _Canvas, n: int, orient: list[float], max_h: float, road_dist=None) -> None:
    """Detached houses with tiled gable / hip roofs, some L-shaped, and a few flat blocks; most
    line the roads (within ``road_dist`` 7–30 m of one), facing them."""
    near = None
    if road_dist is not None:
        ii, jj = np.nonzero((road_dist > 7.0) & (road_dist < 30.0))
        if ii.size:
            near = (ii, jj)
            gy, gx = np.gradient(np.where(np.isfinite(road_dist), road_dist, 1e4))
    for _ in range(n):
        if near is not None and rng.uniform() < 0.75:
            k = int(rng.integers(near[0].size))
            i, j = near[0][k], near[1][k]
            if cv.busy[i, j]:
                continue
            p = (float(cv.X[i, j]), float(cv.Y[i, j]))
            th = float(np.arctan2(-gy[i, j], gx[i, j])) + np.pi / 2 + np.radians(rng.normal(0, 3))  # along the road
        else:
            p = _free_point(rng, cv, 8.0)
            if p is None:
                continue
            th = orient[int(rng.integers(len(orient)))] + np.radians(rng.normal(0, 4))
        tall = rng.uniform() < 0.08
        if tall:
            eave = rng.uniform(10.0, max(11.0, max_h - 1.0))
            boxes = _footprint(rng, *p, th, rng.uniform(18, 32), rng.uniform(10, 14), rng.uniform() < 0.4)
            _stamp_building(cv, boxes, th, eave, "flat", 0.0, rng.uniform(0.25, 0.45), 0.04, rng)
            continue
        roof = "gable" if rng.uniform() < 0.55 else "hip"
        w = rng.uniform(7, 11)
        boxes = _footprint(rng, *p, th, w * rng.uniform(1.2, 1.8), w, rng.uniform() < 0.35)
        tile = rng.uniform(0.13, 0.24) if rng.uniform() < 0.8 else rng.uniform(0.3, 0.4)
        built = _stamp_building(cv, boxes, th, rng.uniform(2.8, 6.5), roof,
                                w * np.tan(np.radians(rng.uniform(18, 32))) / 2, tile, 0.1, rng)
        if built and rng.uniform() < 0.25:
            _pool(rng, cv, boxes[0], th)


def _pool(rng, cv: _Canvas, house: Box, theta: float) -> None:
    """A garden swimming pool beside a house: small, flat, uniform water below a paved rim."""
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    off = house.half_w + rng.uniform(3.5, 6.0)
    px, py = _local_to_world(house.cx, house.cy, theta, rng.uniform(-0.3, 0.3) * house.half_l, side * off)
    hl, hw = rng.uniform(3.0, 5.0), rng.uniform(1.5, 2.5)
    frame = _local_frame(cv, px, py, theta, np.hypot(hl, hw) + 2.0)
    if frame is None:
        return
    win, lx, ly = frame
    rim = (np.abs(lx) <= hl + 1.0) & (np.abs(ly) <= hw + 1.0)
    if not rim.any() or np.any(cv.busy[win] & rim):  # clipped at the tile edge, or no room
        return
    water = (np.abs(lx) <= hl) & (np.abs(ly) <= hw)
    cv.paint(rim, rng.uniform(0.4, 0.55), 0.05, PAVED, win)
    cv.paint(water, rng.uniform(0.09, 0.14), 0.02, WATER, win)
    level = float(cv.ground[win][rim].min())
    cv.ground[win] = np.where(rim, level, cv.ground[win])
    cv.ground[win] = np.where(water, level - 0.3, cv.ground[win])
    cv.busy[win] |= rim


def _sheds(rng, cv: _Canvas, n: int, orient: list[float]) -> None:
    """Flat-roofed industrial sheds (uniform bright roofs) with a parking lot beside them."""
    for _ in range(n):
        p = _free_point(rng, cv, 25.0)
        if p is None:
            return
        th = orient[0] + np.radians(rng.normal(0, 2))
        L, W = rng.uniform(25, 45), rng.uniform(15, 28)
        boxes = [Box(p[0], p[1], L / 2, W / 2)]
        if _stamp_building(cv, boxes, th, rng.uniform(6, 11), "flat", 0.0, rng.uniform(0.45, 0.7), 0.02, rng):
            d = W / 2 + 12.0
            _parking(rng, cv, p[0] - np.sin(th) * d, p[1] + np.cos(th) * d, th, L, 16.0)


def _parking(rng, cv: _Canvas, cx, cy, theta, length, depth) -> None:
    """Asphalt lot with painted stalls and rows of cars: a repetitive pattern."""
    frame = _local_frame(cv, cx, cy, theta, np.hypot(length, depth) / 2 + 1)
    if frame is None:
        return
    win, lx, ly = frame
    c, s = np.cos(theta), np.sin(theta)
    lot = (np.abs(lx) <= length / 2) & (np.abs(ly) <= depth / 2) & ~cv.busy[win]
    if lot.sum() < 20:
        return
    stall = 2.6
    alb = np.where(np.abs(((lx / stall) % 1.0) - 0.5) > 0.45, 0.5, rng.uniform(0.08, 0.13)).astype(np.float32)
    cv.paint(lot, alb, 0.05, PAVED, win)
    for row_y in (-depth / 4, depth / 4):
        for k in range(int(length / stall)):
            if rng.uniform() > 0.7:
                continue
            ax = -length / 2 + (k + 0.5) * stall
            px = cx + ax * c - row_y * s
            py = cy + ax * s + row_y * c
            i = int((cv.Y[0, 0] - py) / cv.cell)
            j = int((px - cv.X[0, 0]) / cv.cell)
            if not (0 <= i < cv.ny and 0 <= j < cv.nx) or cv.busy[i, j]:
                continue
            colour = rng.choice([0.04, 0.08, 0.2, 0.35, 0.55, 0.7])
            _stamp_box_object(cv, px, py, theta + np.pi / 2, 2.2, 0.9, cv.ground[i, j] + rng.uniform(1.35, 1.6),
                              float(colour), CAR)
            cv.counts["cars"] += 1
    cv.busy[win] |= lot


def _compounds(rng, cv: _Canvas, n: int, orient: list[float], max_h: float) -> None:
    """Arid-style flat-roofed houses, many with a courtyard; roof tone close to the soil's."""
    soil = float(np.median(cv.albedo))
    for _ in range(n):
        p = _free_point(rng, cv, 8.0)
        if p is None:
            return
        th = orient[int(rng.integers(len(orient)))] + np.radians(rng.normal(0, 3))
        L, W = rng.uniform(8, 22), rng.uniform(7, 16)
        yard = rng.uniform(0.35, 0.6) if (L > 12 and rng.uniform() < 0.5) else 0.0
        tone = soil * rng.uniform(0.9, 1.2) if rng.uniform() < 0.6 else rng.uniform(0.5, 0.7)
        boxes = _footprint(rng, *p, th, L, W, rng.uniform() < 0.3 and yard == 0)
        _stamp_building(cv, boxes, th, rng.uniform(2.8, min(max_h, 8.0)), "flat", 0.0, tone, 0.05, rng,
                        courtyard=yard)


def _city_blocks(rng, cv: _Canvas, max_h: float) -> None:
    """A rotated street grid with dense blocks of towers and low-rise buildings."""
    x0, x1, y0, y1 = cv.extent
    th = rng.uniform(0, np.pi / 2)
    c, s = np.cos(th), np.sin(th)
    lx = cv.X * c + cv.Y * s
    ly = -cv.X * s + cv.Y * c
    span = 1.5 * max(x1 - x0, y1 - y0)

    def lines(mean_block):
        pos = [-span / 2 + rng.uniform(0, mean_block)]
        while pos[-1] < span / 2:
            pos.append(pos[-1] + rng.uniform(0.6, 1.4) * mean_block)
        return np.array(pos)

    gx, gy = lines(rng.uniform(60, 120)), lines(rng.uniform(60, 120))
    street_w = rng.uniform(8, 16)
    dx, dy = _distance_to_lines(lx, gx), _distance_to_lines(ly, gy)
    street = (dx < street_w / 2) | (dy < street_w / 2)
    sidewalk = ((dx < street_w / 2 + 2.5) | (dy < street_w / 2 + 2.5)) & ~street
    cv.ground = np.where(street | sidewalk, wide_gaussian(cv.ground, 10 / cv.cell), cv.ground)
    alb = np.full(cv.X.shape, rng.uniform(0.07, 0.11), np.float32)
    alb[(np.minimum(dx, dy) < 0.12 + 0.3 * cv.cell)] = 0.5
    cv.paint(street, alb, 0.08, ROAD)
    cv.paint(sidewalk, rng.uniform(0.25, 0.35), 0.06, PAVED)
    cv.paint(~(street | sidewalk) & (cv.label == SOIL), rng.uniform(0.18, 0.28), 0.1, PAVED)
    cv.busy |= street | sidewalk
    downtown = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
    for i in range(gx.size - 1):
        for j in range(gy.size - 1):
            a0, a1 = gx[i] + street_w / 2 + 3, gx[i + 1] - street_w / 2 - 3
            b0, b1 = gy[j] + street_w / 2 + 3, gy[j + 1] - street_w / 2 - 3
            if a1 - a0 < 8 or b1 - b0 < 8:
                continue
            ccx, ccy = 0.5 * (a0 + a1), 0.5 * (b0 + b1)
            wx, wy = ccx * c - ccy * s, ccx * s + ccy * c
            if not (x0 - 60 < wx < x1 + 60 and y0 - 60 < wy < y1 + 60):
                continue
            _fill_block(rng, cv, (a0, a1, b0, b1), th, max_h, downtown)
    _street_furniture(rng, cv, th, gx, gy, street_w)


def _street_furniture(rng, cv: _Canvas, th: float, gx, gy, street_w: float) -> None:
    """Cars parked along the kerbs and trees along the pavements of every street."""
    x0, x1, y0, y1 = cv.extent
    half = 0.5 * np.hypot(x1 - x0, y1 - y0)
    for lines, cross, along_axis in ((gx, gy, 1), (gy, gx, 0)):
        for g in lines:
            for side in (-1.0, 1.0):
                kerb = g + side * (street_w / 2 - 1.3)
                walk = g + side * (street_w / 2 + 1.2)
                t = -half + rng.uniform(0, 6)
                while t < half:
                    near_crossing = np.min(np.abs(cross - t)) < street_w / 2 + 4
                    a, b = (kerb, t) if along_axis == 1 else (t, kerb)
                    px, py = _local_to_world(0.0, 0.0, th, a, b)
                    if x0 < px < x1 and y0 < py < y1 and not near_crossing and rng.uniform() < 0.55:
                        i = int((cv.Y[0, 0] - py) / cv.cell)
                        j = int((px - cv.X[0, 0]) / cv.cell)
                        if cv.label[i, j] == ROAD:
                            heading = th + (np.pi / 2 if along_axis == 1 else 0.0)
                            _stamp_box_object(cv, px, py, heading, 2.2, 0.9, cv.ground[i, j] + rng.uniform(1.35, 1.6),
                                              float(rng.choice([0.04, 0.08, 0.2, 0.35, 0.55, 0.7])), CAR)
                            cv.counts["cars"] += 1
                    a, b = (walk, t) if along_axis == 1 else (t, walk)
                    tx, ty = _local_to_world(0.0, 0.0, th, a, b)
                    if x0 < tx < x1 and y0 < ty < y1 and not near_crossing and rng.uniform() < 0.12:
                        _tree(rng, cv, tx, ty, rng.uniform(2.0, 3.5), rng.uniform(6, 11), allow_busy=True)
                    t += rng.uniform(5.6, 6.6)


def _local_to_world(wx, wy, theta, ox, oy):
    """World (x, y) of the offset (ox, oy) given in the frame rotated by ``theta`` about (wx, wy)."""
    c, s = np.cos(theta), np.sin(theta)
    return wx + ox * c - oy * s, wy + ox * s + oy * c


def _distance_to_lines(coord: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Distance from each coordinate to the nearest of the sorted line positions."""
    k = np.clip(np.searchsorted(lines, coord), 1, lines.size - 1)
    return np.minimum(np.abs(coord - lines[k - 1]), np.abs(coord - lines[k]))


def _fill_block(rng, cv, rect, th, max_h, downtown) -> None:
    """Split a block into lots (both ways) and put a building, a park or a parking lot on each."""
    a0, a1, b0, b1 = rect
    na = max(1, int(round((a1 - a0) / rng.uniform(16, 32))))
    nb = max(1, int(round((b1 - b0) / rng.uniform(16, 32))))
    ea, eb = np.linspace(a0, a1, na + 1), np.linspace(b0, b1, nb + 1)
    c, s = np.cos(th), np.sin(th)
    for ka in range(na):
        for kb in range(nb):
            la0, la1, lb0, lb1 = ea[ka] + 0.8, ea[ka + 1] - 0.8, eb[kb] + 0.8, eb[kb + 1] - 0.8
            ccx, ccy = 0.5 * (la0 + la1), 0.5 * (lb0 + lb1)
            wx, wy = ccx * c - ccy * s, ccx * s + ccy * c
            la, lb = la1 - la0, lb1 - lb0
            use = rng.uniform()
            if use < 0.06:
                _park(rng, cv, wx, wy, th, la, lb)
                continue
            if use < 0.12:
                _parking(rng, cv, wx, wy, th, la, lb)
                continue
            boost = np.exp(-np.hypot(wx - downtown[0], wy - downtown[1]) / 150.0)
            h = float(np.clip(np.exp(rng.normal(np.log(9 + 38 * boost), 0.5)), 4.0, max_h - 1.0))
            L, W = la * rng.uniform(0.8, 0.98), lb * rng.uniform(0.8, 0.98)
            boxes = [Box(wx, wy, L / 2, W / 2)]
            yard = 0.0
            if min(L, W) > 18 and rng.uniform() < 0.3:  # L-shape: two wings along the lot edges
                sx, sy = (1 if rng.uniform() < 0.5 else -1), (1 if rng.uniform() < 0.5 else -1)
                boxes = [Box(*_local_to_world(wx, wy, th, 0.0, sy * 0.3 * W), L / 2, 0.2 * W),
                         Box(*_local_to_world(wx, wy, th, sx * 0.3 * L, 0.0), 0.2 * L, W / 2)]
            elif min(L, W) > 22 and h < 30 and rng.uniform() < 0.3:
                yard = rng.uniform(0.4, 0.6)  # perimeter block around a courtyard
            roof = "flat" if (h > 14 or rng.uniform() < 0.7) else ("hip" if rng.uniform() < 0.5 else "gable")
            ridge = min(W, L) * 0.22 if roof != "flat" else 0.0
            tone = rng.uniform(0.12, 0.7)
            _stamp_building(cv, boxes, th, h, roof, ridge, tone, 0.02 if roof == "flat" else 0.08, rng,
                            courtyard=yard)


def _park(rng, cv, wx, wy, th, la, lb) -> None:
    frame = _local_frame(cv, wx, wy, th, np.hypot(la, lb) / 2)
    if frame is None:
        return
    win, lx, ly = frame
    lawn = (np.abs(lx) < la / 2) & (np.abs(ly) < lb / 2) & ~cv.busy[win]
    cv.paint(lawn, rng.uniform(0.1, 0.18), 0.3, GRASS, win)
    for _ in range(int(la * lb / 40)):
        tx, ty = _local_to_world(wx, wy, th, rng.uniform(-0.45, 0.45) * la, rng.uniform(-0.45, 0.45) * lb)
        _tree(rng, cv, tx, ty, rng.uniform(2.0, 4.5), rng.uniform(5, 14))


# ---------------------------------------------------------------------------------------------
# Vegetation and fields
# ---------------------------------------------------------------------------------------------

def _tree(rng, cv: _Canvas, cx, cy, radius_m, height_m, allow_busy: bool = False) -> None:
    win = cv.window(cx, cy, radius_m + cv.cell)
    if win is None:
        return
    i = int((cv.Y[0, 0] - cy) / cv.cell)
    j = int((cx - cv.X[0, 0]) / cv.cell)
    if not (0 <= i < cv.ny and 0 <= j < cv.nx):
        return
    if not allow_busy and cv.busy[i, j]:
        return
    X, Y = cv.X[win], cv.Y[win]
    d2 = ((X - cx) ** 2 + (Y - cy) ** 2) / radius_m ** 2
    m = d2 < 1.0
    if allow_busy:
        m &= cv.label[win] != ROOF
    if not m.any():
        return
    base = cv.ground[i, j]
    crown_base = 0.45 * height_m
    lumps = 1.0 + 0.12 * np.sin(X * 2.3 + rng.uniform(0, 6)) * np.sin(Y * 2.1 + rng.uniform(0, 6))
    z = base + crown_base + (height_m - crown_base) * np.sqrt(np.clip(1.0 - d2, 0, 1)) * lumps
    cv.objects[win] = np.where(m, np.maximum(cv.objects[win], z), cv.objects[win])
    cv.paint(m, rng.uniform(0.06, 0.11), 0.45, TREE, win)
    cv.counts["trees"] += 1


def _forest(rng, cv: _Canvas, density: float, r_range, h_range) -> None:
    """Tree clusters where a smooth random field is high, denser towards its peaks."""
    f = spectral_noise(rng, cv.X.shape, cv.cell, 3.0, 25.0)
    n = int(density * cv.X.size * cv.cell ** 2 / 100.0)
    x0, x1, y0, y1 = cv.extent
    for _ in range(min(n, 8000)):
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        i = int((cv.Y[0, 0] - y) / cv.cell)
        j = int((x - cv.X[0, 0]) / cv.cell)
        if 0 <= i < cv.ny and 0 <= j < cv.nx and f[i, j] > rng.uniform(0.7, 1.6):
            _tree(rng, cv, x, y, rng.uniform(*r_range), rng.uniform(*h_range))


def _parcels(rng, cv: _Canvas, n: int, kinds: list[str]) -> np.ndarray:
    """Voronoi field parcels, each of one kind (grass, crop rows, bare soil, vineyard, orchard)."""
    x0, x1, y0, y1 = cv.extent
    seeds = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], 1)
    _, pid = cKDTree(seeds).query(np.stack([cv.X.ravel(), cv.Y.ravel()], 1))
    pid = pid.reshape(cv.X.shape)
    for k, win in enumerate(ndimage.find_objects(pid + 1)):
        if win is None:
            continue
        m = (pid[win] == k) & ~cv.busy[win]
        if m.sum() < 10:
            continue
        kind = kinds[int(rng.integers(len(kinds)))]
        ang = rng.uniform(0, np.pi)
        X, Y = cv.X[win], cv.Y[win]
        along = X * np.cos(ang) + Y * np.sin(ang)
        if kind == "grass":
            cv.paint(m, rng.uniform(0.1, 0.2), 0.3, GRASS, win)
        elif kind == "dry":
            cv.paint(m, rng.uniform(0.22, 0.32), 0.2, GRASS, win)
        elif kind == "soil":
            cv.paint(m, rng.uniform(0.18, 0.3), 0.2, SOIL, win)
        elif kind == "crop":
            period = rng.uniform(1.5, 4.0)  # drill rows or tramlines, faint
            base = rng.uniform(0.12, 0.28)
            alb = base * (1 + rng.uniform(0.05, 0.15) * np.sin(along * 2 * np.pi / period))
            cv.paint(m, alb.astype(np.float32), 0.12, CROP, win)
        elif kind == "vineyard":  # trellised rows every 2.2-3 m: a strongly repetitive pattern
            period = rng.uniform(2.2, 3.0)
            phase = (along / period) % 1.0
            row = np.abs(phase - 0.5) < 0.18
            cv.paint(m, np.where(row, 0.09, rng.uniform(0.22, 0.32)).astype(np.float32), 0.2, CROP, win)
            profile = 1.4 * np.clip(1 - np.abs(phase - 0.5) / 0.2, 0, 1) ** 0.5
            rows = m & (profile > 0.05)
            cv.objects[win] = np.where(rows, np.maximum(cv.objects[win], cv.ground[win] + profile), cv.objects[win])
            cv.label[win][rows] = TREE
        elif kind == "orchard":  # round crowns on a square lattice
            period = rng.uniform(5.0, 7.0)
            across = -X * np.sin(ang) + Y * np.cos(ang)
            da = (along / period) % 1.0 - 0.5
            db = (across / period) % 1.0 - 0.5
            radius = rng.uniform(0.25, 0.38)  # crown radius, fraction of the spacing
            d2 = (da * da + db * db) / radius ** 2
            h = rng.uniform(2.5, 4.5)
            crown = m & (d2 < 1.0)
            cv.paint(m, rng.uniform(0.2, 0.3), 0.2, SOIL, win)
            cv.paint(crown, rng.uniform(0.07, 0.11), 0.4, TREE, win)
            profile = 0.4 * h + 0.6 * h * np.sqrt(np.clip(1.0 - d2, 0, 1))
            cv.objects[win] = np.where(crown, np.maximum(cv.objects[win], cv.ground[win] + profile), cv.objects[win])
    return pid


def _terraces(rng, cv: _Canvas) -> None:
    """Agricultural terraces: the slope quantised in contour steps over part of the tile."""
    f = spectral_noise(rng, cv.X.shape, cv.cell, 3.0, 60.0)
    zone = (f > 0.4) & ~cv.busy
    if zone.sum() < 50:
        return
    step = rng.uniform(1.2, 2.5)
    g = cv.ground
    q = step * np.floor(g / step)
    riser = np.clip((g - q) / step * 6 - 5, 0, 1)  # steep risers, flat treads
    terr = q + riser * step
    w = wide_gaussian(zone.astype(float), 3.0 / cv.cell)
    cv.ground = g + w * (terr - g)
    tread = zone & (riser < 0.5)
    cv.paint(tread, rng.uniform(0.14, 0.24), 0.2, CROP)


def _solar_farm(rng, cv: _Canvas) -> None:
    """Rows of dark tilted panels: a strongly repetitive pattern."""
    p = _free_point(rng, cv, 30.0)
    if p is None:
        return
    th = rng.uniform(-0.1, 0.1)
    L, W = rng.uniform(40, 90), rng.uniform(30, 60)
    lx = (cv.X - p[0]) * np.cos(th) + (cv.Y - p[1]) * np.sin(th)
    ly = -(cv.X - p[0]) * np.sin(th) + (cv.Y - p[1]) * np.cos(th)
    zone = (np.abs(lx) < L / 2) & (np.abs(ly) < W / 2) & ~cv.busy
    pitch, depth = rng.uniform(5.5, 7.5), rng.uniform(2.5, 3.5)
    ph = (ly % pitch)
    panel = zone & (ph < depth)
    tilt_h = 0.6 + 1.6 * ph / depth
    cv.objects = np.where(panel, np.maximum(cv.objects, cv.ground + tilt_h), cv.objects)
    grid = (np.abs((lx % 2.0) - 1.0) > 0.93)
    cv.paint(panel, np.where(grid, 0.2, 0.05).astype(np.float32), 0.02, PANEL)
    cv.paint(zone & ~panel, rng.uniform(0.3, 0.4), 0.1, SOIL)
    cv.busy |= zone


def _gullies(rng, cv: _Canvas) -> None:
    """Dry river beds: thin meandering channels of bright sand cut a few metres deep."""
    n = spectral_noise(rng, cv.X.shape, cv.cell, 3.2, 40.0)
    width = rng.uniform(0.08, 0.15)
    bed = np.abs(n) < width
    depth = rng.uniform(1.0, 3.0) * np.clip((width - np.abs(n)) / (0.4 * width), 0, 1)  # flat sandy floor
    cv.ground = cv.ground - np.where(bed, depth, 0.0)
    cv.paint(bed & ~cv.busy, rng.uniform(0.38, 0.5), 0.1, SOIL)


# ---------------------------------------------------------------------------------------------
# Markers (test targets)
# ---------------------------------------------------------------------------------------------

def _reserve_markers(cv: _Canvas, markers, clear_m: float) -> list:
    out = []
    for dx, dy in markers:
        d = np.hypot(cv.X - dx, cv.Y - dy)
        cv.busy |= d < clear_m
        i = int(np.argmin(np.abs(cv.Y[:, 0] - dy)))
        j = int(np.argmin(np.abs(cv.X[0] - dx)))
        out.append((dx, dy, i, j))
    return out


def _paint_markers(cv: _Canvas, reserved, clear_m: float) -> list:
    """Level and clear the ground around every marker first, then lay the targets."""
    for dx, dy, _i, _j in reserved:
        d = np.hypot(cv.X - dx, cv.Y - dy)
        flat = d < clear_m
        level = float(np.median(cv.ground[d < 4.0]))
        cv.ground = np.where(flat, cv.ground + np.clip(1.2 - d / clear_m, 0, 1) * (level - cv.ground), cv.ground)
        cv.objects = np.where(flat, -np.inf, cv.objects)
        cv.paint(flat, 0.2, 0.15, SOIL)
    out = []
    for dx, dy, i, j in reserved:
        square = (np.abs(cv.X - dx) <= 3.0) & (np.abs(cv.Y - dy) <= 3.0)
        cv.paint(square, 0.03, 0.0, MARKER)
        core = (np.abs(cv.X - dx) <= 0.8) & (np.abs(cv.Y - dy) <= 0.8)
        cv.paint(core, 0.95, 0.0, MARKER)
        out.append({"dx_m": float(dx), "dy_m": float(dy), "ground_h_m": float(cv.ground[i, j])})
    return out


# ---------------------------------------------------------------------------------------------
# The scene
# ---------------------------------------------------------------------------------------------

def generate_surface(style: str, rng: np.random.Generator, X: np.ndarray, Y: np.ndarray, cell_m: float,
                     base_h_m: float, max_building_m: float, markers=None, relief_scale: float = 1.0) -> Surface:
    """Build the truth scene of one tile.

    Args:
        style: ``periurban``, ``arid`` or ``city``.
        rng: the tile's generator.
        X, Y: [ny, nx] cell-centre offsets from the scene centre (m, east and north).
        cell_m: grid cell (m).
        base_h_m: height of the terrain's median (m above the ellipsoid).
        max_building_m: tallest building (m).
        markers: optional (dx, dy) m offsets of bright ground targets (tests): the area around
            each is cleared of objects and levelled.
        relief_scale: the region's ruggedness (multiplies large-scale relief and slope).

    Returns:
        The :class:`Surface`.
    """
    ground = base_h_m + _terrain(rng, X, Y, cell_m, style, relief_scale)
    cv = _Canvas(X, Y, cell_m, ground)
    area_ha = X.size * cell_m ** 2 / 1e4
    extent = min(X.max() - X.min(), Y.max() - Y.min())
    # no object may hide a marker from an oblique view or shade it under a low sun (≥ 20°)
    clear = 8.0 + 2.2 * max(max_building_m, 14.0)
    reserved = _reserve_markers(cv, markers or [], clear)
    soil = {"periurban": (0.2, 0.3), "arid": (0.3, 0.42), "city": (0.18, 0.26)}[style]
    mod = 1.0 + 0.12 * spectral_noise(rng, X.shape, cell_m, 2.5, 5.0)
    cv.albedo = (rng.uniform(*soil) * mod).astype(np.float32)
    orient = [rng.uniform(0, np.pi)]
    orient.append(orient[0] + np.pi / 2)
    if style == "periurban":
        road_dist = np.full(X.shape, np.inf)
        if rng.uniform() < 0.5:
            _quarry(rng, cv, rng.uniform(0.15, 0.3) * extent)
        if rng.uniform() < 0.3:
            _pond(rng, cv, rng.uniform(0.05, 0.12) * extent)
        for _ in range(int(rng.integers(2, 5))):
            d = _distance_to(cv, _curve(rng, cv, 0.15))
            d = np.where((cv.label == ROCK) | (cv.label == WATER), np.inf, d)  # roads stop at pits and ponds
            _road(cv, d, rng.uniform(5, 8), True, rng)
            road_dist = np.minimum(road_dist, d)
        _parcels(rng, cv, max(4, int(area_ha / 0.8)), ["grass", "dry", "crop", "soil", "grass", "vineyard", "orchard"])
        _sheds(rng, cv, int(rng.integers(0, 3)), orient)
        _houses(rng, cv, int(area_ha * rng.uniform(4.0, 8.0)), orient, max_building_m, road_dist)
        _forest(rng, cv, rng.uniform(1.0, 4.0), (2.0, 5.0), (5.0, 14.0))
    elif style == "arid":
        _gullies(rng, cv)
        if rng.uniform() < 0.6:
            _quarry(rng, cv, rng.uniform(0.2, 0.4) * extent)
        _terraces(rng, cv)
        for _ in range(int(rng.integers(1, 4))):
            _road(cv, _distance_to(cv, _curve(rng, cv, 0.1)), rng.uniform(4, 6), rng.uniform() < 0.3, rng)
        if rng.uniform() < 0.4:
            _solar_farm(rng, cv)
        _parcels(rng, cv, max(3, int(area_ha / 3)), ["soil", "dry", "soil", "orchard"])
        _compounds(rng, cv, int(area_ha * rng.uniform(1.5, 4.0)), orient, max_building_m)
        _forest(rng, cv, rng.uniform(0.3, 0.8), (0.8, 2.2), (1.0, 3.5))
    else:
        if rng.uniform() < 0.45:
            _canal(rng, cv)
        _city_blocks(rng, cv, max_building_m)
    cv.counts["markers"] = len(reserved)
    marker_info = _paint_markers(cv, reserved, clear)
    height = np.maximum(cv.ground, cv.objects)
    return Surface(height_m=height, ground_m=cv.ground.copy(), albedo=np.clip(cv.albedo, 0.01, 0.98).astype(np.float32),
                   texture_amp=cv.tex.astype(np.float32), label=cv.label, counts=dict(cv.counts), markers=marker_info)


def _canal(rng, cv: _Canvas) -> None:
    """A river or canal between quay walls, the water a few metres below the streets."""
    dist = _distance_to(cv, _curve(rng, cv, 0.08, n_ctrl=4))
    width = rng.uniform(18, 40)
    water = dist < width / 2
    if water.sum() < 20:
        return
    level = float(np.percentile(cv.ground[water], 5)) - rng.uniform(2.5, 5.0)
    cv.ground = np.where(water, level, cv.ground)
    cv.paint(water, rng.uniform(0.025, 0.05), 0.03, WATER)
    cv.busy |= dist < width / 2 + 4.0
