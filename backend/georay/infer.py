"""Reconstruct: RPC views → DSM and σ on a UTM grid (the backend of ``georay reconstruct``).

Stages (DESIGN.md §2, §4), all from the images and RPCs alone:

1. open the views, check N = 2..6, that they overlap and that the area of interest lies in them;
2. coarse height sweep over the RPC height range → the tile's height bracket
   (:func:`georay.matching.sweep_bracket`);
3. relative pointing correction of each source view to the reference
   (:func:`georay.matching.relative_pointing`): rays become consistent, while the common
   pointing error stays the datum gauge that control points fix;
4. windowed inference over the reference image with overlap-and-blend (linear ramps, no seams);
5. rasterisation onto the UTM grid (:mod:`georay.rasterize`), vertical datum, GeoTIFFs.

The per-window estimator is pluggable: the GeoRay network (:class:`NetworkEstimator`) or the
classical plane sweep (:class:`SweepEstimator`, a baseline for evaluation and tests).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from georay.errors import BadInput
from georay.matching import relative_pointing, sweep_bracket
from georay.views import View, common_footprint, parse_aoi, reference_window_for

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MODEL = ROOT / "resources" / "models" / "georay_default.safetensors"
MAX_VIEWS = 6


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
    window_px: int = 256
    overlap_px: int = 48
    pointing_correction: bool = True
    estimator: str = "network"  # or "sweep" (classical baseline)
    extra_tags: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------- estimators

class NetworkEstimator:
    """The GeoRay network on one window (its ``infer``), on the chosen device."""

    def __init__(self, model_path: str | None, device: str = "auto", fusion=None, datum=None):
        from georay.model.checkpoint import load_model, resolve_device

        path = Path(model_path) if model_path else DEFAULT_MODEL
        if not path.is_file():
            raise BadInput(f"model file {path} not found: give --model PATH, or reinstall GeoRay (the embedded "
                           "default lives in resources/models/)")
        self.device = resolve_device(device)
        self.model, self.info = load_model(path, self.device)
        self.path = path
        self.stride = self.model.stride
        self.fusion, self.datum = fusion, datum
        self.name = f"georay:{path.name}"

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket):
        out = self.model.infer(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket,
                               fusion=self.fusion, datum=self.datum, device=self.device)
        height = np.where(out["valid"] | (self.fusion == "mono-only"), out["height_m"], np.nan)
        return height, out["sigma_m"].astype(np.float64), out["cols"], out["rows"]


class SweepEstimator:
    """Classical plane sweep (NCC, winner-take-all with parabolic refinement): a baseline.

    σ is the hypothesis step over the square root of the cost curvature, a common proxy.
    """

    stride = 1
    name = "plane-sweep"
    device = "cpu"

    def __init__(self, steps: int = 64, patch: int = 7):
        self.steps = steps
        self.patch = patch

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket):
        from georay.matching import ncc_volume

        c0, r0, w, h = ref_window
        lo, hi = bracket
        heights = np.linspace(lo, hi, self.steps)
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
        frac = np.where(den < -1e-9, np.clip(0.5 * (a - c) / np.where(den < -1e-9, den, -1), -0.5, 0.5), 0.0)
        step = heights[1] - heights[0]
        height = heights[kk] + frac * step
        peak = np.take_along_axis(mean, k[None], 0)[0]
        good = (peak > 0.3) & (k > 0) & (k < self.steps - 1)
        sigma = step / np.sqrt(np.maximum(-den, 1e-3))
        cols, rows = np.meshgrid(c0 + np.arange(w) + 0.5, r0 + np.arange(h) + 0.5)
        return np.where(good, height, np.nan), sigma, cols, rows


# ----------------------------------------------------------------------------------- pipeline

def _tiles(length: int, tile: int, overlap: int, stride: int) -> tuple[list[int], int]:
    """Start offsets of overlapping tiles covering [0, length) (last tile flush with the end)."""
    tile = min(tile, length)
    tile -= tile % stride
    step = max(stride, tile - overlap)
    starts = list(range(0, max(length - tile, 0) + 1, step))
    if starts[-1] + tile < length:
        starts.append(length - tile)
    return starts, tile


def _ramp(n: int, overlap: int) -> np.ndarray:
    """Blend weights along one tile axis: linear ramps over the overlap, flat in the middle."""
    if overlap <= 0:
        return np.ones(n)
    i = np.arange(n) + 0.5
    return np.clip(np.minimum(i, n - i) / max(overlap, 1), 1e-3, 1.0)


def source_window(ref_rpc, src_rpc, ref_window, bracket, margin_px: int = 16):
    """Source pixel window covering every ray of the reference window through the bracket."""
    c0, r0, w, h = ref_window
    cols = np.array([c0, c0 + w, c0, c0 + w, c0 + w / 2, c0, c0 + w, c0 + w / 2, c0 + w / 2])
    rows = np.array([r0, r0, r0 + h, r0 + h, r0 + h / 2, r0 + h / 2, r0 + h / 2, r0, r0 + h])
    lo, hi = bracket
    hs = np.concatenate([np.full(cols.size, lo), np.full(cols.size, hi)])
    cc, rr = np.concatenate([cols, cols]), np.concatenate([rows, rows])
    lon, lat = ref_rpc.localize(cc, rr, hs)
    qc, qr = src_rpc.project(lon, lat, hs)
    if not (np.all(np.isfinite(qc)) and np.all(np.isfinite(qr))):
        raise BadInput("a window's rays could not be traced into a source view (RPCs inconsistent?)")
    return (int(math.floor(qc.min())) - margin_px, int(math.floor(qr.min())) - margin_px,
            int(math.ceil(qc.max() - qc.min())) + 2 * margin_px, int(math.ceil(qr.max() - qr.min())) + 2 * margin_px)


def reconstruct(job: ReconstructJob, reporter, estimator=None) -> dict:
    """Run a reconstruction; writes ``job.out_dsm`` and ``job.out_sigma`` atomically.

    Returns:
        JSON-ready outputs: paths, grid, bracket, pointing corrections, timings, device.
    """
    from georay.geo import convert_heights, lonlat_to_utm, utm_epsg, utm_to_lonlat
    from georay.io import write_geotiff
    from georay.rasterize import fill_small_gaps, grid_for_bounds, splat_points

    t_start = time.monotonic()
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
    aoi = parse_aoi(job.aoi, job.aoi_file)

    views = [View.open(p) for p in job.images]
    reporter.progress(0.01, "opening views")
    ref = views[job.reference_view]
    srcs = [v for i, v in enumerate(views) if i != job.reference_view]
    if estimator is None:
        if job.estimator == "sweep":
            estimator = SweepEstimator()
        else:
            estimator = NetworkEstimator(job.model, job.device, job.fusion, job.datum)
    reporter.log(f"estimator {estimator.name} on {estimator.device}")

    # coarse sweep over the whole views (decimated reads) → the height bracket
    reporter.progress(0.03, "height sweep")
    factor = max(1, int(max(ref.width, ref.height) // 512))
    sweep = sweep_bracket(ref.read_decimated(factor), ref.rpc.scaled(1.0 / factor),
                          [s.read_decimated(factor) for s in srcs], [s.rpc.scaled(1.0 / factor) for s in srcs])
    bracket = (sweep.lo_m, sweep.hi_m)
    reporter.log(f"height bracket {sweep.lo_m:.1f} .. {sweep.hi_m:.1f} m (RPC frame; RPC offset "
                 f"{ref.rpc.h_off:.1f} m), {100 * sweep.confident_fraction:.0f} % of the coarse sweep confident")

    # overlap and area of interest, at the terrain height the sweep found
    h_mid = sweep.median_m
    common = common_footprint(views, h_mid)
    if aoi is not None:
        from shapely.geometry import box

        region = box(*aoi).intersection(common)
        if region.is_empty or region.area < 1e-14:
            raise BadInput(f"--aoi {aoi} lies outside the area all views see: choose an area inside their "
                           "common footprint (see 'georay geometry --out-geojson')")
    else:
        region = common
    window = reference_window_for(ref, region, sweep.lo_m, sweep.hi_m)
    c0, r0, w, h = window
    ref_img = ref.read(c0, r0, w, h)
    ref_crop = ref.rpc.crop(c0, r0)
    src_wins = [source_window(ref.rpc, s.rpc, window, bracket, margin_px=8) for s in srcs]
    src_full = [s.read(*sw) for s, sw in zip(srcs, src_wins)]
    src_crop_rpcs = [s.rpc.crop(sw[0], sw[1]) for s, sw in zip(srcs, src_wins)]
    # the sweep's height map, in this window's pixels, seeds the tie points
    sweep_local = sweep_bracket(ref_img, ref_crop, src_full, src_crop_rpcs) if job.pointing_correction else None

    # relative pointing correction of each source view
    corrected = []
    pointing = []
    for s, sw, img, crop in zip(srcs, src_wins, src_full, src_crop_rpcs):
        if job.pointing_correction:
            reporter.progress(0.06, "pointing correction")
            res = relative_pointing(ref_img, ref_crop, img, crop, sweep_local)
            # the bias was estimated on crops: move its centre back to full-image pixels
            b = res.bias
            from georay.rpc import ImageBias

            full_bias = ImageBias(b.a_col_px, b.a_row_px, b.A, (b.centre[0] + sw[0], b.centre[1] + sw[1]))
            corrected.append(s.rpc.with_bias(full_bias))
            pointing.append({"view": Path(s.path).name, "bias": full_bias.to_dict(), "ties": res.n_ties,
                             "inliers": res.n_inliers, "rms_before_px": res.rms_before_px,
                             "rms_after_px": res.rms_after_px})
            reporter.log(f"pointing {Path(s.path).name}: {res.n_inliers}/{res.n_ties} ties, epipolar residual "
                         f"{res.rms_before_px:.2f} -> {res.rms_after_px:.2f} px (bias {b.a_col_px:+.2f}, "
                         f"{b.a_row_px:+.2f} px)")
        else:
            corrected.append(s.rpc)

    # windowed inference with overlap-and-blend on the estimator's output grid
    stride = estimator.stride
    gh, gw = h // stride, w // stride
    acc_h = np.zeros((gh, gw))
    acc_s = np.zeros((gh, gw))
    acc_w = np.zeros((gh, gw))
    rows0, th = _tiles(h, job.window_px, job.overlap_px, stride)
    cols0, tw = _tiles(w, job.window_px, job.overlap_px, stride)
    total = len(rows0) * len(cols0)
    done = 0
    for tr in rows0:
        for tc in cols0:
            twin = (c0 + tc, r0 + tr, tw, th)
            wins = [source_window(ref.rpc, rpc, twin, bracket) for rpc in corrected]
            size = (max(x[2] for x in wins), max(x[3] for x in wins))
            wins = [(x[0] - (size[0] - x[2]) // 2, x[1] - (size[1] - x[3]) // 2, size[0], size[1]) for x in wins]
            timg = ref_img[tr:tr + th, tc:tc + tw]
            simgs = [s.read(*x) for s, x in zip(srcs, wins)]
            height, sigma, _, _ = estimator(timg, simgs, ref.rpc, corrected, twin, wins, bracket)
            oh, ow = height.shape
            wgt = np.outer(_ramp(oh, job.overlap_px // stride), _ramp(ow, job.overlap_px // stride))
            ok = np.isfinite(height) & np.isfinite(sigma)
            sl = (slice(tr // stride, tr // stride + oh), slice(tc // stride, tc // stride + ow))
            acc_h[sl] += np.where(ok, height * wgt, 0)
            acc_s[sl] += np.where(ok, sigma * wgt, 0)
            acc_w[sl] += np.where(ok, wgt, 0)
            done += 1
            reporter.progress(0.08 + 0.8 * done / total, f"inference {done}/{total}")
    with np.errstate(invalid="ignore", divide="ignore"):
        H = np.where(acc_w > 0, acc_h / acc_w, np.nan)
        S = np.where(acc_w > 0, acc_s / acc_w, np.nan)

    # rasterise onto the UTM grid of the area of interest
    reporter.progress(0.9, "rasterising")
    epsg = utm_epsg(region.centroid.x, region.centroid.y)
    ring = np.asarray(region.exterior.coords)
    rx, ry = lonlat_to_utm(ring[:, 0], ring[:, 1], epsg)
    gsd = _reference_gsd(ref, epsg, (c0 + w / 2, r0 + h / 2), float(np.nanmedian(H)) if np.isfinite(H).any() else h_mid)
    res_m = float(job.resolution_m) if job.resolution_m else round(gsd, 2)
    grid = grid_for_bounds(epsg, rx.min(), ry.min(), rx.max(), ry.max(), res_m)
    cols = c0 + stride * (np.arange(gw) + 0.5)
    rows = r0 + stride * (np.arange(gh) + 0.5)
    sub = max(2, int(math.ceil(2 * stride * gsd / res_m)))
    offs = (np.arange(sub) + 0.5) / sub - 0.5
    C = (cols[:, None] + stride * offs[None, :]).reshape(-1)
    R = (rows[:, None] + stride * offs[None, :]).reshape(-1)
    CC, RR = np.meshgrid(C, R)
    HH = np.repeat(np.repeat(H, sub, 0), sub, 1)
    SS = np.repeat(np.repeat(S, sub, 0), sub, 1)
    ok = np.isfinite(HH)
    lon, lat = ref.rpc.localize(CC[ok], RR[ok], HH[ok])
    x, y = lonlat_to_utm(lon, lat, epsg)
    dsm, sig = splat_points(grid, x, y, HH[ok], SS[ok])
    dsm, sig = fill_small_gaps(dsm, sig, 3.0)
    # keep only the requested area (the splat may reach beyond it at the edges)
    gx, gy = grid.centres()
    glon, glat = utm_to_lonlat(gx, gy, epsg)
    import shapely

    inside = shapely.contains_xy(region, glon, glat)
    dsm = np.where(inside, dsm, np.nan)
    sig = np.where(inside, sig, np.nan)
    if job.vertical_datum == "egm96":
        ok = np.isfinite(dsm)
        dsm[ok] = convert_heights(glon[ok], glat[ok], dsm[ok], "ellipsoid", "egm96")

    coverage = float(np.isfinite(dsm).sum() / max(inside.sum(), 1))
    tags = {
        "GEORAY_MODEL": estimator.name, "GEORAY_VIEWS": ",".join(Path(p).name for p in job.images),
        "GEORAY_REFERENCE_VIEW": Path(ref.path).name, "VERTICAL_DATUM": job.vertical_datum,
        "GEORAY_CONTROL_K": "0", "GEORAY_BRACKET_M": f"{sweep.lo_m:.3f},{sweep.hi_m:.3f}",
        "GEORAY_POINTING": json.dumps(pointing), "GEORAY_JOB": json.dumps(asdict(job)), "UNITS": "metre",
        **job.extra_tags,
    }
    reporter.progress(0.95, "writing")
    write_geotiff(job.out_dsm, dsm, grid.crs, grid.transform, tags={**tags, "GEORAY_PRODUCT": "DSM"},
                  band_descriptions=["height"], units="metre")
    try:
        write_geotiff(job.out_sigma, sig, grid.crs, grid.transform, tags={**tags, "GEORAY_PRODUCT": "SIGMA"},
                      band_descriptions=["sigma"], units="metre")
    except BaseException:
        Path(job.out_dsm).unlink(missing_ok=True)  # never one output without the other
        raise
    reporter.progress(1.0, "done")
    return {
        "dsm": str(job.out_dsm), "sigma": str(job.out_sigma), "epsg": epsg, "resolution_m": res_m,
        "width": grid.width, "height": grid.height, "coverage": coverage,
        "bracket_m": [sweep.lo_m, sweep.hi_m], "pointing": pointing, "estimator": estimator.name,
        "device": str(estimator.device), "seconds": time.monotonic() - t_start,
        "reference_window": list(window), "vertical_datum": job.vertical_datum,
    }


def _reference_gsd(ref: View, epsg: int, centre, h: float) -> float:
    from georay.geo import lonlat_to_utm

    c, r = centre
    lon, lat = ref.rpc.localize(np.array([c, c + 1, c]), np.array([r, r, r + 1]), np.full(3, h))
    x, y = lonlat_to_utm(lon, lat, epsg)
    return float(np.sqrt(abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))))
