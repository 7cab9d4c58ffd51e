"""One inference window, run on a worker: read its crops, estimate heights, cut its rays, grid them.

Each output pixel of the estimator is cut into ``sub`` × ``sub`` sub-rays so that every output
cell receives several rays; the sub-rays' heights are bilinear on smooth ground and the pixel's
own across an edge (:func:`upsample_heights`). Cut at those heights, the rays are gridded onto
the window's box of output cells (per cell the highest of its surest points, :data:`SPLAT_SIGMA_RATIO`;
small gaps filled), each cell with
the blend weight of its ray (linear ramps over the window overlap). The optional next-view gain
(:mod:`georay.reconstruct.next_view`) is gridded like σ: each cell takes its chosen ray's value.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from georay.camera.lattice import localize_rays
from georay.camera.rpc import RPCModel
from georay.camera.views import View
from georay.camera.windows import source_window
from georay.grid import Grid
from georay.reconstruct.estimators import make_estimator
from georay.reconstruct.rasterize import fill_small_gaps, fill_values, splat_points

EDGE_M = 2.0  # a height step between neighbouring output pixels above this is an edge, not a slope
FILL_PX = 3.0  # largest sampling gap (cells) filled in a window's grid
#: a cell keeps the highest of its rays whose σ is at most this many times the cell's smallest σ: a ray cut
#: high and unsure (an oblique view's facade, a street beside a tower) does not cover a sure one below it,
#: while a roof edge keeps its roof. Chosen on validation seeds 8000–8009 (BENCHMARKS.md): Abs. MAE against
#: the plain highest ray L1 +0.3 %, L2 −0.8 %, L3 −2.2 %, L4 −0.3 %, L5 −0.7 %; 1.0 (the surest ray) cost L1 2.7 %
SPLAT_SIGMA_RATIO = 1.2


@dataclass
class WindowTask:
    """One inference window: everything a worker needs, and nothing it must share."""

    index: int
    ref_path: str
    src_paths: list[str]
    ref_rpc: RPCModel
    src_rpcs: list[RPCModel]  # pointing-corrected
    window: tuple[int, int, int, int]  # reference pixels (col0, row0, width, height)
    bracket: tuple[float, float]
    estimator: dict
    grid: Grid
    cells: tuple[int, int, int, int]  # output cells (row0, col0, rows, cols) this window may touch
    overlap_px: int
    torch_threads: int | None = None
    band: int = 1  # the image band read, 1-based
    next_view: bool = False  # also grid the expected σ reduction with one more view


@dataclass
class WindowResult:
    """A window's contribution to the output: weighted sums over its cell box."""

    index: int
    cells: tuple[int, int, int, int]
    h_w: np.ndarray  # Σ w·H, float64 [rows, cols]
    s_w: np.ndarray  # Σ w·σ
    w: np.ndarray  # Σ w
    seconds: float
    g_w: np.ndarray | None = None  # Σ w·gain (next-view σ reduction), when the task asked for it


def run_window(task: WindowTask) -> WindowResult:
    """Read a window's crops, estimate heights, cut its rays and grid them (runs on a worker).

    Every :data:`TRIM_EVERY` windows of a process, hands the memory their temporaries freed back to
    the system (:func:`release_freed_memory`).
    """
    result = _window_result(task)
    if next(_windows_run) % TRIM_EVERY == TRIM_EVERY - 1:
        release_freed_memory()
    return result


# Trimming after every window cost 8–16 % of the Pleiades pair's wall time (the next window faults its
# pages in again); every 16th bounds the growth at a small part of that cost.
TRIM_EVERY = 16
_windows_run = itertools.count()  # windows this process has run (next() is atomic under the GIL)


@functools.cache
def _glibc(name: str):
    """The C library's function ``name`` (``malloc_trim``, ``mallopt``), or None where it has none
    (macOS, Windows, musl)."""
    import ctypes

    try:
        return getattr(ctypes.CDLL(None), name)
    except (OSError, AttributeError, TypeError):
        return None


M_ARENA_MAX = -8  # glibc's mallopt parameter number (malloc.h)


