"""The SatGauge metrics of a DSM (and its σ) against a reference on one grid (DESIGN.md §6).

This module holds the tile metrics, their composition into one result (:func:`score_arrays`),
its headline row, and :func:`score_files`, which reads the files and scores them. The
alignment is in :mod:`georay.evaluation.alignment`, the σ metrics in
:mod:`georay.evaluation.uncertainty`, tile means and comparisons in
:mod:`georay.evaluation.summary`; files are read by :mod:`georay.evaluation.reference`;
reports are written by :mod:`georay.evaluation.report`.

Notation. ``H`` is the DSM, ``H*`` the reference, both metres in one vertical datum, NaN where
absent. ``Ω_val = {p : H*(p) finite}`` (reference-valid pixels) and
``Ω_eval = Ω_val ∩ {p : H(p) finite}`` (pixels the method predicted). The absolute-frame error
is ``e = H − H*`` on ``Ω_eval``.

Metrics (one implementation each, used for single DSMs and for every tile):

- **Abs. MAE** = mean over Ω_eval of |e| (no registration), metres.
- **Alignment**: a bounded 3-DoF translation t = (t_x, t_y, t_z) of the DSM onto the reference
  with an acceptance guard (:mod:`georay.evaluation.alignment`); with ``coreg="nuth-kaab"`` xDEM's
  Nuth & Kääb shift is reported beside it, in the same convention (:mod:`georay.evaluation.coreg_xdem`,
  ``alignment.nuth_kaab``; not used for the registered error). Registered error:
  ``H_reg(p) − H*(p) := H(p) − t_z − H*(p − t_xy)``. A rejected alignment earns no credit:
  then H_reg = H.
- **Aln. MAE** = mean |H_reg − H*| over the pixels paired after registration.
  **Reg.** = 1 if accepted else 0 (over tiles: the fraction accepted).
- **PAG^c_τ** = 100 · |{p ∈ Ω_eval(H_reg) : |H_reg − H*| < τ}| / |Ω_val| in %, τ ∈ {2.5, 7.5} m;
  unpredicted pixels count as failures. Also given unregistered (``pag_c_abs_pct``).
- **Coverage** = 100 · |Ω_eval| / |Ω_val| in %.
- **RF** (relief fidelity) = 100 · (P95(H) − P5(H)) / (P95(H*) − P5(H*)) in %, both percentile
  spreads over Ω_eval (the same pixels); 100 % is ideal, undefined for a flat reference.
- **Discontinuity error**: pixels beside a reference height step of more than
  :data:`EDGE_STEP_M` between 4-neighbours (walls, roof and canopy edges; a 45° slope makes
  such a step only at 2 m GSD), dilated by :data:`EDGE_DILATION_PX` pixels, intersected with
  Ω_eval; MAE there after registration (``edge_mae_m``) and absolute (``edge_mae_abs_m``), and
  after registration on the other pixels (``smooth_mae_m``).
- **With σ** on Ω_σ = Ω_eval ∩ {σ finite, σ > 0}: Gaussian NLL, interval coverage, reliability,
  sparsification and AUSE in the absolute and relief frames (:mod:`georay.evaluation.uncertainty`).
- **What the field reports** (:mod:`georay.evaluation.error_metrics`), in ``abs`` and ``aln``:
  signed bias (mean and median of e), RMSE, NMAD, LE90, z68/z90 (68th/90th percentiles of |e|),
  completeness and correctness at 0.5/1/3 m; all of them again per terrain-slope bin and
  land-cover group in ``strata`` (:mod:`georay.evaluation.strata`).
- **Water mask** (Sat-NeRF protocol): with a class map and ``mask_water``, water cells leave
  Ω_val before anything is computed, so no metric sees them (``water_mask``).

Every result carries the control budget ``k`` (number of control points used before scoring).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from georay.errors import BadInput
from georay.evaluation.alignment import DEFAULT_MAX_SHIFT_M, align
from georay.evaluation.blunders import blunder_regions
from georay.evaluation.error_metrics import PAG_THRESHOLDS_M, error_stats, frame_metrics, pag_c  # noqa: F401 (re-exported)
from georay.evaluation.json_number import json_number
from georay.evaluation.land_cover import WATER
from georay.evaluation.reference import read_scoring_inputs
from georay.evaluation.resample import shift_raster
from georay.evaluation.strata import strata_metrics
from georay.evaluation.uncertainty import uncertainty_metrics

EDGE_STEP_M = 2.0
EDGE_DILATION_PX = 2


def relief_fidelity(dsm_eval: np.ndarray, ref_eval: np.ndarray) -> float | None:
    """RF in %: 100 · (P95 − P5 of the DSM) / (P95 − P5 of the reference), same pixels."""
    if dsm_eval.size < 2:
        return None
    p_dsm = np.percentile(dsm_eval, [5, 95])
    p_ref = np.percentile(ref_eval, [5, 95])
    spread = p_ref[1] - p_ref[0]
    return json_number(100.0 * (p_dsm[1] - p_dsm[0]) / spread) if spread > 0 else None


def discontinuity_mask(reference: np.ndarray, step_m: float = EDGE_STEP_M, dilation_px: int = EDGE_DILATION_PX) -> np.ndarray:
    """[H, W] bool: pixels next to a reference height step above ``step_m``, dilated by ``dilation_px``.

    A step is the absolute height difference (metres) between 4-neighbouring pixels; both
    pixels of a step are marked, then the mask is dilated with a 3 × 3 square.
    """
    from scipy.ndimage import binary_dilation

    ref = np.asarray(reference, float)
    mask = np.zeros(ref.shape, bool)
    with np.errstate(invalid="ignore"):
        rows = np.abs(np.diff(ref, axis=0)) > step_m
        cols = np.abs(np.diff(ref, axis=1)) > step_m
    mask[:-1] |= rows
    mask[1:] |= rows
    mask[:, :-1] |= cols
    mask[:, 1:] |= cols
    if dilation_px > 0 and mask.any():
        mask = binary_dilation(mask, structure=np.ones((3, 3), bool), iterations=dilation_px)
    return mask


@dataclasses.dataclass
class ScoreResult:
    """Metrics of one DSM plus the rasters the report draws.

    Attributes:
        metrics: JSON-ready nested dict (see :func:`score_arrays`).
        error: [H, W] float64 absolute-frame error H − H* (NaN outside Ω_eval).
        error_reg: [H, W] float64 error of H_reg (NaN outside its Ω_eval).
    """

    metrics: dict
    error: np.ndarray
    error_reg: np.ndarray


def score_arrays(dsm: np.ndarray, reference: np.ndarray, pixel_size_m: tuple[float, float], sigma: np.ndarray | None = None,
                 k: int = 0, max_shift_m: float = DEFAULT_MAX_SHIFT_M, seed: int = 0, cover: np.ndarray | None = None,
                 mask_water: bool = False) -> ScoreResult:
    """Every metric of DESIGN.md §6 for one DSM (definitions in the module docstring).

    Args:
        dsm: [H, W] heights H (metres), NaN where not predicted.
        reference: [H, W] reference heights H* (metres, same grid and vertical datum), NaN where absent.
        pixel_size_m: (x, y) pixel size in metres of the (north-up) grid.
        sigma: optional [H, W] predicted 1-sigma height uncertainty (metres).
        k: control budget (number of control points applied to the DSM before scoring).
        max_shift_m: maxt, half-size of the alignment's x/y window (metres).
        seed: seed of the alignment's pixel sample (results are deterministic for a seed).
        cover: optional [H, W] land-cover group map (:mod:`georay.evaluation.land_cover`).
        mask_water: leave the water cells of ``cover`` out of every metric (Sat-NeRF protocol).

    Returns:
        :class:`ScoreResult`; ``metrics`` has ``k``, ``counts``, ``abs``, ``aln`` (each with the
        field statistics of :func:`georay.evaluation.error_metrics.frame_metrics`), ``alignment``,
        ``reg``, ``pag_c_pct``, ``pag_c_abs_pct``, ``coverage_pct``, ``rf_pct``, ``edges``,
        ``strata`` (:func:`georay.evaluation.strata.strata_metrics`), ``water_mask``, ``blunders``
        (:func:`georay.evaluation.blunders.blunder_regions`: regions of error > 10 m and whether σ
        flags them) and, with σ, ``uncertainty``.
    """
    dsm = np.asarray(dsm, float)
    reference = np.asarray(reference, float)
    if dsm.shape != reference.shape or (cover is not None and cover.shape != dsm.shape):
        raise ValueError(f"DSM {dsm.shape}, reference {reference.shape} and classes are not on one grid")
    slope_source = reference
    reference, water_mask = _mask_water(reference, cover, mask_water)
    val = np.isfinite(reference)
    ev = val & np.isfinite(dsm)
    n_val, n_eval = int(val.sum()), int(ev.sum())
    error = np.where(ev, dsm - reference, np.nan)
    e = error[ev]
    metrics: dict = {"k": int(k), "counts": {"omega_val": n_val, "omega_eval": n_eval, "pixels": int(dsm.size)}}
    metrics["coverage_pct"] = json_number(100.0 * n_eval / n_val) if n_val else None
    metrics["water_mask"] = water_mask
    metrics["abs"] = frame_metrics(e, n_val)
    metrics["pag_c_abs_pct"] = pag_c(e, n_val)
    alignment = align(dsm, reference, pixel_size_m, max_shift_m, seed=seed) if n_eval else None
    metrics["alignment"] = alignment.to_dict() if alignment is not None else None
    metrics["reg"] = 1.0 if alignment is not None and alignment.accepted else 0.0
    ref_reg = _registered_reference(reference, alignment)
    ev_reg = np.isfinite(ref_reg) & np.isfinite(dsm)
    error_reg = np.where(ev_reg, dsm - ref_reg, np.nan)
    e_reg = error_reg[ev_reg]
    metrics["aln"] = frame_metrics(e_reg, n_val)
    metrics["pag_c_pct"] = pag_c(e_reg, n_val)
    metrics["rf_pct"] = relief_fidelity(dsm[ev], reference[ev])
    metrics["edges"] = _edge_metrics(reference, ref_reg, error, error_reg, ev, ev_reg)
    metrics["strata"] = strata_metrics(slope_source, val, pixel_size_m, error, error_reg, alignment, cover)
    if sigma is not None:
        sigma = np.asarray(sigma, float)
        if sigma.shape != dsm.shape:
            raise ValueError(f"σ {sigma.shape} is not on the DSM grid {dsm.shape}")
        ok = ev & np.isfinite(sigma) & (sigma > 0)
        metrics["uncertainty"] = uncertainty_metrics(error[ok], sigma[ok]) if ok.any() else None
        metrics["counts"]["omega_sigma"] = int(ok.sum())
    metrics["blunders"] = blunder_regions(error, sigma)
    return ScoreResult(metrics=metrics, error=error, error_reg=error_reg)


def _mask_water(reference: np.ndarray, cover: np.ndarray | None, mask_water: bool) -> tuple[np.ndarray, dict]:
    """The reference without its water cells when asked (they then leave Ω_val, hence every metric)."""
    if not mask_water:
        return reference, {"applied": False, "excluded_cells": 0}
    if cover is None:
        raise ValueError("masking water needs a land-cover map")
    water = (cover == WATER) & np.isfinite(reference)
    return np.where(water, np.nan, reference), {"applied": True, "excluded_cells": int(water.sum()),
                                                "protocol": "Sat-NeRF: water cells left out of every metric"}


def _registered_reference(reference: np.ndarray, alignment) -> np.ndarray:
    """H*(p − t_xy) + t_z under an accepted alignment (the reference is resampled), else H* itself."""
    if alignment is None or not alignment.accepted:
        return reference
    return shift_raster(reference, (-alignment.shift_px[0], -alignment.shift_px[1])) + alignment.tz_m


def _edge_metrics(reference, ref_reg, error, error_reg, ev, ev_reg) -> dict:
    """MAE on and off the reference's discontinuities, registered and absolute (metres).

    Args:
        reference, ref_reg: [H, W] the reference and its registered version (the same array
            when the alignment was rejected).
        error, error_reg: [H, W] absolute and registered errors, NaN outside their Ω_eval.
        ev, ev_reg: [H, W] bool, Ω_eval before and after registration.
    """
    edges = discontinuity_mask(reference)
    edges_reg = edges if ref_reg is reference else discontinuity_mask(ref_reg)
    return {
        "step_threshold_m": EDGE_STEP_M,
        "dilation_px": EDGE_DILATION_PX,
        "edge_pixels": int(np.count_nonzero(edges & ev)),
        "edge_mae_m": error_stats(error_reg[edges_reg & ev_reg])["mae_m"],
        "edge_mae_abs_m": error_stats(error[edges & ev])["mae_m"],
        "smooth_mae_m": error_stats(error_reg[~edges_reg & ev_reg])["mae_m"],
    }


def headline(metrics: dict) -> dict:
    """The flat row of headline numbers of one result (tile tables, means, comparisons).

    Keys: ``abs_mae_m``, ``aln_mae_m``, ``reg``, ``pag_c_2.5_pct``, ``pag_c_7.5_pct``,
    ``coverage_pct``, ``rf_pct``, ``edge_mae_m``, the field's ``abs_bias_m`` (mean), ``abs_rmse_m``,
    ``abs_nmad_m``, ``abs_le90_m``, ``aln_nmad_m``, ``aln_le90_m``, ``completeness_1_pct`` and
    ``correctness_1_pct`` (aligned frame, 1 m), ``blunder_regions`` and
    ``unflagged_blunder_regions`` (:func:`georay.evaluation.blunders.blunder_regions`) and, with σ, ``nll``, ``cov68_pct``,
    ``cov95_pct``, ``cov68_relief_pct``, ``cov95_relief_pct``, ``ause_m``. None where undefined.
    """
    row = {
        "abs_mae_m": metrics["abs"]["mae_m"],
        "aln_mae_m": metrics["aln"]["mae_m"],
        "reg": metrics["reg"],
        "pag_c_2.5_pct": metrics["pag_c_pct"]["2.5"],
        "pag_c_7.5_pct": metrics["pag_c_pct"]["7.5"],
        "coverage_pct": metrics["coverage_pct"],
        "rf_pct": metrics["rf_pct"],
        "edge_mae_m": metrics["edges"]["edge_mae_m"],
        "abs_bias_m": metrics["abs"].get("bias_mean_m"),
        "abs_rmse_m": metrics["abs"]["rmse_m"],
        "abs_nmad_m": metrics["abs"]["nmad_m"],
        "abs_le90_m": metrics["abs"].get("le90_m"),
        "aln_nmad_m": metrics["aln"]["nmad_m"],
        "aln_le90_m": metrics["aln"].get("le90_m"),
        "completeness_1_pct": metrics["aln"].get("completeness_pct", {}).get("1"),
        "correctness_1_pct": metrics["aln"].get("correctness_pct", {}).get("1"),
        "blunder_regions": metrics.get("blunders", {}).get("regions"),
        "unflagged_blunder_regions": metrics.get("blunders", {}).get("unflagged_regions"),
    }
    unc = metrics.get("uncertainty")
    if unc:
        row.update({
            "nll": unc["abs"]["nll"],
            "cov68_pct": unc["abs"]["interval_coverage_pct"]["0.683"],
            "cov95_pct": unc["abs"]["interval_coverage_pct"]["0.95"],
            "cov68_relief_pct": unc["relief"]["interval_coverage_pct"]["0.683"],
            "cov95_relief_pct": unc["relief"]["interval_coverage_pct"]["0.95"],
            "ause_m": unc["abs"]["ause_m"],
        })
    return row


def score_files(dsm_path, reference_path, sigma_path=None, reference_crs=None, reference_datum=None, dsm_datum=None,
                k: int | None = None, max_shift_m: float = DEFAULT_MAX_SHIFT_M, log=None, classes_path=None,
                classes_convention: str | None = None, mask_water: bool = False, coreg: str | None = None):
    """Read a DSM (and σ, a class raster) and a reference onto the DSM's grid and datum, and score them.

    Args:
        dsm_path, reference_path, sigma_path, reference_crs, reference_datum, dsm_datum, log: as
            :func:`georay.evaluation.reference.read_scoring_inputs`.
        k: control budget label (control points applied to the DSM); None = the DSM's own
            ``GEORAY_CONTROL_K`` tag (see :func:`control_budget`).
        max_shift_m: alignment window half-size (metres).
        classes_path, classes_convention: optional land-cover raster and its convention
            (:func:`georay.evaluation.land_cover.read_cover`).
        mask_water: leave its water cells out of every metric (needs ``classes_path``).
        coreg: also run this coregistration of the field on the same arrays and masks and report
            its shift beside the bounded search's (``metrics["alignment"]["nuth_kaab"]``;
            ``"nuth-kaab"``, needs xDEM: :mod:`georay.evaluation.coreg_xdem`). None: not run.

    Returns:
        (:class:`ScoreResult`, inputs dict with files, CRSs, datums and the grid, the DSM's grid).

    Raises:
        BadInput: every unusable file or parameter, before anything is computed.
    """
    from georay.evaluation.land_cover import read_cover

    if max_shift_m < 0 or not math.isfinite(max_shift_m):
        raise BadInput(f"--max-shift-m must be a non-negative number of metres, not {max_shift_m}")
    if mask_water and not classes_path:
        raise BadInput("--mask-water needs a class raster (--classes FILE, water = class 9 in the DFC2019 convention)")
    if coreg:
        from georay.evaluation import coreg_xdem

        coreg_xdem.require_xdem(coreg)
    inputs = read_scoring_inputs(dsm_path, reference_path, sigma_path, reference_crs, reference_datum, dsm_datum, log)
    grid = inputs.dsm.grid
    cover, classes_info = read_cover(classes_path, grid, classes_convention, log) if classes_path else (None, None)
    k_source = "given" if k is not None else "the DSM's tags"
    k = control_budget(inputs.dsm.tags) if k is None else k
    px = min(grid.pixel_size_m)
    if 0 < max_shift_m < 2 * px and log:
        log(f"--max-shift-m {max_shift_m:g} m is under 2 pixels ({px:g} m): the alignment cannot pass its interior check")
    if coreg:
        coreg_xdem.check_crs(grid.crs)
    result = score_arrays(inputs.dsm.data, inputs.reference, grid.pixel_size_m, sigma=inputs.sigma, k=k,
                          max_shift_m=max_shift_m, cover=cover, mask_water=mask_water)
    bounded = result.metrics["alignment"]
    if coreg and bounded is not None:  # the same arrays and masks as the bounded search
        reference = _mask_water(inputs.reference, cover, mask_water)[0]
        shift = coreg_xdem.nuth_kaab(inputs.dsm.data, reference, grid.transform, grid.crs)
        bounded["nuth_kaab"] = shift.to_dict(bounded)
        if shift.reason and log:
            log(f"--coreg {coreg}: {shift.reason}")
    return result, {**inputs.info, "classes": classes_info, "mask_water": bool(mask_water), "k": int(k),
                    "k_source": k_source, "max_shift_m": float(max_shift_m), "coreg": coreg}, grid


def control_budget(tags: dict) -> int:
    """How many control points corrected a DSM, from its tags (``georay control`` writes
    ``GEORAY_CONTROL_K``; older files only ``GEORAY_CONTROL_POINTS``); 0 for an uncorrected DSM."""
    for key in ("GEORAY_CONTROL_POINTS", "GEORAY_CONTROL_K", "CONTROL_BUDGET_K"):
        value = str((tags or {}).get(key, "")).strip()
        if value.isdigit() and int(value) > 0:
            return int(value)
    return 0
