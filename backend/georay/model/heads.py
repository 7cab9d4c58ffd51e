"""The heads of the GeoRay network (DESIGN.md §4): score, multi-view relief, monocular relief, datum.

Shapes: B batch, K hypotheses, C feature channels, D token width, (Ho, Wo) output grid. Every
head works in relative units (offsets from the bracket centre, hypothesis steps, metres of
relief), never with an absolute height.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from georay.model.backbones import ResBlock


class RayTransformer(nn.Module):
    """Attention over the K hypotheses of each ray and the score head (seed Eq. dist).

    A residual 3×3 convolution first gives each hypothesis slice spatial context; a pre-norm
    Transformer encoder then attends along K; a linear score head gives logits, and
    π_k = softmax_k(logits).
    """

    INFER_RAYS = 256  # rays per encoder call without gradients

    def __init__(self, dim: int, layers: int, heads: int):
        super().__init__()
        self.context = ResBlock(dim, dim)
        layer = nn.TransformerEncoderLayer(dim, heads, dim_feedforward=2 * dim, dropout=0.0,
                                           batch_first=True, norm_first=True, activation="gelu")
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.score = nn.Linear(dim, 1)

    def forward(self, tokens: torch.Tensor):
        """tokens [B, K, D, Ho, Wo] → (logits [B, K, Ho, Wo], features [B, K, D, Ho, Wo])."""
        b, k, d, ho, wo = tokens.shape
        x = self.context(tokens.reshape(b * k, d, ho, wo)).view(b, k, d, ho, wo)
        seq = x.permute(0, 3, 4, 1, 2).reshape(b * ho * wo, k, d)
        if torch.is_grad_enabled():
            seq = self.encoder(seq)
        else:  # inference: rays in cache-sized batches are ~3x faster on a CPU, and the same numbers
            seq = torch.cat([self.encoder(part) for part in seq.split(self.INFER_RAYS)])
        logits = self.score(seq)[..., 0].view(b, ho, wo, k).permute(0, 3, 1, 2)
        feats = seq.view(b, ho, wo, k, d).permute(0, 3, 4, 1, 2)
        return logits, feats


UNET_MAX_CHANNELS = 64  # channels stop doubling here in the deeper levels


class UNetLevel(nn.Module):
    """The inner levels of a UNet, [B, c, H, W] → [B, c, H, W]: one residual block at the deepest
    level, else an encoder block, a stride-2 block down to the next level, and a decoder block
    on the encoder's features beside the next level's, upsampled."""

    def __init__(self, c: int, levels: int):
        super().__init__()
        self.levels = levels
        if levels == 1:
            self.block = ResBlock(c, c)
            return
        c2 = min(2 * c, UNET_MAX_CHANNELS)
        self.enc = ResBlock(c, c)
        self.down = ResBlock(c, c2, stride=2)
        self.inner = UNetLevel(c2, levels - 1)
        self.dec = ResBlock(c + c2, c)

    def forward(self, x):
        if self.levels == 1:
            return self.block(x)
        e = self.enc(x)
        m = self.inner(self.down(e))
        u = F.interpolate(m, size=e.shape[-2:], mode="bilinear", align_corners=False)
        return self.dec(torch.cat([e, u], dim=1))


class SmallUNet(nn.Module):
    """UNet: [B, c_in, H, W] → [B, c_out, H, W] (any H, W); last layer starts at zero.

    ``levels`` 2 (the heads' default): a full-width level and one at half resolution. Each level
    more halves the resolution once more (channels doubling up to ``UNET_MAX_CHANNELS``), so
    that the receptive field spans a whole window: what a monocular relief needs.
    """

    def __init__(self, c_in: int, width: int, c_out: int, levels: int = 2):
        super().__init__()
        self.enc = ResBlock(c_in, width)
        self.down = ResBlock(width, 2 * width, stride=2)
        self.mid = ResBlock(2 * width, 2 * width) if levels == 2 else UNetLevel(2 * width, levels - 1)
        self.dec = ResBlock(3 * width, width)
        self.out = nn.Conv2d(width, c_out, 3, 1, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x):
        e = self.enc(x)
        m = self.mid(self.down(e))
        u = F.interpolate(m, size=e.shape[-2:], mode="bilinear", align_corners=False)
        return self.out(self.dec(torch.cat([e, u], dim=1)))


class ReliefHead(nn.Module):
    """Refines the soft-argmin height and predicts σ_mv (DESIGN.md §4.3).

    Inputs, all in units of the bracket: soft-argmin offset / half-width, entropy and spread of
    π, visible fraction, the π-weighted ray feature and the reference features. Output: a
    residual in hypothesis steps and σ_mv = step·softplus(·) + 0.01 m.
    """

    def __init__(self, dim: int, channels: int, width: int):
        super().__init__()
        self.unet = SmallUNet(dim + channels + 4, width, 2)

    def forward(self, inputs: torch.Tensor, step: torch.Tensor):
        out = self.unet(inputs)
        step = step[:, None, None]
        return step * out[:, 0], step * F.softplus(out[:, 1] + 1.0) + 0.01


class MonoBranch(nn.Module):
    """Monocular relief of the reference image (DESIGN.md §4.4).

    A UNet of ``levels`` levels on the reference features (and, with a pretrained prior, the prior's
    relative inverse depth as a starting relief) gives a relief map r; it is standardised within the tile,
    r̃ = (r − med r) / mean|r − med r|, and multiplied by a learned metric scale s (metres, from
    pooled features and the GSD): H_mono = s·r̃ (median exactly 0), σ_mono = s·softplus(·) + 0.05 m.
    Nothing here sees the RPCs, so the monocular relief is unchanged by a vertical shift.
    """

    def __init__(self, channels: int, width: int, prior: nn.Module | None, levels: int = 2):
        super().__init__()
        self.prior = prior
        self.unet = SmallUNet(channels + 1 + (1 if prior is not None else 0), width, 2, levels)
        self.scale = nn.Sequential(nn.Linear(channels + 1, 32), nn.GELU(), nn.Linear(32, 1))
        nn.init.constant_(self.scale[2].bias, 2.0)

    def forward(self, ref_feat, ref_std, gsd_ref):
        ho, wo = ref_feat.shape[-2:]
        img = F.adaptive_avg_pool2d(ref_std, (ho, wo))
        parts = [ref_feat, img]
        base = 0.0
        if self.prior is not None:
            p = F.adaptive_avg_pool2d(self.prior(ref_std), (ho, wo))
            pm = p.flatten(1).median(1).values[:, None, None, None]
            p = (p - pm) / ((p - pm).abs().mean((1, 2, 3), keepdim=True) + 1e-6)
            parts.append(p)
            base = p[:, 0]
        out = self.unet(torch.cat(parts, dim=1))
        r = base + out[:, 0]
        med = r.flatten(1).median(1).values[:, None, None]
        r_std = (r - med) / ((r - med).abs().mean((1, 2), keepdim=True) + 1e-3)
        pooled = torch.cat([ref_feat.mean((2, 3)), torch.log(gsd_ref)[:, None]], dim=1)
        s = F.softplus(self.scale(pooled))[:, :, None]  # [B, 1, 1] metres
        return s * r_std, s * F.softplus(out[:, 1]) + 0.05, r_std, s[:, 0, 0]


class DatumHead(nn.Module):
    """Datum level (seed Eqs. datumhead, datumlevel).

    Δd = sg[med(H_mv) − med(H_mono)] + r_ψ(z_inv) and d = med(H_mono) + Δd, with z_inv a pooled
    shift-invariant ray summary (π-weighted ray features, entropy, peak, spread and visibility,
    averaged over valid pixels) and r_ψ a small MLP whose output is in hypothesis steps.
    """

    def __init__(self, summary_dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(summary_dim, 32), nn.GELU(), nn.Linear(32, 1))
        nn.init.zeros_(self.mlp[2].weight)
        nn.init.zeros_(self.mlp[2].bias)

    def forward(self, z_inv, step):
        return self.mlp(z_inv)[:, 0] * step
