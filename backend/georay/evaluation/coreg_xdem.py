"""Nuth & Kääb (2011) coregistration through xDEM, reported beside the bounded 3-DoF search.

``georay score --coreg nuth-kaab``: the field's usual DSM coregistration, an iterative fit of
the height differences against the reference's slope and aspect (Nuth & Kääb 2011,
https://doi.org/10.5194/tc-5-271-2011), in xDEM's implementation (:class:`xdem.coreg.NuthKaab`),
not a copy of it. It is fitted on the scorer's grid with the scorer's masks: the reference
(less its water cells under ``--mask-water``) and the DSM as [H, W] arrays with the DSM's
transform and CRS (projected, metres), inliers Ω_eval. Its shift is reported only: the
registered metrics (``aln``) stay those of the bounded search and its guard
(:mod:`georay.evaluation.alignment`).

Sign convention: t = (t_x, t_y, t_z) is that of the bounded search, the DSM's displacement from
the reference in metres of the DSM's CRS (east, north, up): ``H(x) ≈ H*(x − t_xy) + t_z``, so
the DSM is moved onto the reference by −t. xDEM's own ``shift_x``, ``shift_y``, ``shift_z``
(``meta["outputs"]["affine"]``) are the translation that moves the DSM onto the reference, −t;
they are negated here.

xDEM is an optional extra of the backend (``pip install 'georay[coreg]'``), imported only here
and only when asked for.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from georay.errors import BadInput
from georay.evaluation.alignment import registered_error
from georay.evaluation.error_metrics import error_stats
from georay.evaluation.json_number import json_number

COREG_METHODS = ("nuth-kaab",)
INSTALL_HINT = "pip install 'georay[coreg]' (in a GeoRay checkout: .venv/bin/pip install -e '.[coreg]')"
MAX_ITERATIONS = 10
SUBSAMPLE_PX = 500_000
CONVENTION = ("t = the DSM's displacement from the reference (east, north, up; metres of the DSM's CRS), as "
              "alignment.shift_m: DSM(x) ≈ reference(x − t_xy) + t_z; the DSM moves onto the reference by −t "
              "(xDEM's shift_x/y/z)")


def require_xdem(method: str = "nuth-kaab"):
    """The :mod:`xdem` module for ``--coreg method``.

    Raises:
        BadInput: an unknown method, or xDEM not installed (naming the option and the install command).
    """
    if method not in COREG_METHODS:
        raise BadInput(f"--coreg {method}: unknown coregistration (choose from {', '.join(COREG_METHODS)})")
    try:
        import xdem
    except ImportError as exc:
        raise BadInput(f"--coreg {method} needs xDEM, an optional extra of the backend: {INSTALL_HINT}") from exc
    return xdem


@dataclasses.dataclass
class NuthKaabShift:
    """The translation found by xDEM's Nuth & Kääb coregistration, in the bounded search's convention.

    Attributes:
        shift_m: (t_x, t_y) metres east/north, the DSM's displacement from the reference.
        tz_m: t_z metres, the DSM above the reference.
        iterations: Nuth & Kääb iterations xDEM ran (at most :data:`MAX_ITERATIONS`).
        pixels_used: the pixels of xDEM's subsample.
        aligned: MAE, NMAD (metres) and count of ``H − t_z − H*(· − t_xy)`` over the paired pixels.
        xdem_version: the xDEM that computed it.
        reason: why the fit failed ("" when it did not; then the other fields are NaN or 0).
    """

    shift_m: tuple[float, float]
    tz_m: float
    iterations: int
    pixels_used: int
    aligned: dict
    xdem_version: str
    reason: str = ""

    def to_dict(self, bounded: dict | None = None) -> dict:
        """JSON-ready fields; with the bounded search's ``alignment`` dict, also Nuth & Kääb − bounded."""
        shift = {"east": json_number(self.shift_m[0]), "north": json_number(self.shift_m[1]),
                 "up": json_number(self.tz_m)}
        out = {"method": "Nuth & Kääb (2011), xdem.coreg.NuthKaab", "xdem_version": self.xdem_version,
               "convention": CONVENTION,
               "reason": self.reason, "shift_m": shift, "iterations": self.iterations,
               "max_iterations": MAX_ITERATIONS, "pixels_used": self.pixels_used,
               "aligned_mae_m": self.aligned.get("mae_m"), "aligned_nmad_m": self.aligned.get("nmad_m"),
               "aligned_pixels": self.aligned.get("n", 0)}
        if bounded and not self.reason:
            other = bounded["shift_m"]
            out["minus_bounded_m"] = {key: json_number(shift[key] - other[key]) if other[key] is not None else None
                                      for key in shift}
        return out


def check_crs(crs) -> None:
    """Nuth & Kääb needs metres on both axes.

    Raises:
        BadInput: a DSM grid whose CRS is not projected.
    """
    if crs is None or not getattr(crs, "is_projected", False):
        raise BadInput(f"--coreg nuth-kaab needs a DSM in a projected CRS (metres), not {crs}: "
                       "reproject the DSM (e.g. to its UTM zone) first")


def nuth_kaab(dsm: np.ndarray, reference: np.ndarray, transform, crs, seed: int = 0) -> NuthKaabShift:
    """xDEM's Nuth & Kääb coregistration of ``dsm`` onto ``reference`` on their common grid.

    Args:
        dsm, reference: [H, W] heights in metres, NaN where absent, one north-up grid.
        transform: the grid's affine transform (GDAL convention), CRS units metres.
        crs: the grid's (projected) rasterio CRS.
        seed: seed of xDEM's pixel subsample.

    Returns:
        :class:`NuthKaabShift` (``reason`` set, shift NaN, when xDEM could not fit).

    Raises:
        BadInput: xDEM missing, or a CRS that is not projected.
    """
    import scipy.optimize

    xdem = require_xdem()
    check_crs(crs)
    dsm = np.asarray(dsm, float)
    reference = np.asarray(reference, float)
    calls = [0]

    def counted_curve_fit(*args, **kwargs):  # one fit per Nuth & Kääb iteration: xDEM keeps no count
        calls[0] += 1
        return scipy.optimize.curve_fit(*args, **kwargs)

    coreg = xdem.coreg.NuthKaab(max_iterations=MAX_ITERATIONS, fit_optimizer=counted_curve_fit, subsample=SUBSAMPLE_PX)
    inliers = np.isfinite(dsm) & np.isfinite(reference)
    try:
        coreg.fit(reference, dsm, inlier_mask=inliers, transform=transform, crs=crs, random_state=seed)
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:  # too few pixels, flat terrain, no convergence
        return NuthKaabShift((math.nan, math.nan), math.nan, calls[0], 0, {}, xdem.__version__,
                             reason=f"xDEM could not fit: {exc}")
    out = coreg.meta["outputs"]
    t_x, t_y, t_z = (-float(out["affine"][key]) + 0.0 for key in ("shift_x", "shift_y", "shift_z"))
    pixel_size = (abs(transform.a), abs(transform.e))
    err = registered_error(dsm, reference, (t_x, t_y), t_z, pixel_size)
    stats = error_stats(err[np.isfinite(err)])
    return NuthKaabShift(shift_m=(t_x, t_y), tz_m=t_z, iterations=calls[0],
                         pixels_used=int(out.get("random", {}).get("subsample_final", 0)),
                         aligned={key: stats[key] for key in ("mae_m", "nmad_m", "n")}, xdem_version=xdem.__version__)
