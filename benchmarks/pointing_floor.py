"""What the delivered RPCs alone cost at k = 0: a perfect reconstruction through them, scored on each tile.

SatGauge-synth delivers every view's RPC with a pointing bias (``scene.json``: ``bias``, a common
part and a per-view part, and ``rpc_unbiased``, the true camera). The images are rendered through
the true cameras, so even a method that matched every pixel exactly would put each ground point
where the *delivered* rays meet: the reference view's delivered ray through the pixel that sees it,
at the height where the source views' delivered rays agree along their epipolar lines (the across-
epipolar part of their bias is what a relative pointing correction removes). To first order that
is one displacement (ΔE, ΔN, Δh) per tile, from the views' Jacobians at the tile centre (the RPCs' own):

    J₀ ΔX = −b₀ (the reference ray), then the height along it minimising Σᵢ ((Jᵢ ΔX + bᵢ)·eᵢ)²,

eᵢ the direction of source i's epipolar line, bᵢ its bias (px). The perfect DSM is then the truth
moved by (ΔE, ΔN) and raised by Δh plus the tile's datum offset, and ``georay score`` gives its
Abs. MAE at k = 0: the floor that no method keeping the delivered frame can go below.

    .venv/bin/python benchmarks/pointing_floor.py --tiles runs/eval_f_P1/tiles runs/eval_f_P2/tiles \\
        --tiers L1 L2 L3 L4 L5 --out runs/pointing_floor.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np


def delivered_displacement(scene: dict) -> np.ndarray:
    """(ΔE, ΔN, Δh) m: where a perfect match through the delivered RPCs puts the tile centre's point.

    Height in the RPC frame relative to the truth's plus the datum offset (the datum is added apart).
    The views' Jacobians are the RPCs' own (:meth:`georay.camera.rpc.RPCModel.ground_jacobian`, in
    degrees and metres), the displacement is taken to UTM by PROJ.
    """
    from georay.camera.geodesy import lonlat_to_utm
    from georay.camera.rpc import ImageBias, RPCModel

    c = scene["centre"]
    lon, lat, h = np.array([c["lon"]]), np.array([c["lat"]]), np.array([c["h_m"] + scene["datum_offset_m"]["total"]])
    jac, bias = [], []
    for v in scene["views"]:
        rpc = RPCModel.from_dict(v["rpc_unbiased"])
        qc, qr = rpc.project(lon, lat, h)
        bc, br = ImageBias.from_dict(v["bias"]["total"]).apply(qc[0], qr[0])
        jac.append(rpc.ground_jacobian(lon, lat, h)[0])  # [2, 3]: px per degree of lon, lat; px per m
        bias.append(np.array([bc - qc[0], br - qr[0]]))
    x0 = -np.linalg.lstsq(jac[0], bias[0], rcond=None)[0]  # a point of the reference's delivered ray
    ray = np.linalg.svd(jac[0])[2][-1]
    ray = ray / ray[2]  # the ray's direction, per metre of height
    num = den = 0.0
    for J, b in zip(jac[1:], bias[1:]):
        g = J @ ray  # the source's epipolar line: px per m along the reference ray
        rho = float(np.linalg.norm(g))
        num -= float((J @ x0 + b) @ (g / rho)) * rho
        den += rho * rho
    d_lon, d_lat, d_h = x0 + (num / den) * ray
    e0, n0 = lonlat_to_utm(lon, lat, scene["utm_epsg"])
    e1, n1 = lonlat_to_utm(lon + d_lon, lat + d_lat, scene["utm_epsg"])
    return np.array([float(e1[0] - e0[0]), float(n1[0] - n0[0]), float(d_h)])


def perfect_dsm(tile: Path, scene: dict) -> tuple[np.ndarray, dict, np.ndarray]:
    """The truth DSM as a perfect match through the delivered RPCs gives it: (DSM, profile, (ΔE, ΔN, Δh))."""
    import rasterio
    from scipy import ndimage

    d_e, d_n, d_h = delivered_displacement(scene)
    with rasterio.open(tile / "truth_dsm.tif") as ds:
        z = ds.read(1).astype(np.float64)
        profile, (res_x, res_y) = ds.profile, ds.res
    filled = np.where(np.isfinite(z), z, np.nanmedian(z))
    # DSM(E, N) = truth(E − ΔE, N − ΔN) + datum + Δh; rows run south
    moved = ndimage.shift(filled, (d_n / res_y, -d_e / res_x), order=1, mode="nearest")
    dsm = np.where(np.isfinite(z), moved + scene["datum_offset_m"]["total"] + d_h, np.nan).astype(np.float32)
    return dsm, profile, np.array([d_e, d_n, d_h])


def score_tile(tile: Path) -> dict:
    """The perfect DSM of one tile scored against its evaluation truth at k = 0."""
    import rasterio

    from georay.evaluation.protocol import synthetic_tile
    from georay.evaluation.score import headline, score_files

    scene = json.loads((tile / "scene.json").read_text())
    truth = synthetic_tile(tile, scene["tier"], scene["seed"], scene["size_px"][0])  # the area every view sees
    dsm, profile, shift = perfect_dsm(tile, scene)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "perfect_dsm.tif"
        with rasterio.open(path, "w", **profile) as ds:
            ds.write(dsm, 1)
        result, _, _ = score_files(path, truth, k=0)
    row = headline(result.metrics)
    return {"tile": tile.name, "shift_m": [round(float(v), 3) for v in shift],
            "datum_m": round(float(scene["datum_offset_m"]["total"]), 3),
            "abs_mae_m": row["abs_mae_m"], "aln_mae_m": row["aln_mae_m"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", nargs="+", required=True, help="folders holding <tier>_<seed> tile folders")
    ap.add_argument("--tiers", nargs="+", default=["L1", "L2", "L3", "L4", "L5"])
    ap.add_argument("--out", help="JSON of every tile's figures")
    args = ap.parse_args(argv)
    result = {}
    for tier in args.tiers:
        tiles = sorted(t for root in args.tiles for t in Path(root).glob(f"{tier}_*") if (t / "scene.json").is_file())
        rows = [score_tile(t) for t in tiles]
        if not rows:
            print(f"{tier}: no tile")
            continue
        moved = [float(np.hypot(*r["shift_m"][:2])) for r in rows]
        result[tier] = {"tiles": rows, "abs_mae_m": float(np.mean([r["abs_mae_m"] for r in rows])),
                        "aln_mae_m": float(np.mean([r["aln_mae_m"] for r in rows])),
                        "horizontal_shift_median_m": float(np.median(moved)),
                        "height_shift_median_abs_m": float(np.median([abs(r["shift_m"][2]) for r in rows]))}
        print(f"{tier}: {len(rows)} tiles, perfect match through the delivered RPCs: Abs. MAE "
              f"{result[tier]['abs_mae_m']:.2f} m (aligned {result[tier]['aln_mae_m']:.2f}); horizontal shift "
              f"median {result[tier]['horizontal_shift_median_m']:.2f} m, height shift median "
              f"|{result[tier]['height_shift_median_abs_m']:.2f}| m", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
