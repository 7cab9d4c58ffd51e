"""Model batches: the tensors one window (or a training sample) hands the network.

A batch is a dict of tensors with a batch dimension B (see :func:`make_batch`). The first stage
of the height search has the same K hypotheses on every ray (``offsets_m`` [B, K]); a
refinement stage of the cascade gives each ray its own (``offsets_m`` [B, K, Ho, Wo] and
``centre_m`` [B, Ho, Wo], the middle of each ray's hypotheses). Every height in a batch is
relative to the bracket centre ``h_centre_m``, so a batch does not change under a shift of the
vertical origin except for that one float64 number.
"""

from __future__ import annotations

import numpy as np
import torch

from georay.model.rays import RayGeometry, Window

#: Keys of a model batch (see :func:`make_batch`).
BATCH_KEYS = ("ref_image", "src_images", "grid", "grid_valid", "rho_px_per_m", "angle_deg", "gsd_m",
              "offsets_m", "step_m", "h_centre_m")
#: Batch key of a refinement stage: [B, Ho, Wo] the middle of each ray's hypotheses (m, relative).
CENTRE_KEY = "centre_m"


def make_batch(ref_image: np.ndarray, src_images: list[np.ndarray], geometry: RayGeometry) -> dict[str, torch.Tensor]:
    """One sample (B = 1) of model input from crops and their ray geometry.

    Args:
        ref_image: [H, W] reference crop (digital numbers), the window of ``geometry``.
        src_images: S source crops [Hs, Ws], all of one size, in the order of the source RPCs.
        geometry: :func:`georay.model.rays.compute_ray_geometry` of these windows.

    Returns:
        ref_image [1, 1, H, W] f32; src_images [1, S, 1, Hs, Ws] f32; grid [1, S, K, Ho, Wo, 2]
        f32; grid_valid [1, S, K, Ho, Wo] bool; rho_px_per_m [1, S, Ho, Wo] f32; angle_deg
        [1, S] f32; gsd_m [1, S + 1] f32; offsets_m [1, K] f32; step_m [1] f32; h_centre_m [1] f64;
        for a refinement stage (per-ray hypotheses) offsets_m [1, K, Ho, Wo] and centre_m [1, Ho, Wo].
    """
    shapes = {np.shape(s) for s in src_images}
    if len(shapes) != 1:
        raise ValueError(f"source crops must share one size, got {sorted(shapes)}")
    f32 = torch.float32
    batch = {
        "ref_image": torch.as_tensor(np.asarray(ref_image, np.float32))[None, None],
        "src_images": torch.as_tensor(np.stack([np.asarray(s, np.float32) for s in src_images]))[None, :, None],
        "grid": torch.as_tensor(geometry.grid, dtype=f32)[None],
        "grid_valid": torch.as_tensor(geometry.grid_valid)[None],
        "rho_px_per_m": torch.as_tensor(geometry.rho_px_per_m, dtype=f32)[None],
        "angle_deg": torch.as_tensor(geometry.angle_deg, dtype=f32)[None],
        "gsd_m": torch.as_tensor(geometry.gsd_m, dtype=f32)[None],
        "offsets_m": torch.as_tensor(geometry.offsets_m, dtype=f32)[None],
        "step_m": torch.tensor([geometry.step_m], dtype=f32),
        "h_centre_m": torch.tensor([geometry.h_centre_m], dtype=torch.float64),
    }
    if geometry.centre_m is not None:
        batch[CENTRE_KEY] = torch.as_tensor(geometry.centre_m, dtype=f32)[None]
    return batch


def per_ray(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A batch in the per-ray form of a refinement stage (offsets [B, K, Ho, Wo], centre_m), so
    that samples of both stages stack into one training batch; the network's output is unchanged."""
    if CENTRE_KEY in batch:
        return batch
    b, k = batch["offsets_m"].shape
    ho, wo = batch["grid"].shape[3:5]
    out = dict(batch)
    out["offsets_m"] = batch["offsets_m"][:, :, None, None].expand(b, k, ho, wo).contiguous()
    out[CENTRE_KEY] = batch["offsets_m"].new_zeros(b, ho, wo)
    return out


def ray_offsets(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """[B, K, Ho, Wo] (or [B, K, 1, 1] when the same for every ray) hypotheses, m relative."""
    off = batch["offsets_m"]
    return off if off.dim() == 4 else off[:, :, None, None]


def relative_to_rays(batch: dict[str, torch.Tensor], h: torch.Tensor) -> torch.Tensor:
    """Heights [B, ..., Ho, Wo] relative to each ray's own middle hypothesis (itself when none)."""
    return h if CENTRE_KEY not in batch else h - batch[CENTRE_KEY]


def common_size(images: list[np.ndarray], windows: list[Window]):
    """Source crops of different sizes → one size (zeros at the bottom and right), windows grown to match.

    Returns:
        (padded crops, grown windows, original (height, width) of each crop).
    """
    hh = max(np.shape(i)[0] for i in images)
    ww = max(np.shape(i)[1] for i in images)
    out_i, out_w, sizes = [], [], []
    for img, win in zip(images, windows):
        img = np.asarray(img)
        if img.shape != (win.height, win.width):
            raise ValueError(f"source crop of shape {img.shape} for window {win}")
        out_i.append(np.pad(img, ((0, hh - img.shape[0]), (0, ww - img.shape[1]))))
        out_w.append(Window(win.col0, win.row0, ww, hh))
        sizes.append(img.shape)
    return out_i, out_w, sizes


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Concatenate B = 1 batches (same sizes, S and K) along the batch dimension."""
    return {k: torch.cat([s[k] for s in samples]) for k in samples[0]}
