"""Blunder regions and σ flags (georay.evaluation.blunders) on cases counted by hand."""

import numpy as np

from georay.evaluation.blunders import blunder_regions
from georay.evaluation.score import headline, score_arrays


def _field():
    """A 40 × 40 error field: a 12 × 12 block of +15 m (144 cells), a 9 × 9 block of −20 m (81 cells),
    a diagonal chain of 120 cells of 11 m (8-connected only), the rest 0.5 m."""
    e = np.full((40, 40), 0.5)
    e[2:14, 2:14] = 15.0
    e[25:34, 25:34] = -20.0
    return e


def test_regions_are_counted_by_size_and_eight_connectivity():
    e = _field()
    out = blunder_regions(e)
    assert out["regions"] == 1 and out["region_cells"] == 144  # the 81-cell block is under 100 cells
    assert out["largest"][0]["cells"] == 144 and out["largest"][0]["median_abs_error_m"] == 15.0
    assert out["largest"][0]["centre_rc"] == [7.5, 7.5]
    # without σ nothing is flagged
    assert out["unflagged_regions"] == 1 and out["unflagged_cells"] == 144
    chain = np.zeros((130, 130))
    idx = np.arange(120)
    chain[idx, idx] = 11.0  # touching only at corners: one region with 8-connectivity
    assert blunder_regions(chain)["regions"] == 1
    assert blunder_regions(chain, min_cells=121)["regions"] == 0
    assert blunder_regions(-chain, threshold_m=11.0)["regions"] == 0  # strictly above the threshold


def test_sigma_flags_cells_at_a_third_of_the_error():
    e = _field()
    sigma = np.full(e.shape, 0.2)
    sigma[2:14, 2:8] = 5.0   # σ = error / 3 exactly on 72 cells: flagged
    sigma[2:14, 8:14] = 4.9  # just under a third: not flagged, 72 cells, under 100
    out = blunder_regions(e, sigma)
    assert out["regions"] == 1 and out["largest"][0]["flagged_pct"] == 50.0
    assert out["unflagged_regions"] == 0 and out["unflagged_cells"] == 0
    sigma[2:14, 2:8] = np.nan  # a cell without σ is not flagged
    out = blunder_regions(e, sigma)
    assert out["unflagged_regions"] == 1 and out["unflagged_cells"] == 144


def test_the_scorer_reports_blunders_in_its_metrics_and_headline():
    truth = np.zeros((40, 40))
    dsm = truth + _field()
    dsm[0, 0] = np.nan  # not scored: never a blunder cell
    sigma = np.full(dsm.shape, 10.0)  # flags every cell of error ≤ 30 m
    result = score_arrays(dsm, truth, (1.0, 1.0), sigma=sigma)
    row = headline(result.metrics)
    assert row["blunder_regions"] == 1 and row["unflagged_blunder_regions"] == 0
    result = score_arrays(dsm, truth, (1.0, 1.0))
    assert result.metrics["blunders"]["sigma"] is False
    assert headline(result.metrics)["unflagged_blunder_regions"] == 1
