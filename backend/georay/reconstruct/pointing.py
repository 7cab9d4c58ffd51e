"""Relative pointing correction: each source view's RPC corrected to the reference.

Tie points are pooled over sample windows spread across the area (:mod:`georay.reconstruct.matching`):
rays become consistent, while the common pointing error stays the datum gauge that control
points fix.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.views import View
from georay.camera.windows import source_window
from georay.errors import BadInput

SAMPLE_PX = 768  # side of a tie-point sample window, reference pixels
SAMPLES_PER_SIDE = 3
TIE_MARGIN_PX = 8


def pointing_windows(window, size: int = SAMPLE_PX, n: int = SAMPLES_PER_SIDE):
    """Up to n × n sample windows of ``size`` px spread over the reference window (col0, row0, w, h)."""
    c0, r0, w, h = window
    if w <= 2 * size and h <= 2 * size:
        return [window]
    cs = np.linspace(c0, c0 + max(w - size, 0), n).astype(int)
    rs = np.linspace(r0, r0 + max(h - size, 0), n).astype(int)
    return [(int(c), int(r), min(size, w), min(size, h)) for r in rs for c in cs]


def correct_pointing(ref: View, srcs: list[View], window, bracket, reporter, sweep=None,
                     factor: int = 1) -> tuple[list[RPCModel], list]:
    """Each source RPC corrected to the reference, ties pooled over sample windows.

    Each sample window's ties are matched at its own sweep heights; the scene's sweep (run on
    images decimated by ``factor``) serves where it is as fine as a sample's own sweep would be.

    Returns:
        (the corrected source RPCs, a JSON-ready report per corrected view).

    Raises:
        BadInput: a source view shares no tie point with the reference.
    """
    from georay.reconstruct.matching import Ties, fit_pointing

    ties = _pooled_ties(ref, srcs, window, bracket, sweep, factor)
    corrected, report = [], []
    for s, tl in zip(srcs, ties):
        if not tl:
            raise BadInput(f"no tie points between the reference and {Path(s.path).name}: do the views show the "
                           "same area, without clouds?")
        try:
            res = fit_pointing(ref.rpc, s.rpc, Ties.concat(tl))
        except BadInput as exc:  # keep going with the delivered camera, and say so
            reporter.log(f"pointing {Path(s.path).name}: not corrected ({exc})", "warning")
            corrected.append(s.rpc)
            continue
        corrected.append(s.rpc.with_bias(res.bias))
        report.append({"view": Path(s.path).name, "bias": res.bias.to_dict(), "ties": res.n_ties,
                       "inliers": res.n_inliers, "rms_before_px": res.rms_before_px, "rms_after_px": res.rms_after_px})
        reporter.log(f"pointing {Path(s.path).name}: {res.n_inliers}/{res.n_ties} ties, epipolar residual "
                     f"{res.rms_before_px:.2f} -> {res.rms_after_px:.2f} px (bias {res.bias.a_col_px:+.2f}, "
                     f"{res.bias.a_row_px:+.2f} px)")
    return corrected, report


def _pooled_ties(ref: View, srcs: list[View], window, bracket, sweep, factor: int) -> list[list]:
    """Per source view, the tie points of every sample window (full-image pixels)."""
    from georay.reconstruct.matching import match_ties, sweep_bracket, sweep_factors

    ties = [[] for _ in srcs]
    for sw in pointing_windows(window):
        ref_img = ref.read(*sw)
        ref_crop = ref.rpc.crop(sw[0], sw[1])
        wins = [source_window(ref.rpc, s.rpc, sw, bracket, margin_px=TIE_MARGIN_PX) for s in srcs]
        imgs = [s.read(*x) for s, x in zip(srcs, wins)]
        crops = [s.rpc.crop(x[0], x[1]) for s, x in zip(srcs, wins)]
        if sweep is not None and factor * sweep.factor <= sweep_factors(max(ref_img.shape))[1]:
            local = sweep.view(sw[0], sw[1], factor)
        else:
            try:
                local = sweep_bracket(ref_img, ref_crop, imgs, crops, within=bracket)
            except BadInput:
                continue  # a featureless sample window (water, cloud): the others carry the fit
        for i, (img, crop, x) in enumerate(zip(imgs, crops, wins)):
            t = match_ties(ref_img, ref_crop, img, crop, local)
            ties[i].append(t.shifted((sw[0], sw[1]), (x[0], x[1])))
    return ties
