"""σ calibration of a model (``georay calibrate``) on synthetic tiles below the held-out line.

The network's σ is the spread it expects in the relief; at k = 0 a DSM's error also holds the
datum error, one number per window. Part of it is the views' relative pointing error along the
rays, which no image reveals (a shift along the epipolar line is a height change): it is a few
tenths of a pixel, so in metres it grows with the height per pixel of disparity of the window's
geometry, m = 1/√(Σᵢ ρᵢ²) (ρᵢ the disparity rate of source view i, px/m; 0.4 m at 0.5 m GSD and
30° convergence, 2.6 m for a 2.5 m three-line camera). This fits the three numbers of

    σ' = √((a·σ)² + b² + (c·m)²)        (a: scale, b: datum floor, m; c: pointing error, px)

with a ≥ 1 (:data:`MIN_SCALE`), so that the absolute-frame intervals ±z·σ' hold their share of the
errors at every level of the reliability diagram (:data:`georay.evaluation.uncertainty.RELIABILITY_LEVELS`), each tier of the
fit weighted alike and each tile within its tier (a coarse then a fine grid search). The fit is
stored in the model file's information (``sigma_calibration``), which ``georay reconstruct``
applies per window for the model's own fusion and datum head
(:class:`georay.reconstruct.estimators.NetworkEstimator`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: the smallest scale a fit may give: calibration only widens the network's σ. Where it is large (water,
#: occlusions, a search that went astray) a shrunk σ stops warning of errors of tens of metres; on the
#: validation tiles a free fit (a = 0.67 with the pointing term) flagged 17–51 % of the cells off by
#: more than 10 m on L2 and L5, against 43–93 % with a ≥ 1
MIN_SCALE = 1.0
#: the headline interval levels (fraction of errors within ±z·σ') reported before and after the fit
LEVELS = (0.683, 0.95)
RULE = ("sigma' = sqrt((scale*sigma)^2 + datum_m^2 + (pointing_px*m)^2), absolute frame at k = 0; "
        "m = 1/sqrt(sum of the source views' squared disparity rates), m per px, at each window")


def z_of(q: float) -> float:
    """The half-width, in standard deviations, of the central interval holding a fraction q of a normal."""
    from scipy.special import ndtri

    return float(ndtri(0.5 + q / 2))


def calibrated_sigma(sigma, scale: float, datum_m: float, pointing_px: float = 0.0, m_per_px=0.0):
    """σ' = √((scale·σ)² + datum_m² + (pointing_px·m_per_px)²), metres."""
    return np.hypot(scale * np.asarray(sigma, np.float64), np.hypot(datum_m, pointing_px * np.asarray(m_per_px)))


def _per_tile(values, n: int) -> list[float]:
    return [0.0] * n if values is None else [float(v) for v in values]


def coverage(errors: list[np.ndarray], sigmas: list[np.ndarray], scale: float, datum_m: float,
             pointing_px: float = 0.0, m_per_px=None, levels=LEVELS) -> dict:
    """Tile-mean fraction of |error| within ±z·σ' at each level (``{"0.683": …, "0.95": …}``).

    ``m_per_px``: each tile's height per pixel of disparity (m); None = no pointing term.
    """
    m = _per_tile(m_per_px, len(errors))
    return {f"{q:g}": float(np.mean([np.mean(np.abs(e) <= z_of(q) * calibrated_sigma(s, scale, datum_m, pointing_px, mi))
                                     for e, s, mi in zip(errors, sigmas, m)])) for q in levels}


def coverage_by_group(errors: list[np.ndarray], sigmas: list[np.ndarray], groups: list[str], scale: float,
                      datum_m: float, pointing_px: float = 0.0, m_per_px=None, levels=LEVELS) -> dict:
    """:func:`coverage` of each group of tiles (e.g. each tier of a pooled fit), and ``worst_points``: the
    largest distance (percentage points) of any group's coverage from its level."""
    m = _per_tile(m_per_px, len(errors))

    def part(values, g):
        return [v for v, h in zip(values, groups) if h == g]

    out = {g: coverage(part(errors, g), part(sigmas, g), scale, datum_m, pointing_px, part(m, g), levels)
           for g in dict.fromkeys(groups)}
    worst = max(abs(c[f"{q:g}"] - q) for c in out.values() for q in levels)
    return {"groups": out, "worst_points": 100 * worst}


def _gap(ratio_tiles, groups, levels) -> np.ndarray:
    """Σ over groups of the mean over levels of (group coverage − level)²; ratio_tiles: per tile [..., n] |e|/σ'."""
    order = np.argsort(levels)
    q = np.asarray(levels, np.float64)[order]
    z = np.array([z_of(v) for v in q])
    cover = {g: [] for g in dict.fromkeys(groups)}
    for r, g in zip(ratio_tiles, groups):
        r2 = r.reshape(-1, r.shape[-1])
        # bin of each ratio among the sorted z (r ≤ z_l ⇔ bin ≤ l), counted per row, then cumulated
        bins = np.searchsorted(z, r2, side="left") + (z.size + 1) * np.arange(r2.shape[0])[:, None]
        counts = np.bincount(bins.ravel(), minlength=r2.shape[0] * (z.size + 1)).reshape(r2.shape[0], -1)
        cover[g].append((np.cumsum(counts, axis=1)[:, :-1] / r2.shape[1]).reshape(*r.shape[:-1], z.size))
    return sum(np.mean((np.mean(c, axis=0) - q) ** 2, axis=-1) for c in cover.values())


