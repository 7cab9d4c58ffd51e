"""``georay control``: fix a DSM's height datum (1–2 points) or affine height field (3+ points).

Reads control points (GeoPackage, GeoJSON or CSV, any CRS), fits the correction on span{1} or
span{1, x, y} (seed Eq. gcp), writes the corrected DSM (same grid, dtype, nodata, CRS; the
correction in its metadata) and, with ``--report``, a JSON with the residual and leave-one-out
error of every point. Definitions: :mod:`georay.evaluation.control`.
"""

from __future__ import annotations

from pathlib import Path

NAME = "control"
HELP = "apply ground control points to a DSM: scalar datum or affine height-field correction"


def add_arguments(parser) -> None:
    """Declare the command's options."""
    parser.add_argument("--dsm", required=True, help="DSM GeoTIFF to correct")
    parser.add_argument("--gcps", required=True, help="control points: GeoPackage, GeoJSON or CSV (x,y or lon,lat columns)")
    parser.add_argument("--height-field", required=True, help="attribute holding each point's height (metres)")
    parser.add_argument("--mode", choices=("auto", "scalar", "affine"), default="auto",
                        help="scalar (span{1}), affine (span{1,x,y}), or auto: scalar for 1-2 points, affine for 3+ well-spread")
    parser.add_argument("--fit", choices=("robust", "least-squares"), default="robust",
                        help="robust (default: blunders, e.g. a point on a DSM spike, get zero weight and are "
                             "reported; needs 3+ points for scalar, 5+ for affine) or least-squares")
    parser.add_argument("--gcps-crs", help="CRS of the points (default: the file's; EPSG:4326 for CSV)")
    parser.add_argument("--gcps-datum", choices=("ellipsoid", "egm96"),
                        help="vertical datum of the point heights (default: the DSM's)")
    parser.add_argument("--gcps-layer", help="GeoPackage layer when the file has several")
    parser.add_argument("--out", required=True, help="corrected DSM GeoTIFF")
    parser.add_argument("--report", help="JSON report: correction, residuals, leave-one-out errors")


def run(args, reporter) -> dict:
    """Fit and apply the correction; returns the outputs for the result event."""
    from georay.errors import BadInput
    from georay.evaluation.control import control_dsm
    from georay.evaluation.report import write_json
    from georay.io import refuse_overwrite

    for option, value in (("--out", args.out), ("--report", args.report)):
        if value and not Path(value).resolve().parent.is_dir():
            raise BadInput(f"{option} {value}: folder {Path(value).parent} does not exist")
    refuse_overwrite({"--out": args.out, "--report": args.report}, {"--dsm": args.dsm, "--gcps": args.gcps},
                     with_companions=("--dsm",))
    reporter.progress(0.0, "control")
    report = control_dsm(args.dsm, args.gcps, args.height_field, args.out, mode=args.mode, gcps_crs=args.gcps_crs,
                         gcps_datum=args.gcps_datum, layer=args.gcps_layer, fit=args.fit,
                         log=lambda message, level="info": reporter.log(message, level))
    reporter.log(f"mode {report['mode_reason']}; RMS {report['rms_before_m']:.3f} m before, "
                 f"{report['rms_residual_m']:.3f} m after ({report['fit']} fit"
                 f"{', rejected: ' + ', '.join(map(str, report['rejected'])) if report['rejected'] else ''})", "info")
    outputs = {
        "dsm": str(args.out),
        "mode": report["mode"],
        "k": report["k"],
        "coefficients": report["correction"]["coefficients"],
        "rms_before_m": report["rms_before_m"],
        "rms_residual_m": report["rms_residual_m"],
        "loo_rms_m": report["loo_rms_m"],
        "left_out": len(report["left_out"]),
        "rejected": report["rejected"],
        "fit": report["fit"],
        "fit_reason": report["fit_reason"],
        "loo_note": report["loo_note"],
    }
    if args.report:
        write_json(args.report, report)
        outputs["report"] = str(args.report)
    reporter.progress(1.0, "done")
    return outputs
