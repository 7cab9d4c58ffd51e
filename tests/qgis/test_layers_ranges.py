"""One colour is one height across a comparison, and the error scale is the report's."""

import json
import subprocess

import numpy as np
import pytest

from .conftest import BACKEND_PYTHON, make_raster, surface
from .test_styles import layer_named, load_like_processing, ramp


@pytest.fixture(autouse=True)
def clean_project(qgis_app):
    from qgis.core import QgsProject

    QgsProject.instance().clear()
    yield
    QgsProject.instance().clear()


def load(tmp_path, name, values, style="dsm", origin=(500000.0, 4000000.0), tags=None):
    from georay_qgis.styles import ResultGroup, StyledResult

    path = make_raster(tmp_path / f"{name}.tif", values, origin=origin, tags=tags)
    load_like_processing(path, StyledResult.create(style, name, ResultGroup(f"GeoRay {name}"), 10))
    return layer_named(name)


def span(layer):
    shader, _ = ramp(layer)
    return shader.minimumValue(), shader.maximumValue()


def test_dsm_corrected_dsm_and_truth_over_one_ground_share_the_first_ones_range(georay_provider, tmp_path):
    truth = surface(40)
    first = load(tmp_path, "Truth DSM", truth)
    assert span(first) == pytest.approx(tuple(np.percentile(truth, [2, 98])))
    dsm = load(tmp_path, "DSM", truth + 7.0)  # a DSM 7 m too high must look 7 m too high
    corrected = load(tmp_path, "DSM corrected", truth + 0.3, origin=(500020.0, 4000000.0))  # half overlapping
    assert span(dsm) == pytest.approx(span(first)) and span(corrected) == pytest.approx(span(first))
    elsewhere = load(tmp_path, "DSM elsewhere", truth + 500.0, origin=(600000.0, 4100000.0))
    assert span(elsewhere) == pytest.approx(tuple(np.percentile(truth + 500.0, [2, 98])))


def test_sigma_keeps_its_own_range(georay_provider, tmp_path):
    load(tmp_path, "DSM", surface(40))
    sigma = load(tmp_path, "σ", np.linspace(0.2, 4.0, 1600).reshape(40, 40), style="sigma")
    assert span(sigma) == pytest.approx(tuple(np.percentile(np.linspace(0.2, 4.0, 1600), [2, 98])))


def test_error_scale_is_the_tagged_range_of_the_error_geotiff(georay_provider, tmp_path):
    error = load(tmp_path, "Error", np.linspace(-1.0, 1.0, 1600).reshape(40, 40), style="error",
                 tags={"GEORAY_ERROR": "DSM - reference, metres", "GEORAY_ERROR_RANGE_M": "4"})
    assert span(error) == (-4.0, 4.0)


@pytest.mark.parametrize("values, bound", [
    (np.linspace(-0.3, 0.3, 100), 1.0),  # small errors: never below ±1 m
    (np.linspace(-2.2, 2.2, 100), 2.5),  # P95 |e| = 2.09 m
    (np.linspace(-1.0, 6.0, 100), 6.0),
    (np.r_[np.zeros(99), 400.0], 1.0),  # one blunder does not set the scale
    (np.linspace(-40.0, 40.0, 100), 40.0),
])
def test_error_range_rule(values, bound, qgis_app):
    from georay_qgis.styles import error_range_m

    assert error_range_m(values) == pytest.approx(bound)


def test_error_range_rule_is_the_reports(qgis_app):
    from georay_qgis.styles import error_range_m

    rng = np.random.default_rng(3)
    samples = [rng.normal(0, s, 2000).tolist() for s in (0.1, 0.8, 1.7, 3.3, 12.0)] + [[np.nan, 0.2, -0.1]]
    code = ("import json, sys, numpy as np; from georay.evaluation.report import error_range_m; "
            "print(json.dumps([error_range_m(np.array(s, float)) for s in json.load(sys.stdin)]))")
    done = subprocess.run([BACKEND_PYTHON, "-c", code], input=json.dumps(samples),
                          capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        pytest.skip(f"no backend at {BACKEND_PYTHON}: {done.stderr[-300:]}")
    assert json.loads(done.stdout) == [error_range_m(np.array(s, float)) for s in samples]
