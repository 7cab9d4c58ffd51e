"""Ground control of a DSM's height field (seed paper, Proposition 1 and Eq. gcp).

A DSM from RPC cameras is determined up to a height field in B = span{1, x, y}. Control points
(x_i, y_i, h_i) fix it: the correction Δ(x, y) is the least-squares fit of
``d_i = h_i − H(x_i, y_i)`` on span{1} (``scalar``: Δ = a) or span{1, x, y} (``affine``:
Δ = a + b·u + c·v with u = (x − x₀)/s, v = (y − y₀)/s, (x₀, y₀) the points' centroid and s their
RMS distance from it, in the DSM's CRS, for conditioning). The corrected DSM is ``H + Δ``.

- ``auto`` is scalar for 1–2 points and affine for 3+ well-spread points (minor/major RMS
  spread of the points ≥ :data:`WELL_SPREAD_RATIO`); it falls back to scalar otherwise, and says so.
- Rank-deficient designs are refused with the reason and what would work: affine needs ≥ 3
  points not on one line (minor/major spread ≥ :data:`COLLINEAR_RATIO`) and not all on one spot.
- Points off the DSM or on nodata are reported and left out (:func:`georay.evaluation.control_points.sample_dsm`).
- ``robust`` fitting (the default of :func:`control_dsm`) gives blunders zero weight and
  reports them; ``least-squares`` weighs every point alike.
- Per point: the residual after correction and the leave-one-out error (the point predicted by
  the fit of the others; None where the others alone are rank-deficient).

Points are read by :mod:`georay.evaluation.control_points` (GeoPackage, GeoJSON or CSV, any
CRS) and reprojected with pyproj; the corrected DSM is written by :func:`georay.io.write_geotiff`.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from georay.errors import BadInput
from georay.evaluation.control_points import (
    companion_sigma,
    left_out_points,
    points_on_grid,
    read_points,
    sample_dsm,
    uncertain_points,
)
from georay.evaluation.crs import parse_crs, resolve_datum
from georay.evaluation.reference import read_raster
from georay.grid import Grid, crs_label

MODES = ("auto", "scalar", "affine")
WELL_SPREAD_RATIO = 0.1
COLLINEAR_RATIO = 1e-3
COINCIDENT_M = 1e-3
FITS = ("robust", "least-squares")
TUKEY_C = 4.685  # biweight tuning constant: 95 % efficiency for Gaussian residuals
ROBUST_MIN_SIGMA_M = 0.5  # floor of the robust residual scale: a DSM's own noise at a point
CONTROL_TAG_PREFIX = "GEORAY_CONTROL_"


@dataclasses.dataclass
class Correction:
    """A fitted height correction Δ(x, y), metres, in a DSM's CRS.

    Attributes:
        mode: ``"scalar"`` or ``"affine"``.
        coefficients: (a, b, c) of Δ = a + b·u + c·v, u = (x − x₀)/s, v = (y − y₀)/s
            (b = c = 0 for scalar); a in metres, b and c in metres per unit of u, v.
        origin: (x₀, y₀) CRS units.
        scale: s, CRS units.
        crs: the CRS label of x, y.
    """

    mode: str
    coefficients: tuple[float, float, float]
    origin: tuple[float, float]
    scale: float
    crs: str
    fit: str = "least-squares"
    weights: tuple = ()  # per point, 0 for a rejected blunder (robust fit); empty for least squares
    fit_reason: str = ""  # the fit used and why, e.g. least squares where the robust fit lacks points

    def __call__(self, x, y) -> np.ndarray:
        """Δ(x, y) in metres at CRS coordinates x, y (arrays of one shape)."""
        a, b, c = self.coefficients
        u = (np.asarray(x, float) - self.origin[0]) / self.scale
        v = (np.asarray(y, float) - self.origin[1]) / self.scale
        return a + b * u + c * v

    @property
    def plane(self) -> tuple[float, float, float]:
        """(α, β, γ) of Δ = α + β·x + γ·y in raw CRS coordinates (β, γ in m per CRS unit)."""
        a, b, c = self.coefficients
        beta, gamma = b / self.scale, c / self.scale
        return (a - beta * self.origin[0] - gamma * self.origin[1], beta, gamma)

    def tags(self) -> dict:
        """Metadata tags written into the corrected DSM."""
        p = CONTROL_TAG_PREFIX
        return {
            f"{p}MODE": self.mode,
            f"{p}FORMULA": "delta_m = A + B*(x - X0)/S + C*(y - Y0)/S, added to the input heights",
            f"{p}COEFFICIENTS": json.dumps(dict(zip("ABC", self.coefficients))),
            f"{p}ORIGIN": json.dumps({"X0": self.origin[0], "Y0": self.origin[1]}),
            f"{p}SCALE": repr(self.scale),
            f"{p}PLANE": json.dumps(dict(zip(("alpha", "beta", "gamma"), self.plane))),
            f"{p}CRS": self.crs,
            f"{p}FIT": self.fit,
        }

    def to_dict(self) -> dict:
        """JSON-ready fields."""
        return {
            "mode": self.mode,
            "coefficients": dict(zip(("a_m", "b_m", "c_m"), self.coefficients)),
            "origin": list(self.origin),
            "scale": self.scale,
            "plane": dict(zip(("alpha_m", "beta_m_per_unit", "gamma_m_per_unit"), self.plane)),
            "crs": self.crs,
            "fit": self.fit,
        }


# --- the fit ------------------------------------------------------------------------------------

def _spread(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(major, minor) RMS spread of points about their centroid (CRS units)."""
    p = np.stack([x - x.mean(), y - y.mean()], axis=1)
    ev = np.linalg.eigvalsh(p.T @ p / len(x))
    return float(np.sqrt(max(ev[1], 0.0))), float(np.sqrt(max(ev[0], 0.0)))


