"""The GeoRay network (seed Sec. III, DESIGN.md §4): backbone + heads, a dict of named tensors out.

Precision: the network never sees an absolute height. Hypotheses enter as offsets from the
bracket centre (``offsets_m``), every learned quantity is relative, and the absolute height is
``h_centre_m`` (float64) + the relative result, added in float64 at the very end. Shifting every
RPC's height offset and the bracket by δ therefore moves ``height_m`` by δ for any weights
(seed Sec. III-D), and float32 never has to hold a height of thousands of metres.

Shapes: B batch, S = N − 1 source views, K hypotheses, C feature channels, D token width,
(H, W) reference crop, (Hs, Ws) source crops, (Ho, Wo) = (H, W) / stride output grid. The heads
(score, relief, monocular, datum) are in :mod:`georay.model.heads`.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from georay.model.backbones import DepthAnythingPrior, build_backbone, standardise_image
from georay.model.batch import (  # noqa: F401  (the batch helpers are part of this module's interface)
    BATCH_KEYS,
    CENTRE_KEY,
    collate,
    common_size,
    make_batch,
    per_ray,
    ray_offsets,
    relative_to_rays,
)
from georay.model.config import ModelConfig, parse_fusion
from georay.model.heads import DatumHead, MonoBranch, RayTransformer, ReliefHead
from georay.model.rays import Bracket, Window, compute_ray_geometry

#: Entries of the geometry token, in order (all invariant to a vertical-origin shift).
GEOMETRY_TOKEN_ENTRIES = ("t_rel", "step_m", "rho_step_px", "angle_deg", "gsd_m")


def masked_median(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample lower median of x [B, ...] over ``mask`` (all pixels where a sample has none)."""
    flat = x.flatten(1)
    m = mask.flatten(1)
    med = flat.masked_fill(~m, float("nan")).nanmedian(dim=1).values
    return torch.where(m.any(dim=1), med, flat.median(dim=1).values)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample mean of x [B, Z, ...] over mask [B, ...] → [B, Z]."""
    m = mask.unsqueeze(1).to(x.dtype)
    return (x * m).flatten(2).sum(-1) / m.flatten(2).sum(-1).clamp_min(1.0)


class RayFieldSampler(nn.Module):
    """Source features along the reference rays (seed Eq. sampling): F_i(q_i(p, h_k)).

    Bilinear ``grid_sample`` of one source view's features at its normalised grid; positions
    outside the source window read zeros and are masked by ``grid_valid``.
    """

    def forward(self, src_feat: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        """src_feat [B, C, Hf, Wf], grid [B, K, Ho, Wo, 2] → [B, C, K, Ho, Wo]."""
        b, c = src_feat.shape[:2]
        _, k, ho, wo, _ = grid.shape
        out = F.grid_sample(src_feat, grid.reshape(b, k * ho, wo, 2).to(src_feat.dtype),
                            mode="bilinear", padding_mode="zeros", align_corners=False)
        return out.view(b, c, k, ho, wo)


def geometry_token(batch: dict[str, torch.Tensor], ho: int, wo: int) -> torch.Tensor:
    """The per-hypothesis geometry token of every view (DESIGN.md §4.2).

    Entries (:data:`GEOMETRY_TOKEN_ENTRIES`): hypothesis coordinate relative to the middle of the
    ray's hypotheses (the bracket centre, or the ray's own in a refinement stage)
    t = offset / half-width ∈ (−1, 1); its step (m); ρ_i·step (px of track per step); the pairwise
    convergence angle (deg); the reference GSD (m). None depends on the vertical origin.

    Returns:
        [B, S, K, 5, Ho, Wo] float32.
    """
    off, step = ray_offsets(batch), batch["step_m"]
    b, k = off.shape[:2]
    s = batch["angle_deg"].shape[1]
    half = 0.5 * k * step
    ones = off.new_ones(b, s, k, ho, wo)
    rel = off if CENTRE_KEY not in batch else off - batch[CENTRE_KEY][:, None]
    t = (rel / half[:, None, None, None])[:, None] * ones
    st = step[:, None, None, None, None] * ones
    rho_step = (batch["rho_px_per_m"] * step[:, None, None, None])[:, :, None] * ones
    ang = batch["angle_deg"][:, :, None, None, None] * ones
    gsd = batch["gsd_m"][:, 0, None, None, None, None] * ones
    return torch.stack([t, st, rho_step, ang, gsd], dim=3)


def pointwise(conv: nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """A 1×1×1 ``conv`` on [B, C, K, H, W] as the 2-D convolution it is on [B, C, K·H, W]: the same numbers,
    through oneDNN rather than torch's generic 3-D kernel (~2.5× faster on a CPU)."""
    b, _, k, h, w = x.shape
    return F.conv2d(x.reshape(b, -1, k * h, w), conv.weight[..., 0], conv.bias).view(b, -1, k, h, w)


