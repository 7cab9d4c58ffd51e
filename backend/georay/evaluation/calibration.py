"""σ calibration of a model (``georay calibrate``) on synthetic tiles below the held-out line.

The network's σ is the spread it expects in the relief; at k = 0 a DSM's error also holds the
datum error, which is one number per tile. This fits the two numbers of

    σ' = √((a·σ)² + b²)

so that the absolute-frame intervals ±σ' and ±1.96σ' hold 68.3 % and 95 % of the errors over the
calibration tiles (each tile weighted alike; a grid search over a and b). The fit is stored in
the model file's information (``sigma_calibration``), which ``georay reconstruct`` applies for the
model's own fusion and datum head (:class:`georay.reconstruct.pipeline.NetworkEstimator`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: the interval levels the fit aims at (fraction of errors within ±z·σ')
LEVELS = (0.683, 0.95)
RULE = "sigma' = sqrt((scale*sigma)^2 + datum_m^2), absolute frame at k = 0"


def z_of(q: float) -> float:
    """The half-width, in standard deviations, of the central interval holding a fraction q of a normal."""
    from scipy.special import ndtri

    return float(ndtri(0.5 + q / 2))


def coverage_gap(errors: list[np.ndarray], sigmas: list[np.ndarray], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Σ over the two levels of (tile-mean coverage − level)², for every (a, b) of the grids."""
    gap = np.zeros(np.broadcast(a, b).shape)
    for q in LEVELS:
        z = z_of(q)
        cover = np.mean([np.mean(np.abs(e)[None, None, :] <= z * np.sqrt((a[..., None] * s) ** 2 + b[..., None] ** 2),
                                 axis=-1) for e, s in zip(errors, sigmas)], axis=0)
        gap += (cover - q) ** 2
    return gap


def coverage(errors: list[np.ndarray], sigmas: list[np.ndarray], scale: float, datum_m: float) -> dict:
    """Tile-mean fraction of |error| within ±z·σ' at each level (``{"0.683": …, "0.95": …}``)."""
    return {f"{q:g}": float(np.mean([np.mean(np.abs(e) <= z_of(q) * np.hypot(scale * s, datum_m))
                                     for e, s in zip(errors, sigmas)])) for q in LEVELS}


def coverage_by_group(errors: list[np.ndarray], sigmas: list[np.ndarray], groups: list[str], scale: float,
                      datum_m: float) -> dict:
    """:func:`coverage` of each group of tiles (e.g. each tier of a pooled fit), and ``worst_points``: the
    largest distance (percentage points) of any group's coverage from its level."""
    out = {g: coverage([e for e, h in zip(errors, groups) if h == g], [s for s, h in zip(sigmas, groups) if h == g],
                       scale, datum_m) for g in dict.fromkeys(groups)}
    worst = max(abs(c[f"{q:g}"] - q) for c in out.values() for q in LEVELS)
    return {"groups": out, "worst_points": 100 * worst}


def fit_scale_and_floor(errors: list[np.ndarray], sigmas: list[np.ndarray]) -> tuple[float, float]:
    """(a, b) of σ' = √((a·σ)² + b²): a on 49 log-spaced values in [0.5, 8], b (m) on 0.05 m steps in [0, 4]."""
    a = np.geomspace(0.5, 8.0, 49)[:, None]
    b = np.linspace(0.0, 4.0, 81)[None, :]
    gap = coverage_gap(errors, sigmas, a, b)
    i, j = np.unravel_index(np.argmin(gap), gap.shape)
    return float(a[i, 0]), float(b[0, j])


def sample_errors(dsm, sigma, truth, rng, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``samples`` random pixels of one tile: (DSM − truth, σ), metres, where all three are valid."""
    import rasterio

    from georay.evaluation.reference import read_raster, warp_raster

    grid = read_raster(dsm, "DSM").grid
    ref, _ = warp_raster(truth, grid)
    with rasterio.open(dsm) as d, rasterio.open(sigma) as s:
        h = d.read(1, masked=True).filled(np.nan)
        sg = s.read(1, masked=True).filled(np.nan)
    ok = np.isfinite(h) & np.isfinite(sg) & np.isfinite(ref) & (sg > 0)
    idx = np.flatnonzero(ok)
    idx = rng.choice(idx, min(samples, idx.size), replace=False)
    return (h.ravel() - ref.ravel())[idx], sg.ravel()[idx]


def calibrate(model, tiers, seeds: str, size: int, tiles, samples: int = 4000, log=print) -> dict:
    """Fit the σ calibration of ``model`` on the tiles of ``seeds`` (below the held-out line).

    Args:
        model: the model file; tiers: a tier name or several (their tiles are pooled into one fit);
            seeds: ``A-B`` text (of every tier); size: tile size in px.
        tiles: folder of the tiles and of their reconstructions with the raw σ (cached).
        samples: pixels sampled per tile.
        log: called with one line per tile.

    Returns:
        The ``sigma_calibration`` record: ``scale``, ``datum_m``, the tiles it was fitted on, the
        rule, and the interval coverage before and after (pooled, and per tier after).

    Raises:
        BadInput: a malformed seed range, or one reaching the held-out seeds.
    """
    from georay.evaluation.protocol import raw_sigma_reconstruction
    from georay.synth.tiers import seed_range

    tiers = [tiers] if isinstance(tiers, str) else list(tiers)
    errors, sigmas, groups = [], [], []
    rng = np.random.default_rng(0)
    for tier in tiers:
        for seed in seed_range(seeds, held_out=False):
            truth, dsm, sig = raw_sigma_reconstruction(tiles, tier, seed, size, model)
            e, s = sample_errors(dsm, sig, truth, rng, samples)
            errors.append(e)
            sigmas.append(s)
            groups.append(tier)
            log(f"{tier}_{seed}: median |e| {np.median(np.abs(e)):.2f} m, median σ {np.median(s):.2f} m")
    scale, datum_m = fit_scale_and_floor(errors, sigmas)
    fit = {"scale": scale, "datum_m": datum_m, "tier": " ".join(tiers), "seeds": seeds, "size_px": size, "rule": RULE}
    fit["coverage_before"] = coverage(errors, sigmas, 1.0, 0.0)
    fit["coverage_after"] = coverage(errors, sigmas, scale, datum_m)
    fit["coverage_after_by_tier"] = coverage_by_group(errors, sigmas, groups, scale, datum_m)
    return fit


def write_calibrated(model, fit: dict, dest) -> Path:
    """Write a copy of ``model`` with ``fit`` as its ``sigma_calibration`` to ``dest``."""
    from georay.model.checkpoint import load_model, save_model

    network, info = load_model(model)
    return save_model(network, dest, dict(info, sigma_calibration=fit))
