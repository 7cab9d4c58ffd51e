"""``georay synth-dataset``: many synthetic tiles in parallel, one folder each (DIR/<tier>_<seed>/)."""

from __future__ import annotations

NAME = "synth-dataset"
HELP = "make many synthetic tiles in parallel processes (DIR/<tier>_<seed>/ each, progress merged)"


def add_arguments(p):
    p.add_argument("--tier", required=True, help="L1 … L5 (see georay.synth.tiers)")
    p.add_argument("--seeds", required=True, help="inclusive seed range A-B (or one seed); the high seeds (from "
                   "HELD_OUT_SEED of georay.synth.tiers) are held out")
    p.add_argument("--out", required=True, help="output folder; each tile goes to OUT/<tier>_<seed>/")
    p.add_argument("--size", default="512", help="image width and height in pixels (default 512)")
    p.add_argument("--views", default="3", help="views per tile (default 3)")
    p.add_argument("--workers", default=None, help="parallel processes (default: CPU count, at most 8)")


class _QueueProgress:
    """Progress of one tile in a worker, sent to the parent as (seed, fraction)."""

    def __init__(self, queue, seed):
        self.queue, self.seed = queue, seed

    def progress(self, fraction, stage=""):
        self.queue.put((self.seed, float(fraction)))


def _make_tile(tier, seed, size, views, out_dir, queue):
    from georay.synth import make_scene

    progress = _QueueProgress(queue, seed) if queue is not None else None
    scene = make_scene(tier, seed, size, views, out_dir, progress=progress)
    return seed, scene["pairs"][0]["convergence_deg"] if scene["pairs"] else None


def run(args, reporter):
    import multiprocessing as mp
    import os
    import queue as queue_mod
    import time
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from pathlib import Path

    from georay.commands.synth import check_scene_folder, parse_int
    from georay.errors import BadInput
    from georay.synth.scene import check_inputs
    from georay.synth.tiers import HELD_OUT_SEED, seed_range

    seeds = seed_range(args.seeds)
    size, views = parse_int(args.size, "--size"), parse_int(args.views, "--views")
    tier = check_inputs(args.tier, seeds[0], size, views)[0].name  # fail here, not in every worker
    workers = parse_int(args.workers, "--workers") if args.workers is not None else min(os.cpu_count() or 1, 8)
    if workers < 1:
        raise BadInput(f"--workers {workers}: need at least 1")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} is a file, not a folder: give a new or existing folder for the tiles")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise BadInput(f"--out {out}: the folder is not writable; choose another one")
    dirs = {s: out / f"{tier}_{s}" for s in seeds}
    for tile_dir in dirs.values():
        check_scene_folder(tile_dir, "--out tile folder")
    t0 = time.monotonic()
    done: dict[int, float] = {}
    reporter.progress(0.0, f"{len(seeds)} tiles")
    if workers == 1 or len(seeds) == 1:
        for k, s in enumerate(seeds):
            sub = reporter.stage(k / len(seeds), (k + 1) / len(seeds))
            from georay.synth import make_scene

            make_scene(tier, s, size, views, dirs[s], progress=sub)
    else:
        # workers start fresh (spawn) with single-threaded BLAS: N processes use N cores
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        ctx = mp.get_context("spawn")
        with ctx.Manager() as manager:
            q = manager.Queue()
            with ProcessPoolExecutor(max_workers=min(workers, len(seeds)), mp_context=ctx) as pool:
                pending = {pool.submit(_make_tile, tier, s, size, views, str(dirs[s]), q) for s in seeds}
                partial: dict[int, float] = {}
                last = -1.0
                try:
                    while pending:
                        finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                        for f in finished:
                            seed, _ = f.result()  # re-raises a worker's BadInput / error here
                            done[seed] = 1.0
                        while True:
                            try:
                                seed, frac = q.get_nowait()
                            except queue_mod.Empty:
                                break
                            partial[seed] = frac
                        total = sum(done.get(s, partial.get(s, 0.0)) for s in seeds) / len(seeds)
                        if total - last >= 1e-3:  # one line per visible step, not per poll
                            reporter.progress(total, f"{len(done)}/{len(seeds)} tiles")
                            last = total
                except BaseException:
                    for f in pending:
                        f.cancel()
                    raise
    reporter.progress(1.0, "done")
    return {"out": str(out), "tier": tier, "n_tiles": len(seeds), "tiles": [str(dirs[s]) for s in seeds],
            "seconds": round(time.monotonic() - t0, 2),
            "held_out": sum(1 for s in seeds if s >= HELD_OUT_SEED)}
