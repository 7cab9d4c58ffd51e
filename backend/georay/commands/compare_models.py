"""``georay compare-models``: tile means of several models on validation tiles, to choose between them.

Seeds below the held-out line only (held-out seeds are never used to choose). Each model
reconstructs each tile with its raw σ; scored at k = 0. Definitions: :mod:`georay.evaluation.validation`.
"""

from __future__ import annotations

from pathlib import Path

NAME = "compare-models"
HELP = "compare models on synthetic validation tiles below the held-out seeds (tile means at k = 0)"


def add_arguments(p) -> None:
    """Declare the command's options."""
    p.add_argument("--models", nargs="+", required=True, help="model files to compare")
    p.add_argument("--tiles", required=True,
                   help="folder of <tier>_<seed> tiles and per-model reconstructions (made there when missing)")
    p.add_argument("--tier", default="L1", help="tier of the validation tiles: L1 … L5 (default L1)")
    p.add_argument("--seeds", default="8000-8015",
                   help="inclusive seed range A-B of tiles none of the models was trained on, all below the "
                        "held-out seeds (default 8000-8015)")
    p.add_argument("--size", type=int, default=384, help="tile width and height in pixels (default 384)")
    p.add_argument("--out", help="JSON file with the tile means per model")


def run(args, reporter) -> dict:
    """Compare; returns the tile means per model (and the JSON written)."""
    import json

    from georay.errors import BadInput
    from georay.evaluation.validation import compare_models
    from georay.io import write_text
    from georay.synth.tiers import get_tier

    tier = get_tier(args.tier).name
    missing = [m for m in args.models if not Path(m).is_file()]
    if missing:
        raise BadInput(f"--models: no such model file: {', '.join(missing)}")
    if args.out and not Path(args.out).resolve().parent.is_dir():
        raise BadInput(f"--out {args.out}: folder {Path(args.out).parent} does not exist")
    reporter.progress(0.0, "validation tiles")
    means = compare_models(args.models, args.tiles, tier, args.seeds, args.size, log=reporter.log)
    outputs = {"means": means}
    if args.out:
        write_text(args.out, json.dumps({"seeds": args.seeds, "tier": tier, "means": means}, indent=1))
        outputs["json"] = str(args.out)
    reporter.progress(1.0, "done")
    return outputs
