"""Would another view help? The next-view gain: its formula, its raster, its refusals.

The formula (:mod:`georay.reconstruct.next_view`) on hand-computed cases; the raster written by
``georay reconstruct --out-next-view`` with a tiny random network and with the plane sweep on a
small synthetic scene; the options it refuses before anything is read.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import rasterio

from georay.cli import main
from georay.reconstruct.next_view import (
    network_streams,
    next_view_gain_m,
    pair_sigma_m,
    sigma_with_one_more_view,
    sweep_next_view_gain_m,
)
from georay.synth import make_scene

ROOT = Path(__file__).resolve().parents[2]


def _gain(sigma_mv, sigma_mono, n, scale=1.0, floor=0.0):
    """Today's fused σ (Eq. fusion) and its gain with one more view, for arrays of pixels."""
    sigma_mv, sigma_mono, n = (np.asarray(v, float) for v in (sigma_mv, sigma_mono, n))
    inv = np.where(np.isnan(sigma_mv), 0.0, sigma_mv ** -2.0) + sigma_mono ** -2.0
    sigma = inv ** -0.5
    return next_view_gain_m(sigma, sigma_with_one_more_view(sigma_mv, sigma_mono, n), scale, floor)


# --- the formula ----------------------------------------------------------------------------------

def test_one_and_two_views_by_hand():
    # σ_mv = σ_mono = 2 m: σ = √2; n = 1: σ_mv' = √2, σ' = 2/√3; n = 2: σ_mv'² = 8/3, σ' = √(8/5)
    gain = _gain([2.0, 2.0], [2.0, 2.0], [1.0, 2.0])
    assert gain == pytest.approx([0.259513024, 0.149302498], abs=1e-8)


def test_a_pixel_no_source_sees_becomes_a_two_view_pixel():
    # seen pixels: σ_mv · √n = 2 · 1 and 1 · 2, so a single pair has σ_mv = 2 m
    mv = np.array([2.0, 1.0, np.nan])
    n = np.array([1.0, 4.0, 0.0])
    assert pair_sigma_m(mv, n) == pytest.approx(2.0)
    # the unseen pixel has σ = σ_mono = 3 m; with the pair: σ' = (1/4 + 1/9)^(-1/2) = 6/√13
    gain = _gain(mv, [np.inf, np.inf, 3.0], n)
    assert gain[2] == pytest.approx(3.0 - 6.0 / math.sqrt(13.0), abs=1e-9)
    assert gain[0] == pytest.approx(2.0 * (1 - math.sqrt(0.5)), abs=1e-9)  # no mono stream there


def test_a_window_no_source_sees_gains_nothing():
    gain = _gain([np.nan, np.nan], [3.0, 4.0], [0.0, 0.2])
    assert np.array_equal(gain, [0.0, 0.0])


def test_the_sigma_calibration_applies_to_both_sigmas():
    # n = 1 of the first case through σ_cal = √((1.5 σ)² + 0.4²)
    assert _gain([2.0], [2.0], [1.0], 1.5, 0.4)[0] == pytest.approx(0.381064431, abs=1e-8)
    # the floor b is shared by both, so a large one shrinks the gain
    assert _gain([2.0], [2.0], [1.0], 1.0, 5.0)[0] < _gain([2.0], [2.0], [1.0])[0]


def test_the_sweep_gain_by_hand():
    gain = sweep_next_view_gain_m(np.array([3.0, 0.0, np.nan]), 2)
    assert gain[0] == pytest.approx(3.0 * (1 - math.sqrt(2.0 / 3.0)), abs=1e-12)
    assert gain[1] == 0.0 and gain[2] == 0.0


def test_the_gain_falls_with_the_views_that_see_the_pixel():
    n = np.arange(1.0, 7.0)
    gain = _gain(np.full(6, 1.5), np.full(6, 3.0), n, 1.2, 0.1)
    assert (gain > 0).all() and (np.diff(gain) < 0).all()
    sweep = [sweep_next_view_gain_m(np.array([2.0]), s)[0] for s in range(1, 6)]
    assert (np.diff(sweep) < 0).all()