def check_design(x: np.ndarray, y: np.ndarray, mode: str) -> None:
    """Refuse a rank-deficient design for ``mode`` with the reason and what would work.

    Raises:
        BadInput: no point; affine with < 3 points, all points on one spot, or on one line.
    """
    n = len(x)
    if n == 0:
        raise BadInput("no usable control point (all are off the DSM or on nodata): add points inside the DSM's valid area")
    if mode != "affine":
        return
    if n < 3:
        raise BadInput(
            f"affine control needs at least 3 points not on one line, but only {n} usable point(s) remain: "
            "add points, or use --mode scalar to fix only the height datum"
        )
    major, minor = _spread(x, y)
    if major < COINCIDENT_M:
        raise BadInput(
            f"affine control is rank-deficient: all {n} usable points fall on one spot (spread {major:.3g} m), so "
            "no slope can be fitted; add points spread over the DSM, or use --mode scalar"
        )
    if minor < COLLINEAR_RATIO * major:
        raise BadInput(
            f"affine control is rank-deficient: the {n} usable points are collinear (spread {minor:.3g} across the "
            f"line vs {major:.3g} along it), so the slope across the line is undetermined; add a point away from "
            "the line, or use --mode scalar"
        )


def choose_mode(x: np.ndarray, y: np.ndarray, mode: str) -> tuple[str, str]:
    """The mode to fit and why: ``auto`` → affine for ≥ 3 well-spread points, else scalar."""
    if mode not in MODES:
        raise BadInput(f"--mode {mode!r} is not one of {', '.join(MODES)}")
    if mode != "auto":
        return mode, f"{mode} (requested)"
    n = len(x)
    if n < 3:
        return "scalar", f"scalar: {n} usable point(s) (affine needs 3 or more well-spread points)"
    major, minor = _spread(x, y)
    if major < COINCIDENT_M or minor < WELL_SPREAD_RATIO * major:
        return "scalar", (
            f"scalar: the {n} points are not well spread (minor/major spread {minor / max(major, 1e-300):.3g} "
            f"< {WELL_SPREAD_RATIO}), so a slope would be poorly determined"
        )
    return "affine", f"affine: {n} well-spread points"


