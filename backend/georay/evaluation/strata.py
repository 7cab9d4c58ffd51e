"""The field's metrics per terrain-slope bin and per land-cover group, in the absolute and aligned frames.

A stratum is a set of reference cells. Slope is computed from the reference itself with its
cell size: ``slope = atan(|∇H*|)`` in degrees, ∇ by :func:`numpy.gradient` (central differences
inside, one-sided at the edges; undefined next to a reference hole), binned at
:data:`SLOPE_EDGES_DEG` (0–5, 5–10, 10–25, 25–45, ≥ 45°). Land cover is the group map of
:mod:`georay.evaluation.land_cover`.

In each stratum s, with ``Ω_val(s)`` its reference-valid cells, the metrics of
:func:`georay.evaluation.error_metrics.frame_metrics` are taken over the errors of the cells whose
reference cell lies in s, with completeness over |Ω_val(s)|, plus ``n_val``, ``n_eval`` and
``coverage_pct``. In the aligned frame the DSM pixel p pairs with the reference at p − t_xy, so
each error takes the stratum of that cell (the stratum map shifted by the alignment, rounded
to whole pixels: nearest neighbour).
"""

from __future__ import annotations

import numpy as np

from georay.evaluation.error_metrics import frame_metrics
from georay.evaluation.json_number import json_number
from georay.evaluation.land_cover import COVER_GROUPS, NO_CLASS
from georay.evaluation.resample import shift_raster

SLOPE_EDGES_DEG = (5.0, 10.0, 25.0, 45.0)
SLOPE_BINS = ("0-5", "5-10", "10-25", "25-45", "45+")


def slope_deg(reference: np.ndarray, pixel_size_m: tuple[float, float]) -> np.ndarray:
    """[H, W] terrain slope in degrees of a height raster (NaN where a neighbour has no height).

    Args:
        reference: [H, W] heights (metres), NaN where absent.
        pixel_size_m: (x, y) cell size in metres.
    """
    ref = np.asarray(reference, float)
    if min(ref.shape) < 2:
        return np.full(ref.shape, np.nan)
    d_row, d_col = np.gradient(ref, pixel_size_m[1], pixel_size_m[0])
    return np.degrees(np.arctan(np.hypot(d_row, d_col)))


def slope_bins(slope: np.ndarray) -> np.ndarray:
    """[H, W] int8 index into :data:`SLOPE_BINS` (:data:`NO_CLASS` where the slope is undefined)."""
    ok = np.isfinite(slope)
    return np.where(ok, np.digitize(np.where(ok, slope, 0.0), SLOPE_EDGES_DEG), NO_CLASS).astype(np.int8)


def shifted_labels(labels: np.ndarray, alignment) -> np.ndarray:
    """The stratum of the reference cell each DSM pixel pairs with under an accepted alignment."""
    if alignment is None or not alignment.accepted:
        return labels
    d_row, d_col = (-round(v) for v in alignment.shift_px)
    moved = shift_raster(np.where(labels == NO_CLASS, np.nan, labels.astype(float)), (d_row, d_col))
    return np.where(np.isfinite(moved), moved, NO_CLASS).astype(np.int8)


def stratified(error: np.ndarray, error_labels: np.ndarray, ref_labels: np.ndarray, names) -> dict:
    """Field metrics of each stratum.

    Args:
        error: [H, W] errors (metres), NaN outside Ω_eval.
        error_labels: [H, W] stratum index of the reference cell each error pixel pairs with.
        ref_labels: [H, W] stratum index of each reference-valid cell, :data:`NO_CLASS` elsewhere.
        names: the strata's names, by index.

    Returns:
        ``{name: {"n_val", "n_eval", "coverage_pct", **frame_metrics}}``.
    """
    ok = np.isfinite(error)
    out = {}
    for i, name in enumerate(names):
        n_val = int(np.count_nonzero(ref_labels == i))
        e = error[ok & (error_labels == i)]
        out[name] = {"n_val": n_val, "n_eval": int(e.size),
                     "coverage_pct": json_number(100.0 * e.size / n_val) if n_val else None, **frame_metrics(e, n_val)}
    return out


def strata_metrics(reference: np.ndarray, valid: np.ndarray, pixel_size_m, error: np.ndarray, error_reg: np.ndarray,
                   alignment=None, cover: np.ndarray | None = None) -> dict:
    """Every field metric by slope bin and (with a class map) by land-cover group, both frames.

    Args:
        reference: [H, W] the reference heights the slope is computed from (metres).
        valid: [H, W] bool, Ω_val (the reference cells that are scored).
        pixel_size_m: (x, y) cell size in metres.
        error, error_reg: [H, W] absolute and aligned errors, NaN outside their Ω_eval.
        alignment: the :class:`georay.evaluation.alignment.Alignment` (or None).
        cover: optional [H, W] index into :data:`COVER_GROUPS`, :data:`NO_CLASS` where unlabelled.

    Returns:
        ``{"slope": {"bins_deg", "undefined_cells", "abs", "aln"}, "cover": None or
        {"groups", "unlabelled_cells", "abs", "aln"}}``; ``abs``/``aln`` as :func:`stratified`.
    """
    out = {}
    for key, labels, names in (("slope", slope_bins(slope_deg(reference, pixel_size_m)), SLOPE_BINS),
                               ("cover", cover, COVER_GROUPS)):
        if labels is None:
            out[key] = None
            continue
        ref_labels = np.where(valid, labels, NO_CLASS)
        out[key] = {
            "abs": stratified(error, labels, ref_labels, names),
            "aln": stratified(error_reg, shifted_labels(labels, alignment), ref_labels, names),
        }
        unplaced = int(np.count_nonzero(valid & (labels == NO_CLASS)))
        out[key].update({"bins_deg": [0.0, *SLOPE_EDGES_DEG], "undefined_cells": unplaced} if key == "slope"
                        else {"groups": list(COVER_GROUPS), "unlabelled_cells": unplaced})
    return out
