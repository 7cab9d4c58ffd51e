"""``georay synth``: make one synthetic tile with ground truth (SatGauge-synth, issue 3)."""

from __future__ import annotations

import re
from pathlib import Path

NAME = "synth"
HELP = "make a synthetic satellite tile: RPC views, truth DSM, per-view truth heights, scene.json"


def add_arguments(p):
    p.add_argument("--tier", required=True, help="L1 (in-domain, ~30° convergence), L2 (new region, 15-20°), "
                   "L3 (0.3 m city, oblique ~40°), L4 (2.5 m three-line camera, ±22°, mountains), "
                   "L5 (1 m, multi-date, 10-45°)")
    p.add_argument("--seed", required=True, help="integer seed; the high seeds (from HELD_OUT_SEED "
                   "of georay.synth.tiers) are held out for evaluation")
    p.add_argument("--size", default="512", help="image width and height in pixels (default 512)")
    p.add_argument("--views", default="3", help="number of views (default 3; view 0 is the reference)")
    p.add_argument("--bias-px", default=None, help="common pointing bias in px (per-view part is half); default 1")
    p.add_argument("--datum-offset-m", default=None,
                   help="systematic RPC-frame minus truth-frame height offset in m (default: the tier's)")
    p.add_argument("--out", required=True, help="output folder (created if missing)")


def parse_int(value, option: str) -> int:
    """An integer command-line value; BadInput naming ``option`` otherwise."""
    from georay.errors import BadInput

    try:
        return int(str(value).strip())
    except ValueError:
        raise BadInput(f"{option} {value!r} is not an integer") from None


def parse_float(value, option: str) -> float | None:
    """A float command-line value (or None); BadInput naming ``option`` otherwise."""
    from georay.errors import BadInput

    if value is None:
        return None
    try:
        return float(str(value).strip())
    except ValueError:
        raise BadInput(f"{option} {value!r} is not a number") from None


#: names a scene folder holds (:mod:`georay.synth.scene`), with GDAL's side-cars
SCENE_NAMES = re.compile(r"((truth_)?view_\d+\.tif|truth_dsm\.tif)(\.aux\.xml|\.ovr)?|scene\.json")


def check_scene_folder(out, option: str = "--out") -> None:
    """Refuse to write a scene where it could overwrite what is not a GeoRay scene.

    Accepted: a new or empty folder, one that holds a previous scene (its ``scene.json``, or only
    the names a scene has), whose files are replaced. Refused: a path that is a file, or a folder
    holding other files (someone's images, a DSM), named in the message.
    """
    from georay.errors import BadInput
    from georay.synth.scene import SCENE_FILE

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{option} {out} is a file, not a folder: give a new or empty folder for the scene")
    if not out.is_dir() or (out / SCENE_FILE).is_file():
        return
    foreign = sorted(p.name for p in out.iterdir() if not p.name.startswith(".") and not SCENE_NAMES.fullmatch(p.name))
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise BadInput(f"{option} {out} already holds files that are not a GeoRay scene ({shown}): "
                       "give a new or empty folder, so that nothing there is overwritten")


def run(args, reporter):
    from georay.synth import make_scene

    check_scene_folder(args.out)
    scene = make_scene(
        args.tier, parse_int(args.seed, "--seed"), parse_int(args.size, "--size"), parse_int(args.views, "--views"),
        args.out, bias_px=parse_float(args.bias_px, "--bias-px"),
        datum_offset_m=parse_float(args.datum_offset_m, "--datum-offset-m"), progress=reporter)
    return tile_outputs(args.out, scene)


def tile_outputs(out_dir, scene: dict) -> dict:
    """The result event's outputs for one tile: paths and the headline geometry."""
    out = Path(out_dir)
    return {
        "out": str(out), "scene": str(out / "scene.json"), "truth_dsm": str(out / "truth_dsm.tif"),
        "views": [str(out / v["image"]) for v in scene["views"]],
        "truth_views": [str(out / v["truth"]) for v in scene["views"]],
        "tier": scene["tier"], "seed": scene["seed"], "split": scene["split"], "region": scene["region"],
        "convergence_deg": [p["convergence_deg"] for p in scene["pairs"]],
        "disparity_rate_px_per_m": [p["disparity_rate_px_per_m"] for p in scene["pairs"]],
        "rpc_fit_max_px": max(v["rpc_fit"]["delivered"]["max_px"] for v in scene["views"]),
    }
