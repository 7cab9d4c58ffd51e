"""The first-order height–datum gauge (seed Proposition 1, Sec. V-F "Validity of the first-order gauge").

Claim: a change of the height field by a member of B = span{1, x, y} (a constant offset or a
tilted plane) moves every image point by a displacement that an admissible pointing-bias update
(constant + linear image terms, seed Eq. obsmodel) reproduces almost exactly. Images alone can
therefore never tell such a datum error from a pointing bias: it is a gauge freedom, fixed only
by ground control — one point for the constant, three or more well-spread points for the plane.
A height change outside B (a bump) leaves a residual the bias cannot absorb: it is relief, which
the images measure.

Measurement, per view: sample ground points on the image at a height h0; for each mode b of B
and δ ∈ {±10, ±30, ±50} m, form the exact reprojection displacement Δq(p) = P(x, y, h0 + δ b(x, y))
− P(x, y, h0); fit Δq ≈ a + A (q − c) by least squares; report the residual R (px, and m = R / ρ
with ρ the view's height rate in px/m). Repeat for a smooth bump outside B.
"""

from __future__ import annotations

import numpy as np

from georay.camera.rpc import RPCModel

DELTAS_M = (-50.0, -30.0, -10.0, 10.0, 30.0, 50.0)
MODES = ("constant", "x", "y")


def _ground_grid(model: RPCModel, width: int, height: int, h0: float, n: int):
    """Image grid (col, row) and its ground points, with normalised metric coordinates."""
    from georay.camera.geodesy import lonlat_to_utm, utm_epsg

    c, r = (v.reshape(-1) for v in np.meshgrid(np.linspace(0.5, width - 0.5, n), np.linspace(0.5, height - 0.5, n)))
    lon, lat = model.localize(c, r, np.full(c.shape, h0))
    epsg = utm_epsg(float(np.mean(lon)), float(np.mean(lat)))
    x, y = lonlat_to_utm(lon, lat, epsg)
    xc, yc = x.mean(), y.mean()
    half = max(np.ptp(x), np.ptp(y)) / 2.0
    return c, r, lon, lat, (x - xc) / half, (y - yc) / half


def _mode_field(mode: str, xn: np.ndarray, yn: np.ndarray) -> np.ndarray:
    if mode == "constant":
        return np.ones_like(xn)
    if mode == "x":
        return xn
    if mode == "y":
        return yn
    if mode == "bump":
        # a smooth hill of unit height in the middle of the tile: not in span{1, x, y}
        return np.exp(-(xn ** 2 + yn ** 2) / (2 * 0.35 ** 2))
    raise ValueError(f"unknown mode {mode!r}")


def fit_bias_update(col, row, dcol, drow):
    """Least-squares admissible bias update Δq ≈ a + A (q − c̄); returns (params, residual [N, 2])."""
    cc, rc = col - col.mean(), row - row.mean()
    X = np.stack([np.ones_like(cc), cc, rc], axis=1)
    coef_c, *_ = np.linalg.lstsq(X, dcol, rcond=None)
    coef_r, *_ = np.linalg.lstsq(X, drow, rcond=None)
    res = np.stack([dcol - X @ coef_c, drow - X @ coef_r], axis=1)
    return np.stack([coef_c, coef_r]), res


def gauge_residuals(model: RPCModel, width: int, height: int, h0: float, n: int = 25,
                    deltas=DELTAS_M, modes=MODES + ("bump",)) -> dict:
    """Residual of the best bias update for each datum mode and amplitude, for one view.

    Returns:
        JSON-ready dict with ``rho_px_per_m`` and, per mode, rows of δ, the displacement
        field's largest magnitude (px) and the fit residual (max and RMS, px and m).
    """
    c, r, lon, lat, xn, yn = _ground_grid(model, width, height, h0, n)
    q0c, q0r = model.project(lon, lat, np.full(c.shape, h0))
    dcol_dh, drow_dh = model.height_jacobian(lon, lat, np.full(c.shape, h0))
    rho = float(np.mean(np.hypot(dcol_dh, drow_dh)))
    out = {"rho_px_per_m": rho, "height_m": h0, "grid": n, "modes": {}}
    for mode in modes:
        b = _mode_field(mode, xn, yn)
        rows = []
        for delta in deltas:
            qc, qr = model.project(lon, lat, h0 + delta * b)
            dc, dr = qc - q0c, qr - q0r
            _, res = fit_bias_update(q0c, q0r, dc, dr)
            res_norm = np.hypot(res[:, 0], res[:, 1])
            rows.append({
                "delta_m": float(delta),
                "displacement_max_px": float(np.max(np.hypot(dc, dr))),
                "residual_max_px": float(res_norm.max()),
                "residual_rms_px": float(np.sqrt(np.mean(res_norm ** 2))),
                "residual_max_m": float(res_norm.max() / rho),
            })
        out["modes"][mode] = rows
    return out


