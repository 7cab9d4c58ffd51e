"""The window plan: the reference area cut into overlapping windows, each an independent task.

Every window has the same size (a multiple of the network stride), its own height bracket
from the coarse sweep heights inside it (:func:`window_bracket`) and the box of output cells
its rays can reach (:func:`cells_reached`). Windows are ordered band by band, so the block
writer's open blocks stay a bounded strip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.views import View
from georay.grid import Grid
from georay.reconstruct.job import ReconstructJob
from georay.reconstruct.matching import trimmed_range
from georay.reconstruct.worker import WindowTask
from georay.reconstruct.writer import blocks_touched

BAND_PX = 2048  # reference pixels across a band of windows
CELL_MARGIN = 3  # output cells added around the traced box of a window's rays
WINDOW_MARGIN_FRACTION = 0.25  #: a window bracket's margin, a share of its trimmed span (was 0.15)
WINDOW_MIN_CONFIDENT = 0.5  #: share of a window's sweep pixels that must be confident for its own bracket


@dataclass
class WindowPlan:
    """The tasks of a reconstruction and the output blocks each touches.

    Attributes:
        tasks: the windows, band by band.
        blocks: task index → the blocks (bi, bj) it touches.
        expected: block (bi, bj) → the number of windows touching it.
        size: (width, height) of every window, reference pixels.
    """

    tasks: list[WindowTask]
    blocks: dict
    expected: dict
    size: tuple[int, int]


def plan_windows(job: ReconstructJob, ref: View, srcs: list[View], src_rpcs: list[RPCModel], window,
                 sweep, factor: int, grid: Grid, stride: int) -> WindowPlan:
    """Cut the reference window into tasks.

    Args:
        job: the window size, overlap, estimator and scheduler.
        ref, srcs: the reference and source views.
        src_rpcs: the source cameras, pointing-corrected.
        window: the reference pixels to reconstruct (col0, row0, width, height).
        sweep: the coarse sweep (:class:`georay.reconstruct.matching.SweepResult`) on images
            decimated by ``factor``; its range is the scene bracket.
        grid: the output grid.
        stride: the estimator's output stride, pixels.
    """
    c0, r0, w, h = window
    bracket = (sweep.lo_m, sweep.hi_m)
    rows0, th = tile_starts(h, job.window_px, job.overlap_px, stride)
    cols0, tw = tile_starts(w, job.window_px, job.overlap_px, stride)
    band = max(1, BAND_PX // max(tw - job.overlap_px, 1))
    order = [(tr, tc) for b in range(0, len(cols0), band) for tr in rows0 for tc in cols0[b:b + band]]
    spec = job.estimator_spec()
    threads = 1 if job.scheduler == "local" else None  # one torch thread per single-threaded worker
    plan = WindowPlan([], {}, {}, (tw, th))
    for tr, tc in order:
        twin = (c0 + tc, r0 + tr, tw, th)
        wbracket = window_bracket(sweep, factor, twin, bracket)
        cells = cells_reached(ref.rpc, twin, wbracket, grid)
        if cells is None:
            continue
        index = len(plan.tasks)
        plan.tasks.append(WindowTask(index, ref.path, [s.path for s in srcs], ref.rpc, src_rpcs, twin, wbracket,
                                     spec, grid, cells, job.overlap_px, threads, job.band,
                                     next_view=job.out_next_view is not None))
        plan.blocks[index] = blocks_touched(cells)
        for b in plan.blocks[index]:
            plan.expected[b] = plan.expected.get(b, 0) + 1
    return plan


def tile_starts(length: int, tile: int, overlap: int, stride: int) -> tuple[list[int], int]:
    """Start offsets and size of the fewest ``tile``-px tiles covering [0, length) with ``overlap``.

    Every tile has the same size (a multiple of the network stride), so a window's memory is the
    same whatever the area; the starts are spread evenly, so the overlaps share the slack rather
    than one thin tile at the end.
    """
    tile = min(tile, length)
    tile -= tile % stride
    if tile >= length:
        return [0], tile
    n = math.ceil((length - overlap) / max(tile - overlap, 1))
    last = length - tile
    starts = sorted({round(i * last / (n - 1)) for i in range(n)}) if n > 1 else [0]
    return starts, tile


def window_bracket(sweep, factor: int, window, bracket, min_pixels: int = 16) -> tuple[float, float]:
    """A window's own height bracket from the coarse sweep heights inside it.

    The trimmed range (:func:`georay.reconstruct.matching.trimmed_range`) of the confident sweep
    heights over the window (widened by a quarter window for the rays that leave it), plus a
    margin of max(5 m, :data:`WINDOW_MARGIN_FRACTION` of the span, three sweep steps), clipped to
    the scene bracket. Where the sweep knows too little of that area — fewer than
    :data:`WINDOW_MIN_CONFIDENT` of its sweep pixels confident, counting the part beyond the swept
    image, as at a tile's edge or corner — the window keeps the scene bracket: the heights it
    does not know may lie anywhere in it. Anchored to sweep heights only, so it shifts exactly
    with the vertical origin.
    """
    c0, r0, w, h = window
    scale = factor * sweep.factor  # full-image pixels per sweep pixel
    pad_c, pad_r = w / 4, h / 4
    a0, a1 = int((r0 - pad_r) // scale), int(np.ceil((r0 + h + pad_r) / scale))
    b0, b1 = int((c0 - pad_c) // scale), int(np.ceil((c0 + w + pad_c) / scale))
    i0, i1 = max(0, a0), min(sweep.height_map.shape[0], a1)
    j0, j1 = max(0, b0), min(sweep.height_map.shape[1], b1)
    hs = sweep.height_map[i0:i1, j0:j1]
    hs = hs[np.isfinite(hs)]
    if hs.size < max(min_pixels, WINDOW_MIN_CONFIDENT * (a1 - a0) * (b1 - b0)):
        return bracket
    lo, _, hi = trimmed_range(hs, WINDOW_MARGIN_FRACTION, max(5.0, 3 * sweep.step_m))
    lo, hi = max(bracket[0], lo), min(bracket[1], hi)
    return (float(lo), float(hi)) if hi - lo > 1.0 else bracket


def cells_reached(rpc: RPCModel, window, bracket, grid: Grid):
    """Output cell box (row0, col0, rows, cols) a reference window's rays can reach, or None."""
    from georay.camera.geodesy import lonlat_to_utm

    c0, r0, w, h = window
    cols = np.array([c0, c0 + w, c0, c0 + w, c0 + w / 2, c0 + w / 2, c0, c0 + w])
    rows = np.array([r0, r0, r0 + h, r0 + h, r0, r0 + h, r0 + h / 2, r0 + h / 2])
    hs = np.concatenate([np.full(8, bracket[0]), np.full(8, bracket[1])])
    lon, lat = rpc.localize(np.concatenate([cols, cols]), np.concatenate([rows, rows]), hs)
    x, y = lonlat_to_utm(lon, lat, grid.epsg)
    rr, cc = grid.cell_of(x, y)
    a0, a1 = max(0, int(rr.min()) - CELL_MARGIN), min(grid.height, int(rr.max()) + CELL_MARGIN + 1)
    b0, b1 = max(0, int(cc.min()) - CELL_MARGIN), min(grid.width, int(cc.max()) + CELL_MARGIN + 1)
    if a0 >= a1 or b0 >= b1:
        return None
    return (a0, b0, a1 - a0, b1 - b0)
