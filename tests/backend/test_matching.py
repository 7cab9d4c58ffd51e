"""Height bracket sweep, relative pointing correction and rasterisation on the real pair."""

import warnings

import numpy as np
import pytest
import rasterio

from georay.camera.rpc import ImageBias
from georay.camera.rpc_readers import load_rpc
from georay.errors import BadInput
from georay.grid import Grid
from georay.reconstruct.matching import relative_pointing, sweep_bracket
from georay.reconstruct.rasterize import fill_small_gaps, splat_points

from .conftest import PAIR


@pytest.fixture(scope="module")
def pair():
    images = [rasterio.open(PAIR / f).read(1).astype(np.float32) for f in ("img_01.tif", "img_02.tif")]
    models = [load_rpc(PAIR / f) for f in ("img_01.tif", "img_02.tif")]
    return images, models


@pytest.fixture(scope="module")
def sweep(pair):
    (ref_img, src_img), (ref, src) = pair
    return sweep_bracket(ref_img, ref, [src_img], [src])


def test_sweep_finds_the_terrain_far_from_the_rpc_offset(pair, sweep):
    ref = pair[1][0]
    assert abs(ref.h_off - 1295.0) < 1e-9  # the RPC offset is ~1000 m below the terrain
    # terrain of the crop is about 2270-2375 m above the ellipsoid (data README)
    assert 2200 < sweep.lo_m < 2280 and 2360 < sweep.hi_m < 2450
    assert sweep.confident_fraction > 0.5


def test_sweep_is_equivariant_to_a_vertical_origin_shift(pair, sweep):
    (ref_img, src_img), (ref, src) = pair
    shifted = sweep_bracket(ref_img, ref.shifted_height(6.5), [src_img], [src.shifted_height(6.5)])
    assert shifted.lo_m - sweep.lo_m == pytest.approx(6.5, abs=1e-6)
    assert shifted.hi_m - sweep.hi_m == pytest.approx(6.5, abs=1e-6)


def test_sweep_refuses_views_that_do_not_match(pair):
    (ref_img, _), (ref, src) = pair
    noise = np.random.default_rng(0).normal(size=ref_img.shape).astype(np.float32)
    with pytest.raises(BadInput, match="do not match"):
        sweep_bracket(ref_img, ref, [noise], [src])


def test_relative_pointing_recovers_an_injected_bias_across_epipolar_lines(pair, sweep):
    (ref_img, src_img), (ref, src) = pair
    base = relative_pointing(ref_img, ref, src_img, src, sweep)
    assert base.n_inliers > 100 and base.rms_after_px < 0.3
    injected = ImageBias(1.0, -2.0)
    moved = relative_pointing(ref_img, ref, src_img, src.with_bias(injected), sweep)
    delta = np.array([moved.bias.a_col_px - base.bias.a_col_px, moved.bias.a_row_px - base.bias.a_row_px])
    # only the part across the epipolar lines is observable; the part along them is a height (the gauge)
    normal = delta / np.linalg.norm(delta)
    expected = -np.dot(normal, [1.0, -2.0])
    assert np.dot(delta, normal) == pytest.approx(expected, abs=0.1)
    corrected = src.with_bias(injected).with_bias(moved.bias)
    again = relative_pointing(ref_img, ref, src_img, corrected, sweep)
    assert abs(again.bias.a_col_px) < 0.1 and abs(again.bias.a_row_px) < 0.1


def test_splat_keeps_the_highest_point_per_cell():
    grid = Grid.north_up(32740, 0.0, 10.0, 1.0, 10, 10)
    x = np.array([0.2, 0.7, 5.5, 20.0])
    y = np.array([9.5, 9.6, 4.5, 4.5])
    dsm, sig = splat_points(grid, x, y, np.array([1.0, 3.0, 2.0, 9.0]), np.array([0.1, 0.3, 0.2, 0.9]))
    assert dsm[0, 0] == 3.0 and sig[0, 0] == pytest.approx(0.3)
    assert dsm[5, 5] == 2.0
    assert np.isfinite(dsm).sum() == 2  # the point outside the grid is dropped
    # several values at once follow the same chosen point; a point with any value missing does not count
    dsm, sig, w = splat_points(grid, x, y, np.array([1.0, 3.0, 2.0, 9.0]), np.array([0.1, 0.3, 0.2, 0.9]),
                               np.array([7.0, np.nan, 5.0, 4.0]))
    assert dsm[0, 0] == 1.0 and sig[0, 0] == pytest.approx(0.1) and w[0, 0] == 7.0
    assert (dsm[5, 5], w[5, 5]) == (2.0, 5.0) and np.isfinite(w).sum() == 2


def test_splat_with_a_confidence_ratio_lets_only_the_surest_points_of_a_cell_compete():
    grid = Grid.north_up(32740, 0.0, 10.0, 1.0, 10, 10)
    # cell (0, 0): ground at 1 m, σ 0.2; an uncertain point 12 m up (a facade's ray cut too high), σ 6
    # cell (5, 5): a roof edge, 8 m at σ 0.5 and the ground below its edge, 0 m at σ 0.4
    x = np.array([0.2, 0.7, 5.5, 5.6])
    y = np.array([9.5, 9.6, 4.5, 4.4])
    z = np.array([1.0, 12.0, 8.0, 0.0])
    s = np.array([0.2, 6.0, 0.5, 0.4])
    dsm, sig = splat_points(grid, x, y, z, s)
    assert (dsm[0, 0], dsm[5, 5]) == (12.0, 8.0)  # the highest point, however unsure
    dsm, sig, w = splat_points(grid, x, y, z, s, np.array([1.0, 2.0, 3.0, 4.0]), confidence=1.5)
    assert dsm[0, 0] == 1.0 and sig[0, 0] == pytest.approx(0.2) and w[0, 0] == 1.0  # 6 > 1.5 × 0.2
    assert dsm[5, 5] == 8.0 and w[5, 5] == 3.0  # 0.5 ≤ 1.5 × 0.4: both compete, the roof is higher
    dsm, _ = splat_points(grid, x, y, z, s, confidence=1.0)
    assert (dsm[0, 0], dsm[5, 5]) == (1.0, 0.0)  # the surest point of each cell
    assert np.isfinite(dsm).sum() == 2


