"""Per-window height estimators: the GeoRay network and the classical plane sweep (a baseline).

An estimator is called on one reference window's crops and returns heights and σ per output
pixel (``stride`` reference pixels apart), and with ``next_view=True`` a third layer: the
expected σ reduction (m) if one more view were added (:mod:`georay.reconstruct.next_view`). Workers build each one once from its JSON spec
(:meth:`georay.reconstruct.job.ReconstructJob.estimator_spec`) and reuse it.
"""

from __future__ import annotations

import json

import numpy as np

from georay.reconstruct import photometric, spatial_prior
from georay.reconstruct.job import model_file
from georay.reconstruct.next_view import (
    network_streams,
    next_view_gain_m,
    sigma_with_one_more_view,
    sweep_next_view_gain_m,
)


def _centre_m(bracket) -> float:
    """The middle (m) of a window's bracket, a :class:`georay.model.rays.Bracket` or a (lo, hi) pair."""
    from georay.model.rays import Bracket

    lo, hi = (bracket.lo_m, bracket.hi_m) if isinstance(bracket, Bracket) else bracket
    return 0.5 * (lo + hi)


class NetworkEstimator:
    """The GeoRay network on one window (its ``infer``), on the chosen device.

    Args:
        model_path: model file; None = the embedded default.
        device: ``auto``, ``cpu`` or ``cuda``.
        fusion, datum: ablation modes; None = the model's own.
        calibrate: apply the model's σ calibration (only to its own fusion and datum modes).
    """

    def __init__(self, model_path: str | None, device: str, fusion=None, datum=None, calibrate=True):
        from georay.model.checkpoint import load_model, resolve_device

        path = model_file(model_path)
        self.device = resolve_device(device)
        self.model, self.info = load_model(path, self.device)
        self.stride = self.model.stride
        self.fusion, self.datum = fusion, datum
        self.name = f"georay:{path.name}"
        # σ' = √((a·σ)² + b² + (c·m)²), fitted for the model's own fusion and datum head; not for ablations
        cal = self.info.get("sigma_calibration") if calibrate and fusion is None and datum is None else None
        self.sigma_scale, self.sigma_floor_m = (cal["scale"], cal["datum_m"]) if cal else (1.0, 0.0)
        self.sigma_pointing_px = cal.get("pointing_px", 0.0) if cal else 0.0
        # the model's own fusion and datum: heights refined photometrically, and with two views the uncertain
        # ones fused with their confident neighbours' (ablations get the network's heights as they are)
        self.own_modes = fusion is None and datum is None

    def floor_m(self, ref_rpc, src_rpcs, ref_window, bracket) -> float:
        """The window's σ floor √(b² + (c·m)²): the datum floor and its views' pointing term (m)."""
        if not self.sigma_pointing_px:
            return self.sigma_floor_m
        from georay.model.cascade import height_per_disparity_px
        from georay.model.rays import Window

        m = height_per_disparity_px(ref_rpc, src_rpcs, Window.of(ref_window), _centre_m(bracket))
        return float(np.hypot(self.sigma_floor_m, self.sigma_pointing_px * m))

    def refine(self, height, sigma, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket) -> np.ndarray:
        """The network's heights refined by NCC along their rays (:mod:`georay.reconstruct.photometric`)."""
        from georay.model.cascade import max_disparity_rate
        from georay.model.rays import Window

        rho = max_disparity_rate(ref_rpc, src_rpcs, Window.of(ref_window), _centre_m(bracket))
        return photometric.refine_heights(height, self.stride, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window,
                                          src_windows, rho, sigma)

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket, next_view=False):
        """Heights (m, RPC frame, NaN = none) and σ (m), float64 [H // stride, W // stride].

        With ``next_view``, also the expected σ reduction (m) if one more view were added (the
        model's own fusion only: it needs σ_mv and σ_mono of the learned fusion).
        """
        out = self.model.infer(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket,
                               fusion=self.fusion, datum=self.datum, device=self.device)
        keep = out["valid"] | (self.fusion == "mono-only")
        floor = self.floor_m(ref_rpc, src_rpcs, ref_window, bracket)
        sigma = np.hypot(self.sigma_scale * out["sigma_m"].astype(np.float64), floor)
        height = np.where(keep, out["height_m"], np.nan)
        if self.own_modes:
            height = self.refine(height, sigma, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket)
        if self.own_modes and spatial_prior.applies(len(src_imgs)):
            height = spatial_prior.fill_from_neighbours(height, np.where(keep, out["sigma_m"], np.nan), self.stride)
        if not next_view:
            return height, sigma
        if self.fusion not in (None, "learned"):
            raise ValueError(f"the next-view gain needs the model's own fusion, not {self.fusion!r}")
        sigma_next = sigma_with_one_more_view(*network_streams(out, len(src_imgs)))
        # what the cascade's refinements could not reach stays with one more view (as today's σ holds it)
        sigma_next = np.hypot(sigma_next, out.get("sigma_unreached_m", 0.0))
        return height, sigma, next_view_gain_m(out["sigma_m"], sigma_next, self.sigma_scale, floor)


class SweepEstimator:
    """Classical plane sweep (NCC, winner-take-all with parabolic refinement): a baseline.

    It searches like the network's cascade (:mod:`georay.reconstruct.sweep_cascade`): a coarse
    stage over the window's bracket at the level where hypotheses are at most 1.5 px apart,
    then per-pixel refinements down to full resolution. σ is the hypothesis step over the square
    root of the cost curvature, a common proxy.

    Args:
        steps: height hypotheses per stage.
        patch: NCC patch side, pixels.
    """

    stride = 1
    name = "plane-sweep"
    device = "cpu"
    sigma_scale, sigma_floor_m, sigma_pointing_px = 1.0, 0.0, 0.0  # no σ calibration

    def __init__(self, steps: int, patch: int = 7):
        from georay.model.config import CascadeConfig

        self.steps = steps
        self.patch = patch
        self.cascade = CascadeConfig(enabled=True)

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket, next_view=False):
        """Heights (m, RPC frame, NaN where the match is weak) and σ (m), float64 [H, W].

        With ``next_view``, also the expected σ reduction (m) if one more view were added: the
        sweep has no monocular stream and no per-pixel visibility, so σ · (1 − √(S / (S + 1))).
        """
        from georay.reconstruct.sweep_cascade import cascade_sweep

        height, sigma = cascade_sweep(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket,
                                      self.steps, self.cascade, self.patch)
        if not next_view:
            return height, sigma
        return height, sigma, sweep_next_view_gain_m(sigma, len(src_imgs))


_ESTIMATORS: dict = {}


def make_estimator(spec: dict):
    """The estimator a spec names, built once per process (workers reuse it).

    Args:
        spec: :meth:`georay.reconstruct.job.ReconstructJob.estimator_spec` (``kind`` network or sweep).
    """
    key = json.dumps(spec, sort_keys=True)
    if key not in _ESTIMATORS:
        if spec["kind"] == "sweep":
            _ESTIMATORS[key] = SweepEstimator(spec["steps"])
        else:
            _ESTIMATORS[key] = NetworkEstimator(spec["model"], spec["device"], spec["fusion"], spec["datum"],
                                                spec["calibrate"])
    return _ESTIMATORS[key]
