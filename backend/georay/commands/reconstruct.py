"""``georay reconstruct``: RPC views → DSM and σ GeoTIFFs (UTM, absolute geodetic frame).

Every default comes from :class:`georay.reconstruct.job.ReconstructJob`, and every option's
destination is the job field of the same name.
"""

from __future__ import annotations

from dataclasses import fields

from georay.reconstruct.job import ESTIMATORS, MAX_VIEWS, VERTICAL_DATUMS, ReconstructJob, job_default

NAME = "reconstruct"
HELP = "reconstruct a DSM and its per-pixel uncertainty (sigma) from two or more RPC views"


def add_arguments(p):
    d = job_default
    p.add_argument("--images", nargs="+", required=True, help=f"2 to {MAX_VIEWS} images with RPC metadata")
    p.add_argument("--reference-view", type=int, default=d("reference_view"),
                   help=f"index of the reference view (default {d('reference_view')})")
    aoi = p.add_mutually_exclusive_group()
    aoi.add_argument("--aoi", default=d("aoi"), help="area of interest minlon,minlat,maxlon,maxlat (degrees)")
    aoi.add_argument("--aoi-file", default=d("aoi_file"), help="area of interest: a GeoJSON polygon")
    p.add_argument("--resolution", dest="resolution_m", type=float, metavar="M", default=d("resolution_m"),
                   help="output cell size in metres (default: the reference view's ground sample distance)")
    p.add_argument("--band", type=int, metavar="N", default=d("band"),
                   help=f"image band to match, 1-based, the same in every view (default {d('band')})")
    p.add_argument("--device", default=d("device"), help=f"auto (CUDA when available), cpu or cuda (default {d('device')})")
    p.add_argument("--model", default=d("model"), help="model file (default: the embedded GeoRay model)")
    p.add_argument("--vertical-datum", choices=VERTICAL_DATUMS, default=d("vertical_datum"),
                   help=f"heights above the WGS84 ellipsoid or EGM96 geoid heights (default {d('vertical_datum')})")
    p.add_argument("--fusion", default=d("fusion"), help="learned | mv-only | mono-only | fixed:W (ablations)")
    p.add_argument("--datum", choices=("full", "anchor-only", "none"), default=d("datum"),
                   help="datum head mode (ablations)")
    p.add_argument("--estimator", choices=ESTIMATORS, default=d("estimator"),
                   help=f"network (GeoRay) or sweep (classical plane-sweep baseline); default {d('estimator')}")
    p.add_argument("--no-pointing-correction", dest="pointing_correction", action="store_false",
                   default=d("pointing_correction"), help="skip the relative pointing correction")
    p.add_argument("--window", dest="window_px", type=int, metavar="PX", default=d("window_px"),
                   help=f"inference window, reference pixels (default {d('window_px')}: the fastest per pixel on "
                        "a CPU, cache-sized)")
    p.add_argument("--overlap", dest="overlap_px", type=int, metavar="PX", default=d("overlap_px"),
                   help=f"overlap of neighbouring windows, pixels (default {d('overlap_px')})")
    p.add_argument("--scheduler", default=d("scheduler"),
                   help="where windows run: in-process (default), threads, local (a Dask LocalCluster) or "
                        "tcp://HOST:PORT (an existing Dask cluster)")
    p.add_argument("--workers", type=int, default=d("workers"),
                   help="workers of --scheduler local/threads; in-process on a CPU, windows run side by side on "
                   "this many threads (default: cores)")
    p.add_argument("--out-dsm", required=True, help="output DSM GeoTIFF")
    p.add_argument("--out-sigma", required=True, help="output sigma GeoTIFF")
    p.add_argument("--out-next-view", metavar="PATH", default=d("out_next_view"),
                   help="optional output GeoTIFF on the DSM grid: the expected reduction of sigma (m) if one more "
                        "view like the present ones were added (where another view would help)")


def run(args, reporter):
    from georay.reconstruct import reconstruct

    given = vars(args)
    job = ReconstructJob(**{f.name: given[f.name] for f in fields(ReconstructJob) if f.name in given})
    return reconstruct(job, reporter)
