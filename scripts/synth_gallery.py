"""One PNG with L1/L2/L3 synthetic tiles beside the real Pleiades pair, for a photogrammetrist's eye.

Each row shows two views (same contrast stretch as the real images: 0.5-99.5 percentiles), the
truth DSM (elevation colours over a hillshade) and the truth-view height map of view 0; the last
row shows the Pleiades pair of ``../shared/data`` (central 512 × 512 px crops, 0.5 m, the same
ground scale as L1/L2) and the S2P DSM made from it.

    .venv/bin/python scripts/synth_gallery.py [--out demo-output/synth_gallery.png] [--size 512] [--seed 1]
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import rasterio  # noqa: E402
from matplotlib.colors import LightSource  # noqa: E402

from georay.synth import make_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAIR = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"


def _stretch(image: np.ndarray) -> np.ndarray:
    lo, hi = np.nanpercentile(image, [0.5, 99.5])
    return np.clip((image - lo) / max(hi - lo, 1e-9), 0, 1)


def _read(path, masked=True) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with rasterio.open(path) as ds:
            a = ds.read(1, masked=masked).astype(float)
    return a.filled(np.nan) if masked else a


def _centre_crop(a: np.ndarray, n: int) -> np.ndarray:
    i0, j0 = max(0, (a.shape[0] - n) // 2), max(0, (a.shape[1] - n) // 2)
    return a[i0:i0 + n, j0:j0 + n]


def _dsm_rgb(z: np.ndarray, cell_m: float) -> np.ndarray:
    filled = np.where(np.isfinite(z), z, np.nanmedian(z))
    ls = LightSource(azdeg=315, altdeg=45)
    lo, hi = np.nanpercentile(z, [1, 99])
    rgb = ls.shade(filled, cmap=plt.get_cmap("terrain"), vmin=lo, vmax=hi, blend_mode="soft",
                   vert_exag=1.0, dx=cell_m, dy=cell_m)
    rgb[~np.isfinite(z)] = 1.0
    return rgb


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "demo-output" / "synth_gallery.png"))
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tiles", default=None, help="keep the tiles in this folder (default: a temporary one)")
    args = ap.parse_args()
    work = Path(args.tiles) if args.tiles else Path(tempfile.mkdtemp(prefix="georay-gallery-"))
    rows = []
    for tier in ("L1", "L2", "L3"):
        out = work / f"{tier}_{args.seed}"
        scene = make_scene(tier, args.seed, args.size, 3, out)
        v = scene["views"]
        pair = scene["pairs"][0]
        title = (f"{tier} {scene['region']} ({scene['gsd_m']} m GSD) — convergence {pair['convergence_deg']:.0f}°, "
                 f"ρ {pair['disparity_rate_px_per_m']:.2f} px/m")
        rows.append((title, [
            (_read(out / "view_0.tif", masked=False), f"view 0: off-nadir {v[0]['off_nadir_deg']:.0f}°"),
            (_read(out / "view_1.tif", masked=False), f"view 1: off-nadir {v[1]['off_nadir_deg']:.0f}°"),
            (_dsm_rgb(_read(out / "truth_dsm.tif"), scene["gsd_m"]),
             f"truth DSM {scene['height_range_m']['min']:.0f}–{scene['height_range_m']['max']:.0f} m"),
            (_read(out / "truth_view_0.tif"), "truth view 0 (first-hit height)"),
        ]))
    if PAIR.is_dir():
        z = _read(PAIR / "s2p_dsm.tif")
        rows.append(("real: Pleiades 1B pair, Réunion (0.5 m), central 512 px crops; S2P DSM", [
            (_centre_crop(_read(PAIR / "img_01.tif", masked=False), 512), "img_01"),
            (_centre_crop(_read(PAIR / "img_02.tif", masked=False), 512), "img_02"),
            (_dsm_rgb(z, 0.5), f"S2P DSM {np.nanmin(z):.0f}–{np.nanmax(z):.0f} m"),
            (None, ""),
        ]))
    fig, axes = plt.subplots(len(rows), 4, figsize=(20, 5.6 * len(rows)))
    for r, (title, panels) in enumerate(rows):
        for c, (data, label) in enumerate(panels):
            ax = axes[r, c]
            ax.axis("off")
            if data is None:
                continue
            if data.ndim == 3:
                ax.imshow(data, interpolation="nearest")
            elif c == 3:
                ax.imshow(data, cmap="terrain", interpolation="nearest")
            else:
                ax.imshow(_stretch(data), cmap="gray", interpolation="nearest")
            ax.set_title(f"{title}\n{label}" if c == 0 else label, fontsize=12, loc="left" if c == 0 else "center")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.97, bottom=0.01, wspace=0.03, hspace=0.15)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=60)
    print(f"wrote {args.out} (tiles in {work})")


if __name__ == "__main__":
    main()
