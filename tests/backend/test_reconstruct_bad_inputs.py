"""Bad inputs to ``georay reconstruct`` and ``georay geometry``: a clear message, refused early, nothing written.

Refusals that need only the arguments and the RPCs must come before any pixel is read or the
model is loaded: the tests check that no height sweep started and no estimator was built.
"""

import dataclasses
import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from georay.camera.rpc_readers import load_rpc
from georay.cli import main

from .conftest import PAIR

IMAGES = [str(PAIR / "img_01.tif"), str(PAIR / "img_02.tif")]


def _run(args, capsys):
    code = main(args + ["--progress", "json"])
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    return code, events


def _reconstruct(images, out, *options):
    return ["reconstruct", "--images", *images, *options, "--out-dsm", str(out / "d.tif"),
            "--out-sigma", str(out / "s.tif")]


def _refused_early(code, events, *needles):
    """Exit 2 with a BadInput-family error naming ``needles``, before the sweep and the model."""
    assert code == 2, events[-1]
    assert events[-1]["event"] == "error", events[-1]
    for needle in needles:
        assert needle in events[-1]["message"], events[-1]["message"]
    assert not [e for e in events if e["event"] == "progress" and e["stage"] == "height sweep"]
    assert not [e for e in events if e["event"] == "log" and e["message"].startswith("estimator ")]


def _write_with_rpc(path, rpc, bands: np.ndarray):
    """A GeoTIFF of [bands, H, W] pixels with ``rpc`` in its RPC tags."""
    count, height, width = bands.shape
    with rasterio.open(path, "w", driver="GTiff", width=width, height=height, count=count, dtype=bands.dtype.name,
                       transform=from_origin(0, 0, 1, 1)) as dst:
        dst.write(bands)
        dst.update_tags(ns="RPC", **rpc.to_gdal_dict())
    return str(path)


def _far_copy(tmp_path, degrees: float):
    """img_02 of the pair with its RPC moved ``degrees`` of longitude east (a view of other ground)."""
    far = load_rpc(PAIR / "img_02.tif")
    far = dataclasses.replace(far, lon_off=far.lon_off + degrees, _cache={})
    with rasterio.open(PAIR / "img_02.tif") as src:
        data = src.read()
    return _write_with_rpc(tmp_path / "far.tif", far, data)


# --- the arguments alone --------------------------------------------------------------------------

