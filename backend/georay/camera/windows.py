"""Source windows: the pixels of a source view that a reference window's rays can reach.

One definition serves training (crops of a fixed size) and inference (each window's crops).
Windows are ``(col0, row0, width, height)`` in full-image GDAL pixels; a height bracket is
``(lo_m, hi_m)`` metres in the RPC frame.
"""

from __future__ import annotations

import math

import numpy as np

from georay.camera.rpc import RPCModel
from georay.errors import BadInput


def source_window(ref_rpc: RPCModel, src_rpc: RPCModel, ref_window, bracket, margin_px: int = 16,
                  size: tuple[int, int] | None = None) -> tuple[int, int, int, int]:
    """The source window covering every ray of a reference window through a height bracket.

    The reference window's corners, edge midpoints and centre are traced at both ends of the
    bracket into the source view; their bounding box plus ``margin_px`` on each side is the
    window. With ``size`` the window has that size instead, centred on that box (rays outside
    it are masked by the network, not wrong).

    Args:
        ref_rpc, src_rpc: reference and source cameras (full-image pixels).
        ref_window: reference ``(col0, row0, width, height)`` px.
        bracket: ``(lo_m, hi_m)`` heights, metres (RPC frame).
        margin_px: pixels added around the traced box on every side.
        size: ``(width, height)`` px of the window to return, or None for the box itself.

    Returns:
        ``(col0, row0, width, height)`` source pixels.

    Raises:
        BadInput: a ray could not be traced into the source view (inconsistent RPCs).
    """
    c0, r0, w, h = ref_window
    cols = np.array([c0, c0 + w, c0, c0 + w, c0 + w / 2, c0, c0 + w, c0 + w / 2, c0 + w / 2])
    rows = np.array([r0, r0, r0 + h, r0 + h, r0 + h / 2, r0 + h / 2, r0 + h / 2, r0, r0 + h])
    hs = np.concatenate([np.full(cols.size, bracket[0]), np.full(cols.size, bracket[1])])
    lon, lat = ref_rpc.localize(np.concatenate([cols, cols]), np.concatenate([rows, rows]), hs)
    qc, qr = src_rpc.project(lon, lat, hs)
    if not (np.all(np.isfinite(qc)) and np.all(np.isfinite(qr))):
        raise BadInput("a window's rays could not be traced into a source view (RPCs inconsistent?)")
    box = (int(math.floor(qc.min())) - margin_px, int(math.floor(qr.min())) - margin_px,
           int(math.ceil(qc.max() - qc.min())) + 2 * margin_px, int(math.ceil(qr.max() - qr.min())) + 2 * margin_px)
    if size is None:
        return box
    width, height = int(size[0]), int(size[1])
    return (box[0] - (width - box[2]) // 2, box[1] - (height - box[3]) // 2, width, height)