def fit_correction(x: np.ndarray, y: np.ndarray, d: np.ndarray, mode: str, crs: str,
                   fit: str = "least-squares") -> Correction:
    """Correction of the differences ``d`` = h − H (metres) at points (x, y).

    ``least-squares`` weighs every point alike. ``robust`` (M-estimation with Tukey's biweight,
    started from the median difference, scale 1.4826·MAD of the residuals but at least
    :data:`ROBUST_MIN_SIGMA_M`) gives a blunder — a point on a DSM spike, a mistyped height —
    zero weight once its residual exceeds :data:`TUKEY_C` scales; it needs two redundant points
    (3 for scalar, 5 for affine) and is least squares below that, as ``fit_reason`` says.

    Args:
        x, y: [N] CRS coordinates; d: [N] metres.
        mode: ``"scalar"`` or ``"affine"`` (checked by :func:`check_design`).
        fit: ``"least-squares"`` or ``"robust"``.
    """
    if fit not in FITS:
        raise BadInput(f"--fit {fit!r} is not one of {', '.join(FITS)}")
    check_design(x, y, mode)
    x0, y0 = float(x.mean()), float(y.mean())
    scale = float(np.sqrt(np.mean((x - x0) ** 2 + (y - y0) ** 2))) or 1.0
    if mode == "scalar":
        design = np.ones((len(x), 1))
    else:
        design = np.stack([np.ones_like(x), (x - x0) / scale, (y - y0) / scale], axis=1)
    w, used, reason = np.ones(len(x)), fit, f"{fit} (requested)"
    if fit == "robust" and len(x) < design.shape[1] + 2:
        used = "least-squares"
        reason = (f"least-squares (the robust fit needs {design.shape[1] + 2}+ points for "
                  f"{'a plane' if mode == 'affine' else 'a constant'}; {len(x)} given)")
    elif fit == "robust":
        w = _tukey_weights(design, d)
    sol = _weighted_solve(design, d, w)
    coef = tuple(float(v) for v in np.concatenate([sol, np.zeros(3 - sol.size)]))
    weights = tuple(float(v) for v in w) if used == "robust" else ()
    return Correction(mode, coef, (x0, y0), scale, crs, used, weights, reason)


def _weighted_solve(design: np.ndarray, d: np.ndarray, w: np.ndarray) -> np.ndarray:
    sw = np.sqrt(w)
    sol, *_ = np.linalg.lstsq(design * sw[:, None], d * sw, rcond=None)
    return sol


def _tukey_weights(design: np.ndarray, d: np.ndarray, iterations: int = 100) -> np.ndarray:
    """IRLS weights of Tukey's biweight; all ones where the inliers could not fix the model."""
    p = design.shape[1]
    r = d - np.median(d)
    w = np.ones(len(d))
    for _ in range(iterations):
        sigma = max(1.4826 * float(np.median(np.abs(r))), ROBUST_MIN_SIGMA_M)
        u = r / (TUKEY_C * sigma)
        w_new = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        if np.linalg.matrix_rank(design[w_new > 0]) < p:
            return np.ones(len(d))  # too few inliers to fit this model: plain least squares
        r_new = d - design @ _weighted_solve(design, d, w_new)
        done = np.max(np.abs(r_new - r)) < 1e-9
        r, w = r_new, w_new
        if done:
            break
    return w


def leave_one_out(x, y, d, mode, crs, fit: str = "least-squares") -> list:
    """Per point: d_i − Δ₋ᵢ(x_i, y_i) (metres) with Δ₋ᵢ fitted without point i; None where rank-deficient."""
    out = []
    for i in range(len(x)):
        keep = np.arange(len(x)) != i
        try:
            corr = fit_correction(x[keep], y[keep], d[keep], mode, crs, fit)
        except BadInput:
            out.append(None)
            continue
        out.append(float(d[i] - corr(x[i], y[i])))
    return out


