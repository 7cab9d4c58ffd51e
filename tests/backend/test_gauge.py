"""The first-order height-datum gauge (seed Sec. V-F) on real and synthetic cameras."""

import json

import numpy as np
import pytest

from georay.camera.gauge import fit_bias_update, gauge_report
from georay.camera.rpc_readers import load_rpc
from georay.cli import main

from .conftest import PAIR


def test_fit_bias_update_recovers_an_affine_field():
    rng = np.random.default_rng(0)
    col, row = rng.uniform(0, 1000, 200), rng.uniform(0, 1000, 200)
    dcol = 1.5 + 2e-3 * (col - col.mean()) - 1e-3 * (row - row.mean())
    drow = -0.5 + 4e-4 * (col - col.mean())
    params, res = fit_bias_update(col, row, dcol, drow)
    np.testing.assert_allclose(params, [[1.5, 2e-3, -1e-3], [-0.5, 4e-4, 0.0]], atol=1e-12)
    assert np.abs(res).max() < 1e-10
    _, res = fit_bias_update(col, row, dcol + 1e-6 * (col - 500) ** 2, drow)
    assert np.abs(res).max() > 1e-2  # a quadratic field is not absorbed


def test_gauge_on_the_real_pleiades_pair():
    models = [load_rpc(PAIR / "img_01.tif"), load_rpc(PAIR / "img_02.tif")]
    report = gauge_report(models, [(1024, 1024), (1031, 1102)], 2320.0, n=15)
    # a 50 m datum change moves points by ~15 px (rho ~0.3 px/m for these near-nadir views)
    assert 10.0 < report["displacement_max_px"] < 25.0
    # constant mode: absorbed to ~1e-5 px, five or more orders of magnitude below a bump
    assert report["constant_residual_max_px"] < 1e-4
    assert report["constant_bump_ratio"] > 1e5
    # planar modes: absorbed below matching precision, still far below the bump
    assert report["plane_residual_max_px"] < 0.1
    assert report["plane_bump_ratio"] > 50
    assert report["bump_residual_min_px"] > 1.0
    assert report["summary"].startswith("1 control point fixes the datum of these views; 3 well-spread points if you also want the tilt.")
    assert report["summary"].startswith(report["answer"])


def test_gauge_command_writes_json(tmp_path, capsys):
    out = tmp_path / "gauge.json"
    code = main(["gauge", "--images", str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif"),
                 "--height", "2320", "--grid", "9", "--out-json", str(out), "--progress", "json"])
    assert code == 0
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert events[-1]["event"] == "result"
    data = json.loads(out.read_text())
    assert set(data["views"][0]["modes"]) == {"constant", "x", "y", "bump"}
    assert data["constant_bump_ratio"] == pytest.approx(events[-1]["outputs"]["constant_bump_ratio"])


def test_gauge_command_refuses_tiny_grid(capsys):
    code = main(["gauge", "--images", str(PAIR / "img_01.tif"), "--grid", "2", "--progress", "json"])
    assert code == 2
    last = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert last["event"] == "error" and "--grid" in last["message"]


def test_gauge_on_synthetic_pushbroom_cameras(tmp_path):
    """The same property on SatGauge-synth cameras (oblique L3 views: larger displacements)."""
    from georay.synth import make_scene

    scene = make_scene("L3", 11, 64, 2, tmp_path)
    models = [load_rpc(tmp_path / f"view_{i}.tif") for i in range(2)]
    h0 = 0.5 * (scene["rpc_height_range_m"]["min"] + scene["rpc_height_range_m"]["max"])
    report = gauge_report(models, [(64, 64), (64, 64)], h0, n=9)
    assert report["displacement_max_px"] > 20.0  # 50 m at ~0.5-1.5 px/m per view
    assert report["constant_residual_max_px"] < 1e-3
    assert report["constant_bump_ratio"] > 1e4
    assert report["plane_bump_ratio"] > 10
