"""The main job, end to end, on data the project makes or ships (``make demo``).

1. makes a synthetic SatGauge L1 scene (three RPC views + truth; a held-out seed, so the numbers
   are honest) with ``georay synth``;
2. reconstructs it with the embedded default GeoRay model (``georay reconstruct``);
3. scores the DSM and σ against the scene's truth DSM (``georay score``) and writes the report;
4. corrects the datum with one ground control point (``georay control``) and scores again;
5. prints the acquisition geometry and height-datum gauge of the real Pleiades pair in
   ../shared/data (``georay geometry``, ``georay gauge``), and with ``--pleiades`` also
   reconstructs that pair and compares it with the S2P DSM shipped beside it.

    .venv/bin/python scripts/demo.py --out demo-output [--pleiades]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAIR = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"


def run(cmd: list[str], quiet_logs: bool = False) -> dict:
    """Run one georay command in this process, show its log lines; returns its outputs."""
    from georay.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(cmd + ["--progress", "json"])
    events = [json.loads(line) for line in buf.getvalue().splitlines() if line.strip()]
    for e in events:
        if e["event"] == "log" and e["level"] != "debug" and not quiet_logs:
            print("  " + e["message"])
    if code != 0:
        err = next((e for e in events if e["event"] == "error"), {"message": "unknown error"})
        sys.exit(f"georay {cmd[0]} failed: {err['message']}")
    return events[-1]["outputs"]


def headline(label: str, out: dict) -> None:
    m = out.get("headline", out)
    keys = [("abs_mae_m", "Abs. MAE", "m"), ("aln_mae_m", "Aln. MAE", "m"), ("pag_c_2.5_pct", "PAG^c 2.5", "%"),
            ("pag_c_7.5_pct", "PAG^c 7.5", "%"), ("coverage_pct", "coverage", "%"), ("rf_pct", "RF", "%"),
            ("cov68_pct", "σ cov. 68.3", "%"), ("cov95_pct", "σ cov. 95", "%")]
    parts = [f"{name} {m[k]:.2f} {unit}" for k, name, unit in keys if m.get(k) is not None]
    print(f"  {label}: " + ", ".join(parts))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="demo-output")
    ap.add_argument("--seed", default="9500", help="synthetic scene seed (a held-out one)")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--model", default=None, help="model file (default: the embedded one)")
    ap.add_argument("--pleiades", action="store_true", help="also reconstruct the real Pleiades pair")
    args = ap.parse_args()
    from georay.errors import BadInput
    from georay.synth.tiers import seed_range

    try:
        seeds = seed_range(args.seed, held_out=True, option="--seed")  # a held-out seed: honest numbers
    except BadInput as exc:
        sys.exit(str(exc))
    if len(seeds) != 1:
        sys.exit(f"--seed {args.seed}: give one seed, not a range")
    args.seed = seeds[0]
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    scene = out / f"scene_L1_{args.seed}"
    model = ["--model", args.model] if args.model else []

    print(f"== 1. synthetic L1 scene, seed {args.seed}, {args.size} px, three views -> {scene}")
    run(["synth", "--tier", "L1", "--seed", str(args.seed), "--size", str(args.size), "--out", str(scene)],
        quiet_logs=True)
    views = [str(scene / f"view_{i}.tif") for i in range(3)]

    print("== 2. reconstruct with the embedded GeoRay model")
    rec = run(["reconstruct", "--images", *views, *model, "--out-dsm", str(out / "dsm.tif"),
               "--out-sigma", str(out / "sigma.tif")])
    print(f"  {rec['width']} x {rec['height']} cells at {rec['resolution_m']} m (EPSG:{rec['epsg']}), "
          f"{rec['seconds']:.1f} s on {rec['device']}")

    print("== 3. score against the scene's truth (k = 0 control points)")
    from georay.evaluation.protocol import evaluation_reference

    truth = evaluation_reference(scene, out / "truth_eval.tif")  # the truth where every view sees
    s0 = run(["score", "--dsm", str(out / "dsm.tif"), "--sigma", str(out / "sigma.tif"),
              "--reference", str(truth), "--k", "0", "--out-json", str(out / "score_k0.json"),
              "--out-html", str(out / "report_k0.html"), "--out-error", str(out / "error_k0.tif")], quiet_logs=True)

    print("== 4. one ground control point, then score again (k = 1)")
    from georay.evaluation.protocol import pick_control_points, write_points_csv

    points, crs = pick_control_points(truth, 1, args.seed)
    gcps = write_points_csv(points, out / "control_points.csv")
    run(["control", "--dsm", str(out / "dsm.tif"), "--gcps", str(gcps), "--gcps-crs", crs,
         "--height-field", "height_m", "--out", str(out / "dsm_k1.tif"), "--report", str(out / "control.json")])
    s1 = run(["score", "--dsm", str(out / "dsm_k1.tif"), "--sigma", str(out / "sigma.tif"),
              "--reference", str(truth), "--k", "1", "--out-json", str(out / "score_k1.json"),
              "--out-html", str(out / "report_k1.html"), "--out-error", str(out / "error_k1.tif")], quiet_logs=True)

    print("== 5. the real Pleiades pair: geometry and datum gauge")
    pair = [str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif")]
    geo = run(["geometry", "--images", *pair, "--height", "2320", "--out-geojson", str(out / "pleiades_footprints.geojson")],
              quiet_logs=True)
    gauge = run(["gauge", "--images", *pair, "--height", "2320", "--out-json", str(out / "pleiades_gauge.json")],
                quiet_logs=True)
    peer = None
    if args.pleiades:
        from georay.evaluation.protocol import agreement

        run(["reconstruct", "--images", *pair, *model, "--out-dsm", str(out / "pleiades_dsm.tif"),
             "--out-sigma", str(out / "pleiades_sigma.tif")])
        peer, _ = agreement(out / "pleiades_dsm.tif", PAIR / "s2p_dsm.tif")

    print("\nheadline (synthetic L1, held-out seed)")
    headline("k = 0", s0)
    headline("k = 1", s1)
    p = geo["pairs"][0]
    print(f"  Pleiades pair: convergence {p['convergence_deg']:.1f} deg, disparity rate "
          f"{p['disparity_rate_px_per_m']:.3f} px/m; a constant datum error is absorbed by pointing to "
          f"{gauge['constant_residual_max_px']:.0e} px (1 control point fixes it)")
    if peer:
        print(f"  Pleiades pair vs S2P's DSM (a peer, not truth), {peer['common_pixels']} common pixels: median |Δ| "
              f"{peer['median_abs_diff_m']:.2f} m, median Δ {peer['median_diff_m']:+.2f} m (datum), median |Δ − that| "
              f"{peer['median_abs_diff_after_datum_m']:.2f} m (relief); valid: GeoRay "
              f"{peer['dsm_valid_pct_of_its_grid']:.1f} % of its grid, S2P {peer['other_valid_pct_of_its_raster']:.1f} %")
    print(f"\noutputs in {out}: dsm.tif, sigma.tif, report_k0.html, report_k1.html, error_k*.tif, "
          "control_points.csv, pleiades_*")


if __name__ == "__main__":
    main()
