"""The bounded 3-DoF alignment of a DSM onto a reference, with its acceptance guard (DESIGN.md §6).

As the IARPA CORE3D ``align3d`` scorer: a translation t = (t_x, t_y, t_z), modelling the DSM as
``H(x) ≈ H*(x − t_xy) + t_z`` (t is the DSM's displacement from the reference: east, north, up).
x/y are searched on the pixel lattice inside the bounded window |t_x|, |t_y| ≤ maxt metres (a
lattice of about 21 × 21 steps, refined to 1 px around the best, then a sub-pixel pattern search
down to 1/16 px); for every candidate, t_z is the median of ``d(p) = H(p) − H*(p − t_xy)`` and the
objective is J(t_xy) = mean |d(p) − t_z|, over a fixed random sample of predicted pixels (at most
:data:`ALIGN_SAMPLE` on the lattice, :data:`SUBPIXEL_SAMPLE` sub-pixel) and over all pixels for
the final t_z. The reference is the one resampled (bilinear), so the DSM's own noise is never
smoothed by the registration.

Acceptance guard: the alignment is accepted when all of (1) overlap: at the optimum at least
:data:`MIN_OVERLAP` of Ω_eval stays paired (and at least :data:`MIN_OVERLAP_PX` pixels);
(2) interior: the optimum lies at least one pixel inside the window on both axes (an optimum on
the edge means the true offset may lie outside it); (3) distinct: J at the best lattice shift <
:data:`DISTINCT_RATIO` × the median of J over the window's boundary (else x/y is not observable:
a flat or noise-dominated tile); (4) no worse: the aligned MAE is ≤ Abs. MAE. With maxt = 0 only
t_z is fitted and (2), (3) do not apply.

:func:`registered_error` gives the error under any translation in this convention (also that of
xDEM's Nuth & Kääb, :mod:`georay.evaluation.coreg_xdem`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from georay.evaluation.json_number import json_number
from georay.evaluation.resample import shift_raster

DEFAULT_MAX_SHIFT_M = 10.0
ALIGN_SAMPLE = 10_000
SUBPIXEL_SAMPLE = 100_000
MIN_OVERLAP = 0.5
MIN_OVERLAP_PX = 64
DISTINCT_RATIO = 0.9
COARSE_STEPS = 10
SUBPIXEL_STEPS_PX = (0.5, 0.25, 0.125, 0.0625)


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
            "shift_m": {"east": json_number(self.shift_m[0]), "north": json_number(self.shift_m[1]),
                        "up": json_number(self.tz_m)},
            "shift_px": {"row": json_number(self.shift_px[0]), "col": json_number(self.shift_px[1])},
            "objective_m": json_number(self.objective_m),
            "boundary_objective_m": json_number(self.boundary_objective_m),
            "overlap_fraction": json_number(self.overlap_fraction),
            "max_shift_m": self.max_shift_m,
            "candidate_mae_m": json_number(self.mae_m),
        }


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
    window = (int(math.floor(max_shift_m / py + 1e-9)), int(math.floor(max_shift_m / px + 1e-9)))
    searched = bool(window[0] or window[1])
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(np.isfinite(dsm))
    srows, scols = _pixel_sample(rows, cols, rng, ALIGN_SAMPLE)
    shift, j_int, boundary = _lattice_search(dsm, reference, srows, scols, window)
    if searched:
        frows, fcols = _pixel_sample(rows, cols, rng, SUBPIXEL_SAMPLE)
        shift = _subpixel_search(dsm, reference, frows, fcols, shift, window)
    tz, mae, overlap, checks = _guard(dsm, reference, shift, window, j_int, boundary)
    failed = [_reasons(max_shift_m, overlap)[name] for name, ok in checks.items() if ok is False]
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


def registered_error(dsm: np.ndarray, reference: np.ndarray, shift_m: tuple[float, float], tz_m: float,
                     pixel_size_m: tuple[float, float]) -> np.ndarray:
    """The error ``H(p) − t_z − H*(p − t_xy)`` under a translation t given in metres (any coregistration's).

    Args:
        dsm, reference: [H, W] metres, NaN where absent, same north-up grid.
        shift_m: (t_x, t_y) metres east/north, the DSM's displacement from the reference (as
            :attr:`Alignment.shift_m`).
        tz_m: t_z metres, the DSM above the reference.
        pixel_size_m: (x, y) pixel size in metres.

    Returns:
        [H, W] float64 metres, NaN where a pixel is unpaired (the reference resampled bilinearly).
    """
    shift_px = (-shift_m[1] / pixel_size_m[1], shift_m[0] / pixel_size_m[0])
    return dsm - shift_raster(reference, (-shift_px[0], -shift_px[1])) - tz_m


def _pixel_sample(rows: np.ndarray, cols: np.ndarray, rng, n: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``n`` of the pixels (rows, cols), drawn without replacement and kept in order."""
    if rows.size <= n:
        return rows, cols
    pick = np.sort(rng.choice(rows.size, n, replace=False))
    return rows[pick], cols[pick]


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


def _axis_lattice(m: int, step: int) -> np.ndarray:
    """Shifts −m … m every ``step`` pixels, always with −m, 0 and m."""
    return np.unique(np.concatenate([np.arange(-m, m + 1, step), [-m, 0, m]]))


