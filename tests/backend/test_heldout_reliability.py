"""benchmarks/heldout_reliability.py's per-tier coverage on hand-built tiles: the tile mean, its interval."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import benchmark_script


@pytest.fixture(scope="module")
def reliability():
    return benchmark_script("heldout_reliability")


def test_tier_coverage_is_the_mean_of_its_tiles_with_a_tile_bootstrap_interval(reliability):
    sigma = np.ones(4)
    # tile A: every error inside ±z·σ at every level (0); tile B: none (100 σ); tile C: |e| = 0.5 σ, inside
    # at the levels whose z exceeds 0.5, i.e. from 40 % up (z(0.35) = 0.454, z(0.4) = 0.524)
    errors = [np.zeros(4), np.full(4, 100.0), np.full(4, 0.5)]
    out = reliability.tier_reliability(errors, [sigma] * 3, levels=(0.1, 0.35, 0.4, 0.95))
    assert out["tiles"] == 3
    assert out["coverage"] == pytest.approx({"0.1": 1 / 3, "0.35": 1 / 3, "0.4": 2 / 3, "0.95": 2 / 3})
    # the interval of a mean over 3 tiles resampled: from all B (0) to all A (1) at the extreme
    assert out["interval"]["0.1"][0] == pytest.approx(0.0) and out["interval"]["0.95"][1] == pytest.approx(1.0)
    assert out["worst_points"] == pytest.approx(100 * (0.95 - 2 / 3))
    assert out["levels_inside"] == 4  # three tiles this different: every nominal share is inside
    tight = reliability.tier_reliability([np.zeros(4)] * 3, [sigma] * 3, levels=(0.5,))
    assert tight["interval"]["0.5"] == [1.0, 1.0] and tight["levels_inside"] == 0
