"""Per-window height estimators: the GeoRay network and the classical plane sweep (a baseline).

An estimator is called on one reference window's crops and returns heights and σ per output
pixel (``stride`` reference pixels apart). Workers build each one once from its JSON spec
(:meth:`georay.reconstruct.job.ReconstructJob.estimator_spec`) and reuse it.
"""

from __future__ import annotations

import json

import numpy as np

from georay.reconstruct.job import model_file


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
        # σ' = √((a·σ)² + b²), fitted for the model's own fusion and datum head; not for ablations
        cal = self.info.get("sigma_calibration") if calibrate and fusion is None and datum is None else None
        self.sigma_scale, self.sigma_floor_m = (cal["scale"], cal["datum_m"]) if cal else (1.0, 0.0)

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket):
        """Heights (m, RPC frame, NaN = none) and σ (m), float64 [H // stride, W // stride]."""
        out = self.model.infer(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket,
                               fusion=self.fusion, datum=self.datum, device=self.device)
        keep = out["valid"] | (self.fusion == "mono-only")
        sigma = np.hypot(self.sigma_scale * out["sigma_m"].astype(np.float64), self.sigma_floor_m)
        return np.where(keep, out["height_m"], np.nan), sigma


class SweepEstimator:
    """Classical plane sweep (NCC, winner-take-all with parabolic refinement): a baseline.

    σ is the hypothesis step over the square root of the cost curvature, a common proxy.

    Args:
        steps: height hypotheses spread evenly over the window's bracket.
        patch: NCC patch side, pixels.
    """

    stride = 1
    name = "plane-sweep"
    device = "cpu"
    sigma_scale, sigma_floor_m = 1.0, 0.0  # no σ calibration

    def __init__(self, steps: int, patch: int = 7):
        self.steps = steps
        self.patch = patch

    def __call__(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, bracket):
        """Heights (m, RPC frame, NaN where the match is weak) and σ (m), float64 [H, W]."""
        heights = np.linspace(bracket[0], bracket[1], self.steps)
        mean = self._mean_ncc(ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, heights)
        k = np.argmax(mean, axis=0)
        kk = np.clip(k, 1, self.steps - 2)
        a, b, c = (np.take_along_axis(mean, (kk + d)[None], 0)[0] for d in (-1, 0, 1))
        den = a - 2 * b + c
        safe = np.where(den < -1e-9, den, -1.0)
        frac = np.where(den < -1e-9, np.clip(0.5 * (a - c) / safe, -0.5, 0.5), 0.0)
        step = heights[1] - heights[0]
        height = heights[kk] + frac * step
        peak = np.take_along_axis(mean, k[None], 0)[0]
        good = (peak > 0.3) & (k > 0) & (k < self.steps - 1)
        sigma = step / np.sqrt(np.maximum(-den, 1e-3))
        return np.where(good, height, np.nan), sigma

    def _mean_ncc(self, ref_img, src_imgs, ref_rpc, src_rpcs, ref_window, src_windows, heights):
        """[steps, H, W] NCC averaged over the source views that see each pixel; −1 where none does."""
        from georay.reconstruct.matching import ncc_volume

        c0, r0, w, h = ref_window
        ref = ref_rpc.crop(c0, r0)
        score = np.zeros((self.steps, h, w))
        count = np.zeros((self.steps, h, w))
        for img, rpc, win in zip(src_imgs, src_rpcs, src_windows):
            v = ncc_volume(ref_img, ref, img, rpc.crop(win[0], win[1]), heights, patch=self.patch)
            ok = np.isfinite(v)
            score += np.where(ok, v, 0)
            count += ok
        return np.where(count > 0, score / np.maximum(count, 1), -1.0)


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
