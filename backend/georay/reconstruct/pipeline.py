"""Reconstruct: RPC views → DSM and σ on a UTM grid (the backend of ``georay reconstruct``).

Stages (DESIGN.md §2, §4), all from the images and RPCs alone:

1. open the views, check N = 2..6, that they overlap and that the area of interest lies in them;
2. coarse height sweep over the RPC height range on decimated reads → the height bracket
   (:func:`georay.reconstruct.matching.sweep_bracket`);
3. relative pointing correction of each source view to the reference, from tie points pooled
   over sample windows spread across the area (:mod:`georay.reconstruct.matching`): rays become
   consistent, while the common pointing error stays the datum gauge that control points fix;
4. windowed inference: the reference area is cut into overlapping windows, each with its own
   height bracket from the sweep heights inside it (:func:`window_bracket`) and each an
   independent task (:func:`run_window`: read its crops, run the estimator, cut its rays at
   the predicted heights and grid them onto the output UTM grid with linear blend weights);
5. a :class:`BlockWriter` adds each window's weighted cells into 256 × 256 output blocks as
   results arrive and writes every block to the GeoTIFFs as soon as all windows touching it are
   in: no full-scene array is ever held, so memory does not grow with the area.

Tasks run in-process (default), on Dask threads, a Dask ``LocalCluster`` or an existing Dask
cluster (``tcp://host:port``); failed tasks are retried, and a worker lost mid-run only delays
the result. The per-window estimator is the GeoRay network (:class:`NetworkEstimator`) or the
classical plane sweep (:class:`SweepEstimator`, a baseline for evaluation and tests).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.views import View, common_footprint, parse_aoi, reference_window_for
from georay.embedded import default_model_path
from georay.errors import BadInput
from georay.reconstruct.rasterize import Grid, fill_small_gaps, fill_values, grid_for_bounds, splat_points

MAX_VIEWS = 6
BLOCK = 256
EDGE_M = 2.0  # a height step between neighbouring output pixels above this is an edge, not a slope


@dataclass
class ReconstructJob:
    """Everything ``georay reconstruct`` needs (config as data, JSON-ready)."""

    images: list[str]
    out_dsm: str
    out_sigma: str
    reference_view: int = 0
    aoi: str | None = None
    aoi_file: str | None = None
    resolution_m: float | None = None
    device: str = "auto"
    model: str | None = None
    vertical_datum: str = "ellipsoid"
    fusion: str | None = None
    datum: str | None = None
    window_px: int = 160  # windows of this size fit a CPU cache best (BENCHMARKS.md)
    overlap_px: int = 48
    pointing_correction: bool = True
    calibrate_sigma: bool = True  # apply the model's σ calibration (scripts/calibrate_sigma.py), if it has one
    estimator: str = "network"  # or "sweep" (classical baseline)
    sweep_steps: int | None = None  # hypotheses of the sweep baseline (default 64)
    scheduler: str | None = None  # None: in-process; "threads", "local", "tcp://host:port"
    workers: int | None = None
    extra_tags: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------- estimators

class NetworkEstimator:
    """The GeoRay network on one window (its ``infer``), on the chosen device."""

    def __init__(self, model_path: str | None, device: str = "auto", fusion=None, datum=None, calibrate=True):
        from georay.model.checkpoint import load_model, resolve_device

        path = Path(model_path) if model_path else default_model_path()
        if not path.is_file():
            raise BadInput(f"model file {path} not found: give --model PATH, or reinstall GeoRay (the embedded "
                           "default ships inside the georay package, in georay/embedded/)")
        self.device = resolve_device(device)
        self.model, self.info = load_model(path, self.device)
        self.stride = self.model.stride
        self.fusion, self.datum = fusion, datum
        self.name = f"georay:{path.name}"
        # σ' = √((a·σ)² + b²), fitted for the model's own fusion and datum head; not for ablations
        cal = self.info.get("sigma_calibration") if calibrate and fusion is None and datum is None else None
        self.sigma_scale, self.sigma_floor_m = (cal["scale"], cal["datum_m"]) if cal else (1.0, 0.0)

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket):
        out = self.model.infer(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket,
                               fusion=self.fusion, datum=self.datum, device=self.device)
        keep = out["valid"] | (self.fusion == "mono-only")
        sigma = np.hypot(self.sigma_scale * out["sigma_m"].astype(np.float64), self.sigma_floor_m)
        return np.where(keep, out["height_m"], np.nan), sigma


class SweepEstimator:
    """Classical plane sweep (NCC, winner-take-all with parabolic refinement): a baseline.

    σ is the hypothesis step over the square root of the cost curvature, a common proxy.
    """

    stride = 1
    name = "plane-sweep"
    device = "cpu"
    sigma_scale, sigma_floor_m = 1.0, 0.0  # no σ calibration

    def __init__(self, steps: int = 64, patch: int = 7):
        self.steps = steps
        self.patch = patch

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket):
        from georay.reconstruct.matching import ncc_volume

        c0, r0, w, h = ref_window
        heights = np.linspace(bracket[0], bracket[1], self.steps)
        ref = ref_rpc.crop(c0, r0)
        score = np.zeros((self.steps, h, w))
        count = np.zeros((self.steps, h, w))
        for img, rpc, win in zip(src_imgs, src_rpcs, src_windows):
            v = ncc_volume(ref_img, ref, img, rpc.crop(win[0], win[1]), heights, patch=self.patch)
            ok = np.isfinite(v)
            score += np.where(ok, v, 0)
            count += ok
        mean = np.where(count > 0, score / np.maximum(count, 1), -1.0)
        k = np.argmax(mean, axis=0)
        kk = np.clip(k, 1, self.steps - 2)
        a, b, c = (np.take_along_axis(mean, (kk + d)[None], 0)[0] for d in (-1, 0, 1))
        den = a - 2 * b + c
        safe = np.where(den < -1e-9, den, -1.0)
        frac = np.where(den < -1e-9, np.clip(0.5 * (a - c) / safe, -0.5, 0.5), 0.0)
        step = heights[1] - heights[0]
        height = heights[kk] + frac * step
        peak = np.take_along_axis(mean, k[None], 0)[0]
        good = (peak > 0.3) & (k > 0) & (k < self.steps - 1)
        sigma = step / np.sqrt(np.maximum(-den, 1e-3))
        return np.where(good, height, np.nan), sigma


_ESTIMATORS: dict = {}


def make_estimator(spec: dict):
    """The estimator a task spec names, built once per process (workers reuse it)."""
    key = json.dumps(spec, sort_keys=True)
    if key not in _ESTIMATORS:
        if spec["kind"] == "sweep":
            _ESTIMATORS[key] = SweepEstimator(steps=spec.get("steps") or 64)
        else:
            _ESTIMATORS[key] = NetworkEstimator(spec.get("model"), spec.get("device", "auto"),
                                                spec.get("fusion"), spec.get("datum"), spec.get("calibrate", True))
    return _ESTIMATORS[key]


# ----------------------------------------------------------------------------------- windows

def _tiles(length: int, tile: int, overlap: int, stride: int) -> tuple[list[int], int]:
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


def _ramp(n: int, overlap: int) -> np.ndarray:
    """Blend weights along one window axis: linear ramps over the overlap, flat in the middle."""
    if overlap <= 0:
        return np.ones(n)
    i = np.arange(n) + 0.5
    return np.clip(np.minimum(i, n - i) / max(overlap, 1), 1e-3, 1.0)


def source_window(ref_rpc: RPCModel, src_rpc: RPCModel, ref_window, bracket, margin_px: int = 16):
    """Source pixel window covering every ray of the reference window through the bracket."""
    c0, r0, w, h = ref_window
    cols = np.array([c0, c0 + w, c0, c0 + w, c0 + w / 2, c0, c0 + w, c0 + w / 2, c0 + w / 2])
    rows = np.array([r0, r0, r0 + h, r0 + h, r0 + h / 2, r0 + h / 2, r0 + h / 2, r0, r0 + h])
    hs = np.concatenate([np.full(cols.size, bracket[0]), np.full(cols.size, bracket[1])])
    lon, lat = ref_rpc.localize(np.concatenate([cols, cols]), np.concatenate([rows, rows]), hs)
    qc, qr = src_rpc.project(lon, lat, hs)
    if not (np.all(np.isfinite(qc)) and np.all(np.isfinite(qr))):
        raise BadInput("a window's rays could not be traced into a source view (RPCs inconsistent?)")
    return (int(math.floor(qc.min())) - margin_px, int(math.floor(qr.min())) - margin_px,
            int(math.ceil(qc.max() - qc.min())) + 2 * margin_px, int(math.ceil(qr.max() - qr.min())) + 2 * margin_px)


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


@dataclass
class WindowResult:
    """A window's contribution to the output: weighted sums over its cell box."""

    index: int
    cells: tuple[int, int, int, int]
    h_w: np.ndarray  # Σ w·H, float64 [rows, cols]
    s_w: np.ndarray  # Σ w·σ
    w: np.ndarray  # Σ w
    seconds: float


