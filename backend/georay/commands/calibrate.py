"""``georay calibrate``: fit a model's σ calibration on synthetic tiles it was not trained on.

Seeds below the held-out line only. Fits σ' = √((a·σ)² + b²) so that ±σ' and ±1.96σ' hold
68.3 % and 95 % of the absolute-frame errors at k = 0, and with ``--write`` stores it in a copy
of the model file (``sigma_calibration``), which ``georay reconstruct`` applies.
Definitions: :mod:`georay.evaluation.calibration`.
"""

from __future__ import annotations

from pathlib import Path

NAME = "calibrate"
HELP = "fit a model's sigma calibration on synthetic tiles below the held-out seeds and write it into the model file"


def add_arguments(p) -> None:
    """Declare the command's options."""
    p.add_argument("--model", default=None, help="model file to calibrate (default: the embedded GeoRay model)")
    p.add_argument("--tier", nargs="+", default=["L1"],
                   help="tier(s) of the calibration tiles: L1 … L5; several are pooled into one fit (default L1)")
    p.add_argument("--seeds", default="8000-8015",
                   help="inclusive seed range A-B of tiles the model was not trained on, all below the "
                        "held-out seeds (default 8000-8015)")
    p.add_argument("--size", type=int, default=384, help="tile width and height in pixels (default 384)")
    p.add_argument("--out", required=True,
                   help="folder of the calibration tiles and their raw-σ reconstructions (made there once)")
    p.add_argument("--write", help="write the calibrated model here (may be --model itself; default: only report the fit)")
    p.add_argument("--samples", type=int, default=4000, help="pixels sampled per tile (default 4000)")


def run(args, reporter) -> dict:
    """Fit (and write); returns the ``sigma_calibration`` record and the file written."""
    import json

    from georay.embedded import default_model_path
    from georay.errors import BadInput
    from georay.evaluation.calibration import calibrate, write_calibrated
    from georay.synth.tiers import get_tier

    tiers = [get_tier(t).name for t in args.tier]
    model = str(args.model or default_model_path())
    if not Path(model).is_file():
        raise BadInput(f"--model {model}: no such model file")
    if args.write and not Path(args.write).resolve().parent.is_dir():
        raise BadInput(f"--write {args.write}: folder {Path(args.write).parent} does not exist")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise BadInput(f"--out {args.out} is a file, not a folder: give a folder for the calibration tiles")
    if args.samples < 1:
        raise BadInput(f"--samples {args.samples}: need at least 1 pixel per tile")
    reporter.progress(0.0, "calibration tiles")
    fit = calibrate(model, tiers, args.seeds, args.size, args.out, args.samples, log=reporter.log)
    reporter.log(json.dumps(fit, indent=1))
    outputs = {"sigma_calibration": fit}
    if args.write:
        outputs["written"] = str(write_calibrated(model, fit, args.write))
    reporter.progress(1.0, "done")
    return outputs