def test_streams_come_from_infer_with_n_the_views_that_see_each_ray():
    mv, mono = np.array([1.0, 2.0, 5.0]), np.array([3.0, 2.0, 1.0])
    out = {"sigma_mv_m": mv, "sigma_mono_m": mono, "visible_fraction": np.array([0.5, 1.0, 0.25]),
           "valid": np.array([True, True, False])}
    got_mv, got_mono, n = network_streams(out, 2)
    assert np.array_equal(got_mv[:2], mv[:2]) and np.isnan(got_mv[2]) and np.array_equal(got_mono, mono)
    assert np.array_equal(n, [1.0, 2.0, 0.0])  # no multi-view height: no view counted


# --- the raster -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    import torch

    from georay.model.checkpoint import save_model
    from georay.model.config import ModelConfig
    from georay.model.network import GeoRayModel

    cfg = json.loads((ROOT / "configs" / "tiny_test.json").read_text())["model"]
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    save_model(GeoRayModel(ModelConfig.from_dict(cfg)), path)
    return path


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    make_scene("L1", 77, 160, 3, out)
    return [str(out / f"view_{i}.tif") for i in range(3)]


def test_the_network_estimator_gives_the_calibrated_gain(tiny_model, tmp_path, monkeypatch):
    """The estimator's third layer is the formula on its own ``infer`` outputs, through its σ calibration."""
    from georay.model.checkpoint import load_model, save_model
    from georay.reconstruct.estimators import NetworkEstimator

    model, _ = load_model(tiny_model)
    calibrated = save_model(model, tmp_path / "cal.safetensors", {"sigma_calibration": {"scale": 1.5, "datum_m": 0.4}})
    est = NetworkEstimator(str(calibrated), "cpu")
    # σ_mv = σ_mono = 2 m: w = 1/2, σ = √2 where the multi-view stream is fused; σ = σ_mono, w = 0 elsewhere
    out = {"height_m": np.array([[10.0, 11.0]]), "sigma_m": np.array([[2.0 ** 0.5, 2.0]], np.float32),
           "fusion_weight": np.array([[0.5, 0.0]], np.float32), "valid": np.array([[True, False]]),
           "sigma_mv_m": np.array([[2.0, 2.0]], np.float32), "sigma_mono_m": np.array([[2.0, 2.0]], np.float32),
           "visible_fraction": np.array([[1.0, 0.0]], np.float32)}
    monkeypatch.setattr(est.model, "infer", lambda *args, **kw: dict(out))
    monkeypatch.setattr(est, "refine", lambda height, *args: height)  # no images here for the photometric refinement
    crops = (None, [None, None], None, [None, None], None, [None, None], (0.0, 1.0))
    height, sig = est(*crops)
    height3, sig3, gain = est(*crops, next_view=True)
    assert np.array_equal(height, height3, equal_nan=True) and np.array_equal(sig, sig3)
    assert np.isnan(height[0, 1]) and sig[0] == pytest.approx([math.hypot(1.5 * 2 ** 0.5, 0.4), math.hypot(3.0, 0.4)])
    # fused pixel: two sources see it, σ_mv'² = 8/3 and σ' = (3/8 + 1/4)^(-1/2); the other becomes a pair
    # pixel, σ_mv' = 2·√2 (the fused pixel's σ_mv·√n), σ' = (1/8 + 1/4)^(-1/2)
    expected = [math.hypot(1.5 * 2 ** 0.5, 0.4) - math.hypot(1.5 * (5 / 8) ** -0.5, 0.4),
                math.hypot(1.5 * 2.0, 0.4) - math.hypot(1.5 * (3 / 8) ** -0.5, 0.4)]
    assert gain[0] == pytest.approx(expected, rel=1e-6)


def _run(views, out: Path, *options, capsys):
    out.mkdir(exist_ok=True)
    code = main(["reconstruct", "--images", *views, "--window", "96", "--overlap", "16",
                 "--out-dsm", str(out / "dsm.tif"), "--out-sigma", str(out / "sigma.tif"), *options,
                 "--progress", "json"])
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    return code, events


def _read(path):
    with rasterio.open(path) as ds:
        return ds.read(1), ds.profile, ds.tags(), ds.descriptions[0], ds.units[0]


