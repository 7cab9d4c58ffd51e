"""Speed and memory against S2P (issue 13): one run each, on one machine, with the same cores.

Two inputs, as issue 13 names them:

- the real Pleiades pair (1024 px, 0.5 m, two views: its common area);
- a synthetic three-view scene of 1000 × 1000 px with about 300 m of relief (tier L5, seed 9800:
  1 m GSD, multi-date views, the Erzurum region, heights 1679–1978 m), made here with
  ``make_scene`` (a held-out seed, never trained on).

GeoRay (``georay reconstruct``, the embedded default or ``--model``, in-process, windows
side by side on the cores) and S2P (its defaults, no
SRTM; installed by ``run_peers.py setup``) run one after another, never two at once, each with
``--cores`` cores (GeoRay: torch threads; S2P: ``max_processes``), their wall time, CPU time and
peak RSS of the process tree measured by ``measure.run_measured``. GeoRay then runs on the same
scene at twice the side (4× the area) for its peak memory, ``--repeat`` runs at each size, alternating,
and the ratio of the median peaks: a run's peak is the moment two windows' temporaries meet, and on the
1000² px scene one run's peak ranged 556–735 MB on this VM (BENCHMARKS.md). The target: GeoRay's wall
time at most half S2P's on both inputs, and 4× the area at most 1.2× the peak memory.

    .venv/bin/python benchmarks/peers/speed.py --out runs/speed [--cores 2] [--repeat 2] [--only pleiades synthetic memory] [--resume]

Writes ``speed.json`` and ``speed.md`` (the table) into ``--out``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from install import venv_python  # noqa: E402
from methods import Job  # noqa: E402
from run_peers import PLEIADES, PLEIADES_EPSG, PLEIADES_GSD_M, run_method  # noqa: E402

SCENE_TIER, SCENE_SEED, SCENE_SIDE, SCENE_VIEWS = "L5", 9800, 1000, 3


def synthetic_scene(folder: Path, side: int) -> tuple[list[Path], dict]:
    """The synthetic input (made once, then reused): its image paths and scene.json."""
    if not (folder / "scene.json").is_file():
        from georay.synth import make_scene

        print(f"making {SCENE_TIER} seed {SCENE_SEED}, {side} px, {SCENE_VIEWS} views in {folder}", flush=True)
        make_scene(SCENE_TIER, SCENE_SEED, side, SCENE_VIEWS, folder)
    scene = json.loads((folder / "scene.json").read_text())
    return [folder / v["image"] for v in scene["views"]], scene


def georay_log_facts(workdir: Path) -> dict:
    """Bracket, windows and device from GeoRay's JSON log (its ``result`` line)."""
    facts = {}
    for line in (workdir / "log.txt").read_text().splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if event.get("event") == "result":
            out = event.get("outputs", event)
            facts = {k: out.get(k) for k in ("bracket_m", "windows", "window_seconds_median", "device", "width",
                                             "height")}
    return facts


