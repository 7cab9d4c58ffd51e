"""``georay train``: train the GeoRay network on synthetic tiles (see :mod:`georay.training.train`)."""

from __future__ import annotations

from pathlib import Path

NAME = "train"
HELP = "train the GeoRay network on synthetic tiles (training seeds, below the held-out ones) from a JSON configuration"


def add_arguments(parser) -> None:
    parser.add_argument("--config", required=True, help="training configuration (JSON), e.g. configs/default_cpu.json")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in the output folder")
    parser.add_argument("--out", default=None, help="output folder (overrides the configuration's out_dir)")
    parser.add_argument("--data", nargs="+", default=None, help="tile folders (override the configuration's data)")
    parser.add_argument("--steps", type=int, default=None, help="number of steps (overrides the configuration)")
    parser.add_argument("--device", default=None, choices=("auto", "cpu", "cuda"),
                        help="device (overrides the configuration; auto = CUDA when available)")


#: what a run writes into its output folder (:func:`georay.training.train.train`)
RUN_FILES = ("model.safetensors", "latest.json", "train_log.jsonl")


def check_out_dir(out_dir, config, init=None) -> None:
    """Refuse an output folder that is a file, or whose run files would overwrite the configuration or ``init``."""
    from georay.errors import BadInput
    from georay.io import refuse_overwrite

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder: give a folder for the checkpoints and the model")
    refuse_overwrite({f"--out {name}": str(out / name) for name in RUN_FILES},
                     {"--config": config, "init (in --config)": init})


def run(args, reporter) -> dict:
    from georay.training.train import TrainConfig, train

    cfg = TrainConfig.from_file(args.config)
    if args.out:
        cfg.out_dir = args.out
    check_out_dir(cfg.out_dir, args.config, cfg.init)
    if args.data:
        cfg.data = list(args.data)
    if args.steps:
        cfg.steps = args.steps
    if args.device:
        cfg.device = args.device
    return train(cfg, reporter, resume=args.resume)
