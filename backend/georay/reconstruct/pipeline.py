"""Reconstruct: RPC views → DSM and σ on a UTM grid (the backend of ``georay reconstruct``).

The steps (DESIGN.md §2, §4), all from the images and RPCs alone, in the order they run:

1. check the job (:mod:`georay.reconstruct.job`) and open the views (N = 2..6); from their RPCs
   alone, refuse views with no common ground, an area of interest outside it and a resolution
   far coarser than the reference view's ground sample distance; build the estimator;
2. coarse height sweep over the RPC height range on decimated reads → the height bracket
   (:func:`georay.reconstruct.matching.sweep_bracket`);
3. the area all views see at the sweep's terrain height, cut to the area of interest, and the
   reference pixels that cover it;
4. relative pointing correction of each source view to the reference (:mod:`georay.reconstruct.pointing`);
5. the output grid: north-up UTM, the reference view's ground sample distance by default;
6. the window plan (:mod:`georay.reconstruct.plan`): overlapping windows, each with its own
   height bracket, each an independent task (:func:`georay.reconstruct.worker.run_window`);
7. the windows run in-process or on Dask (:mod:`georay.reconstruct.scheduler`) and a block
   writer (:mod:`georay.reconstruct.writer`) streams their results into the GeoTIFFs: the DSM,
   σ and, when asked, the next-view gain (:mod:`georay.reconstruct.next_view`).

The per-window estimator is the GeoRay network or the classical plane sweep, a baseline for
evaluation and tests (:mod:`georay.reconstruct.estimators`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.views import (
    View,
    aoi_outside,
    check_common_ground,
    common_footprint,
    parse_aoi,
    reference_window_for,
)
from georay.errors import BadInput
from georay.grid import Grid
from georay.reconstruct.estimators import make_estimator
from georay.reconstruct.job import ReconstructJob, check_job
from georay.reconstruct.plan import plan_windows
from georay.reconstruct.pointing import correct_pointing
from georay.reconstruct.scheduler import execute
from georay.reconstruct.worker import gsd_m
from georay.reconstruct.writer import BlockWriter, output_rasters, product_tags

SWEEP_PX = 512  # the coarse sweep reads the views decimated to about this many pixels across
COARSE_WARN_GSD = 4.0  # a cell over this many reference GSDs keeps the highest of many points: warned
COARSE_MAX_GSD = 20.0  # over this many, a DSM is hardly one: refused
# Views smaller than this are unreliable: on synthetic L1 scenes (held-out seeds 9200-9202) the mean
# absolute height error was 1.6-6.2 m at 192-320 px and 0.5-1.1 m at 384 px. Near the image borders
# one source sees part of the RPC height range, single-view matches pass the coarse sweep as
# confident and widen every window's bracket; a small image is mostly border.
MIN_RELIABLE_PX = 384


def reconstruct(job: ReconstructJob, reporter) -> dict:
    """Run a reconstruction; writes ``job.out_dsm``, ``job.out_sigma`` (and ``job.out_next_view``) atomically.

    Returns:
        JSON-ready outputs: paths, grid, bracket, pointing corrections, timings, device, the band
        read and ``warnings`` (each also logged at level warning).

    Raises:
        BadInput: a job, view, area of interest or resolution that cannot give a DSM (most
            before any pixel is read), or a result without a single height (nothing is written).
    """
    t_start = time.monotonic()
    check_job(job)
    aoi = parse_aoi(job.aoi, job.aoi_file)
    views = _open_views(job, reporter)
    reporter.progress(0.01, "opening views")
    ref = views[job.reference_view]
    srcs = [v for i, v in enumerate(views) if i != job.reference_view]
    check_common_ground(views, aoi, ref.rpc.h_off - ref.rpc.h_scale, ref.rpc.h_off + ref.rpc.h_scale)
    warnings = _check_resolution(job.resolution_m, ref, reporter) + _check_size(views, reporter)
    estimator = make_estimator(job.estimator_spec())  # loads the model once (check_job found its file)
    reporter.log(f"estimator {estimator.name} on {estimator.device}")

    reporter.progress(0.03, "height sweep")
    sweep, factor = _coarse_sweep(ref, srcs)
    bracket = (sweep.lo_m, sweep.hi_m)
    reporter.log(f"height bracket {sweep.lo_m:.1f} .. {sweep.hi_m:.1f} m (RPC frame; RPC offset "
                 f"{ref.rpc.h_off:.1f} m), {100 * sweep.confident_fraction:.0f} % of the coarse sweep confident")

    region = _region(views, aoi, sweep.median_m)
    window = reference_window_for(ref, region, sweep.lo_m, sweep.hi_m)

    corrected, pointing = [s.rpc for s in srcs], []
    if job.pointing_correction:
        reporter.progress(0.06, "pointing correction")
        corrected, pointing = correct_pointing(ref, srcs, window, bracket, reporter, sweep, factor)

    grid = _output_grid(region, ref.rpc, window, sweep.median_m, job.resolution_m)

    plan = plan_windows(job, ref, srcs, corrected, window, sweep, factor, grid, estimator.stride)
    if not plan.tasks:
        raise BadInput("the area of interest does not reach any reference pixel")
    reporter.log(f"{len(plan.tasks)} windows of {plan.size[0]} x {plan.size[1]} px onto a {grid.width} x "
                 f"{grid.height} grid at {grid.resolution_m:g} m (EPSG:{grid.epsg})")

    tags = product_tags(job, estimator, ref.path, bracket, pointing)
    with output_rasters(job.out_dsm, job.out_sigma, grid, tags, job.out_next_view) as (dsm_ds, sig_ds, gain_ds):
        writer = BlockWriter(dsm_ds, sig_ds, grid, region, plan.expected, job.vertical_datum, gain_ds)
        stats = execute(plan.tasks, plan.blocks, writer, job.scheduler, _workers(job, estimator), reporter)
        writer.close()
        _require_heights(writer)
        reporter.progress(0.96, "overviews")
    reporter.progress(1.0, "done")
    secs = stats.pop("window_seconds")
    return {
        "dsm": str(job.out_dsm), "sigma": str(job.out_sigma), "epsg": grid.epsg, "resolution_m": grid.resolution_m,
        "width": grid.width, "height": grid.height, "coverage": writer.valid / max(writer.inside, 1),
        "bracket_m": list(bracket), "pointing": pointing, "estimator": estimator.name,
        "device": str(estimator.device), "seconds": time.monotonic() - t_start,
        "window_seconds_median": float(np.median(secs)), "peak_open_blocks": writer.peak_blocks,
        "reference_window": list(window), "vertical_datum": job.vertical_datum, "band": job.band,
        "warnings": warnings, **stats, **({"next_view_gain": str(job.out_next_view)} if job.out_next_view else {}),
    }


def _workers(job: ReconstructJob, estimator) -> int | None:
    """Workers of the scheduler; in-process on a CPU, windows side by side on every core."""
    if job.scheduler or job.workers:
        return job.workers
    return (os.cpu_count() or 1) if str(estimator.device) == "cpu" else 1


def _open_views(job: ReconstructJob, reporter) -> list[View]:
    """The job's views, reading ``job.band``; says which band of how many when an image has several."""
    views = [View.open(p, job.band) for p in job.images]
    if any(v.count > 1 for v in views):
        counts = ", ".join(f"{Path(v.path).name}: {v.count}" for v in views)
        reporter.log(f"matching band {job.band} of each view (bands: {counts}); choose another with --band N")
    return views


