"""SatGauge scoring of a DSM (and its σ) against a reference (DESIGN.md §6).

Pure math: [H, W] arrays on one grid in, plain dicts out. Files are read by
:mod:`georay.evaluation.reference`; reports are written by :mod:`georay.evaluation.report`.

Notation. ``H`` is the DSM, ``H*`` the reference, both metres in one vertical datum, NaN where
absent. ``Ω_val = {p : H*(p) finite}`` (reference-valid pixels) and
``Ω_eval = Ω_val ∩ {p : H(p) finite}`` (pixels the method predicted). The absolute-frame error
is ``e = H − H*`` on ``Ω_eval``.

Metrics (one implementation each, used for single DSMs and for every tile):

- **Abs. MAE** = mean over Ω_eval of |e| (no registration), metres.
- **Alignment** (as the IARPA CORE3D ``align3d`` scorer): a 3-DoF translation t = (t_x, t_y, t_z),
  modelling the DSM as ``H(x) ≈ H*(x − t_xy) + t_z`` (t is the DSM's displacement from the
  reference: east, north, up). x/y are searched on the pixel lattice inside the bounded window
  |t_x|, |t_y| ≤ maxt metres (a lattice of about 21 × 21 steps, refined to 1 px around the
  best, then a sub-pixel pattern search down to 1/16 px); for every candidate, t_z is the
  median of ``d(p) = H(p) − H*(p − t_xy)`` and the objective is J(t_xy) = mean |d(p) − t_z|,
  over a fixed random sample of predicted pixels (at most :data:`ALIGN_SAMPLE` on the lattice,
  :data:`SUBPIXEL_SAMPLE` sub-pixel) and over all pixels for the final t_z. The reference is the
  one resampled (bilinear), so the DSM's own noise is never smoothed by the registration.
  Registered error: ``H_reg(p) − H*(p) := H(p) − t_z − H*(p − t_xy)``.
- **Acceptance guard**: the alignment is accepted when all of
  (1) overlap: at the optimum at least :data:`MIN_OVERLAP` of Ω_eval stays paired (and at least
  :data:`MIN_OVERLAP_PX` pixels); (2) interior: the optimum lies at least one pixel inside the
  window on both axes (an optimum on the edge means the true offset may lie outside it);
  (3) distinct: J at the best lattice shift < :data:`DISTINCT_RATIO` × the median of J over the
  window's boundary (else x/y is not observable: a flat or noise-dominated tile); (4) no worse:
  the aligned MAE is ≤ Abs. MAE. With maxt = 0 only t_z is fitted and (2), (3) do not apply.
  A rejected alignment earns no credit: then H_reg = H.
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
- **With σ** (1-sigma height uncertainty, metres) on Ω_σ = Ω_eval ∩ {σ finite, σ > 0}:
  absolute-frame residual r = e; relief-frame residual r̃ = e − median(e).
  Gaussian NLL = mean of ½ ln(2π σ²) + r²/(2σ²) in nats (both frames);
  interval coverage at level q = 100 · fraction of |r| ≤ z_q σ with z_q = Φ⁻¹((1 + q)/2),
  q ∈ {0.683, 0.95} (both frames) and a reliability curve over q = 0.05 … 0.95, 0.99;
  sparsification: remove the fraction f ∈ {0, 0.01, …, 0.99} of pixels with the largest σ and
  take the MAE of |r| of the rest; the oracle removes the largest |r| first;
  AUSE = ∫₀^0.99 (MAE_σ(f) − MAE_oracle(f)) df (trapezoid), metres, absolute frame
  (``ause_m``) and relief frame (``ause_relief_m``). 0 means σ orders errors perfectly.

Every result carries the control budget ``k`` (number of control points used before scoring).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

PAG_THRESHOLDS_M = (2.5, 7.5)
INTERVAL_LEVELS = (0.683, 0.95)
RELIABILITY_LEVELS = tuple(np.round(np.arange(0.05, 0.951, 0.05), 2).tolist()) + (0.99,)
SPARSIFICATION_FRACTIONS = np.round(np.arange(0.0, 0.991, 0.01), 2)
DEFAULT_MAX_SHIFT_M = 10.0
ALIGN_SAMPLE = 10_000
SUBPIXEL_SAMPLE = 100_000
MIN_OVERLAP = 0.5
MIN_OVERLAP_PX = 64
DISTINCT_RATIO = 0.9
COARSE_STEPS = 10
EDGE_STEP_M = 2.0
EDGE_DILATION_PX = 2


@dataclasses.dataclass
class Alignment:
    """A bounded 3-DoF translation of the DSM onto the reference.

    Attributes:
        shift_px: (d_row, d_col) pixels; DSM pixel (row, col) pairs with the reference at
            (row − d_row, col − d_col). Rows grow southwards, so d_row = −t_y / pixel height.
        shift_m: (t_x, t_y) metres east/north: the DSM's horizontal displacement from the reference.
        tz_m: vertical offset t_z (metres) of the DSM above the reference after the shift.
        accepted: the acceptance guard's verdict.
        checks: each guard condition → bool (None when it does not apply).
        reason: plain-words reason when rejected, else "".
        objective_m: J at the optimum (metres, sampled pixels).
        boundary_objective_m: median J over the window boundary (metres; None for maxt = 0).
        overlap_fraction: paired fraction of Ω_eval at the optimum.
        max_shift_m: the window half-size maxt.
        mae_m: MAE after the translation (all pixels), whether accepted or not.
    """

    shift_px: tuple[float, float]
    shift_m: tuple[float, float]
    tz_m: float
    accepted: bool
    checks: dict
    reason: str
    objective_m: float
    boundary_objective_m: float | None
    overlap_fraction: float
    max_shift_m: float
    mae_m: float

    def to_dict(self) -> dict:
        """JSON-ready fields."""
        return {
            "accepted": self.accepted,
            "reason": self.reason,
            "checks": self.checks,
            "shift_m": {"east": _num(self.shift_m[0]), "north": _num(self.shift_m[1]), "up": _num(self.tz_m)},
            "shift_px": {"row": _num(self.shift_px[0]), "col": _num(self.shift_px[1])},
            "objective_m": _num(self.objective_m),
            "boundary_objective_m": _num(self.boundary_objective_m),
            "overlap_fraction": _num(self.overlap_fraction),
            "max_shift_m": self.max_shift_m,
            "candidate_mae_m": _num(self.mae_m),
        }


def _num(value) -> float | None:
    """A float for JSON, None for NaN/inf (undefined)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def bilinear(array: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Sample ``array`` [H, W] at fractional (rows, cols); pixel centres at integers.

    A sample is NaN when it lies outside the centres' hull or when any neighbour with non-zero
    weight is NaN, so nodata never leaks into a value.
    """
    h, w = array.shape
    rows = np.asarray(rows, float)
    cols = np.asarray(cols, float)
    inside = (rows >= 0) & (rows <= h - 1) & (cols >= 0) & (cols <= w - 1)
    r0 = np.clip(np.floor(rows), 0, h - 1).astype(np.intp)
    c0 = np.clip(np.floor(cols), 0, w - 1).astype(np.intp)
    fr = np.where(inside, rows - r0, 0.0)
    fc = np.where(inside, cols - c0, 0.0)
    r1 = np.minimum(r0 + 1, h - 1)
    c1 = np.minimum(c0 + 1, w - 1)
    out = np.zeros(rows.shape)
    valid = inside.copy()
    for rr, cc, wt in ((r0, c0, (1 - fr) * (1 - fc)), (r0, c1, (1 - fr) * fc), (r1, c0, fr * (1 - fc)), (r1, c1, fr * fc)):
        v = array[rr, cc]
        used = wt > 0
        valid &= ~(used & np.isnan(v))
        out += np.where(used, v, 0.0) * wt
    out[~valid] = np.nan
    return out


def _centred_objective(diff: np.ndarray, n_ref: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of ``diff`` [B, N] (NaN = unpaired): (J, t_z, paired fraction).

    t_z is the row median, J the mean absolute deviation from it; J is inf when fewer than
    :data:`MIN_OVERLAP` × ``n_ref`` entries are paired.
    """
    s = np.sort(diff, axis=1)  # NaN last
    n = np.sum(np.isfinite(s), axis=1)
    lo = np.maximum((n - 1) // 2, 0)
    hi = np.maximum(n // 2, 0)
    idx = np.arange(s.shape[0])
    med = 0.5 * (s[idx, lo] + s[idx, hi])
    dev = np.abs(s - med[:, None])
    j = np.nansum(dev, axis=1) / np.maximum(n, 1)
    frac = n / max(n_ref, 1)
    j = np.where((frac >= MIN_OVERLAP) & (n >= min(MIN_OVERLAP_PX, n_ref)) & (n > 0), j, np.inf)
    return j, med, frac


def align(dsm: np.ndarray, reference: np.ndarray, pixel_size_m: tuple[float, float], max_shift_m: float,
          seed: int = 0) -> Alignment:
    """Bounded 3-DoF translation of ``dsm`` onto ``reference`` with the acceptance guard.

    The reference, not the DSM, is resampled: DSM pixel p is paired with ``H*(p − t_xy)``, so the
    DSM's own noise is never smoothed by interpolation (which would flatter a noisy DSM and pull
    the sub-pixel search towards half-pixel shifts).

    Args:
        dsm, reference: [H, W] metres, NaN where absent, same grid (north-up).
        pixel_size_m: (x, y) pixel size in metres.
        max_shift_m: maxt, the half-size of the x/y search window in metres (0: z only).
        seed: seed of the pixel sample used during the search.

    Returns:
        The :class:`Alignment` (see the module docstring for the search and the guard).
    """
    px, py = pixel_size_m
    m_col = int(math.floor(max_shift_m / px + 1e-9))
    m_row = int(math.floor(max_shift_m / py + 1e-9))
    searched = bool(m_row or m_col)
    n_eval = int(np.count_nonzero(np.isfinite(reference) & np.isfinite(dsm)))
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(np.isfinite(dsm))

    def sample(n):
        if rows.size <= n:
            return rows, cols
        pick = np.sort(rng.choice(rows.size, n, replace=False))
        return rows[pick], cols[pick]

    srows, scols = sample(ALIGN_SAMPLE)
    sdsm = dsm[srows, scols].astype(np.float32)
    n_sample_eval = int(np.count_nonzero(np.isfinite(reference[srows, scols])))
    padded = np.pad(reference, ((m_row, m_row), (m_col, m_col)), constant_values=np.nan).astype(np.float32)

    def integer_objective(shifts: np.ndarray):
        dr = m_row - shifts[:, 0:1]
        dc = m_col - shifts[:, 1:2]
        diff = sdsm[None, :] - padded[srows[None, :] + dr, scols[None, :] + dc]
        return _centred_objective(diff, n_sample_eval)

    def lattice(m: int, step: int) -> np.ndarray:
        return np.unique(np.concatenate([np.arange(-m, m + 1, step), [-m, 0, m]]))

    step = max(1, int(math.ceil(max(m_row, m_col) / COARSE_STEPS)))
    rr, cc = np.meshgrid(lattice(m_row, step), lattice(m_col, step), indexing="ij")
    coarse = np.stack([rr.ravel(), cc.ravel()], axis=1)
    j_coarse = _batched(integer_objective, coarse)
    best, j_int = _best(coarse, j_coarse)
    on_edge = (np.abs(coarse[:, 0]) == m_row) | (np.abs(coarse[:, 1]) == m_col)
    ring = j_coarse[on_edge & np.isfinite(j_coarse)]
    boundary = float(np.median(ring)) if searched and ring.size else None
    if step > 1:
        fr, fc = np.meshgrid(np.arange(-step, step + 1), np.arange(-step, step + 1), indexing="ij")
        fine = np.stack([fr.ravel() + best[0], fc.ravel() + best[1]], axis=1)
        fine = fine[(np.abs(fine[:, 0]) <= m_row) & (np.abs(fine[:, 1]) <= m_col)]
        j_fine = _batched(integer_objective, fine)
        best, j_int = _best(fine, j_fine)
    shift = best.astype(float)

    if searched:  # sub-pixel pattern search on a larger sample, bilinear on the reference
        frows, fcols = sample(SUBPIXEL_SAMPLE)
        fdsm = dsm[frows, fcols].astype(np.float32)
        n_fine_eval = int(np.count_nonzero(np.isfinite(reference[frows, fcols])))
        fpad = np.pad(reference, ((m_row + 1, m_row + 1), (m_col + 1, m_col + 1)), constant_values=np.nan).astype(np.float32)
        flat = fpad.ravel()
        base = (frows + m_row + 1) * fpad.shape[1] + (fcols + m_col + 1)

        def shifted_reference(s):
            # every sample sits on a pixel centre, so one shift has one set of bilinear weights
            r, c = -float(s[0]), -float(s[1])
            r0, c0 = math.floor(r), math.floor(c)
            fr, fc = r - r0, c - c0
            out = np.zeros(base.shape, np.float32)
            for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
                if w > 0:
                    out += np.float32(w) * flat[base + (r0 + dr) * fpad.shape[1] + (c0 + dc)]
            return out

        def subpixel_objective(candidates: np.ndarray):
            diff = fdsm[None, :] - np.stack([shifted_reference(s) for s in candidates])
            return _centred_objective(diff, n_fine_eval)[0]

        j_here = subpixel_objective(shift[None])[0]
        for delta in (0.5, 0.25, 0.125, 0.0625):
            moved = True
            while moved:
                moved = False
                offsets = np.array([(a, b) for a in (-delta, 0, delta) for b in (-delta, 0, delta) if a or b])
                cand = shift[None] + offsets
                cand = cand[(np.abs(cand[:, 0]) <= m_row) & (np.abs(cand[:, 1]) <= m_col)]
                if not cand.size:
                    break
                j = subpixel_objective(cand)
                k = int(np.argmin(j))
                if j[k] < j_here - 1e-12:
                    shift, j_here, moved = cand[k], j[k], True

    # final t_z and MAE over every pixel
    diff = dsm - shift_raster(reference, -shift)
    paired = np.isfinite(diff)
    n_paired = int(paired.sum())
    tz = float(np.median(diff[paired])) if n_paired else math.nan
    mae = float(np.mean(np.abs(diff[paired] - tz))) if n_paired else math.nan
    abs_err = (dsm - reference)[np.isfinite(dsm) & np.isfinite(reference)]
    abs_mae = float(np.mean(np.abs(abs_err))) if abs_err.size else math.nan
    overlap = n_paired / max(n_eval, 1)
    checks = {
        "overlap": bool(overlap >= MIN_OVERLAP and n_paired >= min(MIN_OVERLAP_PX, max(n_eval, 1))),
        "interior": bool(abs(shift[0]) <= m_row - 1 and abs(shift[1]) <= m_col - 1) if searched else None,
        "distinct": None if boundary is None else bool(j_int < DISTINCT_RATIO * boundary),
        "no_worse": bool(mae <= abs_mae + 1e-9) if n_paired else False,
    }
    reasons = {
        "overlap": f"less than {MIN_OVERLAP:.0%} of the predicted pixels stay paired after the shift ({overlap:.0%})",
        "interior": f"the best shift lies on the edge of the ±{max_shift_m:g} m search window, so the true offset may be larger",
        "distinct": "the fit hardly depends on the horizontal shift (flat or noise-dominated tile): x/y is not observable",
        "no_worse": "the translation does not lower the error",
    }
    failed = [reasons[name] for name, ok in checks.items() if ok is False]
    return Alignment(
        shift_px=(float(shift[0]), float(shift[1])),
        shift_m=(float(shift[1] * px), float(-shift[0] * py) + 0.0),
        tz_m=tz,
        accepted=not failed,
        checks=checks,
        reason="; ".join(failed),
        objective_m=j_int,
        boundary_objective_m=boundary,
        overlap_fraction=float(overlap),
        max_shift_m=float(max_shift_m),
        mae_m=mae,
    )


def _best(shifts: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, float]:
    """The shift of least objective; ties (within 1e-9 relative) go to the smallest shift."""
    low = float(np.min(j))
    tied = np.nonzero(j <= low + 1e-9 * (1.0 + abs(low)))[0] if np.isfinite(low) else np.arange(len(j))
    pick = tied[int(np.argmin(np.hypot(shifts[tied, 0], shifts[tied, 1])))]
    return shifts[pick], low


def _batched(fn, shifts: np.ndarray, budget: int = 4_000_000) -> np.ndarray:
    """``fn(shifts)[0]`` evaluated in batches of at most ``budget`` gathered values."""
    n = max(1, budget // max(1, ALIGN_SAMPLE))
    return np.concatenate([fn(shifts[i : i + n])[0] for i in range(0, len(shifts), n)])


def shift_raster(array: np.ndarray, shift_px) -> np.ndarray:
    """``array`` [H, W] resampled at (row + d_row, col + d_col): exact for integer shifts, bilinear otherwise."""
    dr, dc = float(shift_px[0]), float(shift_px[1])
    h, w = array.shape
    if dr == int(dr) and dc == int(dc):
        dr, dc = int(dr), int(dc)
        out = np.full(array.shape, np.nan)
        rs, re_ = max(0, -dr), min(h, h - dr)
        cs, ce = max(0, -dc), min(w, w - dc)
        if rs < re_ and cs < ce:
            out[rs:re_, cs:ce] = array[rs + dr : re_ + dr, cs + dc : ce + dc]
        return out
    rows, cols = np.mgrid[0:h, 0:w]
    return bilinear(array, rows + dr, cols + dc)


def error_stats(err: np.ndarray) -> dict:
    """MAE, RMSE, median and NMAD (1.4826 · median |e − median e|) of errors in metres, and count."""
    err = np.asarray(err, float).ravel()
    if not err.size:
        return {"mae_m": None, "rmse_m": None, "median_m": None, "nmad_m": None, "n": 0}
    med = float(np.median(err))
    return {
        "mae_m": _num(np.mean(np.abs(err))),
        "rmse_m": _num(np.sqrt(np.mean(err**2))),
        "median_m": _num(med),
        "nmad_m": _num(1.4826 * np.median(np.abs(err - med))),
        "n": int(err.size),
    }


def pag_c(err_eval: np.ndarray, n_val: int, thresholds=PAG_THRESHOLDS_M) -> dict:
    """PAG^c_τ in %: errors on the predicted pixels below τ, over all reference-valid pixels.

    Args:
        err_eval: errors (metres) of the predicted pixels, any shape.
        n_val: |Ω_val|, the number of reference-valid pixels (unpredicted ones count as failures).
    """
    a = np.abs(np.asarray(err_eval, float).ravel())
    return {f"{t:g}": _num(100.0 * np.count_nonzero(a < t) / n_val) if n_val else None for t in thresholds}


def relief_fidelity(dsm_eval: np.ndarray, ref_eval: np.ndarray) -> float | None:
    """RF in %: 100 · (P95 − P5 of the DSM) / (P95 − P5 of the reference), same pixels."""
    if dsm_eval.size < 2:
        return None
    p_dsm = np.percentile(dsm_eval, [5, 95])
    p_ref = np.percentile(ref_eval, [5, 95])
    spread = p_ref[1] - p_ref[0]
    return _num(100.0 * (p_dsm[1] - p_dsm[0]) / spread) if spread > 0 else None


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


def sparsification(abs_err: np.ndarray, order: np.ndarray, fractions=SPARSIFICATION_FRACTIONS) -> np.ndarray:
    """MAE of the pixels left after removing the fraction f ranked first by ``order``.

    Args:
        abs_err: [N] absolute errors (metres).
        order: [N] permutation ranking the pixels, first removed first (largest σ first, or
            largest |error| first for the oracle).
        fractions: removed fractions in [0, 1).

    Returns:
        [len(fractions)] MAE in metres.
    """
    e = np.asarray(abs_err, float)[order]
    n = e.size
    tail = np.concatenate([np.cumsum(e[::-1])[::-1], [0.0]])  # tail[i] = sum of e[i:]
    removed = np.minimum(np.floor(np.asarray(fractions) * n).astype(int), n - 1)
    return tail[removed] / (n - removed)


def ause(abs_err: np.ndarray, sigma: np.ndarray, fractions=SPARSIFICATION_FRACTIONS,
         sigma_order: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Area under the sparsification error: (AUSE in metres, σ curve, oracle curve).

    Args:
        abs_err: [N] absolute errors (metres); sigma: [N] predicted σ (metres).
        sigma_order: optional precomputed ``argsort(-sigma, stable)``.
    """
    if sigma_order is None:
        sigma_order = np.argsort(-np.asarray(sigma, float), kind="stable")
    by_sigma = sparsification(abs_err, sigma_order, fractions)
    oracle = sparsification(np.sort(abs_err)[::-1], np.arange(abs_err.size), fractions)
    gap = by_sigma - oracle
    area = float(np.sum(0.5 * (gap[1:] + gap[:-1]) * np.diff(fractions)))
    return area, by_sigma, oracle


def interval_coverage(residual: np.ndarray, sigma: np.ndarray, levels) -> dict:
    """Empirical coverage in % of the central Gaussian intervals ±z_q σ, for each level q."""
    from scipy.special import ndtri

    a = np.abs(residual)
    return {f"{q:g}": _num(100.0 * np.mean(a <= ndtri(0.5 + q / 2.0) * sigma)) for q in levels}


def gaussian_nll(residual: np.ndarray, sigma: np.ndarray) -> float | None:
    """Mean Gaussian negative log-likelihood (nats) of residuals (m) under N(0, σ²)."""
    return _num(np.mean(0.5 * np.log(2 * np.pi * sigma**2) + residual**2 / (2 * sigma**2)))


def uncertainty_metrics(err: np.ndarray, sigma: np.ndarray) -> dict:
    """NLL, interval coverage, reliability and sparsification of σ, in both frames.

    Args:
        err: [N] absolute-frame errors H − H* (metres) on Ω_σ.
        sigma: [N] predicted 1-sigma (metres), finite and > 0.
    """
    relief = err - np.median(err)
    out = {"n": int(err.size), "sigma_mean_m": _num(np.mean(sigma))}
    order = np.argsort(-sigma, kind="stable")
    for frame, r in (("abs", err), ("relief", relief)):
        area, curve, oracle = ause(np.abs(r), sigma, sigma_order=order)
        out[frame] = {
            "nll": gaussian_nll(r, sigma),
            "interval_coverage_pct": interval_coverage(r, sigma, INTERVAL_LEVELS),
            "reliability_pct": interval_coverage(r, sigma, RELIABILITY_LEVELS),
            "z_rms": _num(np.sqrt(np.mean((r / sigma) ** 2))),
            "ause_m": _num(area),
            "sparsification_mae_m": [float(v) for v in curve],
            "oracle_mae_m": [float(v) for v in oracle],
        }
    out["fractions"] = [float(f) for f in SPARSIFICATION_FRACTIONS]
    out["reliability_levels"] = list(RELIABILITY_LEVELS)
    return out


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
    metrics["coverage_pct"] = _num(100.0 * n_eval / n_val) if n_val else None
    metrics["abs"] = error_stats(e)
    metrics["pag_c_abs_pct"] = pag_c(e, n_val)
    if n_eval:
        alignment = align(dsm, reference, pixel_size_m, max_shift_m, seed=seed)
        metrics["alignment"] = alignment.to_dict()
        metrics["reg"] = 1.0 if alignment.accepted else 0.0
    else:
        alignment = None
        metrics["alignment"] = None
        metrics["reg"] = 0.0
    if alignment is not None and alignment.accepted:
        # H_reg − H* at DSM pixel p is H(p) − t_z − H*(p − t_xy): the reference is resampled
        ref_reg = shift_raster(reference, (-alignment.shift_px[0], -alignment.shift_px[1])) + alignment.tz_m
    else:
        ref_reg = reference
    ev_reg = np.isfinite(ref_reg) & np.isfinite(dsm)
    error_reg = np.where(ev_reg, dsm - ref_reg, np.nan)
    e_reg = error_reg[ev_reg]
    metrics["aln"] = error_stats(e_reg)
    metrics["pag_c_pct"] = pag_c(e_reg, n_val)
    metrics["rf_pct"] = relief_fidelity(dsm[ev], reference[ev])
    edges = discontinuity_mask(reference)
    edges_reg = edges if ref_reg is reference else discontinuity_mask(ref_reg)
    metrics["edges"] = {
        "step_threshold_m": EDGE_STEP_M,
        "dilation_px": EDGE_DILATION_PX,
        "edge_pixels": int(np.count_nonzero(edges & ev)),
        "edge_mae_m": error_stats(error_reg[edges_reg & ev_reg])["mae_m"],
        "edge_mae_abs_m": error_stats(error[edges & ev])["mae_m"],
        "smooth_mae_m": error_stats(error_reg[~edges_reg & ev_reg])["mae_m"],
    }
    if sigma is not None:
        sigma = np.asarray(sigma, float)
        if sigma.shape != dsm.shape:
            raise ValueError(f"σ {sigma.shape} is not on the DSM grid {dsm.shape}")
        ok = ev & np.isfinite(sigma) & (sigma > 0)
        metrics["uncertainty"] = uncertainty_metrics(error[ok], sigma[ok]) if ok.any() else None
        metrics["counts"]["omega_sigma"] = int(ok.sum())
    return ScoreResult(metrics=metrics, error=error, error_reg=error_reg)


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


LOWER_IS_BETTER = {"abs_mae_m", "aln_mae_m", "edge_mae_m", "nll", "ause_m"}


def bootstrap_mean(values: np.ndarray, n_boot: int = 2000, seed: int = 0) -> tuple[float | None, list]:
    """Unweighted mean over tiles and its 95 % percentile bootstrap interval (tiles resampled).

    Args:
        values: [T] one number per tile (NaN: undefined for that tile, left out).

    Returns:
        (mean, [low, high]); None entries when no tile has a value.
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return None, [None, None]
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    return _num(v.mean()), [_num(np.percentile(means, 2.5)), _num(np.percentile(means, 97.5))]


def summarize_tiles(rows: list[dict], n_boot: int = 2000, seed: int = 0) -> dict:
    """Per-method tile means with bootstrap intervals, and paired comparisons of methods.

    Args:
        rows: one dict per (method, tile) with keys ``method``, ``tile`` and the
            :func:`headline` keys.

    Returns:
        ``{"methods": {method: {"n_tiles", "means": {key: {"mean", "ci95", "n"}}}},
        "paired": [{"a", "b", "n_tiles", "metrics": {key: {"mean_diff", "ci95", "p_value",
        "a_better", "n"}}}]}``; differences are a − b over the tiles both scored; the p-value is
        a two-sided paired sign-flip permutation test (exact up to 2^12 tiles' sign patterns,
        else 20 000 random flips).
    """
    methods = list(dict.fromkeys(r["method"] for r in rows))
    keys = [k for k in dict.fromkeys(k for r in rows for k in r) if k not in ("method", "tile", "k")]
    out = {"methods": {}, "paired": []}
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        means = {}
        for key in keys:
            vals = np.array([_nan(r.get(key)) for r in mine])
            mean, ci = bootstrap_mean(vals, n_boot, seed)
            means[key] = {"mean": mean, "ci95": ci, "n": int(np.isfinite(vals).sum())}
        out["methods"][m] = {"n_tiles": len(mine), "means": means}
    for i, a in enumerate(methods):
        for b in methods[i + 1 :]:
            ra = {r["tile"]: r for r in rows if r["method"] == a}
            rb = {r["tile"]: r for r in rows if r["method"] == b}
            tiles = [t for t in ra if t in rb]
            comp = {}
            for key in keys:
                d = np.array([_nan(ra[t].get(key)) - _nan(rb[t].get(key)) for t in tiles])
                d = d[np.isfinite(d)]
                mean, ci = bootstrap_mean(d, n_boot, seed)
                better = (d < 0) if key in LOWER_IS_BETTER else (d > 0)
                comp[key] = {
                    "mean_diff": mean,
                    "ci95": ci,
                    "p_value": _num(sign_flip_p(d, seed)) if d.size else None,
                    "a_better": int(better.sum()),
                    "n": int(d.size),
                }
            out["paired"].append({"a": a, "b": b, "n_tiles": len(tiles), "metrics": comp})
    return out


def _nan(v) -> float:
    return math.nan if v is None else float(v)


def sign_flip_p(d: np.ndarray, seed: int = 0) -> float:
    """Two-sided p-value of a paired sign-flip permutation test of mean(d) = 0."""
    d = np.asarray(d, float)
    n = d.size
    observed = abs(d.mean())
    if n <= 12:
        signs = 1 - 2 * ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1)
    else:
        signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(20_000, n))
    stats = np.abs((signs * d[None, :]).mean(axis=1))
    return float(np.mean(stats >= observed - 1e-12))


# --- files: one DSM, or many tiles -------------------------------------------------------------

TILE_COLUMNS = ("dsm", "sigma", "reference", "method", "tile")
REFERENCE_NAMES = ("reference", "ref", "truth", "gt")
REFERENCE_SUFFIXES = (".tif", ".tiff", ".las", ".laz", ".vrt")


def score_files(dsm_path, reference_path, sigma_path=None, reference_crs=None, reference_datum=None, dsm_datum=None,
                k: int = 0, max_shift_m: float = DEFAULT_MAX_SHIFT_M, log=None):
    """Read a DSM (and σ) and a reference, bring the reference onto the DSM grid and datum, score.

    Args:
        dsm_path: DSM GeoTIFF (heights in metres; vertical datum from ``dsm_datum``, else its
            ``VERTICAL_DATUM`` tag, else the WGS84 ellipsoid).
        reference_path: raster in any CRS, or ``.las``/``.laz``.
        sigma_path: optional σ raster on the DSM's grid.
        reference_crs: CRS of the reference when its file has none (or to override it).
        reference_datum: vertical datum of the reference when its file does not say.
        dsm_datum: vertical datum of the DSM (overrides its tag).
        k: control budget label.
        max_shift_m: alignment window half-size maxt (metres).
        log: optional callable(message) for warnings.

    Returns:
        (:class:`ScoreResult`, inputs dict with files, CRSs, datums and the grid).

    Raises:
        BadInput: every unusable file or parameter, before anything is computed.
    """
    from georay.errors import BadInput
    from georay.evaluation.reference import (
        DATUM_TAG,
        check_same_grid,
        load_reference,
        parse_datum,
        read_raster,
        resolve_datum,
    )

    if max_shift_m < 0 or not math.isfinite(max_shift_m):
        raise BadInput(f"--max-shift-m must be a non-negative number of metres, not {max_shift_m}")
    dsm = read_raster(dsm_path, "DSM")
    if not dsm.grid.crs.is_projected:
        raise BadInput(f"DSM {dsm_path} is not on a projected grid in metres ({dsm.grid.crs}): reproject it to UTM first")
    if not np.isfinite(dsm.data).any():
        raise BadInput(f"DSM {dsm_path} has no valid height (all nodata)")
    datum, datum_source = resolve_datum(dsm_datum, dsm.tags, dsm.grid.crs, f"DSM {dsm_path}")
    if dsm_datum is not None and DATUM_TAG in dsm.tags and parse_datum(dsm.tags[DATUM_TAG]) != datum and log:
        log(f"--dsm-datum {datum} used instead of the DSM's {DATUM_TAG} tag {dsm.tags[DATUM_TAG]!r}")
    sigma = None
    if sigma_path:
        sig = read_raster(sigma_path, "σ raster")
        check_same_grid(sig, dsm.grid, "σ raster", f"DSM {dsm_path}")
        sigma = sig.data
    reference, ref_info = load_reference(reference_path, dsm.grid, datum, reference_crs, reference_datum)
    px = min(dsm.grid.pixel_size_m)
    if 0 < max_shift_m < 2 * px and log:
        log(f"--max-shift-m {max_shift_m:g} m is under 2 pixels ({px:g} m): the alignment cannot pass its interior check")
    result = score_arrays(dsm.data, reference, dsm.grid.pixel_size_m, sigma=sigma, k=k, max_shift_m=max_shift_m)
    inputs = {
        "dsm": {"path": str(dsm_path), "vertical_datum": datum, "vertical_datum_source": datum_source},
        "sigma": {"path": str(sigma_path)} if sigma_path else None,
        "reference": ref_info,
        "grid": dsm.grid.describe(),
        "k": int(k),
        "max_shift_m": float(max_shift_m),
    }
    return result, inputs, dsm.grid


def read_tiles(path) -> list[dict]:
    """The tiles to score: rows ``{"dsm", "sigma", "reference", "method", "tile"}`` (paths as strings).

    Args:
        path: a CSV file with columns ``dsm, sigma, reference[, method, tile]`` (relative paths
            are relative to the CSV's folder; ``sigma`` may be empty), or a folder holding
            ``<tile>_dsm.tif`` files, optionally in one sub-folder per method, each with an
            optional ``<tile>_sigma.tif`` beside it and a ``<tile>_reference.{tif,las,laz}``
            (or ``_ref``) beside it or in a folder above it up to ``path``.

    Raises:
        BadInput: missing file or columns, a tile without reference, duplicate (method, tile).
    """
    import csv
    from pathlib import Path

    from georay.errors import BadInput

    root = Path(path)
    rows = []
    if root.is_file():
        with open(root, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            cols = [c.strip().lower() for c in reader.fieldnames or []]
            missing = [c for c in ("dsm", "sigma", "reference") if c not in cols]
            if missing:
                raise BadInput(f"tile list {root} lacks the column(s) {', '.join(missing)} (needs dsm,sigma,reference[,method,tile])")
            for i, raw in enumerate(reader, start=2):
                rec = {k.strip().lower(): (v or "").strip() for k, v in raw.items() if k}
                if not rec.get("dsm") or not rec.get("reference"):
                    raise BadInput(f"tile list {root} line {i}: dsm and reference are required")

                def resolve(p):
                    return str(p if Path(p).is_absolute() else root.parent / p) if p else None

                rows.append({
                    "dsm": resolve(rec["dsm"]),
                    "sigma": resolve(rec.get("sigma")),
                    "reference": resolve(rec["reference"]),
                    "method": rec.get("method") or "method",
                    "tile": rec.get("tile") or Path(rec["dsm"]).stem,
                })
    elif root.is_dir():
        for dsm in sorted(root.rglob("*_dsm.tif")):
            tile = dsm.name[: -len("_dsm.tif")]
            sigma = dsm.with_name(f"{tile}_sigma.tif")
            reference = _find_reference(dsm.parent, root, tile)
            if reference is None:
                raise BadInput(
                    f"tile {tile} ({dsm}) has no reference: put {tile}_reference.tif/.las/.laz beside it or in {root}"
                )
            rel = dsm.parent.relative_to(root)
            rows.append({
                "dsm": str(dsm),
                "sigma": str(sigma) if sigma.is_file() else None,
                "reference": str(reference),
                "method": str(rel) if str(rel) != "." else "method",
                "tile": tile,
            })
    else:
        raise BadInput(f"--tiles {root} is neither a CSV file nor a folder")
    if not rows:
        raise BadInput(f"--tiles {root} lists no tile (a CSV needs rows; a folder needs <tile>_dsm.tif files)")
    seen = set()
    for r in rows:
        key = (r["method"], r["tile"])
        if key in seen:
            raise BadInput(f"--tiles {root}: tile {r['tile']!r} of method {r['method']!r} appears twice")
        seen.add(key)
    return rows


def _find_reference(folder, root, tile):
    folder = folder.resolve()
    root = root.resolve()
    while True:
        for name in REFERENCE_NAMES:
            for suffix in REFERENCE_SUFFIXES:
                candidate = folder / f"{tile}_{name}{suffix}"
                if candidate.is_file():
                    return candidate
        if folder == root or root not in folder.parents:
            return None
        folder = folder.parent
