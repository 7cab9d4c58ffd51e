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

Cascade (:mod:`georay.model.cascade`), with a cascade configuration: a sample is a stage of the
coarse-to-fine search. A coarse sample runs at the pyramid level f that inference would pick for
its bracket (a crop of ``ref_crop_px``·f full-resolution pixels, reduced f times); with
probability ``refine_p`` it is a refinement sample instead, at level 1, 2 or 4, whose rays get
K hypotheses ``fine_spacing_px`` × U(``refine_step_px``) apart (default U(0.5, 1), as when half the
previous step is smaller) around the RPC-frame truth plus a smooth error of U(``refine_error_px``) px, the error
a coarser stage leaves. ``views`` (a range [a, b]) draws the number of views per batch.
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
from georay.model.batch import make_batch, per_ray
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
    level: int = 1  # pyramid level of the crops and cameras (reference pixels per crop pixel)
    ray_centre_m: np.ndarray | None = None  # a refinement sample: [Ho, Wo] m, relative to the bracket centre
    ray_step_m: float | None = None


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
    views: tuple[int, int] | None = None
    refine_p: float = 0.0
    refine_levels: tuple[int, ...] = (1, 1, 1, 2, 2, 4)
    refine_error_px: tuple[float, float] = (0.3, 4.0)
    refine_step_px: tuple[float, float] = (0.5, 1.0)  # × fine_spacing_px: a refinement's step, pixels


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
    """Random training samples: crops, bracket, δ-shift, ray geometry, target on the output grid.

    Args:
        cascade: the model's :class:`georay.model.config.CascadeConfig`; when enabled, samples
            are stages of the coarse-to-fine search (module docstring).
    """

    def __init__(self, tiles: list[Tile], cfg: SamplerConfig, num_hypotheses: int, stride: int, seed: int = 0,
                 cascade=None):
        if not tiles:
            raise BadInput("no tiles to sample from")
        lo, hi = cfg.views if cfg.views else (cfg.num_views, cfg.num_views)
        if not 2 <= lo <= hi:
            raise BadInput(f"sampler views {cfg.views}: need 2 <= a <= b")
        if max(len(t.images) for t in tiles) < hi:
            raise BadInput(f"no tile has {hi} views (the configuration's sampler views)")
        for t in tiles:
            if not cfg.views and len(t.images) < cfg.num_views:
                raise BadInput(f"{t.path}: {len(t.images)} views, the configuration wants {cfg.num_views}")
        self.tiles, self.cfg, self.k, self.stride = tiles, cfg, num_hypotheses, stride
        self.cascade = cascade if cascade is not None and cascade.enabled else None
        self.views_range = (lo, hi)
        self.rng = np.random.default_rng(seed)

    def draw_views(self) -> int:
        """Views of the next batch (all its samples have as many)."""
        lo, hi = self.views_range
        return int(self.rng.integers(lo, hi + 1))

    def _crop(self, size: int, num_views: int):
        """A tile with ``num_views`` views and a ``size``-px crop of it with enough truth."""
        cfg, rng = self.cfg, self.rng
        tiles = [t for t in self.tiles if len(t.images) >= num_views]
        for _ in range(50):
            tile = tiles[rng.integers(len(tiles))]
            hh, ww = tile.truth_view0.shape
            if hh < size or ww < size:
                raise BadInput(f"{tile.path}: {ww}×{hh} px is smaller than the {size} px training crop")
            col0, row0 = int(rng.integers(0, ww - size + 1)), int(rng.integers(0, hh - size + 1))
            truth_full = tile.truth_view0[row0:row0 + size, col0:col0 + size]
            if np.isfinite(truth_full).mean() >= cfg.min_valid_fraction:
                return tile, col0, row0, truth_full
        raise BadInput("could not find a training crop with enough valid truth")

    def _bracket(self, tile: Tile, truth_full: np.ndarray) -> Bracket:
        cfg, rng = self.cfg, self.rng
        whole = rng.random() < cfg.tile_bracket_p
        lo, hi = np.nanpercentile((tile.truth_view0 if whole else truth_full).astype(np.float64), [2, 98])
        lo, hi = lo + tile.datum_offset_m, hi + tile.datum_offset_m
        half = 0.5 * (hi - lo) * rng.uniform(*cfg.bracket_widen) + rng.uniform(*cfg.bracket_margin_m)
        centre = 0.5 * (lo + hi) + rng.uniform(-cfg.bracket_jitter, cfg.bracket_jitter) * half
        return Bracket(centre - half, centre + half)

    def draw_refine(self) -> bool:
        """Whether the next sample (or batch, see :meth:`batch_specs`) is a refinement stage."""
        return self.cascade is not None and self.rng.random() < self.cfg.refine_p

    def batch_specs(self, size: int, num_views: int) -> list[SampleSpec]:
        """The samples of one batch. Where the refinements have a K of their own
        (``cascade.refine_hypotheses``) the whole batch is one stage, since its samples stack only
        with one K; otherwise each sample draws its stage (the random stream of before that option)."""
        own_k = self.cascade is not None and bool(self.cascade.refine_hypotheses)
        refine = self.draw_refine() if own_k else None
        return [self.spec(num_views, refine) for _ in range(size)]

    def hypotheses(self, spec: SampleSpec) -> int:
        """K of a sample: the refinements' own (``cascade.refine_hypotheses``) for a refinement sample, else K."""
        if spec.ray_centre_m is not None and self.cascade is not None and self.cascade.refine_hypotheses:
            return self.cascade.refine_hypotheses
        return self.k

    def spec(self, num_views: int | None = None, refine: bool | None = None) -> SampleSpec:
        """One sample's crop, cameras, bracket and stage; ``refine``: the stage drawn for its whole
        batch (:meth:`batch_specs`), or None to draw it here."""
        cfg, rng, s = self.cfg, self.rng, self.cfg.ref_crop_px
        n = num_views or self.views_range[0]
        refine = self.draw_refine() if refine is None else refine and self.cascade is not None
        level = int(rng.choice(cfg.refine_levels)) if refine else 1
        for attempt in range(3):  # a coarse sample: the level inference would choose for its bracket
            tile, col0, row0, truth_full = self._crop(s * level, n)
            src_ids = sorted(rng.choice(np.arange(1, len(tile.images)), n - 1, replace=False).tolist())
            bracket = self._bracket(tile, truth_full)
            if self.cascade is None or refine or attempt == 2:
                break
            f = self._coarse_level(tile, src_ids, (col0, row0, s * level), bracket, len(tile.truth_view0))
            if f == level:
                break
            level = f
        ref_win = Window(col0, row0, s * level, s * level)
        truth = block_mean(truth_full.astype(np.float64), self.stride * level)
        ref_rpc, src_rpcs = tile.rpcs[0], [tile.rpcs[i] for i in src_ids]
        size = (cfg.src_crop_px * level, cfg.src_crop_px * level)
        src_wins = [Window(*source_window(ref_rpc, r, (col0, row0, s * level, s * level),
                                          (bracket.lo_m, bracket.hi_m), size=size)) for r in src_rpcs]
        centre, step = (self._refinement(tile, ref_rpc, src_rpcs, ref_win, bracket, truth, level) if refine
                        else (None, None))
        ref_img, ref_rpc, ref_win = self._level(tile.images[0], ref_rpc, ref_win, level)
        src = [self._level(tile.images[i], r, w, level) for i, r, w in zip(src_ids, src_rpcs, src_wins)]
        src_imgs, src_rpcs, src_wins = [x[0] for x in src], [x[1] for x in src], [x[2] for x in src]
        delta = float(rng.uniform(-cfg.shift_max_m, cfg.shift_max_m)) if rng.random() < cfg.shift_p else 0.0
        if delta:
            ref_rpc, src_rpcs = ref_rpc.shifted_height(delta), [r.shifted_height(delta) for r in src_rpcs]
            bracket, truth = bracket.shifted(delta), truth + delta
        return SampleSpec(ref_rpc, src_rpcs, ref_win, src_wins, bracket, ref_img, src_imgs, truth, delta,
                          str(tile.path), tile.datum_offset_m, level, centre, step)

    def _coarse_level(self, tile, src_ids, crop, bracket, tile_px) -> int:
        from georay.model.cascade import coarse_level, max_disparity_rate

        col0, row0, size = crop
        rho = max_disparity_rate(tile.rpcs[0], [tile.rpcs[i] for i in src_ids], Window(col0, row0, size, size),
                                 bracket.centre_m)
        f = coarse_level(rho, bracket.hi_m - bracket.lo_m, self.k, self.cfg.ref_crop_px * 8, self.cascade,
                         self.stride)
        while f > 1 and self.cfg.ref_crop_px * f > tile_px:  # the tile is too small for that level
            f //= 2
        return f

    def _refinement(self, tile, ref_rpc, src_rpcs, ref_win, bracket, truth, level):
        """Per-ray centres (RPC-frame truth + a smooth error, relative to the bracket centre) and step."""
        from scipy.ndimage import gaussian_filter

        from georay.model.cascade import max_disparity_rate

        cfg, rng = self.cfg, self.rng
        rho = max_disparity_rate(ref_rpc, src_rpcs, ref_win, bracket.centre_m)
        px_m = level / rho  # metres per pixel of track at this level
        rel = truth + tile.datum_offset_m - bracket.centre_m
        rel = np.where(np.isfinite(rel), rel, np.nanmedian(rel))
        noise = gaussian_filter(rng.standard_normal(rel.shape), rng.uniform(0.5, 4.0))
        noise /= max(float(noise.std()), 1e-9)
        centre = rel + rng.uniform(*cfg.refine_error_px) * px_m * noise
        step = self.cascade.fine_spacing_px * px_m * rng.uniform(*cfg.refine_step_px)
        return centre, float(step)

    @staticmethod
    def _level(image, rpc, window: Window, level: int):
        """A crop, its camera and window at a pyramid level (crop coordinates from level 2 on)."""
        img = crop(image, window)
        if level == 1:
            return img, rpc, window
        from georay.model.cascade import level_view, reduce

        rpc_l, win_l = level_view(rpc, window, level)
        return reduce(img, level), rpc_l, win_l

    def sample(self, num_views: int | None = None) -> dict[str, torch.Tensor]:
        spec = self.spec(num_views)
        return build_sample(spec, self.hypotheses(spec), self.stride)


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
    geo = compute_ray_geometry(ref_rpc, src_rpcs, spec.ref_window, spec.src_windows, bracket, num_hypotheses, stride,
                               ray_centre_m=spec.ray_centre_m, ray_step_m=spec.ray_step_m)
    batch = per_ray(make_batch(spec.ref_image, spec.src_images, geo))  # samples of every stage stack
    rel = truth - geo.h_centre_m  # float64 first: then float32 holds metres of relief exactly enough
    batch["target_valid"] = torch.as_tensor(np.isfinite(rel))[None]
    batch["target_rel_m"] = torch.as_tensor(np.where(np.isfinite(rel), rel, 0.0), dtype=torch.float32)[None]
    batch["datum_offset_m"] = torch.tensor([spec.datum_offset_m], dtype=torch.float32)
    return batch
