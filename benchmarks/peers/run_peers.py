"""Peers side by side: S2P and CARS next to GeoRay on the same inputs, scored by ``georay score``.

    .venv/bin/python benchmarks/peers/run_peers.py setup
    .venv/bin/python benchmarks/peers/run_peers.py run --tier L1 --seeds 9000-9002 --size 512 --out DIR
    .venv/bin/python benchmarks/peers/run_peers.py run --pleiades --out DIR
    .venv/bin/python benchmarks/peers/run_peers.py render --out DIR

``setup`` installs both peers, each into its own venv under .peers/ (idempotent; see install.py).
``run`` on synthetic tiles makes them with ``georay synth-dataset``, runs GeoRay, S2P and CARS on
every tile one after another (never two at once), puts each DSM onto one grid and scores it against
the tile's truth DSM cut to the area every view sees (the project's evaluation region, so coverage
has one denominator for all), and scores GeoRay and each peer again on the cells both cover. Wall
time, CPU time, the machine's load and peak RSS are recorded for each run (measure.py). ``run --pleiades`` does the same on the
real Pleiades pair, where there is no truth: GeoRay and CARS are compared with S2P (GeoRay − S2P
median, NMAD, and the share of S2P's valid cells GeoRay covers), with this run's S2P and with the
S2P DSM shipped with the data. DIR gets ``peers.json`` (every figure, the configs, the failures) and
``peers.md`` (the tables; on synthetic tiles also GeoRay − peer paired over tiles on the common cells,
with tile-bootstrap intervals); ``render`` writes ``peers.md`` again from ``peers.json``. A method that fails is recorded with its message, never given a number.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from install import ROOT, setup  # noqa: E402
from methods import METHODS, Job  # noqa: E402
from scoring import GEORAY, evaluation_frame, georay_score, mask_to_common, onto_grid  # noqa: E402

PLEIADES = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"
PLEIADES_EPSG = 32740  # UTM 40S, as the shipped S2P DSM
PLEIADES_GSD_M = 0.5
PEERS = ("s2p", "cars")


def parse_seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def run_method(name: str, job: Job, resume: bool) -> dict:
    """Run one method (or reuse its result.json with --resume) and return its record."""
    record_path = job.workdir / "result.json"
    if resume and record_path.is_file():
        return json.loads(record_path.read_text())
    print(f"  {name}: running in {job.workdir}", flush=True)
    rec = METHODS[name](job)
    rec["method"] = name
    if rec["dsm"] is None:
        why = "timed out" if rec["timed_out"] else f"exit {rec['returncode']}"
        if rec["returncode"] == 0:
            why = "no DSM written"
        rec["failure"] = f"{why}: {rec['tail'].splitlines()[-1] if rec['tail'] else ''}".strip()
    print(f"  {name}: {rec.get('failure', 'ok')}, {rec['wall_s']} s, "
          f"peak RSS {rec['peak_tree_rss_mb']} MB (tree) / {rec['peak_rss_mb']} MB (one process)", flush=True)
    record_path.write_text(json.dumps(rec, indent=1))
    return rec


def score_on(rec: dict, reference: Path, workdir: Path, tag: str) -> dict:
    """Put a method's DSM onto the reference's grid and score it there (see scoring.py)."""
    if rec.get("dsm") is None:
        return {"error": rec.get("failure", "no DSM")}
    on_grid, exact = onto_grid(Path(rec["dsm"]), reference, workdir / f"dsm_{tag}.tif")
    score = georay_score(on_grid, reference, workdir / f"score_{tag}.json")
    return {**score, "dsm_on_grid": str(on_grid), "exact_copy": exact}


def common_scores(georay: dict, peer: dict, reference: Path, workdir: Path) -> dict:
    """GeoRay and a peer, on the reference's grid, scored on the cells both cover."""
    if "dsm_on_grid" not in georay or "dsm_on_grid" not in peer:
        return {"error": "a DSM is missing"}
    name = peer["method"]
    pair = workdir / f"common_georay_{name}"
    pair.mkdir(parents=True, exist_ok=True)
    g, p = mask_to_common(Path(georay["dsm_on_grid"]), Path(peer["dsm_on_grid"]), pair / "georay.tif",
                          pair / f"{name}.tif")
    return {"georay": georay_score(g, reference, pair / "score_georay.json"),
            name: georay_score(p, reference, pair / f"score_{name}.json")}


