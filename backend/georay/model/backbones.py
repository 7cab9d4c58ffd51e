"""Feature backbones Φ with low-rank adapters, and the pretrained monocular prior (DESIGN.md §4.2, §4.4).

- :class:`CNNBackbone`: the embedded default, a small residual CNN trained from scratch.
- :class:`ViTBackbone`: a frozen pretrained ViT (timm layout, e.g. DINOv2) with LoRA adapters
  (seed: rank 16, α 32 on the attention projections of every block and the MLPs of the upper
  half), loaded from a local weights file only.
- :class:`DepthAnythingPrior`: a frozen Depth-Anything-V2 through transformers, from a local
  folder only (``local_files_only=True``).

timm and transformers are optional: they are imported when such a backbone is built, and a
missing package is reported with what to install. Nothing here downloads.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from georay.errors import BadInput
from georay.model.config import BackboneConfig


def standardise_image(x: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """Per-image radiometric standardisation: (I − median) / mean absolute deviation.

    Args:
        x: [B, 1, H, W] digital numbers (any gain and offset).

    Returns:
        [B, 1, H, W] float32, invariant to per-image gain and offset.
    """
    flat = x.float().flatten(1)
    med = flat.median(dim=1).values[:, None]
    mad = (flat - med).abs().mean(dim=1)[:, None]
    return ((flat - med) / (mad + eps)).view_as(x)


class ResBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1)
        self.norm1 = nn.GroupNorm(min(8, c_out), c_out)
        self.norm2 = nn.GroupNorm(min(8, c_out), c_out)
        self.skip = nn.Conv2d(c_in, c_out, 1, stride) if (stride != 1 or c_in != c_out) else nn.Identity()

    def forward(self, x):
        y = F.gelu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return F.gelu(y + self.skip(x))


class CNNBackbone(nn.Module):
    """Embedded default Φ: residual CNN, one stride-2 block per factor of two of ``stride``.

    A thin full-resolution stem (width/2 channels) keeps the cost at full resolution low; the
    residual blocks work at the reduced resolutions.
    Input [B, 1, H, W] standardised image → features [B, C, H/stride, W/stride].
    """

    def __init__(self, cfg: BackboneConfig):
        super().__init__()
        w = cfg.width
        c = max(8, w // 2)
        layers = [nn.Conv2d(1, c, 3, 1, 1), nn.GELU()]
        for _ in range(int(math.log2(cfg.stride))):
            layers.append(ResBlock(c, w, stride=2))
            c = w
        layers += [ResBlock(c, w), ResBlock(w, w)]
        self.body = nn.Sequential(*layers)
        self.out = nn.Conv2d(w, cfg.channels, 1)
        self.stride = cfg.stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(x))


class LoRALinear(nn.Module):
    """A frozen linear layer plus a trainable low-rank update: y = W x + (α/r) B A x.

    B starts at zero, so the adapted layer starts equal to the pretrained one.
    """

    def __init__(self, base: nn.Linear, rank: int, alpha: float):
        super().__init__()
        self.base = base
        for p in self.base.parameters():
            p.requires_grad_(False)
        self.lora_a = nn.Parameter(torch.empty(rank, base.in_features))
        self.lora_b = nn.Parameter(torch.zeros(base.out_features, rank))
        nn.init.kaiming_uniform_(self.lora_a, a=math.sqrt(5))
        self.scale = alpha / rank

    def forward(self, x):
        return self.base(x) + F.linear(F.linear(x, self.lora_a), self.lora_b) * self.scale


def add_lora(vit: nn.Module, rank: int, alpha: float) -> int:
    """Wrap a timm-layout ViT's attention projections (every block) and MLPs (upper half) with LoRA.

    Returns:
        The number of adapted linear layers.
    """
    blocks = list(vit.blocks)
    n = 0
    for i, blk in enumerate(blocks):
        targets = [(blk.attn, "qkv"), (blk.attn, "proj")]
        if i >= len(blocks) // 2:
            targets += [(blk.mlp, "fc1"), (blk.mlp, "fc2")]
        for parent, name in targets:
            layer = getattr(parent, name, None)
            if isinstance(layer, nn.Linear):
                setattr(parent, name, LoRALinear(layer, rank, alpha))
                n += 1
    if n == 0:
        raise BadInput("the ViT has no timm-style blocks[i].attn.qkv / .proj layers to adapt")
    return n


class _Attention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class _Mlp(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, 4 * dim)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(4 * dim, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = _Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = _Mlp(dim)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class _PatchEmbed(nn.Module):
    def __init__(self, patch: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, patch, patch)


class TinyViT(nn.Module):
    """A small ViT with timm's parameter names (``patch_embed.proj``, ``blocks.i.attn.qkv``, ...).

    It stands in for a pretrained timm ViT in tests and small experiments: the same loading,
    freezing and LoRA code paths apply. ``forward_features`` takes [B, 3, H, W] (H, W multiples
    of the patch) and returns [B, 1 + H/p · W/p, D] tokens (class token first), with the
    position embedding interpolated to the input grid as timm's ``dynamic_img_size`` does.
    """

    num_prefix_tokens = 1

    def __init__(self, dim: int = 64, depth: int = 4, heads: int = 4, patch: int = 8, grid: int = 8):
        super().__init__()
        self.patch_embed = _PatchEmbed(patch, dim)
        self.patch = patch
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.randn(1, 1 + grid * grid, dim) * 0.02)
        self.blocks = nn.ModuleList(_Block(dim, heads) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)
        self.embed_dim = dim

    def forward_features(self, x):
        t = self.patch_embed.proj(x)
        b, d, gh, gw = t.shape
        t = t.flatten(2).transpose(1, 2)
        g0 = int(round(math.sqrt(self.pos_embed.shape[1] - 1)))
        pos = self.pos_embed[:, 1:].reshape(1, g0, g0, d).permute(0, 3, 1, 2)
        pos = F.interpolate(pos, size=(gh, gw), mode="bicubic", align_corners=False).flatten(2).transpose(1, 2)
        t = torch.cat([self.cls_token.expand(b, -1, -1) + self.pos_embed[:, :1], t + pos], dim=1)
        for blk in self.blocks:
            t = blk(t)
        return self.norm(t)


def load_state_file(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from a local ``.safetensors`` file or a torch file (``weights_only``)."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: weights file not found (GeoRay never downloads weights; give a local file)")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path))
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupted or foreign file: the user must replace it
        raise BadInput(f"{path}: not a readable weights file ({type(exc).__name__}: {exc})") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise BadInput(f"{path}: does not hold a state dict")
    return state


def _require(package: str, purpose: str):
    import importlib

    try:
        return importlib.import_module(package)
    except ImportError:
        raise BadInput(
            f"{purpose} needs the Python package '{package}', which is not installed in the backend "
            f"environment: run `.venv/bin/python -m pip install {package}` (weights still come from "
            f"your local file; nothing is downloaded)"
        ) from None


def build_vit(cfg: BackboneConfig) -> nn.Module:
    """The pretrained ViT named by ``cfg.vit_source``, its weights loaded from ``cfg.vit_weights``."""
    source = cfg.vit_source or ""
    if source == "georay:tiny":
        vit = TinyViT(cfg.vit_dim, cfg.vit_depth, cfg.vit_heads, cfg.vit_patch)
    elif source.startswith("timm:"):
        timm = _require("timm", f"the ViT backbone {source!r}")
        vit = timm.create_model(source[5:], pretrained=False, num_classes=0, dynamic_img_size=True)
    else:
        raise BadInput(f"vit_source must be 'timm:<name>' or 'georay:tiny', not {source!r}")
    state = load_state_file(cfg.vit_weights)
    try:
        vit.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise BadInput(f"{cfg.vit_weights}: weights do not fit the ViT {source!r}: {str(exc)[:400]}") from None
    return vit


class ViTBackbone(nn.Module):
    """Frozen pretrained ViT + LoRA adapters → dense features at the model stride.

    Input [B, 1, H, W] standardised grey image (repeated to 3 channels, padded to the patch
    size) → tokens → [B, C, H/stride, W/stride] by a trainable 1×1 projection and bilinear
    resampling.
    """

    def __init__(self, cfg: BackboneConfig):
        super().__init__()
        self.vit = build_vit(cfg)
        for p in self.vit.parameters():
            p.requires_grad_(False)
        self.num_adapted = add_lora(self.vit, cfg.lora_rank, cfg.lora_alpha)
        self.patch = int(getattr(self.vit, "patch", None) or self.vit.patch_embed.proj.kernel_size[0])
        dim = int(getattr(self.vit, "embed_dim", 0) or self.vit.num_features)
        self.proj = nn.Conv2d(dim, cfg.channels, 1)
        self.stride = cfg.stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        p = self.patch
        ph, pw = (-h) % p, (-w) % p
        x3 = F.pad(x, (0, pw, 0, ph), mode="replicate").expand(-1, 3, -1, -1)
        tokens = self.vit.forward_features(x3)[:, int(getattr(self.vit, "num_prefix_tokens", 1)):]
        gh, gw = (h + ph) // p, (w + pw) // p
        grid = tokens.transpose(1, 2).reshape(b, -1, gh, gw)
        feat = F.interpolate(self.proj(grid), size=((h + ph) // self.stride, (w + pw) // self.stride),
                             mode="bilinear", align_corners=False)
        return feat[..., : h // self.stride, : w // self.stride]

    def frozen_prefixes(self) -> list[str]:
        return ["vit."]


class DepthAnythingPrior(nn.Module):
    """Frozen Depth-Anything-V2 (transformers ``AutoModelForDepthEstimation``), local folder only.

    Input [B, 1, H, W] standardised image → [B, 1, H, W] relative inverse depth (larger = nearer
    = higher for a nadir-ish view), which the monocular branch standardises within the tile.
    """

    def __init__(self, weights: str):
        super().__init__()
        transformers = _require("transformers", "the Depth-Anything monocular prior")
        if not Path(weights).exists():
            raise BadInput(f"{weights}: Depth-Anything weights folder not found (never downloaded)")
        try:
            self.net = transformers.AutoModelForDepthEstimation.from_pretrained(weights, local_files_only=True)
        except Exception as exc:
            raise BadInput(f"{weights}: could not load a depth model from this folder ({exc})") from None
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.net.eval()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        s = 14 * max(1, round(max(h, w) / 14))
        x3 = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False).expand(-1, 3, -1, -1)
        with torch.no_grad():
            d = self.net(pixel_values=x3).predicted_depth[:, None]
        return F.interpolate(d, size=(h, w), mode="bilinear", align_corners=False)


def build_backbone(cfg: BackboneConfig) -> nn.Module:
    """Φ of the configuration: :class:`CNNBackbone` or :class:`ViTBackbone`."""
    return CNNBackbone(cfg) if cfg.kind == "cnn" else ViTBackbone(cfg)
