"""Reconstruct: RPC views → DSM and σ on a UTM grid (the backend of ``georay reconstruct``).

The steps (DESIGN.md §2, §4), all from the images and RPCs alone, in the order they run:

1. open the views (N = 2..6, :mod:`georay.reconstruct.job` checks the job) and build the estimator;
2. coarse height sweep over the RPC height range on decimated reads → the height bracket
   (:func:`georay.reconstruct.matching.sweep_bracket`);
3. the area all views see at the sweep's terrain height, cut to the area of interest, and the
   reference pixels that cover it;
4. relative pointing correction of each source view to the reference (:mod:`georay.reconstruct.pointing`);
5. the output grid: north-up UTM, the reference view's ground sample distance by default;
6. the window plan (:mod:`georay.reconstruct.plan`): overlapping windows, each with its own
   height bracket, each an independent task (:func:`georay.reconstruct.worker.run_window`);
7. the windows run in-process or on Dask (:mod:`georay.reconstruct.scheduler`) and a block
   writer (:mod:`georay.reconstruct.writer`) streams their results into the two GeoTIFFs.

The per-window estimator is the GeoRay network or the classical plane sweep, a baseline for
evaluation and tests (:mod:`georay.reconstruct.estimators`).
"""

from __future__ import annotations

import time

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.views import View, common_footprint, parse_aoi, reference_window_for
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


def reconstruct(job: ReconstructJob, reporter) -> dict:
    """Run a reconstruction; writes ``job.out_dsm`` and ``job.out_sigma`` atomically.

    Returns:
        JSON-ready outputs: paths, grid, bracket, pointing corrections, timings, device.
    """
    t_start = time.monotonic()
    check_job(job)
    aoi = parse_aoi(job.aoi, job.aoi_file)
    views = [View.open(p) for p in job.images]
    reporter.progress(0.01, "opening views")
    ref = views[job.reference_view]
    srcs = [v for i, v in enumerate(views) if i != job.reference_view]
    estimator = make_estimator(job.estimator_spec())  # fails early (and once) on a bad model file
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
    with output_rasters(job.out_dsm, job.out_sigma, grid, tags) as (dsm_ds, sig_ds):
        writer = BlockWriter(dsm_ds, sig_ds, grid, region, plan.expected, job.vertical_datum)
        stats = execute(plan.tasks, plan.blocks, writer, job.scheduler, job.workers, reporter)
        writer.close()
        reporter.progress(0.96, "overviews")
    reporter.progress(1.0, "done")
    secs = stats.pop("window_seconds")
    return {
        "dsm": str(job.out_dsm), "sigma": str(job.out_sigma), "epsg": grid.epsg, "resolution_m": grid.resolution_m,
        "width": grid.width, "height": grid.height, "coverage": writer.valid / max(writer.inside, 1),
        "bracket_m": list(bracket), "pointing": pointing, "estimator": estimator.name,
        "device": str(estimator.device), "seconds": time.monotonic() - t_start,
        "window_seconds_median": float(np.median(secs)), "peak_open_blocks": writer.peak_blocks,
        "reference_window": list(window), "vertical_datum": job.vertical_datum, **stats,
    }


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
        raise BadInput(f"--aoi {aoi} lies outside the area all views see: choose an area inside their "
                       "common footprint (see 'georay geometry --out-geojson')")
    return region


def _output_grid(region, rpc: RPCModel, window, height_m: float, resolution_m: float | None) -> Grid:
    """North-up grid over the region in the UTM zone of its centre; cells of the reference GSD by default."""
    from georay.camera.geodesy import lonlat_to_utm, utm_epsg

    epsg = utm_epsg(region.centroid.x, region.centroid.y)
    ring = np.asarray(region.exterior.coords)
    rx, ry = lonlat_to_utm(ring[:, 0], ring[:, 1], epsg)
    c0, r0, w, h = window
    if not resolution_m:
        resolution_m = round(gsd_m(rpc, (c0 + w / 2, r0 + h / 2), height_m, epsg), 2)
    return Grid.for_bounds(epsg, rx.min(), ry.min(), rx.max(), ry.max(), float(resolution_m))