MATCHING_PX = 0.1  # what image matching resolves: a residual below it is invisible to the images


def gauge_answer(const_px: float, plane_px: float) -> str:
    """The report's first sentence: how many control points these views need (residuals in px)."""
    if const_px < MATCHING_PX and plane_px < MATCHING_PX:
        return ("1 control point fixes the datum of these views; 3 well-spread points if you also want the tilt. "
                "The images cannot fix either.")
    if const_px < MATCHING_PX:
        return (f"1 control point fixes the datum of these views; their tilt leaves {plane_px:.2f} px, above what "
                "matching resolves, so the images partly fix it (3 well-spread points still pin it down).")
    return (f"These views are unusual: a constant datum shift leaves {const_px:.2f} px, above what matching "
            "resolves; check their RPCs. Control points (1, or 3 well-spread for the tilt) still fix the datum.")


def gauge_report(models: list[RPCModel], sizes: list[tuple[int, int]], h0: float | list[float],
                 names: list[str] | None = None, n: int = 25) -> dict:
    """Gauge residuals of every view, in-family / out-of-family ratios, and what they mean.

    Ratios compare the bump's residual with each mode's residual at the same δ (the smallest
    such ratio over δ and views is reported).
    """
    names = names or [f"view_{i}" for i in range(len(models))]
    heights = h0 if isinstance(h0, (list, tuple)) else [h0] * len(models)
    views = []
    for name, model, (w, h), hh in zip(names, models, sizes, heights):
        res = gauge_residuals(model, w, h, hh, n=n)
        bump = res["modes"]["bump"]
        res["summary"] = {
            mode: {
                "residual_max_px": max(r["residual_max_px"] for r in res["modes"][mode]),
                "residual_max_m": max(r["residual_max_m"] for r in res["modes"][mode]),
                "displacement_max_px": max(r["displacement_max_px"] for r in res["modes"][mode]),
                "bump_ratio": min(b["residual_max_px"] / max(r["residual_max_px"], 1e-300)
                                  for b, r in zip(bump, res["modes"][mode])),
            }
            for mode in MODES
        }
        res["name"] = name
        res["bump_residual_min_px"] = min(b["residual_max_px"] for b in bump)
        views.append(res)

    def worst(mode, key, fn=max):
        return fn(v["summary"][mode][key] for v in views)

    const_px, const_ratio = worst("constant", "residual_max_px"), worst("constant", "bump_ratio", min)
    plane_px = max(worst("x", "residual_max_px"), worst("y", "residual_max_px"))
    plane_m = max(worst("x", "residual_max_m"), worst("y", "residual_max_m"))
    plane_ratio = min(worst("x", "bump_ratio", min), worst("y", "bump_ratio", min))
    disp = max(worst(m, "displacement_max_px") for m in MODES)
    bump_px = min(v["bump_residual_min_px"] for v in views)
    summary = (
        f"{gauge_answer(const_px, plane_px)} In numbers: a height-datum error moves the image points by up to "
        f"{disp:.1f} px here. When the error is a constant offset, a pointing-bias update of each camera reproduces "
        f"that motion to within {const_px:.1e} px ({const_ratio:.0e} times less than for a bump of the same height); "
        f"for a tilted plane, to within {plane_px:.1e} px ({plane_m:.2f} m, {plane_ratio:.0f} times less than the "
        f"bump), against the about {MATCHING_PX:g} px that image matching resolves. A datum error in span{{1, x, y}} "
        "is therefore the ground control's to fix: one point fixes a constant height offset; three or more "
        "well-spread, non-collinear points fix a tilted plane; more points average their own errors and let you "
        f"check the fit (leave-one-out). A height error of any other shape leaves at least {bump_px:.2f} px that no "
        "bias update absorbs: the images see it, so it is the reconstruction's relief error, not a datum question, "
        "and extra control points will not remove it."
    )
    return {"views": views, "constant_residual_max_px": const_px, "constant_bump_ratio": const_ratio,
            "plane_residual_max_px": plane_px, "plane_residual_max_m": plane_m, "plane_bump_ratio": plane_ratio,
            "bump_residual_min_px": bump_px, "displacement_max_px": disp, "answer": gauge_answer(const_px, plane_px),
            "summary": summary}