def control_dsm(dsm_path, gcps_path, height_field: str, out_path, mode: str = "auto", gcps_crs=None,
                gcps_datum: str | None = None, layer: str | None = None, log=None, fit: str = "robust") -> dict:
    """Fit the correction from control points and write the corrected DSM (atomically).

    The output keeps the input's grid, CRS, dtype, nodata, tiling, compression, band
    descriptions and tags; nodata stays nodata; the correction is added to every valid pixel and
    written into the metadata tags (``GEORAY_CONTROL_*``; ``GEORAY_CONTROL_K``: points used, read by score).

    Args:
        dsm_path: input DSM GeoTIFF (vertical datum from its ``VERTICAL_DATUM`` tag, else ellipsoid).
        gcps_path: GeoPackage, GeoJSON or CSV of points.
        height_field: attribute with the point heights (metres).
        out_path: corrected DSM.
        mode: ``auto``, ``scalar`` or ``affine``.
        gcps_crs: CRS of the points (overrides the file's).
        gcps_datum: vertical datum of the point heights (default: the DSM's); converted to the DSM's.
        layer: GeoPackage layer.
        log: optional callable(message, level).
        fit: ``robust`` (blunders get zero weight, see :func:`fit_correction`) or ``least-squares``.

    Returns:
        The report dict (mode, correction, per-point table, left-out points, RMS figures, ``sigma_check``:
        :func:`georay.evaluation.control_points.uncertain_points` or None without a σ beside the DSM).

    Raises:
        BadInput: unusable files, no usable point, or a rank-deficient design; nothing is written.
    """
    log = log or (lambda message, level="info": None)
    if mode not in MODES:
        raise BadInput(f"--mode {mode!r} is not one of {', '.join(MODES)}")
    if fit not in FITS:
        raise BadInput(f"--fit {fit!r} is not one of {', '.join(FITS)}")
    dsm = read_raster(dsm_path, "DSM")
    dsm_datum, datum_source = resolve_datum(None, dsm.tags, dsm.grid.crs, f"DSM {dsm_path}")
    points = read_points(gcps_path, height_field, gcps_crs, layer)
    px, py, h, src_datum = points_on_grid(points, dsm.grid, gcps_datum, dsm_datum)
    values, status = sample_dsm(dsm.data, dsm.grid, px, py)
    used = np.array([s == "ok" for s in status])
    left_out = left_out_points(points.ids, px, py, status, log)
    if not used.any():
        raise BadInput(f"none of the {len(status)} points of {gcps_path} is usable (off the DSM or on nodata): "
                       "add points inside the DSM's valid area or check --gcps-crs")
    x, y, d = px[used], py[used], h[used] - values[used]
    chosen, why = choose_mode(x, y, mode)
    label = crs_label(dsm.grid.crs)
    correction = fit_correction(x, y, d, chosen, label, fit)
    residual = d - correction(x, y)
    loo = leave_one_out(x, y, d, chosen, label, fit)
    ids = [points.ids[i] for i in np.nonzero(used)[0]]
    sigma_check = uncertain_points(sigma, dsm.grid, ids, x, y, d, log) if (sigma := companion_sigma(dsm_path, dsm.tags)) else None
    weight = np.asarray(correction.weights) if correction.weights else np.ones(len(ids))
    table = _point_table(ids, x, y, h[used], values[used], d, residual, loo, weight, log)
    inlier = weight > 0
    loo_defined = [v for v in loo if v is not None]
    checks = _fit_checks(correction, fit, len(x), loo_defined, log)
    report = {
        "dsm": str(dsm_path), "gcps": str(gcps_path), "height_field": height_field,
        "gcps_crs": crs_label(parse_crs(points.crs, "CRS of the control points")),
        "vertical_datum": {"dsm": dsm_datum, "dsm_source": datum_source, "gcps": src_datum},
        "mode_requested": mode, "mode": chosen, "mode_reason": why,
        "correction": correction.to_dict(),
        "k": int(used.sum()),
        "fit_requested": fit,
        **checks,
        "points": table,
        "left_out": left_out,
        "rejected": [row["id"] for row in table if row["rejected"]],
        "sigma_check": sigma_check,
        "rms_before_m": float(np.sqrt(np.mean(d**2))),
        "rms_residual_m": float(np.sqrt(np.mean(residual[inlier] ** 2))),
        "loo_rms_m": float(np.sqrt(np.mean(np.square(loo_defined)))) if loo_defined else None,
        "output": str(out_path),
    }
    k = str(int(used.sum()))
    _write_corrected(dsm_path, out_path, dsm.grid, correction, {
        f"{CONTROL_TAG_PREFIX}POINTS": k, f"{CONTROL_TAG_PREFIX}K": k, "CONTROL_BUDGET_K": k,
        f"{CONTROL_TAG_PREFIX}SOURCE": str(gcps_path), f"{CONTROL_TAG_PREFIX}DATUM": dsm_datum,
    })
    return report