class CrossViewAggregator(nn.Module):
    """Ray tokens from correlation across views with a learned mixing layer (seed Eq. token).

    For each source i, hypothesis k and pixel p: the group-wise correlation
    c_{i,g} = <Φ_r^g(p), Φ_i^g(q_i(p, h_k))> (G groups, Eq. sampling for Φ_i(q_i)), concatenated
    with the view's geometry entries, is mixed by a learned linear layer into D channels; the
    views are averaged over those that see the point (a permutation-invariant mean), and an
    embedding of the shared geometry entries is added. Views are processed one at a time, so
    memory does not grow with their number.
    """

    def __init__(self, channels: int, groups: int, dim: int):
        super().__init__()
        self.groups = groups
        self.sampler = RayFieldSampler()
        self.mix = nn.Conv3d(groups + 4, dim, 1)  # a linear layer on the channels of [B, G + 4, K, Ho, Wo]
        self.geo = nn.Conv3d(4, dim, 1)
        self.scale = 1.0 / math.sqrt(channels // groups)

    def forward(self, ref_feat, src_feat, grid, valid, token, gsd_m):
        """ref_feat [B, C, Ho, Wo], src_feat [B, S, C, Hf, Wf], grid [B, S, K, Ho, Wo, 2],
        valid [B, S, K, Ho, Wo], token [B, S, K, 5, Ho, Wo], gsd_m [B, S + 1] →
        (tokens [B, K, D, Ho, Wo], visible fraction [B, K, Ho, Wo])."""
        b, s = src_feat.shape[:2]
        c, ho, wo = ref_feat.shape[1:]
        g = self.groups
        fr = ref_feat.reshape(b, g, c // g, ho, wo)
        acc, n = 0.0, 0.0
        for i in range(s):
            sampled = self.sampler(src_feat[:, i], grid[:, i])  # [B, C, K, Ho, Wo]
            k = sampled.shape[2]
            # Σ over each group's channels as a product and a sum: the numbers of the einsum, ~4× faster on a CPU
            # (the einsum copies the sampled features to batch ~10⁵ one-row matrix products)
            corr = (sampled.view(b, g, c // g, k, ho, wo) * fr[:, :, :, None]).sum(2) * self.scale
            _, _, rho_step, ang, _ = token[:, i].unbind(2)  # [B, K, Ho, Wo] each
            gsd_ratio = torch.log(gsd_m[:, i + 1] / gsd_m[:, 0])[:, None, None, None].expand_as(ang)
            view_geo = torch.stack([torch.log1p(rho_step), torch.deg2rad(ang), gsd_ratio, torch.ones_like(ang)], 1)
            m = valid[:, i, None].to(corr.dtype)  # [B, 1, K, Ho, Wo]
            acc = acc + pointwise(self.mix, torch.cat([corr, view_geo], dim=1)) * m
            n = n + m
        t, st, _, _, gsd = token[:, 0].unbind(2)
        vis = n[:, 0] / s
        shared = torch.stack([t, torch.log(st / gsd), torch.log(gsd), vis], dim=1)  # [B, 4, K, Ho, Wo]
        tokens = acc / n.clamp_min(1.0) + pointwise(self.geo, shared)  # [B, D, K, Ho, Wo]
        return tokens.transpose(1, 2).contiguous(), vis


def fuse(mode: str, w_fixed: float | None, d, h_mv_c, s_mv, h_mono_c, s_mono, mv_valid):
    """Inverse-variance fusion of the median-centred relief streams (seed Eq. fusion).

    H = d + w·H̃_mv + (1 − w)·H̃_mono. ``learned``: w = σ_mv⁻² / (σ_mv⁻² + σ_mono⁻²) from the
    learned σs, σ² = (σ_mv⁻² + σ_mono⁻²)⁻¹, and w = 0 where no source sees the ray; ``mv-only``
    (w = 1, σ_mv); ``mono-only`` (w = 0, σ_mono); ``fixed:W`` (w = W, σ² of that combination of
    independent streams, w²σ_mv² + (1 − w)²σ_mono²).

    Returns:
        (H relative [B, Ho, Wo], σ [B, Ho, Wo], w [B, Ho, Wo]).
    """
    d = d[:, None, None]
    if mode == "learned":
        inv_mv, inv_mono = s_mv.pow(-2), s_mono.pow(-2)
        w = torch.where(mv_valid, inv_mv / (inv_mv + inv_mono), torch.zeros_like(inv_mv))
        sigma = torch.where(mv_valid, (inv_mv + inv_mono).rsqrt(), s_mono)
    elif mode == "mv-only":
        w, sigma = torch.ones_like(s_mv), s_mv
    elif mode == "mono-only":
        w, sigma = torch.zeros_like(s_mv), s_mono
    else:
        w = torch.full_like(s_mv, w_fixed)
        sigma = (w.square() * s_mv.square() + (1 - w).square() * s_mono.square()).sqrt()
    return d + w * h_mv_c + (1 - w) * h_mono_c, sigma, w


class GeoRayModel(nn.Module):
    """GeoRay: multi-view ray field + monocular relief + datum head, fused with σ (DESIGN.md §4).

    Args:
        cfg: :class:`georay.model.config.ModelConfig`; ``cfg.fusion`` and ``cfg.datum`` are the
            default modes, which ``forward``/``infer`` may override (ablations).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.stride = cfg.backbone.stride
        self.backbone = build_backbone(cfg.backbone)
        c, d = cfg.backbone.channels, cfg.token_dim
        self.aggregator = CrossViewAggregator(c, cfg.corr_groups, d)
        self.ray_transformer = RayTransformer(d, cfg.transformer_layers, cfg.transformer_heads)
        self.relief_head = ReliefHead(d, c, cfg.unet_width)
        prior = DepthAnythingPrior(cfg.mono.weights) if cfg.mono.kind == "depth_anything" else None
        self.mono = MonoBranch(c, cfg.mono.width, prior, cfg.mono.levels)
        self.datum_head = DatumHead(d + 5)

    @property
    def num_hypotheses(self) -> int:
        return self.cfg.num_hypotheses

    def frozen_keys(self) -> set[str]:
        """State-dict keys of frozen pretrained weights (kept in their own files, not in checkpoints).

        The pretrained modules' parameters that do not train and their buffers; their LoRA
        adapters train and are saved.
        """
        prefixes = []
        if hasattr(self.backbone, "frozen_prefixes"):
            prefixes += [f"backbone.{p}" for p in self.backbone.frozen_prefixes()]
        if self.mono.prior is not None:
            prefixes.append("mono.prior.")
        if not prefixes:
            return set()
        prefixes = tuple(prefixes)
        keys = {n for n, p in self.named_parameters() if n.startswith(prefixes) and not p.requires_grad}
        keys |= {n for n, _ in self.named_buffers() if n.startswith(prefixes)}
        return keys

    def forward(self, batch: dict[str, torch.Tensor], fusion: str | None = None, datum: str | None = None,
                image_cache: dict | None = None):
        """Raw outputs for training.

        Args:
            batch: see :func:`make_batch` (keys :data:`BATCH_KEYS`), on the model's device.
            fusion, datum: override the configured modes.
            image_cache: a dict kept by the caller across passes over the same images (the
                stages of a cascade at one pyramid level): what depends on the images alone —
                the backbone features and the monocular branch — is computed once, stored in it
                and read back, the same numbers (inference only).

        Returns:
            dict of tensors: ``height_m`` [B, Ho, Wo] float64 absolute (= h_centre_m + height_rel_m);
            ``height_rel_m`` (relative to the bracket centre), ``sigma_m``, ``fusion_weight``,
            ``h_mv_rel_m`` (refined multi-view height), ``h_soft_rel_m`` (soft-argmin),
            ``sigma_mv_m``, ``h_mono_m`` (centred monocular relief), ``relief_mono_std``,
            ``sigma_mono_m``, ``valid`` (bool), ``visible_fraction``: [B, Ho, Wo];
            ``logits``, ``pi``: [B, K, Ho, Wo]; ``datum_rel_m``, ``anchor_m``, ``datum_residual_m``,
            ``mono_scale_m``: [B]; ``z_inv`` [B, D + 5]; ``geometry_token`` [B, S, K, 5, Ho, Wo].
        """
        mode, w_fixed = parse_fusion(fusion or self.cfg.fusion)
        datum = datum or self.cfg.datum
        if datum not in ("full", "anchor-only", "none"):
            raise ValueError(f"datum mode {datum!r}")
        k, ho, wo = batch["grid"].shape[2:5]
        ref_feat, src_feat, mono = self.image_features(batch, ho, wo, image_cache)

        token = geometry_token(batch, ho, wo)
        tokens, visible = self.aggregator(ref_feat, src_feat, batch["grid"], batch["grid_valid"], token,
                                          batch["gsd_m"])
        logits, ray_feat = self.ray_transformer(tokens)
        pi = logits.softmax(dim=1)
        off = ray_offsets(batch)
        step = batch["step_m"]
        h_soft = (pi * off).sum(1)
        spread = ((pi * (off - h_soft[:, None]).square()).sum(1) + 1e-12).sqrt() / step[:, None, None]
        entropy = -(pi * pi.clamp_min(1e-12).log()).sum(1) / math.log(k)
        peak = pi.max(1).values
        vis = visible.mean(1)
        ctx = (pi[:, :, None] * ray_feat).sum(1)  # [B, D, Ho, Wo]
        half = (0.5 * k * step)[:, None, None]
        t_soft = relative_to_rays(batch, h_soft) / half
        scal = torch.stack([t_soft, entropy, spread, vis], dim=1)
        dh, sigma_mv = self.relief_head(torch.cat([scal, ctx, ref_feat], dim=1), step)
        h_mv = h_soft + dh
        valid = vis > 0.5

        h_mono, sigma_mono, r_std, mono_scale = mono
        z_inv = torch.cat([masked_mean(ctx, valid), masked_mean(scal[:, 1:], valid), masked_mean(peak[:, None], valid),
                           (masked_mean(t_soft[:, None].square(), valid)
                            - masked_mean(t_soft[:, None], valid).square()).clamp_min(0).sqrt()], dim=1)
        med_mv = masked_median(h_mv, valid)
        med_mono = masked_median(h_mono, valid)
        anchor = (med_mv - med_mono).detach()
        residual = self.datum_head(z_inv, step)
        if datum == "full":
            delta_d = anchor + residual
        elif datum == "anchor-only":
            delta_d = anchor
        else:
            delta_d = torch.zeros_like(anchor)
        d = med_mono + delta_d
        h_rel, sigma, w = fuse(mode, w_fixed, d, h_mv - med_mv[:, None, None], sigma_mv,
                               h_mono - med_mono[:, None, None], sigma_mono, valid)
        return {
            "height_m": batch["h_centre_m"].to(torch.float64)[:, None, None] + h_rel.to(torch.float64),
            "height_rel_m": h_rel, "sigma_m": sigma, "fusion_weight": w,
            "h_mv_rel_m": h_mv, "h_soft_rel_m": h_soft, "sigma_mv_m": sigma_mv,
            "h_mono_m": h_mono, "relief_mono_std": r_std, "sigma_mono_m": sigma_mono,
            "valid": valid, "visible_fraction": vis, "logits": logits, "pi": pi,
            "datum_rel_m": d, "anchor_m": anchor, "datum_residual_m": residual, "mono_scale_m": mono_scale,
            "z_inv": z_inv, "geometry_token": token,
        }

    def image_features(self, batch: dict[str, torch.Tensor], ho: int, wo: int, image_cache: dict | None = None):
        """What depends on the images alone: (reference features [B, C, Ho, Wo], source features
        [B, S, C, Hf, Wf], the monocular branch's outputs), from ``image_cache`` when it holds
        them (see :meth:`forward`), else computed (and stored there when it is a dict)."""
        if image_cache:
            return image_cache["ref_feat"], image_cache["src_feat"], image_cache["mono"]
        ref = standardise_image(batch["ref_image"])
        src = batch["src_images"]
        b, s = src.shape[:2]
        src = standardise_image(src.flatten(0, 1)).view_as(src)
        ref_feat = self.backbone(ref)[..., :ho, :wo]
        src_feat = self.backbone(src.flatten(0, 1))
        src_feat = src_feat.view(b, s, *src_feat.shape[1:])
        mono = self.mono(ref_feat, ref, batch["gsd_m"][:, 0])
        if image_cache is not None:
            image_cache.update(ref_feat=ref_feat, src_feat=src_feat, mono=mono)
        return ref_feat, src_feat, mono

    def monocular(self, ref_image: torch.Tensor, gsd_ref_m: torch.Tensor):
        """The monocular branch alone on reference crops [B, 1, H, W] (digital numbers) of GSD
        ``gsd_ref_m`` [B]: (H_mono [B, H/s, W/s] centred relief m, σ_mono, r̃, scale [B] m), the
        numbers :meth:`forward` gets on the same crop (what the monocular training stage trains)."""
        ref = standardise_image(ref_image)
        ho, wo = ref_image.shape[-2] // self.stride, ref_image.shape[-1] // self.stride
        return self.mono(self.backbone(ref)[..., :ho, :wo], ref, gsd_ref_m)

    @torch.inference_mode()
    def infer(self, ref_image, src_images, ref_rpc, src_rpcs, ref_window, src_windows, bracket,
              *, fusion: str | None = None, datum: str | None = None, device=None) -> dict[str, np.ndarray]:
        """DSM and σ of one reference window: geometry, device, dtype and post-processing.

        Args:
            ref_image: [H, W] crop of the reference image at ``ref_window`` (digital numbers).
            src_images: S crops [Hs_i, Ws_i] of the source images at ``src_windows`` (crops of
                different sizes are zero-padded to a common size; rays into the padding are masked).
            ref_rpc, src_rpcs: cameras of the full images (:class:`georay.camera.rpc.RPCModel`), any
                pointing correction already applied.
            ref_window, src_windows: (col0, row0, width, height) px in each full image.
            bracket: :class:`georay.model.rays.Bracket` or (lo_m, hi_m), metres, RPC frame,
                found without the reference truth (coarse sweep / RPC range).
            fusion, datum: override the configured modes.
            device: torch device to run on (default: where the model's parameters are).

        Returns:
            numpy dict on the output grid [Ho, Wo] = (H, W) // stride, whose pixel (i, j) is the
            reference pixel (``cols[i, j]``, ``rows[i, j]``) of the full image: ``height_m``
            (float64, metres above the WGS84 ellipsoid, in the frame the RPCs define, less the
            readout bias the datum head learnt), ``sigma_m`` (m, 1σ), ``fusion_weight``
            (w of Eq. fusion), ``h_mono_m`` (centred monocular relief, m) (float32),
            ``valid`` (bool), ``cols``, ``rows`` (float64), ``datum_rel_m`` (float) and, with the
            cascade (``cfg.cascade.enabled``), ``stages`` (level, step, K of each stage).
        """
        if not isinstance(bracket, Bracket):
            bracket = Bracket(float(bracket[0]), float(bracket[1]))
        ref_window = Window.of(ref_window)
        src_images, src_windows, sizes = common_size(list(src_images), [Window.of(w) for w in src_windows])
        device = torch.device(device) if device is not None else next(self.parameters()).device
        if not self.cfg.cascade.enabled:
            return self.run_stage(ref_image, src_images, ref_rpc, list(src_rpcs), ref_window, src_windows, sizes,
                                  bracket, fusion, datum, device)
        from georay.model.cascade import infer_cascade

        out, stages = infer_cascade(self, ref_image, src_images, ref_rpc, list(src_rpcs), ref_window, src_windows,
                                    sizes, bracket, fusion, datum, device)
        out["stages"] = stages
        return out

    def run_stage(self, ref_image, src_images, ref_rpc, src_rpcs, ref_window: Window, src_windows, sizes,
                  bracket: Bracket, fusion, datum, device, ray_centre_m=None, ray_step_m=None,
                  image_cache: dict | None = None, num_hypotheses: int | None = None) -> dict:
        """One pass of the network over one window (sources of one size, their own sizes in
        ``sizes``): the hypotheses spread over ``bracket``, or per ray around ``ray_centre_m``
        (m relative to the bracket centre) ``ray_step_m`` apart. Numpy outputs as :meth:`infer`'s,
        plus ``h_mv_rel_m`` and ``height_rel_m`` (float64, relative to the bracket centre).
        ``image_cache``: see :meth:`forward` (one dict per set of images); ``num_hypotheses``:
        hypotheses per ray (default K)."""
        geo = compute_ray_geometry(ref_rpc, src_rpcs, ref_window, src_windows, bracket,
                                   num_hypotheses or self.num_hypotheses,
                                   self.stride, ray_centre_m=ray_centre_m, ray_step_m=ray_step_m)
        for i, ((h_i, w_i), win) in enumerate(zip(sizes, src_windows)):
            # rays that land in the zero padding of a smaller crop see nothing
            g = geo.grid[i]
            geo.grid_valid[i] &= (g[..., 0] <= 2.0 * w_i / win.width - 1.0) & (g[..., 1] <= 2.0 * h_i / win.height - 1.0)
        batch = {k: v.to(device) for k, v in make_batch(ref_image, src_images, geo).items()}
        was_training = self.training
        self.eval()
        try:
            out = self.forward(batch, fusion=fusion, datum=datum, image_cache=image_cache)
        finally:
            self.train(was_training)
        res = {k: out[k][0].cpu().numpy() for k in ("height_m", "sigma_m", "fusion_weight", "h_mono_m", "valid",
                                                      "sigma_mv_m", "sigma_mono_m", "visible_fraction")}
        res["h_mv_rel_m"] = out["h_mv_rel_m"][0].double().cpu().numpy()
        res["height_rel_m"] = out["height_rel_m"][0].double().cpu().numpy()
        res["cols"], res["rows"] = geo.ref_cols, geo.ref_rows
        res["datum_rel_m"] = float(out["datum_rel_m"][0])
        return res