def test_rays_cut_at_a_flat_surface_fill_the_grid(pair):
    from georay.camera.geodesy import lonlat_to_utm

    ref = pair[1][0]
    lon, lat = ref.localize(np.array([200.0, 264.0]), np.array([300.0, 364.0]), np.full(2, 2300.0))
    x, y = lonlat_to_utm(lon, lat, 32740)
    grid = Grid.for_bounds(32740, min(x) + 4, min(y) + 4, max(x) - 4, max(y) - 4, 0.5)
    # 2 × 2 rays per pixel of the 64 × 64 px window at (200, 300), cut at 2300 m
    cols, rows = np.meshgrid(200 + (np.arange(128) + 0.5) / 2, 300 + (np.arange(128) + 0.5) / 2)
    h = np.full(cols.size, 2300.0)
    lon, lat = ref.localize(cols.ravel(), rows.ravel(), h)
    px, py = lonlat_to_utm(lon, lat, 32740)
    dsm, sig = fill_small_gaps(*splat_points(grid, px, py, h, np.full_like(h, 0.5)), 3.0)
    assert np.isfinite(dsm).mean() > 0.99
    np.testing.assert_allclose(dsm[np.isfinite(dsm)], 2300.0)


def test_gap_filling_adds_the_local_spread_and_warns_from_no_thread():
    # a hole of one cell amid heights 10 and 14: filled, its σ the neighbours' plus half their spread;
    # an all-empty corner stays empty. No "All-NaN slice" warning: in a reconstruction this runs in
    # worker threads, where a warning filter cannot be set for one thread alone
    dsm = np.full((6, 6), np.nan, np.float32)
    dsm[:3, :3] = [[10, 10, 10], [10, np.nan, 14], [14, 14, 14]]
    sigma = np.where(np.isfinite(dsm), 0.5, np.nan).astype(np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out, sig = fill_small_gaps(dsm, sigma, 1.5)
    assert np.isfinite(out[1, 1]) and 10 <= out[1, 1] <= 14
    assert sig[1, 1] == pytest.approx(0.5 + 2.0)
    assert np.isnan(out[5, 5]) and np.isnan(sig[5, 5])


def test_rasterios_no_geotransform_warning_is_silenced_for_its_fill_only():
    # rasterio's fill wraps bare arrays in a dataset without a geotransform and warned about it in every
    # reconstruction (three times on the Pleiades pair); the filter is one process-wide entry, set on import.
    # In a fresh interpreter: pytest puts its own catch-all filters in front of it for every test
    import subprocess
    import sys

    code = """import warnings
from rasterio.errors import NotGeoreferencedWarning
import georay.reconstruct.rasterize
text = "Dataset has no geotransform, gcps, or rpcs. The identity matrix will be returned."
warnings.warn_explicit(text, NotGeoreferencedWarning, "fill.py", 72, module="rasterio.fill")
warnings.warn_explicit(text, NotGeoreferencedWarning, "views.py", 9, module="georay.camera.views")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "views.py:9" in out.stderr and "fill.py" not in out.stderr  # elsewhere it still reaches the user


def test_bad_resolution():
    with pytest.raises(BadInput, match="--resolution"):
        Grid.for_bounds(32740, 0, 0, 10, 10, 0.0)


def test_interpolated_warp_matches_tracing_every_pixel(pair):
    from georay.reconstruct.photo import warp_coordinates

    (ref_img, _), (ref, src) = pair
    h, w = 203, 317  # not multiples of the knot spacing
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    for hk in (2250.0, 2330.0, 2400.0):
        qc, qr = warp_coordinates(ref, src, hk, h, w)
        lon, lat = ref.localize(cols, rows, np.full(cols.shape, hk))
        ec, er = src.project(lon, lat, np.full(cols.shape, hk))
        assert qc.shape == (h, w)
        assert np.max(np.abs(qc - ec)) < 1e-3 and np.max(np.abs(qr - er)) < 1e-3
    small = warp_coordinates(ref, src, 2330.0, 9, 12)  # below two knot spacings: traced exactly
    lon, lat = ref.localize(cols[:9, :12], rows[:9, :12], np.full((9, 12), 2330.0))
    assert np.allclose(small[0], src.project(lon, lat, np.full((9, 12), 2330.0))[0], atol=1e-9)


def test_the_bracket_keeps_a_feature_on_one_per_cent_of_the_pixels():
    """A tower's roof (or a hill in a corner) on 1 % of the confident pixels stays inside the
    bracket; a few stray matches (0.2 %) do not widen it."""
    from georay.reconstruct.matching import trimmed_range

    ground = np.linspace(0.0, 10.0, 9900)
    lo, med, hi = trimmed_range(np.concatenate([ground, np.full(100, 100.0)]), 0.2, 5.0)
    assert hi >= 100.0 + 5.0 and lo == pytest.approx(0.0 - 0.2 * 100.0, abs=0.5) and med == pytest.approx(5.05, abs=0.1)
    lo, _, hi = trimmed_range(np.concatenate([ground, np.full(20, 300.0)]), 0.2, 5.0)
    assert hi < 20.0 and lo == pytest.approx(-5.0, abs=0.1)  # span ~10 m: the 5 m floor