def run_input(name: str, images, resolution_m: float, epsg: int, out: Path, args, peers=("georay", "s2p"),
              repeat: int = 1) -> dict:
    """Each method ``repeat`` times, alternating (GeoRay, S2P, GeoRay, …: this machine's speed
    drifts by tens of per cent over minutes, and alternation puts both methods in the same drift);
    each method's record is its run of median wall time, with every run's wall time in ``walls_s``."""
    runs: dict[str, list] = {m: [] for m in peers}
    for i in range(repeat):
        for method in peers:
            folder = method if i == 0 else f"{method}_{i + 1}"
            job = Job(images=images, resolution_m=resolution_m, epsg=epsg, workdir=out / name / folder,
                      cores=args.cores, timeout_s=args.timeout_s, model=args.model)
            rec = run_method(method, job, args.resume)
            if method == "georay":
                rec["facts"] = georay_log_facts(job.workdir)
            runs[method].append(rec)
    rows = {}
    for method, recs in runs.items():
        ok = sorted((r for r in recs if r.get("dsm")), key=lambda r: r["wall_s"]) or recs
        rows[method] = {**ok[(len(ok) - 1) // 2], "walls_s": [r["wall_s"] for r in recs]}
    return rows


def _median_peak(recs: list[dict], key: str):
    """The median of ``key`` (a peak RSS) over the runs ``recs`` (None where no run has one)."""
    import statistics

    peaks = [r[key] for r in recs if r.get(key)]
    return round(statistics.median(peaks), 1) if peaks else None


def memory_part(images, scene, out: Path, args) -> tuple[dict, dict]:
    """GeoRay on the scene and on one of twice its side, ``args.repeat`` times each, alternating.

    Returns:
        (the 4×-area input's table row: its run of median peak, with every run's wall time; the
        ``memory`` record: each run's peaks, the median peaks and their ratio).
    """
    big = 2 * SCENE_SIDE
    images4, scene4 = synthetic_scene(out / "scenes" / f"{SCENE_TIER}_{big}", big)
    runs: dict[int, list] = {SCENE_SIDE: [], big: []}
    for i in range(args.repeat):  # alternating sizes: both in the same drift of the machine
        for side, imgs, sc in ((SCENE_SIDE, images, scene), (big, images4, scene4)):
            folder = f"{SCENE_TIER}_{side}" + ("" if i == 0 else f"_mem{i + 1}")
            runs[side].append(run_input(folder, imgs, sc["gsd_m"], sc["utm_epsg"], out, args,
                                        peers=("georay",))["georay"])
    small, large = runs[SCENE_SIDE], runs[big]
    middle = sorted(large, key=lambda r: r.get("peak_tree_rss_mb") or 0)[(len(large) - 1) // 2]
    peak = [_median_peak(r, "peak_tree_rss_mb") for r in (small, large)]
    process = [_median_peak(r, "peak_rss_mb") for r in (small, large)]
    memory = {"side_px": [SCENE_SIDE, big], "runs": args.repeat,
              "peaks_tree_mb": [[r.get("peak_tree_rss_mb") for r in recs] for recs in (small, large)],
              "peak_mb": peak, "ratio": _ratio(peak[1], peak[0]),
              "peak_process_mb": process, "process_ratio": _ratio(process[1], process[0])}
    return {**middle, "walls_s": [r["wall_s"] for r in large]}, memory


def _ratio(a, b):
    return None if not a or not b else round(a / b, 3)


def markdown(res: dict) -> str:
    lines = [f"{res['date']}, {res['machine']}, {res['cores']} core(s) each, one method at a time.", "",
             "| input | method | wall s (middle run; of two, the faster) | every run's wall s | CPU s "
             "| peak RSS MB (tree) | largest process MB | GeoRay / S2P wall | note |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, rows in res["inputs"].items():
        g = rows.get("georay", {})
        for method, rec in rows.items():
            note = rec.get("failure", "")
            if method == "georay" and rec.get("facts"):
                f = rec["facts"]
                lo, hi = f.get("bracket_m") or (None, None)
                note = (f"{f.get('windows')} windows, bracket {hi - lo:.0f} m" if lo is not None else "") + note
            ratio = _ratio(g.get("wall_s"), rec.get("wall_s")) if method == "s2p" and rec.get("dsm") else None
            walls = ", ".join(str(w) for w in rec.get("walls_s", [rec.get("wall_s")]))
            lines.append(f"| {name} | {method} | {rec.get('wall_s')} | {walls} | {rec.get('cpu_s')} | "
                         f"{rec.get('peak_tree_rss_mb')} | {rec.get('peak_rss_mb')} | {'' if ratio is None else ratio} "
                         f"| {note} |")
    m = res.get("memory")
    if m:
        runs = m.get("peaks_tree_mb")
        each = (f" (each run: {', '.join(map(str, runs[1]))} / {', '.join(map(str, runs[0]))} MB)" if runs else "")
        lines += ["", f"GeoRay peak RSS (tree, the median of {m.get('runs', 1)} run(s) at each size) at "
                      f"{m['side_px'][1]}² px / {m['side_px'][0]}² px (4× the area): "
                      f"{m['peak_mb'][1]} / {m['peak_mb'][0]} MB = **{m['ratio']}** (target ≤ 1.2){each}; the largest "
                      f"single process: {m['peak_process_mb'][1]} / {m['peak_process_mb'][0]} MB = "
                      f"{m['process_ratio']}."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1, help="cores each method may use (default: all)")
    ap.add_argument("--timeout-s", type=float, default=3600.0, help="wall-clock limit per method run")
    ap.add_argument("--resume", action="store_true", help="reuse a method's result.json where it exists")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each method per input, alternating (median)")
    ap.add_argument("--only", choices=("pleiades", "synthetic", "memory"), nargs="+",
                    default=["pleiades", "synthetic", "memory"], help="which parts to run (default: all)")
    ap.add_argument("--model", help="GeoRay's model file (default: the embedded one)")
    args = ap.parse_args(argv)
    if not venv_python("s2p").is_file():
        sys.exit(f"S2P is not installed ({venv_python('s2p')} is missing): run "
                 "benchmarks/peers/run_peers.py setup --peers s2p first")
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    res = {"date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
           "cores": args.cores, "repeat": args.repeat, "inputs": {}}
    if "pleiades" in args.only:
        res["inputs"]["Pleiades pair"] = run_input("pleiades", [PLEIADES / "img_01.tif", PLEIADES / "img_02.tif"],
                                                   PLEIADES_GSD_M, PLEIADES_EPSG, out, args, repeat=args.repeat)
    name = f"synthetic {SCENE_TIER} {SCENE_SIDE}² px, {SCENE_VIEWS} views"
    if {"synthetic", "memory"} & set(args.only):  # the scene is made only when a part runs on it
        images, scene = synthetic_scene(out / "scenes" / f"{SCENE_TIER}_{SCENE_SIDE}", SCENE_SIDE)
    if "synthetic" in args.only:
        res["inputs"][name] = run_input(f"{SCENE_TIER}_{SCENE_SIDE}", images, scene["gsd_m"], scene["utm_epsg"], out,
                                        args, repeat=args.repeat)
    if "memory" in args.only:
        row, res["memory"] = memory_part(images, scene, out, args)
        res["inputs"][f"synthetic {SCENE_TIER} {2 * SCENE_SIDE}² px (4× the area), {SCENE_VIEWS} views"] = {
            "georay": row}
    (out / "speed.json").write_text(json.dumps(res, indent=1))
    md = markdown(res)
    (out / "speed.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
