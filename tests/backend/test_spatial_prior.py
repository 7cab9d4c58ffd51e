"""The two-view spatial prior: uncertain heights fused with their confident neighbours' estimates."""

import numpy as np
import pytest

from georay.reconstruct import spatial_prior
from georay.reconstruct.spatial_prior import fill_from_neighbours


def _plane_with_a_pit():
    """A tilted plane (0.1 m a pixel) with a 6 × 6 pit 8 m too low whose σ says so (10 m); σ 0.3 m elsewhere."""
    rows, cols = np.mgrid[0:40, 0:40]
    truth = 100.0 + 0.1 * cols
    height, sigma = truth.copy(), np.full(truth.shape, 0.3)
    pit = (slice(17, 23), slice(17, 23))
    height[pit] -= 8.0
    sigma[pit] = 10.0
    return truth, height, sigma, pit


def test_an_uncertain_pit_takes_its_neighbours_heights_and_the_confident_ground_keeps_its_own():
    truth, height, sigma, pit = _plane_with_a_pit()
    out = fill_from_neighbours(height, sigma)
    assert np.abs(out[pit] - truth[pit]).max() < 1.0  # 8 m off before
    far = np.ones(truth.shape, bool)
    far[10:30, 10:30] = False
    assert np.abs(out[far] - height[far]).max() < 1e-3  # confident pixels away from the pit: their own, to 1 mm


def test_a_confident_pixel_is_not_pulled_by_its_neighbours():
    """With every σ under the gate nothing moves, even a 5 m step (a building edge the pair resolved)."""
    height = np.where(np.arange(30)[None, :] < 15, 100.0, 105.0) * np.ones((30, 1))
    out = fill_from_neighbours(height, np.full(height.shape, 0.5))
    assert np.abs(out - height).max() < 1e-3


def test_it_moves_with_a_vertical_shift_and_keeps_the_gaps():
    truth, height, sigma, pit = _plane_with_a_pit()
    height[0, :5] = np.nan
    sigma[5, 5] = np.nan
    out = fill_from_neighbours(height, sigma)
    shifted = fill_from_neighbours(height + 1234.5, sigma)
    ok = np.isfinite(out)
    assert np.array_equal(ok, np.isfinite(height) & np.isfinite(sigma))
    assert np.abs(shifted[ok] - out[ok] - 1234.5).max() < 1e-9


def test_the_scales_are_in_reference_pixels():
    """At stride 2 the same ground gets the same smoothing as at stride 1 on a grid twice as fine."""
    truth, height, sigma, pit = _plane_with_a_pit()
    fine = fill_from_neighbours(height, sigma, stride=1, scales_px=(4.0,))
    coarse = fill_from_neighbours(height, sigma, stride=2, scales_px=(8.0,))
    assert np.abs(fine - coarse).max() < 1e-12


@pytest.mark.parametrize("sources, used", [(1, True), (2, False), (4, False)])
def test_only_two_views_get_it(sources, used):
    assert spatial_prior.applies(sources) is used


def test_the_network_estimator_uses_it_with_two_views_only(monkeypatch):
    """The estimator's heights are the prior's on its raw σ with one source view, its network's with two."""
    from georay.reconstruct.estimators import NetworkEstimator

    truth, height, sigma, pit = _plane_with_a_pit()
    est = NetworkEstimator(None, "cpu")
    out = {"height_m": height, "sigma_m": sigma.astype(np.float32), "valid": np.ones(height.shape, bool)}
    monkeypatch.setattr(est.model, "infer", lambda *args, **kw: dict(out))
    monkeypatch.setattr(est, "floor_m", lambda *args: 0.0)  # no RPCs here for the pointing term
    monkeypatch.setattr(est, "refine", lambda height, *args: height)  # nor images for the photometric refinement
    two = est(None, [None], None, [None], None, [None], (0.0, 1.0))[0]
    three = est(None, [None, None], None, [None, None], None, [None, None], (0.0, 1.0))[0]
    assert np.array_equal(three, height)
    assert np.allclose(two, fill_from_neighbours(height, sigma.astype(np.float32), est.stride), atol=1e-9)
    assert np.abs(two[pit] - truth[pit]).max() < np.abs(height[pit] - truth[pit]).min()
    ablation = NetworkEstimator(None, "cpu", fusion="mv-only")
    monkeypatch.setattr(ablation.model, "infer", lambda *args, **kw: dict(out))
    monkeypatch.setattr(ablation, "floor_m", lambda *args: 0.0)
    assert np.array_equal(ablation(None, [None], None, [None], None, [None], (0.0, 1.0))[0], height)
