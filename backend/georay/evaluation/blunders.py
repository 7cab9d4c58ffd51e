"""Regional blunders: connected areas of large error, and whether σ flags them (issue 16).

A *blunder region* is an 8-connected set of at least ``min_cells`` scored cells whose absolute
error |H − H*| exceeds ``threshold_m`` (10 m, 100 cells by default). σ *flags* a cell when
σ ≥ ``sigma_fraction`` · |error| (a third by default): an analyst who looks at the σ layer sees
that the height there cannot be trusted to better than a few σ. An *unflagged* region is an
8-connected set of at least ``min_cells`` cells that are both in error by more than the threshold
and not flagged: a wrong height that nothing warns of, the failure the issue forbids.

Regions are counted on the DSM's grid (cells, not metres²), so a figure depends on the cell size;
the report gives the cell size beside it.
"""

from __future__ import annotations

import numpy as np

from georay.evaluation.json_number import json_number

THRESHOLD_M = 10.0
MIN_CELLS = 100
SIGMA_FRACTION = 1.0 / 3.0
_EIGHT = np.ones((3, 3), dtype=bool)


def _components(mask: np.ndarray, min_cells: int) -> tuple[np.ndarray, list[int]]:
    """8-connected labels of ``mask`` and the labels of the components with at least ``min_cells`` cells."""
    from scipy.ndimage import label

    labels, n = label(mask, structure=_EIGHT)
    if n == 0:
        return labels, []
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    return labels, [int(i) for i in np.flatnonzero(sizes >= min_cells) if i > 0]


def blunder_regions(error: np.ndarray, sigma: np.ndarray | None = None, threshold_m: float = THRESHOLD_M,
                    min_cells: int = MIN_CELLS, sigma_fraction: float = SIGMA_FRACTION) -> dict:
    """The blunder regions of one DSM and how many of them σ leaves unflagged (module docstring).

    Args:
        error: [H, W] absolute-frame error H − H* (m), NaN where not scored.
        sigma: [H, W] predicted 1-σ (m) on the same grid, or None (then no cell is flagged).
        threshold_m, min_cells, sigma_fraction: the definitions of the module docstring.

    Returns:
        JSON-ready: the definitions, ``regions`` (count), ``region_cells`` (cells in them),
        ``unflagged_regions`` and ``unflagged_cells``, and ``largest``: up to five regions, largest
        first, each with ``cells``, ``median_abs_error_m``, ``flagged_pct`` (its cells that σ flags) and
        ``centre_rc`` (row, col of its centroid).
    """
    error = np.asarray(error, float)
    big = np.isfinite(error) & (np.abs(error) > threshold_m)
    if sigma is None:
        flagged = np.zeros_like(big)
    else:
        sigma = np.asarray(sigma, float)
        if sigma.shape != error.shape:
            raise ValueError(f"σ {sigma.shape} is not on the error's grid {error.shape}")
        flagged = big & np.isfinite(sigma) & (sigma >= sigma_fraction * np.abs(error))
    labels, keep = _components(big, min_cells)
    unflagged_labels, unflagged_keep = _components(big & ~flagged, min_cells)
    unflagged_cells = int(np.isin(unflagged_labels, unflagged_keep).sum()) if unflagged_keep else 0
    regions = []
    for i in keep:
        cells = labels == i
        rows, cols = np.nonzero(cells)
        regions.append({"cells": int(cells.sum()), "median_abs_error_m": json_number(np.median(np.abs(error[cells]))),
                        "flagged_pct": json_number(100.0 * flagged[cells].mean()),
                        "centre_rc": [json_number(rows.mean()), json_number(cols.mean())]})
    regions.sort(key=lambda r: -r["cells"])
    return {"threshold_m": threshold_m, "min_cells": min_cells, "sigma_fraction": sigma_fraction,
            "sigma": sigma is not None, "regions": len(regions), "region_cells": sum(r["cells"] for r in regions),
            "unflagged_regions": len(unflagged_keep), "unflagged_cells": unflagged_cells, "largest": regions[:5]}
