"""``georay evaluate``: the held-out evaluation table of a model on SatGauge-synth tiles.

Held-out seeds only. For each tier and seed, each method row (the model and its ablations, the
plane-sweep baseline) at control budgets k = 0, 1, 10; writes ``OUT/results.json`` (every tile
row and the summary) and ``OUT/results.md`` (the tables). Definitions: :mod:`georay.evaluation.benchmark`.
"""

from __future__ import annotations

from pathlib import Path

NAME = "evaluate"
HELP = "held-out evaluation table of a model on synthetic tiles: method rows x control budgets k = 0, 1, 10"


def add_arguments(p) -> None:
    """Declare the command's options."""
    from georay.evaluation.benchmark import METHODS

    p.add_argument("--model", default=None, help="model file (default: the embedded GeoRay model)")
    p.add_argument("--tiers", nargs="+", default=None, help="tiers to evaluate (default: every tier, L1 … L5)")
    p.add_argument("--seeds", default=None, help="inclusive range A-B (or one seed) of held-out seeds only "
                   "(default: the first ten held-out seeds, HELD_OUT_SEED of georay.synth.tiers and up)")
    p.add_argument("--size", type=int, default=512, help="tile width and height in pixels (default 512)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS), metavar="METHOD",
                   help="subset of the method rows: " + ", ".join(f"'{m}'" for m in METHODS))
    p.add_argument("--out", required=True, help="output folder: tiles, reconstructions, results.json, results.md")
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu or cuda")
    p.add_argument("--render-only", action="store_true", help="only rewrite OUT/results.md from OUT/results.json")


def run(args, reporter) -> dict:
    """Evaluate (or re-render); returns the paths of the results and how many rows failed."""
    from georay.embedded import default_model_path
    from georay.errors import BadInput
    from georay.evaluation import benchmark
    from georay.synth.tiers import HELD_OUT_SEED, TIERS, get_tier

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder: give a folder for the tiles and the results")
    outputs = {"json": str(out / "results.json"), "markdown": str(out / "results.md")}
    if args.render_only:
        if not (out / "results.json").is_file():
            raise BadInput(f"--render-only: {out / 'results.json'} does not exist; run the evaluation first")
        reporter.log(benchmark.rerender(out))
        return outputs
    tiers = [get_tier(t).name for t in (args.tiers or TIERS)]
    seeds = args.seeds or f"{HELD_OUT_SEED}-{HELD_OUT_SEED + 9}"
    model = str(args.model or default_model_path())
    if not Path(model).is_file() and any(benchmark.METHODS[m][0] == "network" for m in args.methods):
        raise BadInput(f"--model {model}: no such model file")
    rows = benchmark.evaluate_held_out(out, tiers, seeds, args.size, args.methods, model, args.device,
                                       log=reporter.log, progress=reporter.stage(0.0, 0.95).progress)
    reporter.progress(0.95, "tables")
    md = benchmark.write_results(out, rows, benchmark.summarize(rows, tiers), model, seeds, args.size)
    reporter.log(md)
    reporter.progress(1.0, "done")
    return {**outputs, "n_rows": len(rows), "n_failed": sum("error" in r for r in rows)}