def _check_resolution(resolution_m: float | None, ref: View, reporter) -> list[str]:
    """Refuse a cell size far coarser than the reference GSD (from the RPCs alone), warn a coarse one.

    Returns:
        The warnings (also logged).
    """
    from georay.camera.geodesy import utm_epsg

    if resolution_m is None:
        return []
    centre = (ref.width / 2, ref.height / 2)
    lon, lat = ref.rpc.localize(*centre, ref.rpc.h_off)
    gsd = gsd_m(ref.rpc, centre, ref.rpc.h_off, utm_epsg(float(lon), float(lat)))
    ratio = resolution_m / gsd
    if ratio > COARSE_MAX_GSD:
        raise BadInput(f"--resolution {resolution_m:g} m is {ratio:.0f} x the reference view's ground sample "
                       f"distance ({gsd:.2f} m): far too coarse for a DSM of these images; give at most "
                       f"{COARSE_MAX_GSD * gsd:.1f} m, or leave --resolution out for the GSD")
    if ratio <= COARSE_WARN_GSD:
        return []
    message = (f"--resolution {resolution_m:g} m is {ratio:.1f} x the reference view's ground sample distance "
               f"({gsd:.2f} m): each cell keeps the highest of many points, so small features and edges are "
               f"lost; {COARSE_WARN_GSD * gsd:.1f} m or finer keeps them")
    reporter.log(message, "warning")
    return [message]


