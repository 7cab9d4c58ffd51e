"""The SatGauge metrics of a DSM (and its σ) against a reference on one grid (DESIGN.md §6).

This module holds the error metrics, their composition into one result (:func:`score_arrays`),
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
  with an acceptance guard (:mod:`georay.evaluation.alignment`). Registered error:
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

Every result carries the control budget ``k`` (number of control points used before scoring).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from georay.errors import BadInput
from georay.evaluation.alignment import DEFAULT_MAX_SHIFT_M, align
from georay.evaluation.json_number import json_number
from georay.evaluation.reference import read_scoring_inputs
from georay.evaluation.resample import shift_raster
from georay.evaluation.uncertainty import uncertainty_metrics

PAG_THRESHOLDS_M = (2.5, 7.5)
EDGE_STEP_M = 2.0
EDGE_DILATION_PX = 2


def error_stats(err: np.ndarray) -> dict:
    """MAE, RMSE, median and NMAD (1.4826 · median |e − median e|) of errors in metres, and count."""
    err = np.asarray(err, float).ravel()
    if not err.size:
        return {"mae_m": None, "rmse_m": None, "median_m": None, "nmad_m": None, "n": 0}
    med = float(np.median(err))
    return {
        "mae_m": json_number(np.mean(np.abs(err))),
        "rmse_m": json_number(np.sqrt(np.mean(err**2))),
        "median_m": json_number(med),
        "nmad_m": json_number(1.4826 * np.median(np.abs(err - med))),
        "n": int(err.size),
    }


def pag_c(err_eval: np.ndarray, n_val: int, thresholds=PAG_THRESHOLDS_M) -> dict:
    """PAG^c_τ in %: errors on the predicted pixels below τ, over all reference-valid pixels.

    Args:
        err_eval: errors (metres) of the predicted pixels, any shape.
        n_val: |Ω_val|, the number of reference-valid pixels (unpredicted ones count as failures).
    """
    a = np.abs(np.asarray(err_eval, float).ravel())
    return {f"{t:g}": json_number(100.0 * np.count_nonzero(a < t) / n_val) if n_val else None for t in thresholds}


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
                 k: int = 0, max_shift_m: float = DEFAULT_MAX_SHIFT_M, seed: int = 0) -> ScoreResult:
    """Every metric of DESIGN.md §6 for one DSM (definitions in the module docstring).

    Args:
        dsm: [H, W] heights H (metres), NaN where not predicted.
        reference: [H, W] reference heights H* (metres, same grid and vertical datum), NaN where absent.
        pixel_size_m: (x, y) pixel size in metres of the (north-up) grid.
        sigma: optional [H, W] predicted 1-sigma height uncertainty (metres).
        k: control budget (number of control points applied to the DSM before scoring).
        max_shift_m: maxt, half-size of the alignment's x/y window (metres).
        seed: seed of the alignment's pixel sample (results are deterministic for a seed).

    Returns:
        :class:`ScoreResult`; ``metrics`` has ``k``, ``counts``, ``abs``, ``aln``, ``alignment``,
        ``reg``, ``pag_c_pct``, ``pag_c_abs_pct``, ``coverage_pct``, ``rf_pct``, ``edges`` and,
        with σ, ``uncertainty``.
    """
    dsm = np.asarray(dsm, float)
    reference = np.asarray(reference, float)
    if dsm.shape != reference.shape:
        raise ValueError(f"DSM {dsm.shape} and reference {reference.shape} are not on one grid")
    val = np.isfinite(reference)
    ev = val & np.isfinite(dsm)
    n_val, n_eval = int(val.sum()), int(ev.sum())
    error = np.where(ev, dsm - reference, np.nan)
    e = error[ev]
    metrics: dict = {"k": int(k), "counts": {"omega_val": n_val, "omega_eval": n_eval, "pixels": int(dsm.size)}}
    metrics["coverage_pct"] = json_number(100.0 * n_eval / n_val) if n_val else None
    metrics["abs"] = error_stats(e)
    metrics["pag_c_abs_pct"] = pag_c(e, n_val)
    alignment = align(dsm, reference, pixel_size_m, max_shift_m, seed=seed) if n_eval else None
    metrics["alignment"] = alignment.to_dict() if alignment is not None else None
    metrics["reg"] = 1.0 if alignment is not None and alignment.accepted else 0.0
    ref_reg = _registered_reference(reference, alignment)
    ev_reg = np.isfinite(ref_reg) & np.isfinite(dsm)
    error_reg = np.where(ev_reg, dsm - ref_reg, np.nan)
    e_reg = error_reg[ev_reg]
    metrics["aln"] = error_stats(e_reg)
    metrics["pag_c_pct"] = pag_c(e_reg, n_val)
    metrics["rf_pct"] = relief_fidelity(dsm[ev], reference[ev])
    metrics["edges"] = _edge_metrics(reference, ref_reg, error, error_reg, ev, ev_reg)
    if sigma is not None:
        sigma = np.asarray(sigma, float)
        if sigma.shape != dsm.shape:
            raise ValueError(f"σ {sigma.shape} is not on the DSM grid {dsm.shape}")
        ok = ev & np.isfinite(sigma) & (sigma > 0)
        metrics["uncertainty"] = uncertainty_metrics(error[ok], sigma[ok]) if ok.any() else None
        metrics["counts"]["omega_sigma"] = int(ok.sum())
    return ScoreResult(metrics=metrics, error=error, error_reg=error_reg)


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
    ``coverage_pct``, ``rf_pct``, ``edge_mae_m`` and, with σ, ``nll``, ``cov68_pct``,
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
                k: int | None = None, max_shift_m: float = DEFAULT_MAX_SHIFT_M, log=None):
    """Read a DSM (and σ) and a reference onto the DSM's grid and datum, and score them.

    Args:
        dsm_path, reference_path, sigma_path, reference_crs, reference_datum, dsm_datum, log: as
            :func:`georay.evaluation.reference.read_scoring_inputs`.
        k: control budget label (control points applied to the DSM); None = the DSM's own
            ``GEORAY_CONTROL_K`` tag (see :func:`control_budget`).
        max_shift_m: alignment window half-size (metres).

    Returns:
        (:class:`ScoreResult`, inputs dict with files, CRSs, datums and the grid, the DSM's grid).

    Raises:
        BadInput: every unusable file or parameter, before anything is computed.
    """
    if max_shift_m < 0 or not math.isfinite(max_shift_m):
        raise BadInput(f"--max-shift-m must be a non-negative number of metres, not {max_shift_m}")
    inputs = read_scoring_inputs(dsm_path, reference_path, sigma_path, reference_crs, reference_datum, dsm_datum, log)
    grid = inputs.dsm.grid
    k_source = "given" if k is not None else "the DSM's tags"
    k = control_budget(inputs.dsm.tags) if k is None else k
    px = min(grid.pixel_size_m)
    if 0 < max_shift_m < 2 * px and log:
        log(f"--max-shift-m {max_shift_m:g} m is under 2 pixels ({px:g} m): the alignment cannot pass its interior check")
    result = score_arrays(inputs.dsm.data, inputs.reference, grid.pixel_size_m, sigma=inputs.sigma, k=k,
                          max_shift_m=max_shift_m)
    return result, {**inputs.info, "k": int(k), "k_source": k_source, "max_shift_m": float(max_shift_m)}, grid


def control_budget(tags: dict) -> int:
    """How many control points corrected a DSM, from its tags (``georay control`` writes
    ``GEORAY_CONTROL_K``; older files only ``GEORAY_CONTROL_POINTS``); 0 for an uncorrected DSM."""
    for key in ("GEORAY_CONTROL_POINTS", "GEORAY_CONTROL_K", "CONTROL_BUDGET_K"):
        value = str((tags or {}).get(key, "")).strip()
        if value.isdigit() and int(value) > 0:
            return int(value)
    return 0
