"""Experiments 1 and 2 of ``georay experiments``: gauge tracking and the gauge of Proposition 1.

1. **Tracking** (seed Sec. III-D). Every RPC's height offset is moved by δ (``RPCModel.shifted_height``:
   the camera sees at h + δ what it saw at h), the views rewritten and reconstructed. The DSM must
   move by exactly δ: the response H(δ) − H(0) of every cell both runs have is regressed on δ
   (slope, intercept, pooled over cells and δ), ``C_trk = mean |H(δ) − H(0) − δ|`` (m). The DSM
   files are float32, so on them C_trk is bounded below by float32 rounding of heights of
   hundreds of metres (``float32_spacing_m``, the gap between float32 numbers at the tile's
   largest height); the network's own output (the float64 bracket centre plus its float32 relief) is
   measured too, by ``model.forward`` on one window's batch with the same cameras and bracket moved
   by δ (as ``georay.training.train.monitor_identities`` does in training): ``C_trk`` there, and ``C_inv``, the largest change of the shift-invariant
   quantities (the geometry tokens, the pooled ray summary z_inv and the monocular relief h_mono).
2. **Proposition 1.** (a) The constant mode: each view gets the constant image shift that a height
   change δ makes at the tile centre, a_i = P_i(X₀ − δ·ẑ) − P_i(X₀) px: to first order a pure
   height change, the datum gauge, which the DSM must take up as a constant. (b) Out of the family:
   a tilt of the same largest displacement, an image bias linear in the row,
   row' = row + ε·(row − row_c) in every view, ε·(height / 2) = max_i |a_i|. Each is written into the
   views' RPCs (both are exact RPC00B models), reconstructed with the pointing correction on, and
   measured by the residual after the best constant: the RMS of ΔH − mean(ΔH) over common cells.
   The ratio (tilt / constant) is ≥ 10³ where the mechanism holds. Beside each: the bracket and
   pointing correction the pipeline found from the changed views (the constant mode should move
   the bracket by δ and leave the pointing as it was).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from georay.camera.rpc import ImageBias, RPCModel
from georay.evaluation.experiments_runs import NORMAL, TileRuns, on_grid, read_dsm

DELTA_RANGE_M = (-10.0, 10.0)
PROP1_DELTA_M = 5.0  #: the height change whose image shifts are the constant mode of experiment 2
INVARIANT_KEYS = ("geometry_token", "z_inv", "h_mono_m")  #: outputs no vertical shift may change
HEIGHT_CENTRE_KEY = "h_centre_m"  #: the one model input a vertical shift moves (georay.model.batch)
IDENTITY_WINDOW_PX = 160  #: side of the window the network identities are measured on (at most)


def tracking_deltas(n: int) -> list[float]:
    """The shifts δ of ``n`` values evenly over [−10, 10] m, without 0 (δ = 0 is the normal run)."""
    return [float(round(v, 6)) for v in np.linspace(*DELTA_RANGE_M, n) if abs(v) > 1e-9]


def _regression(sums: dict) -> dict:
    """Slope and intercept of response on δ from sufficient sums (n, sx, sy, sxx, sxy), and C_trk."""
    n = sums["n"]
    if n < 2:
        return {"slope": None, "intercept": None, "c_trk_m": None, "cells": int(n)}
    var = sums["sxx"] - sums["sx"] ** 2 / n
    cov = sums["sxy"] - sums["sx"] * sums["sy"] / n
    slope = cov / var if var > 0 else None
    intercept = (sums["sy"] - slope * sums["sx"]) / n if slope is not None else None
    return {"slope": slope, "intercept": intercept, "c_trk_m": sums["sabs"] / n, "cells": int(n)}


def add_sums(total: dict, part: dict) -> dict:
    """Sufficient sums of two regressions added (to pool tiles)."""
    return {k: total.get(k, 0.0) + v for k, v in part.items()}


def tracking(runs: TileRuns, deltas: list[float]) -> dict:
    """Experiment 1 on one tile's DSMs: per δ and over all of them (see the module docstring).

    Returns:
        ``per_delta`` rows (δ, mean response, C_trk, max |residual|, residual RMS about the
        response's own mean, cells), the regression (``slope``, ``intercept``, ``c_trk_m``),
        ``float32_spacing_m``, ``sums`` (to pool tiles) and ``failed`` (δ whose run failed).
    """
    base = runs.run(NORMAL)
    h0 = read_dsm(base.dsm)[0]
    rpcs = runs.rpcs()
    rows, failed = [], []
    sums = {"n": 0.0, "sx": 0.0, "sy": 0.0, "sxx": 0.0, "sxy": 0.0, "sabs": 0.0}
    for delta in deltas:
        name = f"shift_{delta:+.3f}m"
        run = runs.run(name, runs.write_variant(name, [r.shifted_height(delta) for r in rpcs]))
        if run.error is not None:
            failed.append({"delta_m": delta, "error": run.error})
            continue
        h1 = on_grid(base.dsm, run.dsm)
        both = np.isfinite(h0) & np.isfinite(h1)
        y = (h1 - h0)[both]
        if not y.size:
            failed.append({"delta_m": delta, "error": "no cell in common with the normal run"})
            continue
        res = y - delta
        rows.append({"delta_m": delta, "mean_response_m": float(y.mean()), "c_trk_m": float(np.abs(res).mean()),
                     "max_abs_residual_m": float(np.abs(res).max()),
                     "rms_about_constant_m": float(np.sqrt(np.mean((y - y.mean()) ** 2))), "cells": int(y.size),
                     "cells_lost": int((np.isfinite(h0) & ~np.isfinite(h1)).sum()),
                     "cells_gained": int((~np.isfinite(h0) & np.isfinite(h1)).sum())})
        sums = add_sums(sums, {"n": y.size, "sx": delta * y.size, "sy": float(y.sum()), "sxx": delta ** 2 * y.size,
                               "sxy": float(delta * y.sum()), "sabs": float(np.abs(res).sum())})
    top = float(np.nanmax(np.abs(h0)))
    return {"per_delta": rows, **_regression(sums), "sums": sums, "failed": failed,
            "float32_spacing_m": float(np.spacing(np.float32(top)))}


def pooled_tracking(tiles: list[dict]) -> dict:
    """The regression and C_trk over every tile's cells and shifts."""
    sums: dict = {}
    for t in tiles:
        sums = add_sums(sums, t["sums"])
    return _regression(sums) if sums else _regression({"n": 0})


def identity_window(width: int, height: int, stride: int) -> tuple[int, int, int, int]:
    """The central reference window (col0, row0, w, h) of at most :data:`IDENTITY_WINDOW_PX` px a side."""
    side = min(IDENTITY_WINDOW_PX, width, height)
    side -= side % (4 * stride)
    return (width - side) // 2, (height - side) // 2, side, side


def _window_batch(views, rpcs: list[RPCModel], window, bracket, model) -> dict:
    """The model batch of one reference window (sources cut to one size, as the reconstruction's worker does)."""
    from georay.camera.windows import source_window
    from georay.model import Bracket, compute_ray_geometry, make_batch

    ref, srcs = rpcs[0], rpcs[1:]
    boxes = [source_window(ref, s, window, bracket) for s in srcs]
    size = (max(b[2] for b in boxes), max(b[3] for b in boxes))
    wins = [source_window(ref, s, window, bracket, size=size) for s in srcs]
    geo = compute_ray_geometry(ref, srcs, window, wins, Bracket(*bracket), model.num_hypotheses, model.stride)
    return make_batch(views[0].read(*window), [v.read(*w) for v, w in zip(views[1:], wins)], geo)


def network_identities(runs: TileRuns, deltas: list[float], device: str = "cpu") -> dict:
    """C_trk and C_inv of the network's forward pass on the tile's central window (module docstring).

    The cameras are the delivered ones, the bracket the normal run's; δ moves both.

    Returns:
        ``window``, ``per_delta`` rows (δ, C_trk (m), max |ΔH − δ|, the largest change of each
        invariant output), ``c_trk_m`` (mean over δ), ``c_trk_max_m``, ``float32_spacing_m`` (the gap
        between float32 numbers at the largest relative height: the output height is the float64 bracket
        centre plus a float32 relief, so one rounding step of the network's float32 inputs, e.g. of a
        sampling coordinate the shifted cameras give, can move it by that much), ``c_inv`` (max over δ
        and :data:`INVARIANT_KEYS`) and ``h_mono_max_change_m``; beside them ``c_trk_exact_inputs_max_m``, the
        same residual for the inputs exact arithmetic would give (every shift-invariant input of the unshifted
        batch, its height centre moved by δ: the network's own arithmetic), ``inputs_changed_max``, how many of
        the ``inputs_total`` shift-invariant input numbers the shifted cameras changed (float rounding of the RPC
        arithmetic).
    """
    import torch

    from georay.camera.views import View
    from georay.model import load_model, resolve_device

    model, _ = load_model(runs.model, resolve_device(device))
    views = [View.open(str(p)) for p in runs.views()]
    rpcs = [v.rpc for v in views]
    lo, hi = runs.run(NORMAL).info["bracket_m"]
    window = identity_window(views[0].width, views[0].height, model.stride)
    dev = next(model.parameters()).device
    with torch.no_grad():
        base_batch = {k: v.to(dev) for k, v in _window_batch(views, rpcs, window, (lo, hi), model).items()}
        base = model(base_batch)
        rows = []
        for delta in deltas:
            moved = [dataclasses.replace(v, rpc=r.shifted_height(delta)) for v, r in zip(views, rpcs)]
            batch = {k: v.to(dev) for k, v in _window_batch(moved, [v.rpc for v in moved], window,
                                                             (lo + delta, hi + delta), model).items()}
            out = model(batch)
            res = (out["height_m"] - base["height_m"] - delta).abs()
            # the inputs exact arithmetic gives: every shift-invariant input the unshifted one, the centre moved by δ
            exact = model({**base_batch, HEIGHT_CENTRE_KEY: base_batch[HEIGHT_CENTRE_KEY] + delta})
            changed = sum(_changed(batch[k], base_batch[k]) for k in base_batch if k != HEIGHT_CENTRE_KEY)
            rows.append({"delta_m": delta, "c_trk_m": float(res.mean()), "max_abs_residual_m": float(res.max()),
                         "exact_inputs_max_abs_residual_m": float((exact["height_m"] - base["height_m"] - delta).abs().max()),
                         "inputs_changed": changed,
                         **{f"max_change_{k}": float((out[k] - base[k]).abs().max()) for k in INVARIANT_KEYS}})
    rel = float(base["height_rel_m"].abs().max())  # the float32 relief the float64 height adds to its centre
    return {"window": list(window), "per_delta": rows, "c_trk_m": float(np.mean([r["c_trk_m"] for r in rows])),
            "c_trk_max_m": max(r["max_abs_residual_m"] for r in rows),
            "c_trk_exact_inputs_max_m": max(r["exact_inputs_max_abs_residual_m"] for r in rows),
            "inputs_changed_max": max(r["inputs_changed"] for r in rows),
            "inputs_total": sum(int(v.numel()) for k, v in base_batch.items() if k != HEIGHT_CENTRE_KEY),
            "float32_spacing_m": float(np.spacing(np.float32(rel))),
            "c_inv": max(r[f"max_change_{k}"] for r in rows for k in INVARIANT_KEYS),
            "h_mono_max_change_m": max(r["max_change_h_mono_m"] for r in rows)}


def _changed(a, b) -> int:
    """How many numbers of tensor ``a`` differ from ``b`` (all of them where the shapes differ)."""
    return int((a != b).sum()) if a.shape == b.shape else int(a.numel())


def with_row_drift(rpc: RPCModel, eps: float, row_c: float) -> RPCModel:
    """The camera whose rows are ``row + eps·(row − row_c)`` (an exact RPC00B model: the row
    normalisation scaled), the same as ``rpc.with_bias(ImageBias(A=((0, 0), (0, eps)), centre=(·, row_c)))``."""
    from georay.camera.rpc import PIXEL_CENTRE

    off = (1 + eps) * (rpc.row_off + PIXEL_CENTRE) - eps * row_c - PIXEL_CENTRE
    return dataclasses.replace(rpc, row_scale=(1 + eps) * rpc.row_scale, row_off=off, _cache={})


def constant_mode_shifts(rpcs: list[RPCModel], col: float, row: float, h0: float, delta_m: float) -> list:
    """a_i = P_i(X₀ − δ·ẑ) − P_i(X₀) (px) with X₀ the reference pixel (col, row) on the ground at h0."""
    lon, lat = rpcs[0].localize(np.array([col]), np.array([row]), np.array([h0]))
    shifts = []
    for r in rpcs:
        c0, r0 = r.project(lon, lat, np.array([h0]))
        c1, r1 = r.project(lon, lat, np.array([h0 - delta_m]))
        shifts.append((float(c1[0] - c0[0]), float(r1[0] - r0[0])))
    return shifts


def _residual_after_constant(runs: TileRuns, variant: str, paths: list[str]) -> dict:
    """The DSM change of a variant and its residual after the best constant (least squares: the mean)."""
    base = runs.run(NORMAL)
    run = runs.run(variant, paths)
    if run.error is not None:
        return {"error": run.error}
    h0, h1 = read_dsm(base.dsm)[0], on_grid(base.dsm, run.dsm)
    both = np.isfinite(h0) & np.isfinite(h1)
    d = (h1 - h0)[both]
    if not d.size:
        return {"error": "no cell in common with the normal run"}
    r = d - d.mean()
    return {"constant_m": float(d.mean()), "residual_rms_m": float(np.sqrt(np.mean(r ** 2))),
            "residual_mae_about_median_m": float(np.mean(np.abs(d - np.median(d)))),
            "residual_max_m": float(np.abs(r).max()), "cells": int(d.size), **_pipeline_change(base.info, run.info)}


def _pipeline_change(normal: dict, other: dict) -> dict:
    """What the pipeline found differently from the images alone: the bracket (m) and the pointing correction (px)."""
    lo, hi = other["bracket_m"]
    n_lo, n_hi = normal["bracket_m"]
    moved = [float(np.hypot(a["bias"]["a_col_px"] - b["bias"]["a_col_px"], a["bias"]["a_row_px"] - b["bias"]["a_row_px"]))
             for a, b in zip(normal.get("pointing", []), other.get("pointing", []))]
    return {"bracket_m": [lo, hi], "bracket_change_m": [lo - n_lo, hi - n_hi],
            "pointing_change_max_px": max(moved, default=None)}


def proposition_one(runs: TileRuns, delta_m: float = PROP1_DELTA_M) -> dict:
    """Experiment 2 on one tile (module docstring): the constant mode, the tilt, their residuals and ratio."""
    from georay.camera.views import View

    rpcs = runs.rpcs()
    ref = View.open(str(runs.views()[0]))
    lo, hi = runs.run(NORMAL).info["bracket_m"]
    shifts = constant_mode_shifts(rpcs, ref.width / 2, ref.height / 2, 0.5 * (lo + hi), delta_m)
    largest = max(float(np.hypot(*s)) for s in shifts)
    const = [r.with_bias(ImageBias(a_col_px=a, a_row_px=b)) for r, (a, b) in zip(rpcs, shifts)]
    eps = largest / (ref.height / 2)
    tilt = [with_row_drift(r, eps, ref.height / 2) for r in rpcs]
    a = _residual_after_constant(runs, "prop1_constant", runs.write_variant("prop1_constant", const))
    b = _residual_after_constant(runs, "prop1_tilt", runs.write_variant("prop1_tilt", tilt))
    ratio = None
    if "error" not in a and "error" not in b:
        ratio = b["residual_rms_m"] / a["residual_rms_m"] if a["residual_rms_m"] > 0 else None  # None: 0 exactly
    return {"delta_m": delta_m, "constant_shifts_px": [list(s) for s in shifts], "largest_shift_px": largest,
            "tilt_row_drift": eps, "tilt_largest_shift_px": eps * ref.height / 2,
            "constant": a, "tilt": b, "ratio_tilt_to_constant": ratio}
