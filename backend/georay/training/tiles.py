"""Training samples from synthetic tiles (the folders ``georay synth-dataset`` writes).

A tile folder holds ``view_0.tif``, ``view_1.tif``, ... (uint16, RPC tags), ``truth_view_0.tif``
(float32 truth-frame height seen by each view-0 pixel, nodata −9999) and ``scene.json`` (with
its ``seed``). Held-out seeds (≥ ``georay.synth.tiers.HELD_OUT_SEED``) are for evaluation and refused here.

Height bracket for training (documented leakage, training only): the 2–98 % range of the
crop's truth, moved into the RPC frame with the tile's datum offset from ``scene.json``
(h_rpc = h_truth + offset; 0 when the file does not say), widened by a random factor U(1.15, 1.5) plus a margin U(4, 12) m and moved by a
random fraction U(−0.15, 0.15) of its half-width, so the network learns to work with
brackets of the looseness and offset a truth-free sweep gives at inference. With probability
``tile_bracket_p`` the range is the whole tile's instead of the crop's, as when a pipeline
gives every window the bracket of the whole scene.

δ-shift augmentation (seed Sec. III-D): with probability p every RPC height offset, the
bracket and the truth move together by δ ~ U(−δ_max, δ_max).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from georay.camera.rpc import RPCModel
from georay.camera.windows import source_window
from georay.errors import BadInput
from georay.io import NODATA
from georay.model.network import make_batch
from georay.model.rays import Bracket, Window, compute_ray_geometry
from georay.synth.tiers import HELD_OUT_SEED


@dataclass
class Tile:
    """One synthetic tile in memory: images [H, W] uint16, their RPCs, view-0 truth [H, W] float32
    (metres, truth frame, NaN = none), and the RPC-frame minus truth-frame offset (m)."""

    path: Path
    seed: int
    images: list[np.ndarray]
    rpcs: list[RPCModel]
    truth_view0: np.ndarray
    datum_offset_m: float = 0.0


def find_tiles(dirs: list[str | Path]) -> list[Path]:
    """Tile folders (with ``scene.json`` and ``view_0.tif``) under ``dirs``; refuses held-out seeds."""
    found = []
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            raise BadInput(f"training data folder {d} does not exist")
        cands = [d] if (d / "scene.json").is_file() else sorted(p.parent for p in d.glob("*/scene.json"))
        for c in cands:
            if (c / "view_0.tif").is_file() and (c / "truth_view_0.tif").is_file():
                seed = tile_seed(c)
                if seed >= HELD_OUT_SEED:
                    raise BadInput(f"{c}: seed {seed} is held out for evaluation (seeds ≥ {HELD_OUT_SEED}); "
                                   f"train on seeds below {HELD_OUT_SEED} only")
                found.append(c)
    if not found:
        raise BadInput(f"no synthetic tiles (folders with scene.json, view_0.tif, truth_view_0.tif) under {list(map(str, dirs))}")
    return found


def _scene(path: Path) -> dict:
    try:
        scene = json.loads((Path(path) / "scene.json").read_text())
        int(scene["seed"])
        return scene
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BadInput(f"{path}/scene.json: unreadable or without a 'seed' ({exc})") from None


def tile_seed(path: Path) -> int:
    return int(_scene(path)["seed"])


def datum_offset(scene: dict) -> float:
    """RPC-frame minus truth-frame height (m) of a tile: ``datum_offset_m`` (a number or its ``total``)."""
    d = scene.get("datum_offset_m", 0.0)
    return float(d["total"] if isinstance(d, dict) else d)


def load_tile(path: Path) -> Tile:
    """Read a tile folder (all views, their RPCs, the view-0 truth, the datum offset)."""
    import warnings

    from rasterio.errors import NotGeoreferencedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)  # views carry RPCs, not a geotransform
        return _load_tile(Path(path))


def _load_tile(path: Path) -> Tile:
    import rasterio

    from georay.camera.rpc_readers import load_rpc

    views = sorted(path.glob("view_*.tif"), key=lambda p: int(p.stem.split("_")[1]))
    images, rpcs = [], []
    for v in views:
        with rasterio.open(v) as ds:
            images.append(ds.read(1))
        rpcs.append(load_rpc(v))
    with rasterio.open(path / "truth_view_0.tif") as ds:
        truth = ds.read(1).astype(np.float32)  # the file's own precision; tiles stay in memory
        nd = ds.nodata if ds.nodata is not None else NODATA
    truth[(truth == nd) | ~np.isfinite(truth)] = np.nan
    scene = _scene(path)
    return Tile(path, int(scene["seed"]), images, rpcs, truth, datum_offset(scene))


@dataclass
class SampleSpec:
    """Everything that defines one sample, so it can be rebuilt (e.g. shifted by δ for C_trk)."""

    ref_rpc: RPCModel
    src_rpcs: list[RPCModel]
    ref_window: Window
    src_windows: list[Window]
    bracket: Bracket
    ref_image: np.ndarray
    src_images: list[np.ndarray]
    truth: np.ndarray  # [Ho, Wo] float64 absolute truth-frame height on the output grid, NaN = none
    delta_m: float = 0.0
    tile: str = ""
    datum_offset_m: float = 0.0  # RPC frame − truth frame (m), from scene.json


@dataclass
class SamplerConfig:
    ref_crop_px: int = 64
    src_crop_px: int = 96
    num_views: int = 3
    shift_p: float = 0.5
    shift_max_m: float = 10.0
    min_valid_fraction: float = 0.8
    bracket_widen: tuple[float, float] = (1.15, 1.5)
    bracket_margin_m: tuple[float, float] = (4.0, 12.0)
    bracket_jitter: float = 0.15
    tile_bracket_p: float = 0.0


def crop(image: np.ndarray, w: Window) -> np.ndarray:
    """The window of an image, zero outside it: [w.height, w.width]."""
    out = np.zeros((w.height, w.width), dtype=image.dtype)
    r0, c0 = max(w.row0, 0), max(w.col0, 0)
    r1, c1 = min(w.row0 + w.height, image.shape[0]), min(w.col0 + w.width, image.shape[1])
    if r1 > r0 and c1 > c0:
        out[r0 - w.row0:r1 - w.row0, c0 - w.col0:c1 - w.col0] = image[r0:r1, c0:c1]
    return out


def block_mean(a: np.ndarray, s: int) -> np.ndarray:
    """Mean over s×s blocks, NaN where any pixel of the block is NaN: [H, W] → [H//s, W//s]."""
    h, w = (a.shape[0] // s) * s, (a.shape[1] // s) * s
    return a[:h, :w].reshape(h // s, s, w // s, s).mean(axis=(1, 3))


class TileSampler:
    """Random training samples: crops, bracket, δ-shift, ray geometry, target on the output grid."""

    def __init__(self, tiles: list[Tile], cfg: SamplerConfig, num_hypotheses: int, stride: int, seed: int = 0):
        if not tiles:
            raise BadInput("no tiles to sample from")
        for t in tiles:
            if len(t.images) < cfg.num_views:
                raise BadInput(f"{t.path}: {len(t.images)} views, the configuration wants {cfg.num_views}")
        self.tiles, self.cfg, self.k, self.stride = tiles, cfg, num_hypotheses, stride
        self.rng = np.random.default_rng(seed)

    def spec(self) -> SampleSpec:
        cfg, rng = self.cfg, self.rng
        s = cfg.ref_crop_px
        for _ in range(50):
            tile = self.tiles[rng.integers(len(self.tiles))]
            hh, ww = tile.truth_view0.shape
            if hh < s or ww < s:
                raise BadInput(f"{tile.path}: {ww}×{hh} px is smaller than the {s} px training crop")
            col0, row0 = int(rng.integers(0, ww - s + 1)), int(rng.integers(0, hh - s + 1))
            truth_full = tile.truth_view0[row0:row0 + s, col0:col0 + s]
            if np.isfinite(truth_full).mean() >= cfg.min_valid_fraction:
                break
        else:
            raise BadInput("could not find a training crop with enough valid truth")
        whole = rng.random() < cfg.tile_bracket_p
        lo, hi = np.nanpercentile((tile.truth_view0 if whole else truth_full).astype(np.float64), [2, 98])
        lo, hi = lo + tile.datum_offset_m, hi + tile.datum_offset_m
        half = 0.5 * (hi - lo) * rng.uniform(*cfg.bracket_widen) + rng.uniform(*cfg.bracket_margin_m)
        centre = 0.5 * (lo + hi) + rng.uniform(-cfg.bracket_jitter, cfg.bracket_jitter) * half
        bracket = Bracket(centre - half, centre + half)
        src_ids = sorted(rng.choice(np.arange(1, len(tile.images)), cfg.num_views - 1, replace=False).tolist())
        ref_win = Window(col0, row0, s, s)
        truth = block_mean(truth_full.astype(np.float64), self.stride)
        ref_rpc, src_rpcs = tile.rpcs[0], [tile.rpcs[i] for i in src_ids]
        delta = float(rng.uniform(-cfg.shift_max_m, cfg.shift_max_m)) if rng.random() < cfg.shift_p else 0.0
        if delta:
            ref_rpc, src_rpcs = ref_rpc.shifted_height(delta), [r.shifted_height(delta) for r in src_rpcs]
            bracket, truth = bracket.shifted(delta), truth + delta
        size = (cfg.src_crop_px, cfg.src_crop_px)
        src_wins = [Window(*source_window(ref_rpc, r, (col0, row0, s, s), (bracket.lo_m, bracket.hi_m), size=size))
                    for r in src_rpcs]
        return SampleSpec(ref_rpc, src_rpcs, ref_win, src_wins, bracket, crop(tile.images[0], ref_win),
                          [crop(tile.images[i], w) for i, w in zip(src_ids, src_wins)], truth, delta, str(tile.path),
                          tile.datum_offset_m)

    def sample(self) -> dict[str, torch.Tensor]:
        return build_sample(self.spec(), self.k, self.stride)


def build_sample(spec: SampleSpec, num_hypotheses: int, stride: int, delta_m: float = 0.0) -> dict[str, torch.Tensor]:
    """Model batch (B = 1) of a sample plus the training targets.

    Adds ``target_rel_m`` [1, Ho, Wo] (truth-frame height minus the bracket centre, m),
    ``target_valid`` [1, Ho, Wo] and ``datum_offset_m`` [1] (RPC frame − truth frame, m: the
    multi-view stream is supervised in the RPC frame, where the images agree).

    ``delta_m`` shifts the sample once more (every RPC, the bracket and the truth), for C_trk.
    """
    ref_rpc, src_rpcs, bracket, truth = spec.ref_rpc, spec.src_rpcs, spec.bracket, spec.truth
    if delta_m:
        ref_rpc, src_rpcs = ref_rpc.shifted_height(delta_m), [r.shifted_height(delta_m) for r in src_rpcs]
        bracket, truth = bracket.shifted(delta_m), truth + delta_m
    geo = compute_ray_geometry(ref_rpc, src_rpcs, spec.ref_window, spec.src_windows, bracket, num_hypotheses, stride)
    batch = make_batch(spec.ref_image, spec.src_images, geo)
    rel = truth - geo.h_centre_m  # float64 first: then float32 holds metres of relief exactly enough
    batch["target_valid"] = torch.as_tensor(np.isfinite(rel))[None]
    batch["target_rel_m"] = torch.as_tensor(np.where(np.isfinite(rel), rel, 0.0), dtype=torch.float32)[None]
    batch["datum_offset_m"] = torch.tensor([spec.datum_offset_m], dtype=torch.float32)
    return batch
