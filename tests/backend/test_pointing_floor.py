"""benchmarks/pointing_floor.py: where a perfect match through the delivered RPCs puts the ground."""

from __future__ import annotations

import json

import numpy as np
import pytest

from georay.camera.geodesy import utm_to_lonlat
from georay.camera.rpc import RPCModel
from georay.camera.rpc_readers import load_rpc
from georay.synth import make_scene

from .conftest import benchmark_script

floor = benchmark_script("pointing_floor")


def _projection(rpc, scene, x):
    lon, lat = utm_to_lonlat(np.array([x[0]]), np.array([x[1]]), scene["utm_epsg"])
    c, r = rpc.project(lon, lat, np.array([x[2]]))
    return np.array([c[0], r[0]])


@pytest.fixture(scope="module")
def biased_pair(tmp_path_factory):
    out = tmp_path_factory.mktemp("floor") / "L2_0005"
    make_scene("L2", 5, 96, 2, out, bias_px=1.0)
    return out, json.loads((out / "scene.json").read_text())


def test_the_displaced_point_is_seen_where_the_true_cameras_see_the_truth(biased_pair):
    tile, scene = biased_pair
    c = scene["centre"]
    x = np.array([c["utm_x_m"], c["utm_y_m"], c["h_m"] + scene["datum_offset_m"]["total"]])
    shift = floor.delivered_displacement(scene)
    assert np.hypot(*shift[:2]) > 0.2  # a pixel of bias moves the ground by tenths of metres at 0.5 m GSD
    true = [RPCModel.from_dict(v["rpc_unbiased"]) for v in scene["views"]]
    delivered = [load_rpc(tile / v["image"]) for v in scene["views"]]
    # the reference's delivered ray through the pixel that sees the truth point
    ref_miss = _projection(delivered[0], scene, x + shift) - _projection(true[0], scene, x)
    assert np.abs(ref_miss).max() < 0.02
    # one source: its delivered ray meets that ray along its epipolar line (the rest is the pointing
    # correction's across-epipolar part)
    src_miss = _projection(delivered[1], scene, x + shift) - _projection(true[1], scene, x)
    pixel = _projection(true[0], scene, x)
    h = x[2] + shift[2]
    lon, lat = delivered[0].localize(pixel[0], pixel[1], np.array([h, h + 1.0]))  # the delivered ray
    cols, rows = delivered[1].project(lon, lat, np.array([h, h + 1.0]))
    along = np.array([cols[1] - cols[0], rows[1] - rows[0]])  # that ray seen in the source: its epipolar line
    assert abs(src_miss @ (along / np.linalg.norm(along))) < 0.02
    assert np.linalg.norm(src_miss) > 0.05  # what is left lies across the line


def test_without_bias_the_perfect_dsm_is_the_truth_raised_by_the_datum(tmp_path):
    out = tmp_path / "L1_0003"
    make_scene("L1", 3, 96, 2, out, bias_px=0.0, datum_offset_m=1.5)
    scene = json.loads((out / "scene.json").read_text())
    assert np.abs(floor.delivered_displacement(scene)).max() < 1e-6
    row = floor.score_tile(out)
    assert row["abs_mae_m"] == pytest.approx(abs(scene["datum_offset_m"]["total"]), abs=1e-3)
    assert row["aln_mae_m"] < 1e-3
