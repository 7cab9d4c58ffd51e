"""The embedded default model, shipped as package data (safetensors with its config, a model card).

Found through :mod:`importlib.resources`, so an installed backend finds it as well as a source
checkout does. Importing this module imports no torch.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

MODEL_FILE = "georay_default.safetensors"


def default_model_path() -> Path:
    """Path of the embedded default model file."""
    return Path(str(files(__name__) / MODEL_FILE))