@pytest.mark.parametrize("value", ["inf", "nan", "-1", "0"])
def test_a_resolution_that_is_not_a_positive_number_is_refused_at_once(value, tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--resolution", value), capsys)
    _refused_early(code, events, "--resolution", "positive number")
    assert events[-1]["kind"] == "BadInput"
    assert list(tmp_path.iterdir()) == []


def test_a_missing_model_file_is_refused_before_anything_is_read(tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--model", str(tmp_path / "none.safetensors")), capsys)
    _refused_early(code, events, "none.safetensors", "--model")
    assert list(tmp_path.iterdir()) == []


def test_a_band_below_one_is_refused(tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--band", "0"), capsys)
    _refused_early(code, events, "--band 0")


def test_fewer_than_one_worker_is_refused(tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--workers", "0"), capsys)
    _refused_early(code, events, "--workers 0", "1 or more")
    assert list(tmp_path.iterdir()) == []


# --- the RPCs alone -------------------------------------------------------------------------------

def test_a_resolution_far_coarser_than_the_gsd_is_refused_before_the_sweep(tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--resolution", "1000"), capsys)
    _refused_early(code, events, "--resolution 1000", "ground sample distance (0.5", "give at most 10.")
    assert list(tmp_path.iterdir()) == []


def test_an_aoi_outside_every_footprint_is_refused_before_the_sweep(tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--aoi", "10,10,10.01,10.01"), capsys)
    _refused_early(code, events, "10,10,10.01,10.01", "--aoi", "outside")
    assert list(tmp_path.iterdir()) == []


def test_views_that_never_overlap_are_refused_before_the_sweep(tmp_path, capsys):
    far = _far_copy(tmp_path, 0.5)
    code, events = _run(_reconstruct([IMAGES[0], far], tmp_path), capsys)
    _refused_early(code, events, "do not overlap", "at any height", "far.tif")
    assert not (tmp_path / "d.tif").exists() and not (tmp_path / "s.tif").exists()


def test_a_band_the_image_does_not_have_is_refused_naming_the_file(tmp_path, capsys):
    code, events = _run(_reconstruct(IMAGES, tmp_path, "--band", "2"), capsys)
    _refused_early(code, events, "--band 2", "img_01.tif", "only 1 band")


# --- a small multi-band scene: the band used, the warnings, and a result with no height ---------

@pytest.fixture(scope="module")
def three_band_views(tmp_path_factory):
    """A 192-px synthetic scene with each view as a 3-band float image: the texture in band 2 only."""
    from georay.synth import make_scene

    root = tmp_path_factory.mktemp("bands")
    make_scene("L1", 7, 192, 3, root / "scene")
    paths = []
    for view in sorted((root / "scene").glob("view_*.tif")):
        with rasterio.open(view) as src:
            image = src.read(1).astype(np.float32)
        flat = np.zeros_like(image)  # a textureless band: matching it would find nothing
        paths.append(_write_with_rpc(root / f"rgb_{view.name}", load_rpc(view), np.stack([flat, image, flat])))
    return paths


def test_the_band_is_said_and_small_views_and_coarse_cells_are_warned(three_band_views, tmp_path, capsys):
    code, events = _run(_reconstruct(three_band_views, tmp_path, "--band", "2", "--estimator", "sweep",
                                     "--resolution", "3"), capsys)
    assert code == 0, events[-1]
    logs = [e["message"] for e in events if e["event"] == "log"]
    assert any("matching band 2 of each view" in m and "rgb_view_0.tif: 3" in m for m in logs)
    outputs = events[-1]["outputs"]
    assert outputs["band"] == 2 and outputs["coverage"] > 0.5
    warnings = outputs["warnings"]
    assert any("--resolution 3 m" in w and "ground sample distance" in w for w in warnings)
    assert any("192 x 192 px, below the 384 x 384 px" in w for w in warnings)
    warned = [e["message"] for e in events if e["event"] == "log" and e["level"] == "warning"]
    assert warned == warnings
    with rasterio.open(tmp_path / "d.tif") as ds:
        assert json.loads(ds.tags()["GEORAY_JOB"])["band"] == 2


def test_a_band_past_the_last_is_refused_naming_the_file(three_band_views, tmp_path, capsys):
    code, events = _run(_reconstruct(three_band_views, tmp_path, "--band", "4"), capsys)
    _refused_early(code, events, "--band 4", "rgb_view_0.tif", "3 bands")


def test_a_result_without_any_height_is_a_failure_and_writes_nothing(three_band_views, tmp_path, capsys,
                                                                      monkeypatch):
    from georay.reconstruct.estimators import SweepEstimator

    def nothing(self, ref_img, *args):
        empty = np.full(ref_img.shape, np.nan)
        return empty, empty

    monkeypatch.setattr(SweepEstimator, "__call__", nothing)
    code, events = _run(_reconstruct(three_band_views, tmp_path, "--band", "2", "--estimator", "sweep"), capsys)
    assert code == 2 and events[-1]["kind"] == "BadInput"
    assert "coverage 0" in events[-1]["message"] and "try" in events[-1]["message"]
    assert list(tmp_path.iterdir()) == []


# --- georay geometry ------------------------------------------------------------------------------

def test_geometry_of_views_far_apart_warns_that_they_see_different_ground(tmp_path, capsys):
    far = _far_copy(tmp_path, 10.0)  # about 1000 km east
    code, events = _run(["geometry", "--images", IMAGES[0], far], capsys)
    assert code == 0, events[-1]
    outputs = events[-1]["outputs"]
    assert outputs["overlap"] == 0.0 and outputs["pairs"][0]["overlap"] == 0.0
    assert len(outputs["warnings"]) == 1 and "do not see the same ground" in outputs["warnings"][0]
    assert any(e["event"] == "log" and e["level"] == "warning" and "do not see the same ground" in e["message"]
               for e in events)


def test_geometry_of_the_pair_reports_its_overlap_without_a_warning(capsys):
    code, events = _run(["geometry", "--images", *IMAGES], capsys)
    assert code == 0, events[-1]
    outputs = events[-1]["outputs"]
    assert 0.3 < outputs["overlap"] <= 1.0 and outputs["pairs"][0]["overlap"] == pytest.approx(outputs["overlap"])
    assert outputs["warnings"] == []


def test_footprint_overlap_is_the_share_of_the_smallest_footprint():
    from georay.camera.geometry import footprint_overlap

    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]], float)
    assert footprint_overlap([square, square]) == pytest.approx(1.0)
    assert footprint_overlap([square, square + [1, 0]]) == pytest.approx(0.5)
    assert footprint_overlap([square, square / 2]) == pytest.approx(1.0)  # the small one lies inside
    assert footprint_overlap([square, square + [5, 0]]) == 0.0
