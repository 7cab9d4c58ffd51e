"""Statistics of a set of height errors e = H − H* (metres): one implementation for every frame and stratum.

Used by :mod:`georay.evaluation.score` (the whole tile, absolute and aligned frames) and by
:mod:`georay.evaluation.strata` (each slope bin and land-cover class). Definitions:

- **MAE** = mean |e|; **RMSE** = √mean e²; **bias** = mean e (``bias_mean_m``) and median e
  (``bias_median_m``, also ``median_m``); positive bias: the DSM lies above the reference.
- **NMAD** = 1.4826 · median |e − median e| (a robust σ: equal to σ for Gaussian errors).
- **z68, z90** = the 68th and 90th percentiles of |e| (numpy's linear interpolation between
  order statistics); **LE90** = z90, the 90 % linear error of the mapping standards. For
  zero-mean Gaussian errors z68 ≈ 0.99 σ and z90 ≈ 1.64 σ.
- **PAG^c_τ** = share of the reference-valid cells whose DSM height is within τ (< τ strictly),
  unpredicted cells counting as misses; **completeness_τ** is the same rule at the field's
  thresholds 0.5, 1 and 3 m (DFC2019 reports it at 1 m); **correctness_τ** = share of the
  DSM's scored cells (those where the reference has a height to judge by) within τ. Hence
  completeness = correctness × coverage.
"""

from __future__ import annotations

import numpy as np

from georay.evaluation.json_number import json_number

PAG_THRESHOLDS_M = (2.5, 7.5)
FIELD_THRESHOLDS_M = (0.5, 1.0, 3.0)
NMAD_SCALE = 1.4826
STAT_KEYS = ("mae_m", "rmse_m", "median_m", "nmad_m", "bias_mean_m", "bias_median_m", "le90_m", "z68_m", "z90_m")


def error_stats(err: np.ndarray) -> dict:
    """MAE, RMSE, bias (mean, median), NMAD, LE90, z68 and z90 of errors in metres, and the count ``n``.

    Args:
        err: errors e = H − H* (metres), any shape, finite.

    Returns:
        ``{key: float or None for key in STAT_KEYS, "n": int}`` (None for an empty set).
    """
    err = np.asarray(err, float).ravel()
    if not err.size:
        return {**dict.fromkeys(STAT_KEYS), "n": 0}
    med = float(np.median(err))
    z68, z90 = np.percentile(np.abs(err), [68.0, 90.0])
    return {
        "mae_m": json_number(np.mean(np.abs(err))),
        "rmse_m": json_number(np.sqrt(np.mean(err**2))),
        "median_m": json_number(med),
        "nmad_m": json_number(NMAD_SCALE * np.median(np.abs(err - med))),
        "bias_mean_m": json_number(np.mean(err)),
        "bias_median_m": json_number(med),
        "le90_m": json_number(z90),
        "z68_m": json_number(z68),
        "z90_m": json_number(z90),
        "n": int(err.size),
    }


def pag_c(err_eval: np.ndarray, n_val: int, thresholds=PAG_THRESHOLDS_M) -> dict:
    """Share in % of ``n_val`` cells whose error is below τ, for each τ (keys ``f"{τ:g}"``).

    Args:
        err_eval: errors (metres) of the predicted pixels, any shape.
        n_val: the denominator: |Ω_val| for PAG^c and completeness (unpredicted pixels count as
            failures), the number of scored DSM cells for correctness.
    """
    a = np.abs(np.asarray(err_eval, float).ravel())
    return {f"{t:g}": json_number(100.0 * np.count_nonzero(a < t) / n_val) if n_val else None for t in thresholds}


def frame_metrics(err_eval: np.ndarray, n_val: int) -> dict:
    """:func:`error_stats` plus ``completeness_pct`` and ``correctness_pct`` at :data:`FIELD_THRESHOLDS_M`.

    Args:
        err_eval: errors (metres) of the cells both the DSM and the reference have.
        n_val: the reference-valid cells of the same set (the completeness denominator).
    """
    err_eval = np.asarray(err_eval, float).ravel()
    return {
        **error_stats(err_eval),
        "completeness_pct": pag_c(err_eval, n_val, FIELD_THRESHOLDS_M),
        "correctness_pct": pag_c(err_eval, err_eval.size, FIELD_THRESHOLDS_M),
    }
