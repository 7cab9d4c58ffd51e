"""``georay reconstruct`` end to end on the real pair (classical estimator) and its bad inputs."""

import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from georay.cli import main

from .conftest import PAIR

IMAGES = [str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif")]
AOI = "55.6497,-21.2310,55.6507,-21.2301"  # about 100 x 100 m in the middle of the pair


def _run(args, capsys):
    code = main(args + ["--progress", "json"])
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    return code, events


@pytest.fixture(scope="module")
def sweep_result(tmp_path_factory):
    import contextlib
    import io

    out = tmp_path_factory.mktemp("rec")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["reconstruct", "--images", *IMAGES, "--aoi", AOI, "--estimator", "sweep",
                     "--out-dsm", str(out / "dsm.tif"), "--out-sigma", str(out / "sigma.tif"), "--progress", "json"])
    events = [json.loads(line) for line in buf.getvalue().splitlines()]
    return code, events, out


def test_reconstruct_writes_a_georeferenced_dsm_and_sigma(sweep_result):
    code, events, out = sweep_result
    assert code == 0, events[-1]
    res = events[-1]["outputs"]
    assert res["epsg"] == 32740
    assert 2200 < res["bracket_m"][0] < res["bracket_m"][1] < 2450
    with rasterio.open(out / "dsm.tif") as dsm, rasterio.open(out / "sigma.tif") as sig:
        assert dsm.crs.to_epsg() == 32740 and dsm.nodata == -9999
        assert dsm.transform == sig.transform and dsm.shape == sig.shape
        tags = dsm.tags()
        assert tags["VERTICAL_DATUM"] == "ellipsoid" and tags["GEORAY_CONTROL_K"] == "0"
        assert "img_02.tif" in tags["GEORAY_VIEWS"]
        h = dsm.read(1, masked=True)
        s = sig.read(1, masked=True)
        assert h.count() > 0.8 * h.size
        assert 2250 < np.ma.median(h) < 2400
        assert float(s.min()) > 0
        # the S2P DSM of the pair (another pipeline, not truth) agrees to a few metres
        with rasterio.open(PAIR / "s2p_dsm.tif") as ref:
            from rasterio.warp import Resampling, reproject

            peer = np.full(h.shape, np.nan, np.float32)
            reproject(ref.read(1), peer, src_transform=ref.transform, src_crs=ref.crs,
                      dst_transform=dsm.transform, dst_crs=dsm.crs, resampling=Resampling.nearest)
        both = ~h.mask & np.isfinite(peer)
        assert both.sum() > 1000
        assert np.median(np.abs(h.data[both] - peer[both])) < 3.0


def test_progress_is_monotone_and_ends_with_result(sweep_result):
    _, events, _ = sweep_result
    fr = [e["fraction"] for e in events if e["event"] == "progress"]
    assert fr == sorted(fr) and fr[-1] == 1.0
    assert any("pointing" in e.get("message", "") for e in events if e["event"] == "log")


def test_one_view_is_refused(tmp_path, capsys):
    code, events = _run(["reconstruct", "--images", IMAGES[0], "--estimator", "sweep",
                         "--out-dsm", str(tmp_path / "d.tif"), "--out-sigma", str(tmp_path / "s.tif")], capsys)
    assert code == 2 and "at least two views" in events[-1]["message"]
    assert list(tmp_path.iterdir()) == []


def test_aoi_outside_the_footprint_is_refused(tmp_path, capsys):
    code, events = _run(["reconstruct", "--images", *IMAGES, "--aoi", "10,10,10.01,10.01", "--estimator", "sweep",
                         "--out-dsm", str(tmp_path / "d.tif"), "--out-sigma", str(tmp_path / "s.tif")], capsys)
    assert code == 2 and "outside" in events[-1]["message"]
    assert list(tmp_path.iterdir()) == []


def test_views_that_do_not_overlap_are_refused(tmp_path, capsys):
    from georay.camera.rpc_readers import load_rpc

    far = load_rpc(PAIR / "img_02.tif")
    import dataclasses

    far = dataclasses.replace(far, lon_off=far.lon_off + 0.5, _cache={})
    image = tmp_path / "far.tif"
    with rasterio.open(PAIR / "img_02.tif") as src:
        data = src.read()
        with rasterio.open(image, "w", driver="GTiff", width=src.width, height=src.height, count=1,
                           dtype=data.dtype, transform=from_origin(0, 0, 1, 1)) as dst:
            dst.write(data)
            dst.update_tags(ns="RPC", **far.to_gdal_dict())
    code, events = _run(["reconstruct", "--images", IMAGES[0], str(image), "--estimator", "sweep",
                         "--out-dsm", str(tmp_path / "d.tif"), "--out-sigma", str(tmp_path / "s.tif")], capsys)
    assert code == 2 and ("do not overlap" in events[-1]["message"] or "do not match" in events[-1]["message"])
    assert not (tmp_path / "d.tif").exists() and not (tmp_path / "s.tif").exists()


def test_image_without_rpc_is_refused(tmp_path, capsys):
    plain = tmp_path / "plain.tif"
    with rasterio.open(plain, "w", driver="GTiff", width=8, height=8, count=1, dtype="uint16",
                       transform=from_origin(0, 8, 1, 1)) as dst:
        dst.write(np.ones((1, 8, 8), np.uint16))
    code, events = _run(["reconstruct", "--images", IMAGES[0], str(plain), "--estimator", "sweep",
                         "--out-dsm", str(tmp_path / "d.tif"), "--out-sigma", str(tmp_path / "s.tif")], capsys)
    assert code == 2 and "plain.tif" in events[-1]["message"] and "RPC" in events[-1]["message"]


