"""benchmarks/reach_sigma.py: the reach term from saved stage σs, and the choice on hand-built windows."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import benchmark_script


@pytest.fixture(scope="module")
def reach_sigma():
    return benchmark_script("reach_sigma")


def window(sigma, smv0, e, w=1.0, k=32, step=1.0):
    """One window of two stages on one grid: stage 0's σ_mv ``smv0``, stage 1 the refinement."""
    n = len(sigma)
    return {"e": np.asarray(e, float)[None], "sigma": np.asarray(sigma, float)[None], "valid": np.ones((1, n), bool),
            "w": np.full((1, n), w), "steps": np.array([np.nan, step]), "K": k,
            "smv0": np.asarray(smv0, float)[None], "mv0": np.ones((1, n), bool),
            "smv1": np.ones((1, n)), "mv1": np.ones((1, n), bool)}


def test_the_reach_term_is_the_cascades_rule(reach_sigma):
    win = window([1.0, 1.0], [1.0, 8.0], [0.0, 0.0], w=0.5)
    assert np.array_equal(reach_sigma.sigma_with_reach(win, 0.0), [[1.0, 1.0]])
    win["mv0"][0, 1] = False  # no multi-view stream at the coarse stage: nothing of it to reach
    assert np.array_equal(reach_sigma.sigma_with_reach(win, 2.0), [[1.0, 1.0]])
    win["mv0"][0, 1] = True
    # R = 32 · 1 m / 2 = 16 m; γ·σ_mv = 16 m: E[(|X| − R)₊²] = 2σ²((1 + 1)Φ(−1) − φ(1)) = 256 · 0.1506796
    got = reach_sigma.sigma_with_reach(win, 2.0)[0]
    assert got[0] == pytest.approx(1.0, abs=1e-9)  # 2 m against a 16 m reach: nothing beyond it
    assert got[1] == pytest.approx(np.sqrt(1.0 + 0.25 * 256 * 0.1506796), rel=1e-6)


def test_choose_prefers_the_gamma_whose_sigma_covers_the_blunders(reach_sigma, tmp_path):
    rng = np.random.default_rng(1)
    for tile in ("L1_8000", "L1_8001"):
        # a sure fine stage everywhere (σ 1 m); where the coarse stage was unsure (σ_mv 10 m) the error is 25 m
        n, bad = 4000, 400
        e = rng.normal(0, 1.0, n)
        e[:bad] = 25.0 * rng.choice([-1, 1], bad)
        smv0 = np.full(n, 1.0)
        smv0[:bad] = 10.0
        np.savez(tmp_path / f"{tile}_0_0.npz", **window(np.ones(n), smv0, e))
    rows = reach_sigma.choose(tmp_path, [0.0, 2.5])
    assert rows[0]["flagged_pct"] == 0.0 and rows[1]["flagged_pct"] == 100.0
    assert rows[1]["worst_points"] < rows[0]["worst_points"]
