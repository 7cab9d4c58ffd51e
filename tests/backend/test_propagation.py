"""Propagation: uncertain heights take a neighbour's height where it matches clearly better."""

import numpy as np

from georay.reconstruct import propagation
from georay.reconstruct.propagation import propagate, shifted


def test_shifted_holds_the_value_of_the_pixel_that_far_away():
    a = np.arange(12.0).reshape(3, 4)
    b = shifted(a, 1, -2)
    assert b[0, 2] == a[1, 0] and b[1, 3] == a[2, 1]
    assert np.isnan(b[2]).all() and np.isnan(b[:, :2]).all()
    assert np.isnan(shifted(a, 3, 0)).all()


def _street():
    """A 60 × 60 ground at 10 m with a 12 × 12 patch raised to 25 m, uncertain, inside it: a street filled."""
    truth = np.full((60, 60), 10.0)
    height = truth.copy()
    wrong = (slice(24, 36), slice(24, 36))
    height[wrong] = 25.0
    may = np.zeros(truth.shape, bool)
    may[wrong] = True
    return truth, height, may, wrong


def _score(truth, offset=0.0):
    """A matcher that likes heights near the truth: 1 at the truth, falling to 0 at 5 m off."""
    return lambda h: np.clip(1.0 - np.abs(h - truth - offset) / 5.0, 0.0, 1.0)


def test_the_uncertain_pixels_take_their_neighbours_heights_and_the_rest_stays():
    truth, height, may, wrong = _street()
    out = propagate(height, may, _score(truth))
    assert np.abs(out[wrong] - truth[wrong]).max() < 1e-12  # 15 m off before; the centre is 6 px from the edge
    assert np.array_equal(out[~may], height[~may])


def test_a_confident_pixel_keeps_its_height_however_it_matches():
    truth, height, may, wrong = _street()
    out = propagate(height, np.zeros_like(may), _score(truth))
    assert np.array_equal(out, height)


def test_a_neighbour_must_match_clearly_better():
    """A score gain below the margin, or a score below the floor, changes nothing."""
    truth, height, may, wrong = _street()
    flat = lambda h: np.where(h == 10.0, 0.45, 0.4)  # noqa: E731 -- better, but below MIN_NCC
    assert np.array_equal(propagate(height, may, flat), height)
    small = lambda h: np.where(h == 10.0, 0.95, 0.9)  # noqa: E731 -- above the floor, gain under MARGIN
    assert propagation.MARGIN > 0.05 and np.array_equal(propagate(height, may, small), height)


def test_it_moves_with_a_vertical_shift_and_keeps_the_gaps():
    truth, height, may, wrong = _street()
    height[30, 30] = np.nan
    out = propagate(height, may, _score(truth))
    moved = propagate(height + 321.25, may, _score(truth, 321.25))
    assert np.isnan(out[30, 30]) and np.isnan(moved[30, 30])
    ok = np.isfinite(out)
    assert np.abs(moved[ok] - out[ok] - 321.25).max() < 1e-9