def run_synthetic(args) -> dict:
    out = Path(args.out).resolve()
    tiles_dir = out / "tiles"
    seeds = parse_seeds(args.seeds)
    missing = [s for s in seeds if not (tiles_dir / f"{args.tier}_{s}" / "scene.json").is_file()]
    if missing:
        subprocess.run([*GEORAY, "synth-dataset", "--progress", "quiet", "--tier", args.tier, "--seeds",
                        f"{min(missing)}-{max(missing)}", "--size", str(args.size), "--out", str(tiles_dir),
                        "--workers", str(args.cores)], check=True)
    tiles = []
    for seed in seeds:
        name = f"{args.tier}_{seed}"
        tile, work = tiles_dir / name, out / "runs" / name
        scene = json.loads((tile / "scene.json").read_text())
        images = [tile / v["image"] for v in scene["views"]]
        work.mkdir(parents=True, exist_ok=True)
        frame = evaluation_frame(tile, work / "truth_every_view_sees.tif")
        print(f"{name}: {len(images)} views, {args.size} px", flush=True)
        runs, scores = {}, {}
        for method in ("georay", *args.peers):
            job = Job(images=images, resolution_m=scene["gsd_m"], epsg=scene["utm_epsg"],
                      workdir=work / method, cores=args.cores, timeout_s=args.timeout_s,
                      cars_resolutions=args.cars_resolutions)
            runs[method] = run_method(method, job, args.resume)
            scores[method] = score_on(runs[method], frame, job.workdir, "truth")
            runs[method]["method"] = method
            if "dsm_on_grid" in scores[method]:
                runs[method]["dsm_on_grid"] = scores[method]["dsm_on_grid"]
        common = {p: common_scores(runs["georay"], runs[p], frame, work) for p in args.peers}
        tiles.append({"tile": name, "seed": seed, "views": len(images), "size_px": args.size,
                      "reference": str(frame), "runs": runs, "scores": scores, "common": common})
    return {"kind": "synthetic", "tier": args.tier, "seeds": seeds, "size_px": args.size, "tiles": tiles}


def run_pleiades(args) -> dict:
    out = Path(args.out).resolve()
    images = [PLEIADES / "img_01.tif", PLEIADES / "img_02.tif"]
    shipped = PLEIADES / "s2p_dsm.tif"
    runs = {}
    for method in ("georay", *args.peers):
        job = Job(images=images, resolution_m=PLEIADES_GSD_M, epsg=PLEIADES_EPSG,
                  workdir=out / "runs" / "pleiades" / method, cores=args.cores, timeout_s=args.timeout_s,
                  cars_initial_elevation_m=args.cars_initial_elevation_m, cars_resolutions=args.cars_resolutions)
        runs[method] = run_method(method, job, args.resume)
    work = out / "runs" / "pleiades"
    references = {"shipped S2P DSM": shipped}
    if runs.get("s2p", {}).get("dsm"):
        references["this run's S2P"] = Path(runs["s2p"]["dsm"])
    comparisons = []
    for ref_name, ref in references.items():
        tag = "vs_shipped_s2p" if ref is shipped else "vs_run_s2p"
        for method, rec in runs.items():
            if ref_name == "this run's S2P" and method == "s2p":
                continue
            comparisons.append({"method": method, "reference": ref_name,
                                "score": score_on(rec, ref, work / method, tag)})
    return {"kind": "pleiades", "images": [str(p) for p in images], "runs": runs, "comparisons": comparisons}


# ---------------------------------------------------------------- reports

def _f(x, nd=2):
    return "–" if x is None else f"{x:.{nd}f}"


def _err_cells(s: dict) -> list[str]:
    if "error" in s:
        return [f"failed: {s['error']}", "", "", ""]
    return [_f(s["abs_mae_m"]), _f(s["aln_mae_m"]), _f(s["aln_rmse_m"]), _f(s["coverage_pct"], 1)]


def _mem(rec: dict) -> list[str]:
    load = rec.get("load_1min")
    return [_f(rec["wall_s"], 1), _f(rec.get("cpu_s"), 1), "–" if load is None else f"{load[0]:.1f}→{load[1]:.1f}",
            f"{rec['peak_tree_rss_mb']:.0f} / {rec['peak_rss_mb']:.0f}"]


def _mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


PAIRED_METRICS = ("abs_mae_m", "aln_mae_m", "aln_rmse_m")


