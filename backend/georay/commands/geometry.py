"""``georay geometry``: footprints, viewing angles and disparity rates of RPC views."""

from __future__ import annotations

import json
from pathlib import Path

NAME = "geometry"
MIN_OVERLAP = 0.2  # below this share of the smallest footprint, the views barely see common ground
HELP = "report the acquisition geometry of RPC views: footprints, incidence angles, disparity rates"


def add_arguments(p):
    p.add_argument("--images", nargs="+", required=True, help="images with RPC metadata (or RPC files)")
    p.add_argument("--height", type=float, default=None,
                   help="ground height in metres above the ellipsoid (default: the reference RPC's height offset)")
    p.add_argument("--reference-view", type=int, default=0, help="index of the reference view")
    p.add_argument("--out-json", default=None, help="write the full report as JSON")
    p.add_argument("--out-geojson", default=None, help="write the footprints as GeoJSON (EPSG:4326)")


def run(args, reporter):
    from georay.camera.geometry import footprints_geojson, view_geometry
    from georay.camera.rpc_readers import cameras_and_sizes
    from georay.errors import BadInput
    from georay.io import atomic_output, refuse_overwrite

    if not 0 <= args.reference_view < len(args.images):
        raise BadInput(f"--reference-view {args.reference_view} is not an index of the {len(args.images)} images")
    refuse_overwrite({"--out-json": args.out_json, "--out-geojson": args.out_geojson}, {"--images": args.images},
                     with_companions=("--images",))
    reporter.progress(0.05, "reading RPCs")
    models, sizes = cameras_and_sizes(args.images, reporter.log)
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
            f"{p['base_to_height']:.3f}, disparity rate {p['disparity_rate_px_per_m']:.4f} px/m, "
            f"footprint overlap {100 * p['overlap']:.0f} %"
        )
    warnings = _overlap_warnings(report)
    for w in warnings:
        reporter.log(w, "warning")
    outputs = {"height_m": height, "overlap": report["overlap"], "warnings": warnings}
    for key, path, content in (("json", args.out_json, report), ("geojson", args.out_geojson, None)):
        if path:
            with atomic_output(path) as tmp:
                tmp.write_text(json.dumps(content if content is not None else footprints_geojson(report), indent=2))
            outputs[f"out_{key}"] = str(path)
    reporter.progress(1.0, "done")
    outputs["views"] = [{k: v[k] for k in ("name", "zenith_deg", "azimuth_deg", "gsd_col_m")} for v in report["views"]]
    outputs["pairs"] = [{k: p[k] for k in ("source", "convergence_deg", "base_to_height", "disparity_rate_px_per_m",
                                            "overlap")} for p in report["pairs"]]
    return outputs


def _overlap_warnings(report: dict) -> list[str]:
    """A warning when the views see no, or hardly any, common ground at the report's height."""
    overlap, height = report["overlap"], report["height_m"]
    names = ", ".join(v["name"] for v in report["views"])
    if overlap <= 0:
        return [f"these views do not see the same ground: their footprints at {height:.0f} m do not overlap "
                f"({names}): choose images of the same area (the angles and rates above mean nothing for matching)"]
    if overlap < MIN_OVERLAP:
        return [f"these views barely see the same ground: all of them see only {100 * overlap:.0f} % of the "
                f"smallest footprint at {height:.0f} m ({names}); a reconstruction covers only that area"]
    return []
