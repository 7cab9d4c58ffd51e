"""Model configuration: plain data, loaded from JSON and saved inside every checkpoint."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from georay.errors import BadInput

FUSION_MODES = ("learned", "mv-only", "mono-only")  # plus "fixed:W"
DATUM_MODES = ("full", "anchor-only", "none")


@dataclass
class BackboneConfig:
    """Feature backbone Φ.

    Attributes:
        kind: ``"cnn"`` (the embedded default, trained from scratch) or ``"vit"`` (a frozen
            pretrained ViT with LoRA adapters, from a local weights file).
        channels: feature channels C handed to the heads.
        stride: reference pixels per feature pixel (a power of two; the output DSM grid).
        width: hidden channels of the CNN.
        vit_source: ``"timm:<model name>"`` (needs timm) or ``"georay:tiny"`` (the timm-layout
            ViT of :mod:`georay.model.backbones`, for tests and small experiments).
        vit_weights: local weights file (``.safetensors`` or a torch state dict); never downloaded.
        vit_dim, vit_depth, vit_heads, vit_patch: architecture of ``georay:tiny``.
        lora_rank, lora_alpha: low-rank adapters on attention projections (all blocks) and MLPs
            (upper half of the blocks).
    """

    kind: str = "cnn"
    channels: int = 32
    stride: int = 2
    width: int = 32
    vit_source: str | None = None
    vit_weights: str | None = None
    vit_dim: int = 64
    vit_depth: int = 4
    vit_heads: int = 4
    vit_patch: int = 8
    lora_rank: int = 16
    lora_alpha: float = 32.0


@dataclass
class MonoConfig:
    """Monocular prior of the reference image.

    Attributes:
        kind: ``"cnn"`` (small UNet on the backbone features, trained with the model) or
            ``"depth_anything"`` (a frozen Depth-Anything-V2 folder, through transformers,
            ``local_files_only``).
        weights: local folder or file of the pretrained prior.
        width: hidden channels of the trainable monocular head.
        levels: resolution levels of its UNet (2: the first models'; more levels see more of
            the window, which relief from one image needs).
    """

    kind: str = "cnn"
    weights: str | None = None
    width: int = 16
    levels: int = 2


@dataclass
class CascadeConfig:
    """Coarse-to-fine height search in image units (DESIGN.md §4.1).

    Off (``enabled`` false, models trained before it): one pass of K hypotheses spread over the
    window's bracket. On: a coarse stage over the bracket at the pyramid level f (images reduced
    f times, f a power of two) at which neighbouring hypotheses are at most ``coarse_spacing_px``
    apart in the most oblique view, then one refinement stage per level f/2, …, 1 (at least one),
    each with K per-pixel hypotheses around the previous stage's height, ``fine_spacing_px``
    apart at its level. K and the work per window stay the same whatever the bracket, GSD and
    convergence.

    Attributes:
        enabled: use the cascade.
        coarse_spacing_px: largest hypothesis spacing of the coarse stage, px of its level.
        fine_spacing_px: hypothesis spacing of a refinement stage, px of its level.
        min_level_px: smallest window side (px) a pyramid level may have; caps f.
        min_coarse_level: smallest f (a power of two): 2 runs the coarse stage on images reduced
            at least twice even where a full-resolution one would be fine enough, so that a window
            costs about 1.25 full-resolution passes rather than 2 (1 = the level the spacing asks for).
        reach_sigma_factor: γ of the σ a refinement cannot reach (:func:`georay.model.cascade.
            unreached_variance_m2`): the previous stage's error is taken as N(0, (γ·σ_mv)²), and
            the part of it beyond the refinement's ± K·step/2 stays in σ. 0 = not counted (a
            refinement's σ alone, which holds only if the previous stage was right).
        refine_hypotheses: hypotheses per ray of a refinement stage (0 = K, the coarse stage's):
            fewer search a narrower ± refine_hypotheses·step/2 around the previous stage's height
            at the same spacing, in proportionally less time; the reach term above counts the rest.
    """

    enabled: bool = False
    coarse_spacing_px: float = 1.5
    fine_spacing_px: float = 1.0
    min_level_px: int = 32
    reach_sigma_factor: float = 0.0
    min_coarse_level: int = 1
    refine_hypotheses: int = 0


@dataclass
class ModelConfig:
    """The whole GeoRay network (DESIGN.md §4).

    Attributes:
        num_hypotheses: K, hypotheses per ray.
        token_dim: D, width of the ray tokens.
        corr_groups: G, feature groups of the correlation (Eq. token).
        transformer_layers, transformer_heads: Ray Transformer over the K hypotheses.
        unet_width: channels of the relief-head UNet.
        fusion: ``learned`` | ``mv-only`` | ``mono-only`` | ``fixed:W`` (Eq. fusion).
        datum: ``full`` | ``anchor-only`` | ``none`` (Eqs. datumhead, datumlevel).
        cascade: the coarse-to-fine search (:class:`CascadeConfig`).
    """

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    mono: MonoConfig = field(default_factory=MonoConfig)
    cascade: CascadeConfig = field(default_factory=CascadeConfig)
    num_hypotheses: int = 32
    token_dim: int = 32
    corr_groups: int = 8
    transformer_layers: int = 2
    transformer_heads: int = 2
    unet_width: int = 16
    fusion: str = "learned"
    datum: str = "full"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def weights_layout(self) -> dict[str, Any]:
        """The fields that shape the weights (not the search or the default modes): two
        configurations with one layout can load each other's weights."""
        d = self.to_dict()
        for key in ("cascade", "fusion", "datum"):
            d.pop(key)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        d = dict(d)
        backbone = build_dataclass(BackboneConfig, d.pop("backbone", {}), "model.backbone")
        mono = build_dataclass(MonoConfig, d.pop("mono", {}), "model.mono")
        cascade = build_dataclass(CascadeConfig, d.pop("cascade", {}), "model.cascade")
        cfg = build_dataclass(cls, d, "model")
        cfg.backbone, cfg.mono, cfg.cascade = backbone, mono, cascade
        cfg.validate()
        return cfg

    def validate(self) -> None:
        b = self.backbone
        if b.kind not in ("cnn", "vit"):
            raise BadInput(f"model.backbone.kind must be 'cnn' or 'vit', not {b.kind!r}")
        if b.stride < 1 or b.stride & (b.stride - 1):
            raise BadInput(f"model.backbone.stride must be a power of two, not {b.stride}")
        if b.kind == "vit" and not (b.vit_source and b.vit_weights):
            raise BadInput("a 'vit' backbone needs vit_source and a local vit_weights file")
        if self.mono.kind not in ("cnn", "depth_anything"):
            raise BadInput(f"model.mono.kind must be 'cnn' or 'depth_anything', not {self.mono.kind!r}")
        if not (isinstance(self.mono.levels, int) and 2 <= self.mono.levels <= 8):
            raise BadInput(f"model.mono.levels must be an integer from 2 to 8, not {self.mono.levels!r}")
        if self.mono.kind == "depth_anything" and not self.mono.weights:
            raise BadInput("a 'depth_anything' monocular prior needs a local weights folder")
        if b.channels % self.corr_groups:
            raise BadInput(f"backbone channels ({b.channels}) must be a multiple of corr_groups ({self.corr_groups})")
        if self.token_dim % self.transformer_heads:
            raise BadInput("token_dim must be a multiple of transformer_heads")
        c = self.cascade
        if not (c.coarse_spacing_px > 0 and c.fine_spacing_px > 0 and c.min_level_px >= 8):
            raise BadInput("model.cascade: spacings must be positive and min_level_px at least 8")
        if not c.reach_sigma_factor >= 0:
            raise BadInput(f"model.cascade.reach_sigma_factor must be 0 or more, not {c.reach_sigma_factor}")
        m = c.min_coarse_level
        if not (isinstance(m, int) and m >= 1 and m & (m - 1) == 0):
            raise BadInput(f"model.cascade.min_coarse_level must be a power of two (1, 2, 4, …), not {m!r}")
        r = c.refine_hypotheses
        if not (isinstance(r, int) and (r == 0 or 2 <= r <= self.num_hypotheses)):
            raise BadInput(f"model.cascade.refine_hypotheses must be 0 (= K) or from 2 to K = {self.num_hypotheses}, "
                           f"not {r!r}")
        parse_fusion(self.fusion)
        if self.datum not in DATUM_MODES:
            raise BadInput(f"datum mode must be one of {DATUM_MODES}, not {self.datum!r}")


def parse_fusion(mode: str) -> tuple[str, float | None]:
    """``"fixed:0.5"`` → ("fixed", 0.5); other modes → (mode, None)."""
    if mode in FUSION_MODES:
        return mode, None
    if isinstance(mode, str) and mode.startswith("fixed:"):
        try:
            w = float(mode.split(":", 1)[1])
        except ValueError:
            w = float("nan")
        if 0.0 <= w <= 1.0:
            return "fixed", w
    raise BadInput(f"fusion mode must be learned, mv-only, mono-only or fixed:W with 0 ≤ W ≤ 1, not {mode!r}")


def build_dataclass(cls, d: dict, where: str):
    """``cls(**d)`` for a JSON object, refusing unknown keys with a BadInput naming ``where``."""
    if not isinstance(d, dict):
        raise BadInput(f"{where} must be a JSON object")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise BadInput(f"{where}: unknown key(s) {unknown}; known: {sorted(names)}")
    return cls(**d)
