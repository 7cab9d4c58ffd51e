"""Photometric refinement: the network's heights polished by NCC along their rays, within a gate."""

import numpy as np
import pytest
import rasterio

from georay.camera.rpc_readers import load_rpc
from georay.model.cascade import max_disparity_rate
from georay.model.rays import Window
from georay.reconstruct import photometric

from .model_scenes import make_tile

SIZE = 96


@pytest.fixture(scope="module")
def tile(tmp_path_factory):
    """A 3-view tile on real Pleiades cameras: images, cameras, truth (RPC frame) per reference pixel, ρ."""
    out = make_tile(tmp_path_factory.mktemp("tile"), seed=2, size=SIZE)
    imgs, rpcs = [], []
    for i in range(3):
        with rasterio.open(out / f"view_{i}.tif") as ds:
            imgs.append(ds.read(1).astype(np.float32))
        rpcs.append(load_rpc(out / f"view_{i}.tif"))
    with rasterio.open(out / "truth_view_0.tif") as ds:
        truth = ds.read(1, masked=True).filled(np.nan).astype(np.float64)
    window = (0, 0, SIZE, SIZE)
    rho = max_disparity_rate(rpcs[0], rpcs[1:], Window.of(window), float(np.nanmedian(truth)))
    return imgs, rpcs, truth, window, rho


def _refine(tile, height, rpcs=None, sigma=None):
    imgs, cams, _, window, rho = tile
    cams = cams if rpcs is None else rpcs
    return photometric.refine_heights(height, 2, imgs[0], imgs[1:], cams[0], cams[1:], window, [window] * 2, rho,
                                      sigma)


def _on_grid(truth):
    return truth.reshape(SIZE // 2, 2, SIZE // 2, 2).mean(axis=(1, 3))


def test_a_sub_pixel_error_is_mostly_removed(tile):
    _, _, truth, _, rho = tile
    target = _on_grid(truth)
    rows, cols = np.mgrid[0:SIZE // 2, 0:SIZE // 2]
    error = 0.4 / rho * np.sin(cols / 7.0) * np.cos(rows / 9.0)  # a smooth error of up to 0.4 px of track
    refined = _refine(tile, target + error)
    inner = (slice(6, -6), slice(6, -6))  # the NCC window needs its patch inside the image
    before = np.nanmedian(np.abs(error[inner]))
    after = np.nanmedian(np.abs(refined - target)[inner])
    assert after < 0.5 * before


def test_no_height_moves_beyond_the_gate(tile):
    """Three pixels of track off, the search cannot reach the surface: no pixel moves more than the gate
    (a full-resolution pixel at most GATE_PX; their mean on the output grid no more), and gaps stay gaps."""
    _, _, truth, _, rho = tile
    height = _on_grid(truth) + 3.0 / rho
    height[0, 0] = np.nan
    refined = _refine(tile, height)
    assert np.isnan(refined[0, 0]) and np.isfinite(refined[0, 1])
    moved = np.abs(refined - height)
    assert np.nanmax(moved) <= photometric.GATE_PX / rho + 1e-9
    assert np.nanmedian(np.abs(refined - _on_grid(truth))) > 0.5 * 3.0 / rho  # still far off: not a fit to the truth


def test_it_moves_with_a_vertical_shift_of_the_cameras(tile):
    _, rpcs, truth, _, rho = tile
    height = _on_grid(truth) + 0.3 / rho
    base = _refine(tile, height)
    delta = 7.5
    shifted = _refine(tile, height + delta, [r.shifted_height(delta) for r in rpcs])
    assert np.nanmax(np.abs(shifted - base - delta)) < 1e-6
    # with an uncertain block that takes its neighbours' heights, too
    height[16:28, 18:30] += 8.0 / rho
    sigma = np.where(np.isfinite(height), 0.2 / rho, np.nan)
    sigma[16:28, 18:30] = 10.0 / rho
    base = _refine(tile, height, sigma=sigma)
    shifted = _refine(tile, height + delta, [r.shifted_height(delta) for r in rpcs], sigma)
    assert np.nanmax(np.abs(base - height)) > 4.0 / rho  # the block moved
    assert np.nanmax(np.abs(shifted - base - delta)) < 1e-6


def test_an_uncertain_block_far_off_takes_its_neighbours_heights(tile):
    """A block eight pixels of track off, beyond the refinement's reach: with its σ saying so it is mended
    from its neighbours' heights (then refined); without σ, or with a small σ, it stays off."""
    _, _, truth, _, rho = tile
    target = _on_grid(truth)
    height, sigma = target.copy(), np.full(target.shape, 0.2 / rho)
    block = (slice(16, 28), slice(18, 30))
    height[block] += 8.0 / rho
    plain = _refine(tile, height)
    assert np.nanmedian(np.abs(plain[block] - target[block])) * rho > 6.0
    assert np.array_equal(_refine(tile, height, sigma=sigma), plain)  # every σ small: nothing may move
    sigma[block] = 10.0 / rho
    mended = _refine(tile, height, sigma=sigma)
    assert np.nanmedian(np.abs(mended[block] - target[block])) * rho < 0.5
    away = np.ones(target.shape, bool)
    away[12:32, 14:34] = False  # beyond the NCC patch of every pixel that moved
    assert np.nanmax(np.abs(mended - plain)[away]) < 1e-6  # the confident ground as before (the warps to 1e-6 m)


def test_scores_in_a_box_are_those_of_the_whole_crop(tile):
    """Scoring only the box around the uncertain pixels (with the NCC window's margin) changes none of their scores."""
    from georay.model.cascade import level_view
    from georay.reconstruct.sweep_cascade import ncc_scorer

    imgs, cams, truth, window, rho = tile
    ref_cam = level_view(cams[0], Window.of(window), 1)[0]
    src_cams = [level_view(c, Window.of(window), 1)[0] for c in cams[1:]]
    rows, cols = np.mgrid[0:SIZE, 0:SIZE]
    height = truth + 2.0 / rho * np.sin(cols / 5.0)
    may = np.zeros(truth.shape, bool)
    may[30:41, 52:70] = True
    lo, hi = float(np.nanmin(height)), float(np.nanmax(height))
    whole = ncc_scorer(imgs[0], ref_cam, imgs[1:], src_cams, lo, hi, 7)(height)
    box = photometric.box_around(may, 3)
    assert box == (27, 44, 49, 73)
    part = ncc_scorer(imgs[0], ref_cam, imgs[1:], src_cams, lo, hi, 7, box)(height)
    assert np.isfinite(whole[may]).all()
    assert np.allclose(part[may], whole[may], atol=1e-9, rtol=0)
    assert np.isnan(part[:27]).all() and np.isnan(part[:, 73:]).all()