def fit_calibration(errors: list[np.ndarray], sigmas: list[np.ndarray], m_per_px=None, groups=None,
                    levels=None, min_scale: float = MIN_SCALE) -> tuple[float, float, float]:
    """(a, b, c) of σ' = √((a·σ)² + b² + (c·m)²), m the tiles' ``m_per_px`` (None: c stays 0).

    A grid search, coarse then fine around the best: a in [min_scale, 8] (log-spaced), b in
    [0, 4] m, c in [0, 3] px. ``groups`` (default one) are weighted alike; ``levels`` default to
    the reliability diagram's.
    """
    from georay.evaluation.uncertainty import RELIABILITY_LEVELS

    levels = RELIABILITY_LEVELS if levels is None else levels
    groups = ["all"] * len(errors) if groups is None else list(groups)
    m = np.array(_per_tile(m_per_px, len(errors)))
    with_c = m_per_px is not None
    abs_e = [np.abs(np.asarray(e, np.float64)) for e in errors]
    sig = [np.asarray(s, np.float64) for s in sigmas]

    def search(a_grid, b_grid, c_grid):
        best = (np.inf, None)
        for b in b_grid:
            for c in c_grid:
                ratios = [e[None, :] / calibrated_sigma(s[None, :] * a_grid[:, None], 1.0, b, c, mi)
                          for e, s, mi in zip(abs_e, sig, m)]
                gap = _gap(ratios, groups, levels)
                i = int(np.argmin(gap))
                if gap[i] < best[0]:
                    best = (gap[i], (float(a_grid[i]), float(b), float(c)))
        return best[1]

    a, b, c = search(np.geomspace(min_scale, 8.0, 25), np.arange(0.0, 4.01, 0.25),
                     np.arange(0.0, 3.01, 0.25) if with_c else [0.0])
    a_fine = np.unique(np.clip(a * np.geomspace(0.89, 1.12, 11), min_scale, 8.0))
    b_fine = np.clip(b + np.arange(-0.2, 0.21, 0.05), 0.0, 4.0)
    c_fine = np.clip(c + np.arange(-0.2, 0.21, 0.05), 0.0, 3.0) if with_c else [0.0]
    return search(a_fine, np.unique(b_fine), np.unique(c_fine))


def height_per_pixel_m(tile) -> float:
    """m of a synthetic tile: height per pixel of disparity at its reference view's centre (m)."""
    from georay.camera.rpc_readers import load_rpc
    from georay.model.cascade import height_per_disparity_px
    from georay.model.rays import Window

    views = sorted(Path(tile).glob("view_*.tif"), key=lambda p: int(p.stem.split("_")[1]))
    ref, *srcs = [load_rpc(v) for v in views]
    import rasterio

    with rasterio.open(views[0]) as ds:
        window = Window(0, 0, ds.width, ds.height)
    return height_per_disparity_px(ref, srcs, window, ref.h_off)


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
        The ``sigma_calibration`` record: ``scale``, ``datum_m``, ``pointing_px``, the tiles it was
        fitted on, the rule, and the interval coverage before and after (pooled, and per tier after,
        at the headline levels and at every level of the reliability diagram).

    Raises:
        BadInput: a malformed seed range, or one reaching the held-out seeds.
    """
    from georay.evaluation.protocol import raw_sigma_reconstruction
    from georay.synth.tiers import seed_range

    tiers = [tiers] if isinstance(tiers, str) else list(tiers)
    errors, sigmas, groups, m_per_px = [], [], [], []
    rng = np.random.default_rng(0)
    for tier in tiers:
        for seed in seed_range(seeds, held_out=False):
            truth, dsm, sig = raw_sigma_reconstruction(tiles, tier, seed, size, model)
            e, s = sample_errors(dsm, sig, truth, rng, samples)
            errors.append(e)
            sigmas.append(s)
            groups.append(tier)
            m_per_px.append(height_per_pixel_m(Path(tiles) / f"{tier}_{seed}"))
            log(f"{tier}_{seed}: median |e| {np.median(np.abs(e)):.2f} m, median σ {np.median(s):.2f} m, "
                f"{m_per_px[-1]:.2f} m per px of disparity")
    scale, datum_m, pointing_px = fit_calibration(errors, sigmas, m_per_px, groups)
    fit = {"scale": scale, "datum_m": datum_m, "pointing_px": pointing_px, "tier": " ".join(tiers), "seeds": seeds,
           "size_px": size, "rule": RULE}
    after = (scale, datum_m, pointing_px, m_per_px)
    fit["coverage_before"] = coverage(errors, sigmas, 1.0, 0.0)
    fit["coverage_after"] = coverage(errors, sigmas, *after)
    fit["coverage_after_by_tier"] = coverage_by_group(errors, sigmas, groups, *after)
    from georay.evaluation.uncertainty import RELIABILITY_LEVELS

    fit["reliability_after_by_tier"] = coverage_by_group(errors, sigmas, groups, *after, levels=RELIABILITY_LEVELS)
    return fit


def write_calibrated(model, fit: dict, dest) -> Path:
    """Write a copy of ``model`` with ``fit`` as its ``sigma_calibration`` to ``dest``."""
    from georay.model.checkpoint import load_model, save_model

    network, info = load_model(model)
    return save_model(network, dest, dict(info, sigma_calibration=fit))