def paired_on_common(res: dict) -> dict:
    """Per peer: GeoRay − peer per tile on the cells both cover, its mean and 95 % tile-bootstrap interval.

    Returns:
        peer → ``tiles`` (both produced a DSM) and, per metric of :data:`PAIRED_METRICS`, ``mean``,
        ``low``, ``high`` (m) and ``georay_lower`` (tiles where GeoRay's figure is the lower).
    """
    from georay.evaluation.summary import bootstrap_mean

    out = {}
    for p in res["peers"]:
        both = [t["common"][p] for t in res["tiles"]
                if "error" not in t["common"][p] and "error" not in t["common"][p]["georay"]
                and "error" not in t["common"][p][p]]
        row = {"tiles": len(both)}
        for k in PAIRED_METRICS:
            d = [c["georay"][k] - c[p][k] for c in both]
            mean, (low, high) = bootstrap_mean(d)
            row[k] = {"mean": mean, "low": low, "high": high, "georay_lower": sum(v < 0 for v in d)}
        out[p] = row
    return out


def synthetic_markdown(res: dict) -> str:
    methods = ["georay", *res["peers"]]
    lines = [f"Tier {res['tier']}, seeds {res['seeds'][0]}–{res['seeds'][-1]}, {res['size_px']} px, "
             f"{res['cores']} core(s) per method, methods run one at a time; load = the machine's 1-minute load "
             "average before→after the run (it is shared).", "",
             "Each method on its own cells, scored against the truth DSM cut to the area every view sees "
             "(the project's evaluation region; coverage = % of its cells, the same for every method):",
             "", "| tile | method | Abs. MAE m | Aln. MAE m | Aln. RMSE m | coverage % | wall s | CPU s | load | "
             "peak RSS MB (tree / one process) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for t in res["tiles"]:
        for m in methods:
            lines.append("| " + " | ".join([t["tile"], m, *_err_cells(t["scores"][m]), *_mem(t["runs"][m])]) + " |")
    lines += ["", "Means over the tiles where the method produced a DSM (n = such tiles; wall time and memory over the same tiles):", "",
              "| method | n | Abs. MAE m | Aln. MAE m | Aln. RMSE m | coverage % | wall s | CPU s | peak RSS MB (tree) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        ok = [t for t in res["tiles"] if "error" not in t["scores"][m]]
        row = [m, f"{len(ok)}/{len(res['tiles'])}"]
        row += [_f(_mean([t["scores"][m][k] for t in ok])) for k in ("abs_mae_m", "aln_mae_m", "aln_rmse_m")]
        row += [_f(_mean([t["scores"][m]["coverage_pct"] for t in ok]), 1),
                _f(_mean([t["runs"][m]["wall_s"] for t in ok]), 1),
                _f(_mean([t["runs"][m].get("cpu_s") for t in ok]), 1),
                _f(_mean([t["runs"][m]["peak_tree_rss_mb"] for t in ok]), 0)]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "On the cells both GeoRay and the peer cover (each DSM emptied where the other is empty):", "",
              "| tile | pair | method | Abs. MAE m | Aln. MAE m | Aln. RMSE m | coverage % |", "|---|---|---|---|---|---|---|"]
    for t in res["tiles"]:
        for p in res["peers"]:
            c = t["common"][p]
            for m in ("georay", p):
                cells = [f"failed: {c['error']}", "", "", ""] if "error" in c else _err_cells(c[m])
                lines.append("| " + " | ".join([t["tile"], f"georay ∩ {p}", m, *cells]) + " |")
    lines += ["", "Means on common cells (tiles where both produced a DSM):", "",
              "| pair | method | n | Abs. MAE m | Aln. MAE m | Aln. RMSE m | coverage % |", "|---|---|---|---|---|---|---|"]
    for p in res["peers"]:
        ok = [t for t in res["tiles"] if "error" not in t["common"][p]]
        for m in ("georay", p):
            good = [t["common"][p][m] for t in ok if "error" not in t["common"][p][m]]
            row = [f"georay ∩ {p}", m, f"{len(good)}/{len(res['tiles'])}"]
            row += [_f(_mean([s[k] for s in good])) for k in ("abs_mae_m", "aln_mae_m", "aln_rmse_m")]
            row.append(_f(_mean([s["coverage_pct"] for s in good]), 1))
            lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Paired over tiles, GeoRay − peer on the cells both cover (mean, 95 % tile-bootstrap interval; "
              "negative: GeoRay lower; wins: tiles where GeoRay is lower):", "",
              "| pair | tiles | Abs. MAE m | Aln. MAE m | Aln. RMSE m | GeoRay's wins (Abs. / Aln. MAE / Aln. RMSE) |",
              "|---|---|---|---|---|---|"]
    for p, row in paired_on_common(res).items():
        cells = [f"{_f(row[k]['mean'])} [{_f(row[k]['low'])}, {_f(row[k]['high'])}]" for k in PAIRED_METRICS]
        wins = " / ".join(str(row[k]["georay_lower"]) for k in PAIRED_METRICS)
        lines.append(f"| georay − {p} | {row['tiles']} | {' | '.join(cells)} | {wins} |")
    failures = [(t["tile"], m, t["runs"][m]["failure"]) for t in res["tiles"] for m in methods
                if "failure" in t["runs"][m]]
    if failures:
        lines += ["", "Failures:", ""] + [f"- {tile} {m}: `{msg}`" for tile, m, msg in failures]
    return "\n".join(lines) + "\n"


def pleiades_markdown(res: dict) -> str:
    lines = [f"Pleiades pair (Réunion, 2 views, 0.5 m), {res['cores']} core(s) per method, one at a time.", "",
             "| method | status | wall s | CPU s | load | peak RSS MB (tree / one process) |", "|---|---|---|---|---|---|"]
    for m, rec in res["runs"].items():
        lines.append("| " + " | ".join([m, rec.get("failure", "ok"), *_mem(rec)]) + " |")
    lines += ["", "Against S2P (no truth: S2P is another method, not a reference): method − S2P on the cells S2P "
              "has; coverage = % of S2P's valid cells the method has.", "",
              "| method | S2P DSM | median m | NMAD m | coverage % | Aln. MAE m | z shift of the alignment m |",
              "|---|---|---|---|---|---|---|"]
    for c in res["comparisons"]:
        s = c["score"]
        cells = [f"failed: {s['error']}", "", "", "", ""] if "error" in s else [
            _f(s["abs_median_m"]), _f(s["abs_nmad_m"]), _f(s["coverage_pct"], 1), _f(s["aln_mae_m"]),
            _f(s["shift_m"]["up"]) if s["reg"] else "alignment refused"]
        lines.append("| " + " | ".join([c["method"], c["reference"], *cells]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    st = sub.add_parser("setup", help="install S2P and CARS into .peers/<name>-venv (idempotent)")
    st.add_argument("--peers", nargs="+", default=list(PEERS), choices=PEERS)
    rn = sub.add_parser("run", help="run GeoRay and the peers side by side and score them")
    where = rn.add_mutually_exclusive_group(required=True)
    where.add_argument("--tier", help="synthetic tier (L1, L2, L3)")
    where.add_argument("--pleiades", action="store_true", help="the real Pleiades pair in shared/data")
    rn.add_argument("--seeds", default="9000-9002", help="inclusive seed range A-B (synthetic)")
    rn.add_argument("--size", type=int, default=512, help="tile side in pixels (synthetic)")
    rn.add_argument("--out", required=True, help="output folder")
    rn.add_argument("--peers", nargs="+", default=list(PEERS), choices=PEERS)
    rn.add_argument("--cores", type=int, default=1, help="cores each method may use (default 1)")
    rn.add_argument("--timeout-s", type=float, default=3600.0, help="wall-clock limit per method run")
    rn.add_argument("--cars-initial-elevation-m", type=float, default=None,
                    help="Pleiades: CARS's flat initial elevation (default: the RPC HEIGHT_OFF)")
    rn.add_argument("--cars-resolutions", type=int, nargs="+", default=None,
                    help="CARS's epipolar resolutions, coarse to fine (default: its own, 4 then 1)")
    rn.add_argument("--resume", action="store_true",
                    help="reuse method runs already in --out (made with the same options)")
    rd = sub.add_parser("render", help="write peers.md again from an output folder's peers.json (no run)")
    rd.add_argument("--out", required=True, help="output folder of an earlier run")
    args = ap.parse_args(argv)

    if args.command == "render":
        res = json.loads((Path(args.out) / "peers.json").read_text())
        md = pleiades_markdown(res) if res.get("kind") == "pleiades" else synthetic_markdown(res)
        (Path(args.out) / "peers.md").write_text(md)
        print(md)
        return

    if args.command == "setup":
        setup(tuple(args.peers))
        return
    res = run_pleiades(args) if args.pleiades else run_synthetic(args)
    res.update(date=datetime.date.today().isoformat(), peers=list(args.peers), cores=args.cores,
               machine=f"{platform.machine()}, {os.cpu_count()} cores", command=" ".join(sys.argv))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "peers.json").write_text(json.dumps(res, indent=1, default=str))
    md = pleiades_markdown(res) if args.pleiades else synthetic_markdown(res)
    (out / "peers.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
