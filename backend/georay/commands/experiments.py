"""``georay experiments``: the seed paper's mechanism measurements on held-out synthetic tiles.

Held-out seeds only (≥ 9000). Gauge tracking, the gauge of Proposition 1, the conditional gain
law, σ calibration and counterfactuals on the views, for one tier; writes ``OUT/experiments.json``
(every number) and ``OUT/experiments.html`` (summary, tables, figures). Definitions:
:mod:`georay.evaluation.experiments`.
"""

from __future__ import annotations

from pathlib import Path

NAME = "experiments"
HELP = "mechanism experiments on held-out synthetic tiles: gauge tracking, Proposition 1, gain law, calibration, views"


def add_arguments(p) -> None:
    """Declare the command's options."""
    p.add_argument("--model", default=None, help="model file (default: the embedded GeoRay model)")
    p.add_argument("--tier", default="L1", help="tier of the tiles: L1 … L5 (default L1)")
    p.add_argument("--seeds", default="9000-9009", help="inclusive range A-B (or one seed) of held-out seeds only, "
                   ">= 9000 (default 9000-9009)")
    p.add_argument("--size", type=int, default=384, help="tile width and height in pixels (default 384)")
    p.add_argument("--out", required=True, help="output folder: tiles, their variants and reconstructions, "
                   "experiments.json, experiments.html")
    p.add_argument("--deltas", type=int, default=9, help="values of the height-origin shift δ, evenly over "
                   "[-10, 10] m; δ = 0 is the normal run (default 9)")
    p.add_argument("--permutations", type=int, default=1000,
                   help="draws of the gain law's permutation null (default 1000)")
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu or cuda")


def run(args, reporter) -> dict:
    """Run the experiments; returns the paths written and the checks."""
    from georay.embedded import default_model_path
    from georay.errors import BadInput
    from georay.synth.tiers import get_tier, seed_range

    seed_range(args.seeds, held_out=True)  # refused before any work: evaluation uses held-out seeds only
    tier = get_tier(args.tier).name
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder: give a folder for the tiles and the results")
    model = str(args.model or default_model_path())
    if not Path(model).is_file():
        raise BadInput(f"--model {model}: no such model file")
    if args.size < 64:
        raise BadInput(f"--size {args.size}: tiles need at least 64 px a side")
    if args.deltas < 2:
        raise BadInput(f"--deltas {args.deltas}: need at least 2 values of δ (e.g. 9: −10, −7.5, …, 10 m)")
    if args.permutations < 1:
        raise BadInput(f"--permutations {args.permutations}: need at least 1 (1000 or more for a p-value)")
    from georay.evaluation import experiments

    out.mkdir(parents=True, exist_ok=True)
    result = experiments.run_experiments(out, tier, args.seeds, args.size, model, args.deltas, args.permutations,
                                         args.device, log=reporter.log, progress=reporter.stage(0.0, 0.98).progress)
    paths = experiments.write_results(out, result)
    reporter.progress(1.0, "done")
    return {**paths, "checks": {k: v["holds"] for k, v in result["checks"].items()}}
