"""Model checkpoints: one safetensors file holding the weights and the model configuration.

The configuration (JSON, in the safetensors metadata) rebuilds the model, so a checkpoint
needs nothing else. Frozen pretrained weights (a ViT, a Depth-Anything prior) are not copied
in: the configuration names their local files. Loading refuses a corrupted file, a file that
is not a GeoRay model and weights that do not fit the architecture, with a BadInput message.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from georay.errors import BadInput
from georay.model.config import ModelConfig

FORMAT = "georay-model"
FORMAT_VERSION = "1"


def checkpoint_state(model) -> dict[str, torch.Tensor]:
    """The model's state dict without its frozen pretrained parts, contiguous and on the CPU."""
    frozen = model.frozen_keys()
    return {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items() if k not in frozen}


def save_model(model, path: str | os.PathLike, info: dict | None = None) -> Path:
    """Write ``model`` (weights + config + optional ``info``) to ``path`` atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": json.dumps(model.cfg.to_dict()),
            "info": json.dumps(info or {})}
    tmp = path.with_name(f".{path.name}.partial")
    save_file(checkpoint_state(model), str(tmp), metadata=meta)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | os.PathLike) -> tuple[ModelConfig, dict[str, torch.Tensor], dict]:
    """(config, weights, info) of a checkpoint file, validated; BadInput when unusable."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: model file not found")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:
        raise BadInput(f"{path}: not a readable safetensors model file (corrupted or truncated?): "
                       f"{type(exc).__name__}: {exc}") from None
    if meta.get("format") != FORMAT or "config" not in meta:
        raise BadInput(f"{path}: a safetensors file, but not a GeoRay model (no GeoRay configuration inside)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise BadInput(f"{path}: GeoRay model format {meta.get('format_version')!r}; this version reads {FORMAT_VERSION}")
    try:
        cfg = ModelConfig.from_dict(json.loads(meta["config"]))
        info = json.loads(meta.get("info", "{}"))
    except (json.JSONDecodeError, TypeError) as exc:
        raise BadInput(f"{path}: the model configuration inside is unreadable ({exc})") from None
    return cfg, tensors, info


def load_weights(model, tensors: dict[str, torch.Tensor], source: str) -> None:
    """Load checkpoint tensors into ``model``; BadInput unless every key and shape fits."""
    expected = checkpoint_state(model)
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    wrong = sorted(k for k in set(expected) & set(tensors) if expected[k].shape != tensors[k].shape)
    if missing or extra or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if extra:
            parts.append(f"{len(extra)} unexpected (e.g. {extra[0]})")
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} of the wrong shape (e.g. {k}: {tuple(tensors[k].shape)} "
                         f"instead of {tuple(expected[k].shape)})")
        raise BadInput(f"{source}: weights do not fit the architecture its configuration describes: "
                       + "; ".join(parts))
    bad = [k for k, v in tensors.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise BadInput(f"{source}: weights hold NaN or inf values (e.g. {bad[0]}); the file is damaged")
    model.load_state_dict(tensors, strict=False)


def load_model(path: str | os.PathLike, device="cpu"):
    """Rebuild the model a checkpoint describes and load its weights.

    Returns:
        (model in eval mode on ``device``, info dict saved with it).
    """
    from georay.model.network import GeoRayModel

    cfg, tensors, info = read_checkpoint(path)
    model = GeoRayModel(cfg)
    load_weights(model, tensors, str(path))
    return model.to(device).eval(), info


def resolve_device(name: str = "auto") -> torch.device:
    """``auto`` → CUDA when this torch build has a usable GPU, else CPU; or ``cpu`` / ``cuda[:i]``."""
    if name in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise BadInput("device 'cuda' was asked for, but this backend's torch has no usable CUDA "
                       "(install a CUDA build of torch into the backend venv, or use --device cpu)")
    if name not in ("cpu",) and not name.startswith("cuda"):
        raise BadInput(f"device must be auto, cpu or cuda, not {name!r}")
    return torch.device(name)
