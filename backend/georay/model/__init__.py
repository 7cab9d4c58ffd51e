"""The GeoRay network (DESIGN.md §4): ray geometry, backbones, heads, checkpoints.

Inference on one reference window (what ``georay reconstruct`` calls)::

    from georay.model import load_model, resolve_device

    model, info = load_model(default_model_path(), resolve_device("auto"))  # georay.embedded
    out = model.infer(ref_crop, [src_crop_1, ...], ref_rpc, [src_rpc_1, ...],
                      ref_window, [src_window_1, ...], (lo_m, hi_m), fusion=None, datum=None)
    # out["height_m"], out["sigma_m"], out["valid"], out["cols"], out["rows"]: [H // s, W // s]

- crops are numpy [h, w] digital numbers cut from the full images at the windows
  (col0, row0, width, height) px; RPCs are the full-image cameras (pointing corrections applied);
  the bracket (lo_m, hi_m) is in metres, RPC frame, found without the reference truth;
- ``model.stride`` s: output pixel (i, j) is the reference pixel (cols[i, j], rows[i, j]), the centre
  of an s × s block; heights are float64 metres above the ellipsoid, σ metres (1σ);
- source windows should cover every ray of the reference window through the bracket
  (:func:`georay.camera.windows.source_window` gives one, of a chosen size if need be); rays
  outside a source window are masked.

Training uses ``GeoRayModel.forward(batch)`` on batches of :func:`make_batch` (keys
:data:`BATCH_KEYS`) and :mod:`georay.training.train`. Importing this package imports torch; the CLI
imports it late.
"""

from georay.model.checkpoint import load_model, resolve_device, save_model
from georay.model.config import BackboneConfig, ModelConfig, MonoConfig
from georay.model.network import BATCH_KEYS, GeoRayModel, collate, make_batch
from georay.model.rays import Bracket, RayGeometry, Window, compute_ray_geometry

__all__ = [
    "BATCH_KEYS", "BackboneConfig", "Bracket", "GeoRayModel", "ModelConfig", "MonoConfig", "RayGeometry",
    "Window", "collate", "compute_ray_geometry", "load_model", "make_batch", "resolve_device", "save_model",
]