def run_window(task: WindowTask) -> WindowResult:
    """Read a window's crops, estimate heights, cut its rays and grid them (runs on a worker)."""
    from georay.camera.geodesy import lonlat_to_utm

    t0 = time.monotonic()
    if task.torch_threads:
        import torch

        torch.set_num_threads(task.torch_threads)
    est = make_estimator(task.estimator)
    ref = View(task.ref_path, task.ref_rpc, 0, 0)
    c0, r0, w, h = task.window
    wins = [source_window(task.ref_rpc, rpc, task.window, task.bracket) for rpc in task.src_rpcs]
    size = (max(x[2] for x in wins), max(x[3] for x in wins))
    wins = [(x[0] - (size[0] - x[2]) // 2, x[1] - (size[1] - x[3]) // 2, size[0], size[1]) for x in wins]
    ref_img = ref.read(c0, r0, w, h)
    src_imgs = [View(p, rpc, 0, 0).read(*x) for p, rpc, x in zip(task.src_paths, task.src_rpcs, wins)]
    height, sigma = est(ref_img, src_imgs, task.ref_rpc, task.src_rpcs, task.window, wins, task.bracket)
    stride = est.stride
    oh, ow = height.shape
    wgt = np.outer(_ramp(oh, task.overlap_px // stride), _ramp(ow, task.overlap_px // stride))
    # every output cell should receive several rays: sub-rays take their pixel's height (nearest)
    gsd = _gsd(task.ref_rpc, (c0 + w / 2, r0 + h / 2), 0.5 * (task.bracket[0] + task.bracket[1]), task.grid.epsg)
    sub = max(2, int(math.ceil(2 * stride * gsd / task.grid.resolution_m)))
    offs = (np.arange(sub) + 0.5) / sub
    cols = (c0 + stride * (np.arange(ow)[:, None] + offs[None, :])).reshape(-1)
    rows = (r0 + stride * (np.arange(oh)[:, None] + offs[None, :])).reshape(-1)
    CC, RR = np.meshgrid(cols, rows)

    H, S = upsample_heights(height, sigma, sub)
    W = np.repeat(np.repeat(wgt, sub, 0), sub, 1)
    ok = np.isfinite(H) & np.isfinite(S)
    lon, lat = task.ref_rpc.localize(CC[ok], RR[ok], H[ok])
    x, y = lonlat_to_utm(lon, lat, task.grid.epsg)
    gr0, gc0, nr, nc = task.cells
    box = Grid(task.grid.epsg, task.grid.west_m + gc0 * task.grid.resolution_m,
               task.grid.north_m - gr0 * task.grid.resolution_m, task.grid.resolution_m, nc, nr)
    dsm, sig = splat_points(box, x, y, H[ok], S[ok])
    _, wcell = splat_points(box, x, y, H[ok], W[ok])  # the blend weight of each cell's chosen ray
    hit = np.isfinite(dsm)
    dsm, sig = fill_small_gaps(dsm, sig, 3.0)
    wcell = fill_values(np.nan_to_num(wcell, nan=0.0), hit, 3.0)
    got = np.isfinite(dsm) & np.isfinite(sig) & np.isfinite(wcell) & (wcell > 0)
    wv = np.where(got, wcell, 0.0).astype(np.float64)
    return WindowResult(task.index, task.cells, np.where(got, dsm * wv, 0.0), np.where(got, sig * wv, 0.0), wv,
                        time.monotonic() - t0)


def upsample_heights(height: np.ndarray, sigma: np.ndarray, sub: int, edge_m: float = EDGE_M):
    """Heights and σ at ``sub`` × ``sub`` sub-rays per network output pixel.

    Bilinear between the output pixels' centres where the four around a sub-ray lie within
    ``edge_m`` of each other (smooth ground: no 1-m terraces in the DSM), the pixel's own value
    across a larger step (a roof edge stays a step, with no made-up heights half-way down the
    wall). Shifting every height by δ shifts the result by δ.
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


def _gsd(rpc: RPCModel, centre, h: float, epsg: int) -> float:
    """Ground sample distance (m/px) of a view at a pixel and height."""
    from georay.camera.geodesy import lonlat_to_utm

    c, r = centre
    lon, lat = rpc.localize(np.array([c, c + 1, c]), np.array([r, r, r + 1]), np.full(3, h))
    x, y = lonlat_to_utm(lon, lat, epsg)
    return float(np.sqrt(abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))))


# ----------------------------------------------------------------------------------- writer

class BlockWriter:
    """Adds window results into output blocks and writes each block once all its windows are in.

    Holds only the blocks some pending window still touches; with windows processed band by
    band, that is a bounded strip whatever the scene size.
    """

    def __init__(self, dsm_ds, sigma_ds, grid: Grid, region, expected: dict, vertical_datum: str):
        self.dsm_ds, self.sigma_ds = dsm_ds, sigma_ds
        self.grid = grid
        self.region = region
        self.expected = dict(expected)  # block (bi, bj) -> windows still to come
        self.acc: dict = {}
        self.datum = vertical_datum
        self.valid = 0
        self.inside = 0
        self.peak_blocks = 0
        self.written: set = set()

    def _block_slice(self, bi, bj):
        r0, c0 = bi * BLOCK, bj * BLOCK
        return r0, c0, min(BLOCK, self.grid.height - r0), min(BLOCK, self.grid.width - c0)

    def add(self, res: WindowResult, blocks: list) -> None:
        gr0, gc0, nr, nc = res.cells
        for bi, bj in blocks:
            r0, c0, h, w = self._block_slice(bi, bj)
            acc = self.acc.get((bi, bj))
            if acc is None:
                acc = self.acc[(bi, bj)] = np.zeros((3, h, w))
            # overlap of the window's cell box with the block
            a0, a1 = max(r0, gr0), min(r0 + h, gr0 + nr)
            b0, b1 = max(c0, gc0), min(c0 + w, gc0 + nc)
            if a0 < a1 and b0 < b1:
                src = (slice(a0 - gr0, a1 - gr0), slice(b0 - gc0, b1 - gc0))
                dst = (slice(a0 - r0, a1 - r0), slice(b0 - c0, b1 - c0))
                acc[0][dst] += res.h_w[src]
                acc[1][dst] += res.s_w[src]
                acc[2][dst] += res.w[src]
            self.expected[(bi, bj)] -= 1
            self.peak_blocks = max(self.peak_blocks, len(self.acc))
            if self.expected[(bi, bj)] == 0:
                self._flush(bi, bj)

    def _flush(self, bi, bj) -> None:
        import shapely
        from rasterio.windows import Window

        from georay.camera.geodesy import convert_heights, utm_to_lonlat

        r0, c0, h, w = self._block_slice(bi, bj)
        acc = self.acc.pop((bi, bj), None)
        if acc is None:
            acc = np.zeros((3, h, w))
        x = self.grid.west_m + (c0 + np.arange(w) + 0.5) * self.grid.resolution_m
        y = self.grid.north_m - (r0 + np.arange(h) + 0.5) * self.grid.resolution_m
        gx, gy = np.meshgrid(x, y)
        glon, glat = utm_to_lonlat(gx, gy, self.grid.epsg)
        inside = shapely.contains_xy(self.region, glon, glat)
        with np.errstate(invalid="ignore", divide="ignore"):
            dsm = np.where(inside & (acc[2] > 0), acc[0] / acc[2], np.nan)
            sig = np.where(inside & (acc[2] > 0), acc[1] / acc[2], np.nan)
        if self.datum == "egm96":
            ok = np.isfinite(dsm)
            if ok.any():
                dsm[ok] = convert_heights(glon[ok], glat[ok], dsm[ok], "ellipsoid", "egm96")
        self.valid += int(np.isfinite(dsm).sum())
        self.inside += int(inside.sum())
        win = Window(c0, r0, w, h)
        self.dsm_ds.write(np.where(np.isfinite(dsm), dsm, -9999.0).astype(np.float32)[None], window=win)
        self.sigma_ds.write(np.where(np.isfinite(sig), sig, -9999.0).astype(np.float32)[None], window=win)
        self.written.add((bi, bj))

    def close(self) -> None:
        """Write every block no window touched (nodata) and any block still open."""
        nb_r = math.ceil(self.grid.height / BLOCK)
        nb_c = math.ceil(self.grid.width / BLOCK)
        for bi in range(nb_r):
            for bj in range(nb_c):
                if (bi, bj) not in self.written:
                    self._flush(bi, bj)


# ----------------------------------------------------------------------------------- scheduling

def _client(scheduler: str, workers: int | None):
    """A Dask distributed client for ``threads``, ``local`` or a scheduler address."""
    from distributed import Client, LocalCluster

    n = workers or os.cpu_count() or 1
    if scheduler == "threads":
        return Client(LocalCluster(processes=False, n_workers=1, threads_per_worker=n, dashboard_address=None))
    if scheduler == "local":
        return Client(LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None))
    if scheduler.startswith(("tcp://", "tls://", "ucx://")):
        try:
            return Client(scheduler, timeout="20s")
        except OSError as exc:
            raise BadInput(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
    raise BadInput(f"--scheduler {scheduler!r}: choose local, threads or a scheduler address tcp://HOST:PORT")


def execute(tasks: list[WindowTask], blocks: dict, writer: BlockWriter, scheduler: str | None,
            workers: int | None, reporter, start: float = 0.1, end: float = 0.95) -> dict:
    """Run the window tasks and feed their results to the writer as they arrive."""
    total = len(tasks)
    stats = {"windows": total, "window_seconds": [], "scheduler": scheduler or "in-process"}
    if not scheduler:
        for i, task in enumerate(tasks):
            res = run_window(task)
            writer.add(res, blocks[res.index])
            stats["window_seconds"].append(res.seconds)
            reporter.progress(start + (end - start) * (i + 1) / total, f"inference {i + 1}/{total}")
        return stats
    from distributed import as_completed

    client = _client(scheduler, workers)
    try:
        n_workers = max(1, len(client.scheduler_info()["workers"]))
        stats["workers"] = n_workers
        reporter.log(f"Dask scheduler {client.scheduler.address} with {n_workers} worker(s)")
        queue = list(tasks)
        in_flight = as_completed()
        for _ in range(min(len(queue), 2 * n_workers)):
            in_flight.add(client.submit(run_window, queue.pop(0), retries=3, pure=False))
        done = 0
        for fut in in_flight:
            res = fut.result()
            fut.release()
            writer.add(res, blocks[res.index])
            stats["window_seconds"].append(res.seconds)
            done += 1
            reporter.progress(start + (end - start) * done / total, f"inference {done}/{total}")
            if queue:
                in_flight.add(client.submit(run_window, queue.pop(0), retries=3, pure=False))
    finally:
        cluster = getattr(client, "cluster", None)
        client.close()
        if cluster is not None and scheduler in ("threads", "local"):
            cluster.close()
    return stats


# ----------------------------------------------------------------------------------- pipeline

def _pointing_windows(window, size: int = 768, n: int = 3):
    """Up to n × n sample windows of ``size`` px spread over the reference window."""
    c0, r0, w, h = window
    if w <= 2 * size and h <= 2 * size:
        return [window]
    cs = np.linspace(c0, c0 + max(w - size, 0), n).astype(int)
    rs = np.linspace(r0, r0 + max(h - size, 0), n).astype(int)
    return [(int(c), int(r), min(size, w), min(size, h)) for r in rs for c in cs]


def _correct_pointing(ref: View, srcs: list[View], window, bracket, reporter, sweep=None,
                      factor: int = 1) -> tuple[list[RPCModel], list]:
    """Each source RPC corrected to the reference, ties pooled over sample windows.

    Each sample window's ties are matched at its own sweep heights; the scene's sweep (run on
    images decimated by ``factor``) serves where it is as fine as a sample's own sweep would be.
    """
    from georay.reconstruct.matching import Ties, fit_pointing, match_ties, sweep_bracket, sweep_factors

    samples = _pointing_windows(window)
    ties = [[] for _ in srcs]
    for sw in samples:
        ref_img = ref.read(*sw)
        ref_crop = ref.rpc.crop(sw[0], sw[1])
        wins = [source_window(ref.rpc, s.rpc, sw, bracket, margin_px=8) for s in srcs]
        imgs = [s.read(*x) for s, x in zip(srcs, wins)]
        crops = [s.rpc.crop(x[0], x[1]) for s, x in zip(srcs, wins)]
        if sweep is not None and factor * sweep.factor <= sweep_factors(max(ref_img.shape))[1]:
            local = sweep.view(sw[0], sw[1], factor)
        else:
            try:
                local = sweep_bracket(ref_img, ref_crop, imgs, crops, within=bracket)
            except BadInput:
                continue  # a featureless sample window (water, cloud): the others carry the fit
        for i, (img, crop, x) in enumerate(zip(imgs, crops, wins)):
            t = match_ties(ref_img, ref_crop, img, crop, local)
            ties[i].append(t.shifted((sw[0], sw[1]), (x[0], x[1])))
    corrected, report = [], []
    for s, tl in zip(srcs, ties):
        if not tl:
            raise BadInput(f"no tie points between the reference and {Path(s.path).name}: do the views show the "
                           "same area, without clouds?")
        try:
            res = fit_pointing(ref.rpc, s.rpc, Ties.concat(tl))
        except BadInput as exc:  # keep going with the delivered camera, and say so
            reporter.log(f"pointing {Path(s.path).name}: not corrected ({exc})", "warning")
            corrected.append(s.rpc)
            continue
        corrected.append(s.rpc.with_bias(res.bias))
        report.append({"view": Path(s.path).name, "bias": res.bias.to_dict(), "ties": res.n_ties,
                       "inliers": res.n_inliers, "rms_before_px": res.rms_before_px, "rms_after_px": res.rms_after_px})
        reporter.log(f"pointing {Path(s.path).name}: {res.n_inliers}/{res.n_ties} ties, epipolar residual "
                     f"{res.rms_before_px:.2f} -> {res.rms_after_px:.2f} px (bias {res.bias.a_col_px:+.2f}, "
                     f"{res.bias.a_row_px:+.2f} px)")
    return corrected, report


def _check_job(job: ReconstructJob) -> None:
    n = len(job.images)
    if n < 2:
        raise BadInput(f"Reconstruct needs at least two views of the same area; got {n}")
    if n > MAX_VIEWS:
        raise BadInput(f"Reconstruct takes at most {MAX_VIEWS} views; got {n}: choose the best-converging ones")
    if not 0 <= job.reference_view < n:
        raise BadInput(f"--reference-view {job.reference_view} is not an index of the {n} views (0..{n - 1})")
    if job.vertical_datum not in ("ellipsoid", "egm96"):
        raise BadInput(f"--vertical-datum {job.vertical_datum!r}: choose ellipsoid or egm96")
    for out in (job.out_dsm, job.out_sigma):
        if not Path(out).parent.exists():
            raise BadInput(f"output folder {Path(out).parent} does not exist: create it or choose another path")
    if Path(job.out_dsm).resolve() == Path(job.out_sigma).resolve():
        raise BadInput("--out-dsm and --out-sigma must be two different files")
    if job.window_px < 32 or job.overlap_px < 0 or job.overlap_px >= job.window_px // 2:
        raise BadInput(f"--window {job.window_px} / --overlap {job.overlap_px}: need window ≥ 32 and "
                       "0 ≤ overlap < window / 2")


def reconstruct(job: ReconstructJob, reporter) -> dict:
    """Run a reconstruction; writes ``job.out_dsm`` and ``job.out_sigma`` atomically.

    Returns:
        JSON-ready outputs: paths, grid, bracket, pointing corrections, timings, device.
    """
    import rasterio
    from shapely.geometry import box

    from georay.camera.geodesy import lonlat_to_utm, utm_epsg
    from georay.io import atomic_output, geotiff_profile
    from georay.reconstruct.matching import sweep_bracket

    t_start = time.monotonic()
    _check_job(job)
    aoi = parse_aoi(job.aoi, job.aoi_file)
    views = [View.open(p) for p in job.images]
    reporter.progress(0.01, "opening views")
    ref = views[job.reference_view]
    srcs = [v for i, v in enumerate(views) if i != job.reference_view]
    spec = {"kind": job.estimator, "model": job.model, "device": job.device, "fusion": job.fusion,
            "datum": job.datum, "steps": job.sweep_steps, "calibrate": job.calibrate_sigma}
    if job.estimator not in ("network", "sweep"):
        raise BadInput(f"--estimator {job.estimator!r}: choose network or sweep")
    estimator = make_estimator(spec)  # fails early (and once) on a bad model file
    reporter.log(f"estimator {estimator.name} on {estimator.device}")

    # 2. coarse sweep over the whole views (decimated reads) → the height bracket
    reporter.progress(0.03, "height sweep")
    factor = max(1, int(max(ref.width, ref.height) // 512))
    sweep = sweep_bracket(ref.read_decimated(factor), ref.rpc.scaled(1.0 / factor),
                          [s.read_decimated(factor) for s in srcs], [s.rpc.scaled(1.0 / factor) for s in srcs])
    bracket = (sweep.lo_m, sweep.hi_m)
    reporter.log(f"height bracket {sweep.lo_m:.1f} .. {sweep.hi_m:.1f} m (RPC frame; RPC offset "
                 f"{ref.rpc.h_off:.1f} m), {100 * sweep.confident_fraction:.0f} % of the coarse sweep confident")

    # 1. overlap and area of interest, at the terrain height the sweep found
    common = common_footprint(views, sweep.median_m)
    region = common
    if aoi is not None:
        region = box(*aoi).intersection(common)
        if region.is_empty or region.area < 1e-14 or region.geom_type != "Polygon":
            raise BadInput(f"--aoi {aoi} lies outside the area all views see: choose an area inside their "
                           "common footprint (see 'georay geometry --out-geojson')")
    window = reference_window_for(ref, region, sweep.lo_m, sweep.hi_m)

    # 3. relative pointing correction
    pointing = []
    corrected = [s.rpc for s in srcs]
    if job.pointing_correction:
        reporter.progress(0.06, "pointing correction")
        corrected, pointing = _correct_pointing(ref, srcs, window, bracket, reporter, sweep, factor)

    # the output grid: UTM zone of the area's centre, north-up, the reference GSD by default
    epsg = utm_epsg(region.centroid.x, region.centroid.y)
    ring = np.asarray(region.exterior.coords)
    rx, ry = lonlat_to_utm(ring[:, 0], ring[:, 1], epsg)
    c0, r0, w, h = window
    gsd = _gsd(ref.rpc, (c0 + w / 2, r0 + h / 2), sweep.median_m, epsg)
    res_m = float(job.resolution_m) if job.resolution_m else round(gsd, 2)
    grid = grid_for_bounds(epsg, rx.min(), ry.min(), rx.max(), ry.max(), res_m)

    # 4. windows as tasks, band by band so the writer's open blocks stay a bounded strip
    stride = estimator.stride
    rows0, th = _tiles(h, job.window_px, job.overlap_px, stride)
    cols0, tw = _tiles(w, job.window_px, job.overlap_px, stride)
    band = max(1, 2048 // max(tw - job.overlap_px, 1))
    order = [(tr, tc) for b in range(0, len(cols0), band) for tr in rows0 for tc in cols0[b:b + band]]
    tasks, blocks_of = [], {}
    expected: dict = {}
    threads = 1 if job.scheduler == "local" else None
    for tr, tc in order:
        twin = (c0 + tc, r0 + tr, tw, th)
        wbracket = window_bracket(sweep, factor, twin, bracket)
        cells = _cells_of(ref.rpc, twin, wbracket, grid)
        if cells is None:
            continue
        tasks.append(WindowTask(len(tasks), ref.path, [s.path for s in srcs], ref.rpc, corrected, twin, wbracket,
                                spec, grid, cells, job.overlap_px, threads))
        bl = _blocks_of(cells)
        blocks_of[len(tasks) - 1] = bl
        for b in bl:
            expected[b] = expected.get(b, 0) + 1
    if not tasks:
        raise BadInput("the area of interest does not reach any reference pixel")
    reporter.log(f"{len(tasks)} windows of {tw} x {th} px onto a {grid.width} x {grid.height} grid "
                 f"at {res_m:g} m (EPSG:{epsg})")

    tags = {
        "GEORAY_MODEL": estimator.name, "GEORAY_VIEWS": ",".join(Path(p).name for p in job.images),
        "GEORAY_REFERENCE_VIEW": Path(ref.path).name, "VERTICAL_DATUM": job.vertical_datum,
        "GEORAY_CONTROL_K": "0", "GEORAY_BRACKET_M": f"{sweep.lo_m:.3f},{sweep.hi_m:.3f}",
        "GEORAY_SIGMA_CALIBRATION": json.dumps({"scale": estimator.sigma_scale, "datum_m": estimator.sigma_floor_m}),
        "GEORAY_POINTING": json.dumps(pointing), "GEORAY_JOB": json.dumps(asdict(job)), "UNITS": "metre",
        **job.extra_tags,
    }
    profile = geotiff_profile(grid.width, grid.height, grid.crs, grid.transform)
    profile.update(tiled=True, blockxsize=BLOCK, blockysize=BLOCK)
    with atomic_output(job.out_dsm) as tdsm, atomic_output(job.out_sigma) as tsig:
        with rasterio.open(tdsm, "w", **profile) as dsm_ds, rasterio.open(tsig, "w", **profile) as sig_ds:
            writer = BlockWriter(dsm_ds, sig_ds, grid, region, expected, job.vertical_datum)
            stats = execute(tasks, blocks_of, writer, job.scheduler, job.workers, reporter)
            writer.close()
            reporter.progress(0.96, "overviews")
            for ds, product, name in ((dsm_ds, "DSM", "height"), (sig_ds, "SIGMA", "sigma")):
                ds.update_tags(**{k: str(v) for k, v in tags.items()}, GEORAY_PRODUCT=product)
                ds.set_band_description(1, name)
                ds.set_band_unit(1, "metre")
        for path in (tdsm, tsig):
            _build_overviews(path)
    reporter.progress(1.0, "done")
    secs = stats.pop("window_seconds")
    return {
        "dsm": str(job.out_dsm), "sigma": str(job.out_sigma), "epsg": epsg, "resolution_m": res_m,
        "width": grid.width, "height": grid.height, "coverage": writer.valid / max(writer.inside, 1),
        "bracket_m": [sweep.lo_m, sweep.hi_m], "pointing": pointing, "estimator": estimator.name,
        "device": str(estimator.device), "seconds": time.monotonic() - t_start,
        "window_seconds_median": float(np.median(secs)), "peak_open_blocks": writer.peak_blocks,
        "reference_window": list(window), "vertical_datum": job.vertical_datum, **stats,
    }


def window_bracket(sweep, factor: int, window, bracket, min_pixels: int = 16) -> tuple[float, float]:
    """A window's own height bracket from the coarse sweep heights inside it.

    The 2–98 % range of the confident sweep heights over the window (widened by a quarter
    window for the rays that leave it), plus a margin of max(5 m, 15 % of the span, three sweep
    steps), clipped to the scene bracket; the scene bracket where the sweep is not confident.
    Anchored to sweep heights only, so it shifts exactly with the vertical origin.
    """
    c0, r0, w, h = window
    scale = factor * sweep.factor  # full-image pixels per sweep pixel
    pad_c, pad_r = w / 4, h / 4
    i0 = max(0, int((r0 - pad_r) // scale))
    i1 = min(sweep.height_map.shape[0], int(np.ceil((r0 + h + pad_r) / scale)))
    j0 = max(0, int((c0 - pad_c) // scale))
    j1 = min(sweep.height_map.shape[1], int(np.ceil((c0 + w + pad_c) / scale)))
    hs = sweep.height_map[i0:i1, j0:j1]
    hs = hs[np.isfinite(hs)]
    if hs.size < min_pixels:
        return bracket
    p2, p98 = np.percentile(hs, [2, 98])
    margin = max(5.0, 0.15 * (p98 - p2), 3 * sweep.step_m)
    lo, hi = max(bracket[0], p2 - margin), min(bracket[1], p98 + margin)
    return (float(lo), float(hi)) if hi - lo > 1.0 else bracket


def _cells_of(rpc: RPCModel, window, bracket, grid: Grid):
    """Output cell box (row0, col0, rows, cols) a reference window's rays can reach, or None."""
    from georay.camera.geodesy import lonlat_to_utm

    c0, r0, w, h = window
    cols = np.array([c0, c0 + w, c0, c0 + w, c0 + w / 2, c0 + w / 2, c0, c0 + w])
    rows = np.array([r0, r0, r0 + h, r0 + h, r0, r0 + h, r0 + h / 2, r0 + h / 2])
    hs = np.concatenate([np.full(8, bracket[0]), np.full(8, bracket[1])])
    lon, lat = rpc.localize(np.concatenate([cols, cols]), np.concatenate([rows, rows]), hs)
    x, y = lonlat_to_utm(lon, lat, grid.epsg)
    rr, cc = grid.cell_of(x, y)
    a0, a1 = max(0, int(rr.min()) - 3), min(grid.height, int(rr.max()) + 4)
    b0, b1 = max(0, int(cc.min()) - 3), min(grid.width, int(cc.max()) + 4)
    if a0 >= a1 or b0 >= b1:
        return None
    return (a0, b0, a1 - a0, b1 - b0)


def _blocks_of(cells) -> list[tuple[int, int]]:
    r0, c0, nr, nc = cells
    return [(bi, bj) for bi in range(r0 // BLOCK, (r0 + nr - 1) // BLOCK + 1)
            for bj in range(c0 // BLOCK, (c0 + nc - 1) // BLOCK + 1)]


def _build_overviews(path) -> None:
    import rasterio
    from rasterio.enums import Resampling

    with rasterio.open(path, "r+") as ds:
        factors = []
        f = 2
        while min(ds.width, ds.height) // f >= 128:
            factors.append(f)
            f *= 2
        if factors:
            ds.build_overviews(factors, Resampling.average)
            ds.update_tags(ns="rio_overview", resampling="average")