def _lattice_search(dsm, reference, srows, scols, window) -> tuple[np.ndarray, float, float | None]:
    """The best integer shift over the sampled pixels: coarse lattice, then every pixel around the best.

    Args:
        dsm, reference: [H, W] metres, NaN where absent.
        srows, scols: [N] the sampled DSM pixels.
        window: (m_row, m_col) half-size of the search window in pixels.

    Returns:
        ([2] float shift (d_row, d_col) pixels, J there in metres, median J over the window's
        boundary in metres or None when only t_z is fitted).
    """
    m_row, m_col = window
    sdsm = dsm[srows, scols].astype(np.float32)
    n_sample_eval = int(np.count_nonzero(np.isfinite(reference[srows, scols])))
    padded = np.pad(reference, ((m_row, m_row), (m_col, m_col)), constant_values=np.nan).astype(np.float32)

    def objective(shifts: np.ndarray):
        dr = m_row - shifts[:, 0:1]
        dc = m_col - shifts[:, 1:2]
        diff = sdsm[None, :] - padded[srows[None, :] + dr, scols[None, :] + dc]
        return _centred_objective(diff, n_sample_eval)

    step = max(1, int(math.ceil(max(m_row, m_col) / COARSE_STEPS)))
    rr, cc = np.meshgrid(_axis_lattice(m_row, step), _axis_lattice(m_col, step), indexing="ij")
    coarse = np.stack([rr.ravel(), cc.ravel()], axis=1)
    j_coarse = _batched(objective, coarse)
    best, j_int = _best(coarse, j_coarse)
    on_edge = (np.abs(coarse[:, 0]) == m_row) | (np.abs(coarse[:, 1]) == m_col)
    ring = j_coarse[on_edge & np.isfinite(j_coarse)]
    boundary = float(np.median(ring)) if (m_row or m_col) and ring.size else None
    if step > 1:
        fr, fc = np.meshgrid(np.arange(-step, step + 1), np.arange(-step, step + 1), indexing="ij")
        fine = np.stack([fr.ravel() + best[0], fc.ravel() + best[1]], axis=1)
        fine = fine[(np.abs(fine[:, 0]) <= m_row) & (np.abs(fine[:, 1]) <= m_col)]
        best, j_int = _best(fine, _batched(objective, fine))
    return best.astype(float), j_int, boundary


def _subpixel_search(dsm, reference, frows, fcols, shift, window) -> np.ndarray:
    """Pattern search from ``shift`` in steps of :data:`SUBPIXEL_STEPS_PX`, bilinear on the reference.

    Args:
        dsm, reference: [H, W] metres, NaN where absent.
        frows, fcols: [N] the sampled DSM pixels.
        shift: [2] starting shift (d_row, d_col) pixels.
        window: (m_row, m_col) half-size of the search window in pixels.

    Returns:
        [2] the refined shift (d_row, d_col) pixels.
    """
    m_row, m_col = window
    fdsm = dsm[frows, fcols].astype(np.float32)
    n_fine_eval = int(np.count_nonzero(np.isfinite(reference[frows, fcols])))
    fpad = np.pad(reference, ((m_row + 1, m_row + 1), (m_col + 1, m_col + 1)), constant_values=np.nan).astype(np.float32)
    flat = fpad.ravel()
    base = (frows + m_row + 1) * fpad.shape[1] + (fcols + m_col + 1)

    def objective(candidates: np.ndarray):
        diff = fdsm[None, :] - np.stack([_shifted_samples(flat, base, fpad.shape[1], s) for s in candidates])
        return _centred_objective(diff, n_fine_eval)[0]

    j_here = objective(shift[None])[0]
    for delta in SUBPIXEL_STEPS_PX:
        moved = True
        while moved:
            moved = False
            offsets = np.array([(a, b) for a in (-delta, 0, delta) for b in (-delta, 0, delta) if a or b])
            cand = shift[None] + offsets
            cand = cand[(np.abs(cand[:, 0]) <= m_row) & (np.abs(cand[:, 1]) <= m_col)]
            if not cand.size:
                break
            j = objective(cand)
            k = int(np.argmin(j))
            if j[k] < j_here - 1e-12:
                shift, j_here, moved = cand[k], j[k], True
    return shift


def _shifted_samples(flat: np.ndarray, base: np.ndarray, width: int, shift) -> np.ndarray:
    """[N] float32 bilinear samples of a padded reference (``flat``, ``width`` columns) at ``base`` − ``shift``.

    Every sample sits on a pixel centre, so one shift has one set of bilinear weights.
    """
    r, c = -float(shift[0]), -float(shift[1])
    r0, c0 = math.floor(r), math.floor(c)
    fr, fc = r - r0, c - c0
    out = np.zeros(base.shape, np.float32)
    for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        if w > 0:
            out += np.float32(w) * flat[base + (r0 + dr) * width + (c0 + dc)]
    return out


def _guard(dsm, reference, shift, window, j_int: float, boundary: float | None) -> tuple[float, float, float, dict]:
    """The final t_z and MAE over every pixel at ``shift``, and the acceptance guard's checks.

    Returns:
        (t_z metres, MAE metres, paired fraction of Ω_eval, checks: condition → bool or None).
    """
    m_row, m_col = window
    n_eval = int(np.count_nonzero(np.isfinite(reference) & np.isfinite(dsm)))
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
        "interior": bool(abs(shift[0]) <= m_row - 1 and abs(shift[1]) <= m_col - 1) if (m_row or m_col) else None,
        "distinct": None if boundary is None else bool(j_int < DISTINCT_RATIO * boundary),
        "no_worse": bool(mae <= abs_mae + 1e-9) if n_paired else False,
    }
    return tz, mae, overlap, checks


def _reasons(max_shift_m: float, overlap: float) -> dict:
    """The plain-words reason of each failed guard check."""
    return {
        "overlap": f"less than {MIN_OVERLAP:.0%} of the predicted pixels stay paired after the shift ({overlap:.0%})",
        "interior": f"the best shift lies on the edge of the ±{max_shift_m:g} m search window, so the true offset may be larger",
        "distinct": "the fit hardly depends on the horizontal shift (flat or noise-dominated tile): x/y is not observable",
        "no_worse": "the translation does not lower the error",
    }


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