def _check_size(views: list[View], reporter) -> list[str]:
    """Warn views below the size the model is reliable at (:data:`MIN_RELIABLE_PX`)."""
    small = min(views, key=lambda v: min(v.width, v.height))
    if min(small.width, small.height) >= MIN_RELIABLE_PX:
        return []
    message = (f"{Path(small.path).name} is {small.width} x {small.height} px, below the {MIN_RELIABLE_PX} x "
               f"{MIN_RELIABLE_PX} px the model is reliable at: expect height errors of metres; give larger images "
               "around the area (the area of interest can stay small)")
    reporter.log(message, "warning")
    return [message]


def _require_heights(writer: BlockWriter) -> None:
    """A DSM with no height at all is a failure, not a result (the outputs are then not written)."""
    if writer.valid == 0:
        raise BadInput("no output cell got a height (coverage 0): the views found no match in this area; try a "
                       "larger area of interest, leave --resolution out (the reference view's GSD), check with "
                       "'georay geometry' that the views see the same ground, or try --estimator sweep")


def _coarse_sweep(ref: View, srcs: list[View]):
    """The sweep over the whole views, read decimated by ``factor``: (sweep result, factor)."""
    from georay.reconstruct.matching import sweep_bracket

    factor = max(1, int(max(ref.width, ref.height) // SWEEP_PX))
    sweep = sweep_bracket(ref.read_decimated(factor), ref.rpc.scaled(1.0 / factor),
                          [s.read_decimated(factor) for s in srcs], [s.rpc.scaled(1.0 / factor) for s in srcs])
    return sweep, factor


def _region(views: list[View], aoi, height_m: float):
    """The (lon, lat) polygon all views see at ``height_m``, cut to the area of interest if any."""
    from shapely.geometry import box

    common = common_footprint(views, height_m)
    if aoi is None:
        return common
    region = box(*aoi).intersection(common)
    if region.is_empty or region.area < 1e-14 or region.geom_type != "Polygon":
        raise aoi_outside(aoi)
    return region


def _output_grid(region, rpc: RPCModel, window, height_m: float, resolution_m: float | None) -> Grid:
    """North-up grid over the region in the UTM zone of its centre; cells of the reference GSD by default."""
    from georay.camera.geodesy import lonlat_to_utm, utm_epsg

    epsg = utm_epsg(region.centroid.x, region.centroid.y)
    ring = np.asarray(region.exterior.coords)
    rx, ry = lonlat_to_utm(ring[:, 0], ring[:, 1], epsg)
    c0, r0, w, h = window
    if resolution_m is None:
        resolution_m = round(gsd_m(rpc, (c0 + w / 2, r0 + h / 2), height_m, epsg), 2)
    return Grid.for_bounds(epsg, rx.min(), ry.min(), rx.max(), ry.max(), float(resolution_m))