def share_one_arena() -> None:
    """Have this process's threads allocate from one glibc arena (``mallopt(M_ARENA_MAX, 1)``; nothing
    where the C library has no ``mallopt``).

    Windows run side by side on threads, each allocating and freeing hundreds of MB. In an arena per
    thread, what one thread freed is no use to the other, and the resident set of a 2000² px scene
    peaked at 1.26–1.36× that of a 1000² px one (988–1 073 against 785–792 MB); with one arena at
    1.09–1.15× (766–851 against 703–743 MB), 0–7 % slower (BENCHMARKS.md, "Stage F ships").
    """
    mallopt = _glibc("mallopt")
    if mallopt is not None:
        mallopt(M_ARENA_MAX, 1)


def release_freed_memory() -> None:
    """Return the heap's free pages to the system (glibc ``malloc_trim(0)``; nothing elsewhere).

    A window frees hundreds of MB of arrays. Freed, glibc keeps them in the arena of the thread
    that allocated them, and windows side by side each have an arena: without this the resident
    set grew by about 400 MB over the 324 windows of a 2000² px scene (1 026 MB after three windows,
    1 432 MB at the end); trimmed after every window it peaked at 1 216 MB, every 16th at 1 253 MB
    (BENCHMARKS.md).
    """
    trim = _glibc("malloc_trim")
    if trim is not None:
        trim(0)


def _window_result(task: WindowTask) -> WindowResult:
    """:func:`run_window`'s work."""
    t0 = time.monotonic()
    if task.torch_threads:
        import torch

        torch.set_num_threads(task.torch_threads)
    est = make_estimator(task.estimator)
    wins = _source_windows(task)
    ref_img = View(task.ref_path, task.ref_rpc, 0, 0, task.band).read(*task.window)
    src_imgs = [View(p, rpc, 0, 0, task.band).read(*x) for p, rpc, x in zip(task.src_paths, task.src_rpcs, wins)]
    crops = (ref_img, src_imgs, task.ref_rpc, task.src_rpcs, task.window, wins, task.bracket)
    if task.next_view:
        height, sigma, gain = est(*crops, next_view=True)
    else:
        (height, sigma), gain = est(*crops), None
    dsm, sig, wcell, gcell = _grid_window(task, height, sigma, est.stride, gain)
    got = np.isfinite(dsm) & np.isfinite(sig) & np.isfinite(wcell) & (wcell > 0)
    wv = np.where(got, wcell, 0.0).astype(np.float64)
    g_w = None if gcell is None else np.where(got, gcell * wv, 0.0)
    return WindowResult(task.index, task.cells, np.where(got, dsm * wv, 0.0), np.where(got, sig * wv, 0.0), wv,
                        time.monotonic() - t0, g_w)


def _source_windows(task: WindowTask) -> list[tuple[int, int, int, int]]:
    """Source windows of one size (the largest traced box), each centred on its own rays."""
    boxes = [source_window(task.ref_rpc, rpc, task.window, task.bracket) for rpc in task.src_rpcs]
    size = (max(b[2] for b in boxes), max(b[3] for b in boxes))
    return [source_window(task.ref_rpc, rpc, task.window, task.bracket, size=size) for rpc in task.src_rpcs]


