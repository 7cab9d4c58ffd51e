"""``georay gauge``: measure the first-order height–datum gauge of RPC views (seed Sec. V-F)."""

from __future__ import annotations

import json
from pathlib import Path

NAME = "gauge"
HELP = "measure how far a pointing-bias update absorbs constant/planar height-datum changes (gauge diagnostics)"


def add_arguments(p):
    p.add_argument("--images", nargs="+", required=True, help="images with RPC metadata (or RPC files)")
    p.add_argument("--height", type=float, default=None,
                   help="ground height in metres above the ellipsoid (default: each RPC's height offset)")
    p.add_argument("--grid", type=int, default=25, help="ground points per image side")
    p.add_argument("--out-json", default=None, help="write every number as JSON")


def run(args, reporter):
    from georay.camera.gauge import gauge_report
    from georay.camera.rpc_readers import cameras_and_sizes
    from georay.errors import BadInput
    from georay.io import atomic_output, refuse_overwrite

    if args.grid < 3:
        raise BadInput(f"--grid {args.grid}: need at least 3 points per side to fit a linear bias")
    refuse_overwrite({"--out-json": args.out_json}, {"--images": args.images}, with_companions=("--images",))
    models, sizes = cameras_and_sizes(args.images, reporter.log)
    heights = [args.height if args.height is not None else m.h_off for m in models]
    reporter.progress(0.2, "gauge residuals")
    report = gauge_report(models, sizes, heights, names=[Path(p).name for p in args.images], n=args.grid)
    reporter.log(report["answer"])  # the answer first, the numbers after
    for v in report["views"]:
        s = v["summary"]
        reporter.log(
            f"{v['name']}: rho {v['rho_px_per_m']:.3f} px/m; residual constant {s['constant']['residual_max_px']:.1e} px, "
            f"x {s['x']['residual_max_px']:.1e} px, y {s['y']['residual_max_px']:.1e} px, "
            f"bump >= {v['bump_residual_min_px']:.2f} px"
        )
    reporter.log(report["summary"])
    keys = ("constant_residual_max_px", "constant_bump_ratio", "plane_residual_max_px", "plane_residual_max_m",
            "plane_bump_ratio", "bump_residual_min_px", "displacement_max_px", "answer", "summary")
    outputs = {k: report[k] for k in keys}
    if args.out_json:
        with atomic_output(args.out_json) as tmp:
            tmp.write_text(json.dumps(report, indent=2))
        outputs["out_json"] = str(args.out_json)
    reporter.progress(1.0, "done")
    return outputs
