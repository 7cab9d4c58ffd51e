"""The monocular training stage (``"stage": "mono"`` of ``georay train``; issue 16).

The monocular branch (DESIGN.md §4.4) carries the surface where matching along the rays is weak,
and the fusion (Eq. fusion) gives it weight through σ_mono. In the full training it sees 64 px
crops, a quarter of the side of inference's windows, and shares each step with the costly
multi-view stream. This stage trains it alone, on reference crops of the size of inference's
windows (``crop_px``, 160 px: ``ReconstructJob.window_px``), where a step costs a small fraction
of a full one:

    L = λ_mono · mean |H_mono − (H* − med H*)| + λ_nll · NLL(H_mono (detached), σ_mono)
        + λ_shape · mean |r̃ − t̃| + λ_scale · mean |log s − log mean |H* − med H*||

over the truth pixels of each crop (the losses L_mono and the monocular part of L_nll of
:mod:`georay.training.train`, and the shape and scale terms of :func:`mono_losses`, weighted by
the configuration's ``mono_shape_weight`` and ``mono_scale_weight``). Every other weight is frozen and runs without gradients: the
multi-view stream, the datum head and the search of the init model are kept bit for bit, and
only w and σ of Eq. fusion change. The branch sees no RPC, so the vertical-origin identities
hold for it by construction (the reference crop and its GSD do not move with a shift).
"""

from __future__ import annotations

import numpy as np
import torch

from georay.errors import BadInput
from georay.training.losses import gaussian_nll
from georay.training.tiles import Tile, block_mean

MONO_PREFIX = "mono."  # the parameters this stage trains


def reference_crop(tile: Tile, col0: int, row0: int, size: int, stride: int) -> tuple[np.ndarray, float, np.ndarray]:
    """A ``size``-px crop of a tile's reference view: (image [S, S] float32, its GSD (m/px, from the
    reference RPC at the crop centre and the truth's median height in the RPC frame), the truth on the
    output grid (``stride``) minus its median, NaN = none): what the monocular branch gets and is
    scored against."""
    from georay.model.rays import ground_sample_distance

    truth = tile.truth_view0[row0:row0 + size, col0:col0 + size]
    h = float(np.nanmedian(truth)) + tile.datum_offset_m
    lon, lat = tile.rpcs[0].localize(col0 + 0.5 * size, row0 + 0.5 * size, h)
    gsd = float(ground_sample_distance(tile.rpcs[0], lon, lat, h))
    t = block_mean(truth.astype(np.float64), stride)
    image = tile.images[0][row0:row0 + size, col0:col0 + size].astype(np.float32)
    return image, gsd, t - np.nanmedian(t)


class MonoSampler:
    """Reference-view crops of ``crop_px`` with at least ``min_valid_fraction`` truth, their GSD
    (m/px, from the reference RPC at the crop centre) and the median-centred truth relief on the
    output grid (``stride``), image and truth turned and mirrored together by one of the eight
    symmetries of the square: a mirrored scene under a mirrored sun is a scene too, and the branch
    sees no camera geometry that would tell them apart."""

    def __init__(self, tiles: list[Tile], crop_px: int, stride: int, min_valid_fraction: float = 0.8,
                 seed: int = 0):
        if not tiles:
            raise BadInput("no tiles to sample from")
        if crop_px < 8 * stride or crop_px % stride:
            raise BadInput(f"monocular crop of {crop_px} px: need a multiple of the stride {stride}, ≥ {8 * stride}")
        small = [t.path for t in tiles if min(t.truth_view0.shape) < crop_px]
        if small:
            raise BadInput(f"{small[0]}: smaller than the {crop_px} px monocular crop")
        self.tiles, self.crop_px, self.stride, self.min_valid = tiles, crop_px, stride, min_valid_fraction
        self.rng = np.random.default_rng(seed)

    def _crop(self):
        s, rng = self.crop_px, self.rng
        for _ in range(50):
            tile = self.tiles[rng.integers(len(self.tiles))]
            hh, ww = tile.truth_view0.shape
            c0, r0 = int(rng.integers(0, ww - s + 1)), int(rng.integers(0, hh - s + 1))
            truth = tile.truth_view0[r0:r0 + s, c0:c0 + s]
            if np.isfinite(truth).mean() >= self.min_valid:
                return tile, c0, r0, truth
        raise BadInput("could not find a monocular training crop with enough valid truth")

    def sample(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(reference crop [S, S] float32, GSD m/px, centred truth [S/stride, S/stride] NaN = none)."""
        tile, c0, r0, _ = self._crop()
        image, gsd, t = reference_crop(tile, c0, r0, self.crop_px, self.stride)
        k, flip = int(self.rng.integers(4)), bool(self.rng.integers(2))  # one of the 8 symmetries of the square
        image, t = np.rot90(image, k), np.rot90(t, k)
        if flip:
            image, t = image[:, ::-1], t[:, ::-1]
        return np.ascontiguousarray(image), gsd, np.ascontiguousarray(t)

    def batch(self, n: int) -> dict[str, torch.Tensor]:
        """``n`` samples: ref_image [n, 1, S, S], gsd_m [n], target_rel_m and target_valid [n, Ho, Wo]."""
        images, gsds, targets = zip(*(self.sample() for _ in range(n)))
        t = np.stack(targets)
        return {"ref_image": torch.as_tensor(np.stack(images))[:, None],
                "gsd_m": torch.tensor(gsds, dtype=torch.float32),
                "target_rel_m": torch.as_tensor(np.where(np.isfinite(t), t, 0.0), dtype=torch.float32),
                "target_valid": torch.as_tensor(np.isfinite(t))}


def mono_losses(model, batch: dict, weights: dict[str, float], shape_weight: float = 0.0,
                scale_weight: float = 0.0) -> dict:
    """L_mono, the monocular NLL, the shape and scale terms and their weighted sum (``total``);
    ``mae_m`` = L_mono (m).

    H_mono = s·r̃ (the standardised relief times the metric scale), so the gradient of L_mono that
    reaches the shape r̃ is s times smaller than the error it corrects: while the shape is poor, a
    small s is the best L1 fit, and a small s in turn starves the shape of gradient (the first
    run of this stage stayed at the error of a flat relief). The shape term, mean |r̃ − t̃| with
    t̃ the truth standardised like r̃ (centred, divided by its mean absolute deviation), and the
    scale term, mean |log s − log mean|t − med t||, train the two apart.
    """
    h, sigma, r_std, scale = model.monocular(batch["ref_image"], batch["gsd_m"])
    t, m = batch["target_rel_m"], batch["target_valid"].float()
    n = m.sum().clamp_min(1.0)
    l1 = ((h - t).abs() * m).sum() / n
    nll = (gaussian_nll(h, sigma, t) * m).sum() / n
    spread = ((t.abs() * m).sum((1, 2)) / m.sum((1, 2)).clamp_min(1.0)).clamp_min(0.05)  # [B] m
    shape = ((r_std - t / spread[:, None, None]).abs() * m).sum() / n
    log_scale = (torch.log(scale) - torch.log(spread)).abs().mean()
    losses = {"mono": l1, "nll": nll, "shape": shape, "scale": log_scale,
              "total": weights["mono"] * l1 + weights["nll"] * nll + shape_weight * shape + scale_weight * log_scale}
    losses["mae_m"] = l1.detach()
    return losses


def freeze_all_but_mono(model) -> None:
    """Only the monocular branch trains (its pretrained prior, if any, stays frozen)."""
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith(MONO_PREFIX) and not name.startswith(MONO_PREFIX + "prior."))
