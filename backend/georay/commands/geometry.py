"""``georay geometry``: footprints, viewing angles and disparity rates of RPC views."""

from __future__ import annotations

import json
from pathlib import Path

NAME = "geometry"
HELP = "report the acquisition geometry of RPC views: footprints, incidence angles, disparity rates"


def add_arguments(p):
    p.add_argument("--images", nargs="+", required=True, help="images with RPC metadata (or RPC files)")
    p.add_argument("--height", type=float, default=None,
                   help="ground height in metres above the ellipsoid (default: the reference RPC's height offset)")
    p.add_argument("--reference-view", type=int, default=0, help="index of the reference view")
    p.add_argument("--out-json", default=None, help="write the full report as JSON")
    p.add_argument("--out-geojson", default=None, help="write the footprints as GeoJSON (EPSG:4326)")


def run(args, reporter):
    import rasterio

    from georay.camera.geometry import footprints_geojson, view_geometry
    from georay.camera.rpc_readers import load_rpc
    from georay.errors import BadInput
    from georay.io import atomic_output

    if not 0 <= args.reference_view < len(args.images):
        raise BadInput(f"--reference-view {args.reference_view} is not an index of the {len(args.images)} images")
    models, sizes = [], []
    for i, path in enumerate(args.images):
        models.append(load_rpc(path))
        with rasterio.open(path) as ds:
            sizes.append((ds.width, ds.height))
        reporter.progress((i + 1) / (len(args.images) + 1), "reading RPCs")
    height = args.height if args.height is not None else models[args.reference_view].h_off
    report = view_geometry(models, sizes, height, names=[Path(p).name for p in args.images],
                           reference=args.reference_view)
    for v in report["views"]:
        reporter.log(
            f"{v['name']}: {v['width_px']}x{v['height_px']} px, centre ({v['centre_lon_deg']:.5f}, "
            f"{v['centre_lat_deg']:.5f}), zenith {v['zenith_deg']:.2f} deg, azimuth {v['azimuth_deg']:.1f} deg, "
            f"GSD {v['gsd_col_m']:.3f} x {v['gsd_row_m']:.3f} m"
        )
    for p in report["pairs"]:
        reporter.log(
            f"{p['reference']} / {p['source']}: convergence {p['convergence_deg']:.2f} deg, B/H "
            f"{p['base_to_height']:.3f}, disparity rate {p['disparity_rate_px_per_m']:.4f} px/m"
        )
    outputs = {"height_m": height}
    for key, path, content in (("json", args.out_json, report), ("geojson", args.out_geojson, None)):
        if path:
            with atomic_output(path) as tmp:
                tmp.write_text(json.dumps(content if content is not None else footprints_geojson(report), indent=2))
            outputs[f"out_{key}"] = str(path)
    reporter.progress(1.0, "done")
    outputs["views"] = [{k: v[k] for k in ("name", "zenith_deg", "azimuth_deg", "gsd_col_m")} for v in report["views"]]
    outputs["pairs"] = [{k: p[k] for k in ("source", "convergence_deg", "base_to_height", "disparity_rate_px_per_m")}
                        for p in report["pairs"]]
    return outputs