def _grid_window(task: WindowTask, height: np.ndarray, sigma: np.ndarray, stride: int, gain=None):
    """Cut the window's sub-rays at their heights and grid them onto its cell box.

    Args:
        height, sigma: the estimator's [oh, ow] output (m); gain: its next-view gain (m) or None.

    Returns:
        (dsm, sigma, weight, gain) float32 [rows, cols] of ``task.cells``: per cell the highest of
        the points whose σ is within :data:`SPLAT_SIGMA_RATIO` of its smallest, that point's σ, blend
        weight and gain (None without ``gain``), small gaps filled, NaN elsewhere.
    """
    c0, r0, w, h = task.window
    oh, ow = height.shape
    gsd = gsd_m(task.ref_rpc, (c0 + w / 2, r0 + h / 2), 0.5 * (task.bracket[0] + task.bracket[1]), task.grid.epsg)
    sub = max(2, int(math.ceil(2 * stride * gsd / task.grid.resolution_m)))  # several rays per output cell
    offs = (np.arange(sub) + 0.5) / sub
    cols = (c0 + stride * (np.arange(ow)[:, None] + offs[None, :])).reshape(-1)
    rows = (r0 + stride * (np.arange(oh)[:, None] + offs[None, :])).reshape(-1)
    H, S = upsample_heights(height, sigma, sub)
    ramp = np.outer(blend_ramp(oh, task.overlap_px // stride), blend_ramp(ow, task.overlap_px // stride))
    W = np.repeat(np.repeat(ramp, sub, 0), sub, 1)
    ok = np.isfinite(H) & np.isfinite(S)
    fill = float(H[ok].mean()) if ok.any() else 0.5 * (task.bracket[0] + task.bracket[1])
    # sub-rays → easting, northing: through the lattice where it is exact (georay.camera.lattice)
    _, _, X, Y = localize_rays(task.ref_rpc, cols, rows, np.where(ok, H, fill), task.grid.epsg)
    x, y = X[ok], Y[ok]
    box = task.grid.subgrid(*task.cells)
    # with the blend weight of each cell's ray; only a cell's surest rays compete for its highest
    dsm, sig, wcell = splat_points(box, x, y, H[ok], S[ok], W[ok], confidence=SPLAT_SIGMA_RATIO)
    hit = np.isfinite(dsm)
    dsm, sig = fill_small_gaps(dsm, sig, FILL_PX)
    wcell = fill_values(np.nan_to_num(wcell, nan=0.0), hit, FILL_PX)
    if gain is None:
        return dsm, sig, wcell, None
    _, G = upsample_heights(height, gain, sub)  # the heights' choice of bilinear or own value, as for σ
    _, _, gcell = splat_points(box, x, y, H[ok], S[ok], G[ok], confidence=SPLAT_SIGMA_RATIO)  # the chosen ray's gain
    return dsm, sig, wcell, fill_values(gcell, hit, FILL_PX)


def blend_ramp(n: int, overlap: int) -> np.ndarray:
    """[n] blend weights along one window axis: linear ramps over the overlap, flat in the middle."""
    if overlap <= 0:
        return np.ones(n)
    i = np.arange(n) + 0.5
    return np.clip(np.minimum(i, n - i) / max(overlap, 1), 1e-3, 1.0)


def upsample_heights(height: np.ndarray, sigma: np.ndarray, sub: int, edge_m: float = EDGE_M):
    """Heights and σ at ``sub`` × ``sub`` sub-rays per network output pixel.

    Bilinear between the output pixels' centres where the four around a sub-ray lie within
    ``edge_m`` of each other (smooth ground: no 1-m terraces in the DSM), the pixel's own value
    across a larger step (a roof edge stays a step, with no made-up heights half-way down the
    wall). Shifting every height by δ shifts the result by δ.

    Args:
        height, sigma: [oh, ow] metres, NaN = none.
        sub: sub-rays per output pixel side.
        edge_m: the height step (m) above which neighbours are across an edge.

    Returns:
        (height, sigma) [oh · sub, ow · sub].
    """
    oh, ow = height.shape
    offs = (np.arange(sub) + 0.5) / sub - 0.5

    def axis(n):
        u = np.clip((np.arange(n)[:, None] + offs[None, :]).reshape(-1), 0.0, n - 1.0)
        i0 = np.clip(np.floor(u).astype(int), 0, max(n - 2, 0))
        return i0, np.minimum(i0 + 1, n - 1), u - i0

    r0, r1, tr = axis(oh)
    c0, c1, tc = axis(ow)
    weights = [np.outer(a, b) for a in (1 - tr, tr) for b in (1 - tc, tc)]
    smooth = None
    out = []
    for a in (height, sigma):
        corners = [a[np.ix_(r, c)] for r in (r0, r1) for c in (c0, c1)]
        with np.errstate(invalid="ignore"):
            if smooth is None:  # from the heights; σ follows the same choice
                span = np.max(corners, axis=0) - np.min(corners, axis=0)
                smooth = np.isfinite(span) & (span < edge_m)
            bilinear = sum(w * v for w, v in zip(weights, corners))
        out.append(np.where(smooth, bilinear, np.repeat(np.repeat(a, sub, 0), sub, 1)))
    return out[0], out[1]


def gsd_m(rpc: RPCModel, pixel, h: float, epsg: int) -> float:
    """Ground sample distance (m/px) of a view at a pixel ``(col, row)`` and height ``h`` (m), in a UTM zone."""
    from georay.camera.geodesy import lonlat_to_utm

    c, r = pixel
    lon, lat = rpc.localize(np.array([c, c + 1, c]), np.array([r, r, r + 1]), np.full(3, h))
    x, y = lonlat_to_utm(lon, lat, epsg)
    return float(np.sqrt(abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))))