def _check_gain_raster(out: Path):
    """The gain raster's grid, tags and values against its DSM; returns (gain, σ, valid)."""
    dsm, dsm_profile, _, _, _ = _read(out / "dsm.tif")
    sigma = _read(out / "sigma.tif")[0]
    gain, profile, tags, name, unit = _read(out / "gain.tif")
    for key in ("width", "height", "crs", "transform", "dtype", "nodata"):
        assert profile[key] == dsm_profile[key], key
    assert tags["GEORAY_PRODUCT"] == "NEXT_VIEW_GAIN" and name == "next_view_gain" and unit == "metre"
    valid = dsm != dsm_profile["nodata"]
    assert valid.sum() > 0.3 * valid.size
    assert (gain[~valid] == profile["nodata"]).all()
    assert np.isfinite(gain[valid]).all() and (gain[valid] >= 0).all()
    return gain.astype(np.float64), sigma.astype(np.float64), valid


def test_network_next_view_raster_leaves_the_dsm_and_sigma_unchanged(views, tiny_model, tmp_path, capsys):
    code, events = _run(views, tmp_path / "plain", "--model", str(tiny_model), capsys=capsys)
    assert code == 0, events[-1]
    code, events = _run(views, tmp_path / "gain", "--model", str(tiny_model), "--out-next-view",
                        str(tmp_path / "gain" / "gain.tif"), capsys=capsys)
    assert code == 0, events[-1]
    assert events[-1]["outputs"]["next_view_gain"] == str(tmp_path / "gain" / "gain.tif")
    for name in ("dsm.tif", "sigma.tif"):
        assert _read(tmp_path / "plain" / name)[0].tobytes() == _read(tmp_path / "gain" / name)[0].tobytes(), name
    gain, sigma, valid = _check_gain_raster(tmp_path / "gain")
    # one more view cannot remove more than the whole σ, and it helps somewhere
    assert (gain[valid] < sigma[valid]).all() and gain[valid].max() > 0


def test_sweep_next_view_raster_is_its_sigma_times_the_view_factor(views, tmp_path, capsys):
    code, events = _run(views, tmp_path, "--estimator", "sweep", "--out-next-view",
                        str(tmp_path / "gain.tif"), capsys=capsys)
    assert code == 0, events[-1]
    gain, sigma, valid = _check_gain_raster(tmp_path)
    factor = 1 - math.sqrt(2 / 3)  # two source views, then three
    # each cell takes its chosen ray's gain, as σ takes its σ; filled gaps add a spread to σ only
    exact = np.isclose(gain[valid], factor * sigma[valid], rtol=1e-5, atol=1e-6)
    assert exact.mean() > 0.9
    assert (gain[valid] <= factor * sigma[valid] * (1 + 1e-5) + 1e-6).all()


# --- refusals -------------------------------------------------------------------------------------

@pytest.mark.parametrize("same_as, needles", [
    ("dsm.tif", ["--out-dsm", "--out-next-view", "two different files"]),
    ("sigma.tif", ["--out-sigma", "--out-next-view", "two different files"]),
])
def test_the_next_view_output_must_be_a_third_file(views, same_as, needles, tmp_path, capsys):
    code, events = _run(views, tmp_path, "--out-next-view", str(tmp_path / same_as), capsys=capsys)
    assert code == 2 and events[-1]["kind"] == "BadInput"
    for needle in needles:
        assert needle in events[-1]["message"]
    assert not [e for e in events if e["event"] == "progress" and e["stage"] == "height sweep"]
    assert list(tmp_path.iterdir()) == []


def test_the_next_view_output_never_overwrites_an_input(views, tmp_path, capsys):
    code, events = _run(views, tmp_path, "--out-next-view", views[1], capsys=capsys)
    assert code == 2 and "--out-next-view" in events[-1]["message"] and "overwritten" in events[-1]["message"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fusion", ["mv-only", "mono-only", "fixed:0.5"])
def test_an_ablation_fusion_refuses_the_next_view_output(views, fusion, tmp_path, capsys):
    code, events = _run(views, tmp_path, "--fusion", fusion, "--out-next-view", str(tmp_path / "g.tif"),
                        capsys=capsys)
    assert code == 2 and events[-1]["kind"] == "BadInput"
    assert "--out-next-view" in events[-1]["message"] and f"--fusion {fusion}" in events[-1]["message"]
    assert list(tmp_path.iterdir()) == []