def test_window_bracket_is_local_and_shifts_with_the_vertical_origin():
    from georay.reconstruct.matching import SweepResult
    from georay.reconstruct.plan import window_bracket

    hm = np.full((64, 64), np.nan)
    hm[:32] = 100.0
    hm[32:] = np.linspace(100, 140, 32)[:, None]
    sweep = SweepResult(50.0, 200.0, 110.0, 0.9, 2.0, hm, 2)
    flat = window_bracket(sweep, 4, (0, 0, 128, 128), (50.0, 200.0))
    slope = window_bracket(sweep, 4, (0, 380, 128, 128), (50.0, 200.0))
    assert flat == pytest.approx((94.0, 106.0))  # 5 m margin around a flat window
    assert 100 < slope[0] < 115 and 135 < slope[1] < 150
    shifted = SweepResult(56.5, 206.5, 116.5, 0.9, 2.0, hm + 6.5, 2)
    assert window_bracket(shifted, 4, (0, 380, 128, 128), (56.5, 206.5)) == pytest.approx(
        (slope[0] + 6.5, slope[1] + 6.5))
    empty = SweepResult(50.0, 200.0, 110.0, 0.9, 2.0, np.full((64, 64), np.nan), 2)
    assert window_bracket(empty, 4, (0, 0, 128, 128), (50.0, 200.0)) == (50.0, 200.0)
    # a corner window the sweep hardly knows (its confident heights cover under half of the padded
    # area, the rest unmatched or beyond the image): the scene bracket, not the few heights it has
    corner = np.full((64, 64), np.nan)
    corner[:8, :8] = 100.0
    part = SweepResult(50.0, 200.0, 110.0, 0.9, 2.0, corner, 2)
    assert window_bracket(part, 4, (0, 0, 64, 64), (50.0, 200.0)) == (50.0, 200.0)
    corner[:12, :12] = 100.0  # more than half of the padded window's sweep pixels
    assert window_bracket(part, 4, (0, 0, 64, 64), (50.0, 200.0)) == pytest.approx((94.0, 106.0))


@pytest.mark.parametrize("length", [700, 760, 1460, 257, 256, 100, 4001])
def test_windows_share_the_length_evenly_and_overlap_enough(length):
    from georay.reconstruct.plan import tile_starts

    starts, tile = tile_starts(length, 256, 48, 2)
    assert tile == min(256, length - length % 2)  # one window size whatever the length: flat memory
    assert starts[0] == 0 and starts[-1] + tile >= length - 1  # covered (an odd pixel may be left at the end)
    gaps = np.diff(starts)
    assert np.all(tile - gaps >= 48)  # every seam has the full blend overlap
    assert np.ptp(gaps) <= 1 if len(gaps) else True  # the slack is shared evenly
    n = len(starts)
    assert n == 1 or (n - 2) * (256 - 48) + 256 < length  # one fewer could not cover it


def test_a_sweep_viewed_through_a_crop_of_the_full_resolution_image():
    from georay.reconstruct.matching import SweepResult

    hm = np.arange(64 * 64, dtype=float).reshape(64, 64)
    sweep = SweepResult(0.0, 1.0, 0.5, 1.0, 1.0, hm, 2)  # swept on an image decimated 4x: 8 full px per cell
    crop = sweep.view(40, 24, 4)  # a full-resolution window at (40, 24)
    cols, rows = np.array([0.5, 7.9, 100.0]), np.array([0.5, 3.0, 50.0])
    assert np.array_equal(crop.height_at(cols, rows), sweep.height_at((40 + cols) / 4, (24 + rows) / 4))
    assert crop.height_at(0.5, 0.5) == hm[24 // 8, 40 // 8]
    twice = crop.view(16, 8)  # a crop of that window, same scale
    assert np.array_equal(twice.height_at(cols, rows), crop.height_at(16 + cols, 8 + rows))


def test_sub_rays_interpolate_slopes_and_keep_edges_sharp():
    from georay.reconstruct.worker import upsample_heights

    j = np.arange(12.0)
    ramp = np.tile(100.0 + 0.8 * j, (10, 1))  # 0.8 m per output pixel: a slope
    sigma = np.full_like(ramp, 0.5)
    h, s = upsample_heights(ramp, sigma, 4)
    assert h.shape == (40, 48) and np.allclose(s, 0.5)
    u = np.clip((np.arange(12)[:, None] + (np.arange(4) + 0.5) / 4 - 0.5).reshape(-1), 0, 11)
    assert np.allclose(h[0], 100.0 + 0.8 * u)  # a linear surface is reproduced: no terraces
    roof = np.where(j >= 6, 112.0, 100.0)[None, :].repeat(10, 0)  # a 12 m wall
    h, _ = upsample_heights(roof, sigma, 4)
    assert set(np.unique(h)) == {100.0, 112.0}  # nothing made up half-way down the wall
    shifted, _ = upsample_heights(ramp + 6.5, sigma, 4)
    assert np.allclose(shifted - upsample_heights(ramp, sigma, 4)[0], 6.5)
    holes = ramp.copy()
    holes[3, 3] = np.nan
    h, _ = upsample_heights(holes, sigma, 4)
    assert np.isnan(h[12:16, 12:16]).all() and np.isfinite(h[:, 24:]).all()  # a hole stays a hole
