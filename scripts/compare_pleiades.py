"""The real Pleiades pair: reconstruct it and compare the DSM with the S2P DSM shipped beside it.

S2P's DSM is another pipeline's result, not ground truth: the comparison is agreement between
peers. Prints and writes (JSON) the median |Δ| over the pixels both have, the median signed Δ
(a datum difference) and the median |Δ − median Δ| (the relief difference once that is
removed), each DSM's coverage, and renders both DSMs side by side with their difference (PNG).

    .venv/bin/python scripts/compare_pleiades.py --out runs/pleiades [--dsm DSM.tif] [--model M]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAIR = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"


def render(arrays: dict, stats: dict, png) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource

    lo, hi = np.nanpercentile(np.concatenate([arrays["ours"].ravel(), arrays["other"].ravel()]), [2, 98])
    ls = LightSource(azdeg=315, altdeg=45)
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.4), constrained_layout=True)
    titles = {"ours": f"GeoRay (embedded default): {stats['dsm_valid_pct_of_its_grid']:.1f} % of its grid valid",
              "other": f"S2P: {stats['other_valid_pct_of_its_raster']:.1f} % of its raster valid (on GeoRay's grid)"}
    for ax, key in ((axes[0], "ours"), (axes[1], "other")):
        z = arrays[key]
        filled = np.where(np.isfinite(z), z, lo)
        shade = ls.hillshade(filled, vert_exag=1.0, dx=0.5, dy=0.5)
        rgb = plt.cm.terrain((np.clip(filled, lo, hi) - lo) / (hi - lo))[..., :3] * (0.45 + 0.55 * shade[..., None])
        rgb[~np.isfinite(z)] = 1.0
        ax.imshow(rgb)
        ax.set_title(titles[key])
        ax.axis("off")
    im = axes[2].imshow(arrays["diff"], cmap="RdBu_r", vmin=-5, vmax=5)
    axes[2].set_title(f"GeoRay − S2P − median ({stats['median_diff_m']:+.2f} m); "
                      f"median |·| {stats['median_abs_diff_after_datum_m']:.2f} m")
    axes[2].axis("off")
    fig.colorbar(im, ax=axes[2], shrink=0.8, label="m")
    sm = plt.cm.ScalarMappable(cmap="terrain", norm=plt.Normalize(lo, hi))
    fig.colorbar(sm, ax=axes[:2], shrink=0.8, label="height above the WGS84 ellipsoid, m")
    fig.savefig(png, dpi=80)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "runs" / "pleiades"))
    ap.add_argument("--dsm", help="a GeoRay DSM of the pair already made (default: reconstruct it)")
    ap.add_argument("--model", help="model file (default: the embedded one)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dsm = Path(args.dsm) if args.dsm else out / "pleiades_dsm.tif"
    if not args.dsm:
        cmd = [sys.executable, "-m", "georay", "reconstruct", "--images", str(PAIR / "img_01.tif"),
               str(PAIR / "img_02.tif"), "--out-dsm", str(dsm), "--out-sigma", str(out / "pleiades_sigma.tif"),
               "--progress", "quiet"] + (["--model", args.model] if args.model else [])
        subprocess.run(cmd, check=True)
    from georay.evaluation.protocol import agreement

    stats, arrays = agreement(dsm, PAIR / "s2p_dsm.tif")
    render(arrays, stats, out / "pleiades_vs_s2p.png")
    (out / "pleiades_vs_s2p.json").write_text(json.dumps(stats, indent=1))
    for k, v in stats.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    print(f"figure: {out / 'pleiades_vs_s2p.png'}")


if __name__ == "__main__":
    main()
