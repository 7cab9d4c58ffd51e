"""``georay reconstruct``: RPC views → DSM and σ GeoTIFFs (UTM, absolute geodetic frame)."""

from __future__ import annotations

NAME = "reconstruct"
HELP = "reconstruct a DSM and its per-pixel uncertainty (sigma) from two or more RPC views"


def add_arguments(p):
    p.add_argument("--images", nargs="+", required=True, help="two to six images with RPC metadata")
    p.add_argument("--reference-view", type=int, default=0, help="index of the reference view (default 0)")
    aoi = p.add_mutually_exclusive_group()
    aoi.add_argument("--aoi", default=None, help="area of interest minlon,minlat,maxlon,maxlat (degrees)")
    aoi.add_argument("--aoi-file", default=None, help="area of interest: a GeoJSON polygon")
    p.add_argument("--resolution", type=float, default=None,
                   help="output cell size in metres (default: the reference view's ground sample distance)")
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu or cuda")
    p.add_argument("--model", default=None, help="model file (default: the embedded GeoRay model)")
    p.add_argument("--vertical-datum", choices=("ellipsoid", "egm96"), default="ellipsoid",
                   help="heights above the WGS84 ellipsoid (default) or EGM96 geoid heights")
    p.add_argument("--fusion", default=None, help="learned | mv-only | mono-only | fixed:W (ablations)")
    p.add_argument("--datum", choices=("full", "anchor-only", "none"), default=None, help="datum head mode (ablations)")
    p.add_argument("--estimator", choices=("network", "sweep"), default="network",
                   help="network (GeoRay, default) or sweep (classical plane-sweep baseline)")
    p.add_argument("--no-pointing-correction", action="store_true", help="skip the relative pointing correction")
    p.add_argument("--window", type=int, default=160,
                   help="inference window, reference pixels (160: the fastest per pixel on a CPU, cache-sized)")
    p.add_argument("--overlap", type=int, default=48, help="overlap of neighbouring windows, pixels")
    p.add_argument("--scheduler", default=None,
                   help="where windows run: in-process (default), threads, local (a Dask LocalCluster) or "
                        "tcp://HOST:PORT (an existing Dask cluster)")
    p.add_argument("--workers", type=int, default=None, help="workers of --scheduler local/threads (default: cores)")
    p.add_argument("--out-dsm", required=True, help="output DSM GeoTIFF")
    p.add_argument("--out-sigma", required=True, help="output sigma GeoTIFF")


def run(args, reporter):
    from georay.reconstruct.pipeline import ReconstructJob, reconstruct

    job = ReconstructJob(
        images=list(args.images), out_dsm=args.out_dsm, out_sigma=args.out_sigma,
        reference_view=args.reference_view, aoi=args.aoi, aoi_file=args.aoi_file,
        resolution_m=args.resolution, device=args.device, model=args.model, vertical_datum=args.vertical_datum,
        fusion=args.fusion, datum=args.datum, window_px=args.window, overlap_px=args.overlap,
        pointing_correction=not args.no_pointing_correction, estimator=args.estimator,
        scheduler=args.scheduler, workers=args.workers,
    )
    return reconstruct(job, reporter)
