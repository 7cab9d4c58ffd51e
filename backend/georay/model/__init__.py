"""The GeoRay network (DESIGN.md §4): ray geometry, backbones, heads, checkpoints.

Importing this package imports torch; the CLI imports it late.
"""

from georay.model.checkpoint import load_model, resolve_device, save_model
from georay.model.config import BackboneConfig, ModelConfig, MonoConfig
from georay.model.network import BATCH_KEYS, GeoRayModel, collate, make_batch
from georay.model.rays import Bracket, RayGeometry, Window, compute_ray_geometry, source_window_for

__all__ = [
    "BATCH_KEYS", "BackboneConfig", "Bracket", "GeoRayModel", "ModelConfig", "MonoConfig", "RayGeometry",
    "Window", "collate", "compute_ray_geometry", "load_model", "make_batch", "resolve_device", "save_model",
    "source_window_for",
]