def _fit_checks(correction: Correction, requested: str, n: int, loo_defined: list, log) -> dict:
    """The report's ``fit``, ``fit_reason`` and ``loo_note``; a fallback or an unchecked fit is logged."""
    shape = "a plane" if correction.mode == "affine" else "a constant"
    loo_note = None if loo_defined else (
        f"leave-one-out impossible: {n} point(s) fit {shape} exactly, so no point is left to check the "
        "correction with; add points to check it")
    log(f"fit: {correction.fit_reason}", "info" if correction.fit == requested else "warning")
    if loo_note:
        log(loo_note, "warning")
    return {"fit": correction.fit, "fit_reason": correction.fit_reason, "loo_note": loo_note}


def _point_table(ids, x, y, h, values, d, residual, loo, weight, log) -> list[dict]:
    """One row per used point (metres: height, DSM there, before, residual, leave-one-out); blunders logged.

    Args:
        ids: [N] point names; x, y: [N] DSM CRS; h, values, d, residual: [N] metres;
        loo: [N] metres or None; weight: [N] robust weights (0 for a rejected blunder).
    """
    table = [
        {"id": ids[j], "x": float(x[j]), "y": float(y[j]), "height_m": float(h[j]), "dsm_m": float(values[j]),
         "before_m": float(d[j]), "residual_m": float(residual[j]), "loo_m": loo[j], "weight": float(weight[j]),
         "rejected": bool(weight[j] == 0.0)}
        for j in range(len(ids))
    ]
    for row in table:
        if row["rejected"]:
            log(f"control point {row['id']} rejected as a blunder: {row['residual_m']:+.2f} m from the fitted "
                "correction (check its height, or the DSM there)", "warning")
    return table


def _write_corrected(dsm_path, out_path, grid: Grid, correction: Correction, tags: dict) -> None:
    """Write the DSM at ``dsm_path`` with ``correction`` added to every valid pixel of band 1, atomically.

    The output keeps the input's profile (dtype, nodata, tiling, compression), its other bands,
    band descriptions, units and tags; ``tags`` and the correction's tags are added.
    """
    import rasterio

    from georay.io import write_geotiff

    with rasterio.open(dsm_path) as src:
        raw = src.read()
        profile = src.profile.copy()
        descriptions = src.descriptions
        units = src.units
        all_tags = src.tags()
        band_tags = [src.tags(i + 1) for i in range(src.count)]
        valid = src.read_masks(1) > 0
    band = raw[0].astype(np.float64)
    ok = valid & np.isfinite(band)
    rows, cols = np.nonzero(ok)
    gx, gy = grid.xy(rows, cols)
    band[rows, cols] += correction(gx, gy)
    out = raw.copy()
    dtype = np.dtype(profile["dtype"])
    out[0][ok] = np.round(band[ok]).astype(dtype) if dtype.kind in "iu" else band[ok].astype(dtype)
    all_tags.update(correction.tags())
    all_tags.update(tags)
    write_geotiff(out_path, out, profile["crs"], profile["transform"], nodata=profile.get("nodata"), tags=all_tags,
                  band_descriptions=descriptions, units=units, band_tags=band_tags, overviews=False, profile=profile)
