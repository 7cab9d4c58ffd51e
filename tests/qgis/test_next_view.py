"""Reconstruct's optional output "Would another view help?": its parameter, its guard, a real run loaded styled."""

from pathlib import Path

import numpy as np
import pytest
from osgeo import gdal

from .conftest import PLEIADES, make_raster
from .test_end_to_end import model_ready, reconstruct_ready, valid  # noqa: F401 (fixtures)
from .test_styles import layer_named, ramp

NAME = "Would another view help? σ reduction"


@pytest.fixture(autouse=True)
def clean_project(qgis_app):
    from qgis.core import QgsProject

    QgsProject.instance().clear()
    yield
    QgsProject.instance().clear()


def test_the_output_is_optional_and_off_by_default(georay_provider):
    from qgis.core import QgsApplication, QgsProcessingParameterDefinition

    alg = QgsApplication.processingRegistry().createAlgorithmById("georay:reconstruct")
    param = alg.parameterDefinition("OUTPUT_NEXT_VIEW")
    assert param.description() == "Would another view help? (σ reduction, m)"
    assert param.flags() & QgsProcessingParameterDefinition.FlagOptional and not param.createByDefault()
    assert "Would another view help?" in alg.shortHelpString()


def test_the_output_may_not_be_the_dsm(georay_provider, run_alg, tmp_path):
    from qgis.core import QgsProcessingException

    views = [str(PLEIADES / "img_01.tif"), str(PLEIADES / "img_02.tif")]
    with pytest.raises(QgsProcessingException, match="σ-reduction output .* is the same file as DSM output"):
        run_alg("georay:reconstruct", {"VIEWS": views, "OUTPUT_DSM": str(tmp_path / "d.tif"),
                                       "OUTPUT_SIGMA": str(tmp_path / "s.tif"), "OUTPUT_NEXT_VIEW": str(tmp_path / "d.tif")})
    assert list(tmp_path.iterdir()) == []


def test_the_next_view_raster_is_neither_a_dsm_nor_a_sigma(georay_provider, tmp_path):
    from qgis.core import QgsProcessingException, QgsProject, QgsRasterLayer

    from georay_qgis.dsm_inputs import dsm_input, sigma_input

    path = make_raster(tmp_path / "gain.tif", np.full((8, 8), 0.4), tags={"GEORAY_PRODUCT": "NEXT_VIEW_GAIN"})
    layer = QgsRasterLayer(path, "gain", "gdal")
    with pytest.raises(QgsProcessingException, match="'gain' is a GeoRay 'would another view help\\?' raster"):
        dsm_input(layer, QgsProject.instance())
    with pytest.raises(QgsProcessingException, match="'gain' is a GeoRay σ-reduction raster"):
        sigma_input(layer, QgsProject.instance())


def test_reconstruct_writes_and_loads_the_styled_next_view_raster(georay_provider, model_ready, synth_scene,  # noqa: F811
                                                                  tmp_path):
    import processing

    views = sorted(str(p) for p in Path(synth_scene).glob("view_*.tif"))
    results = processing.runAndLoadResults("georay:reconstruct", {
        "VIEWS": views, "DEVICE": 1, "OUTPUT_DSM": str(tmp_path / "dsm.tif"), "OUTPUT_SIGMA": str(tmp_path / "sigma.tif"),
        "OUTPUT_NEXT_VIEW": str(tmp_path / "gain.tif")})
    assert Path(results["OUTPUT_NEXT_VIEW"]) == tmp_path / "gain.tif"
    gain, gain_ds = valid(results["OUTPUT_NEXT_VIEW"])
    dsm, dsm_ds = valid(results["OUTPUT_DSM"])
    assert gain.size == dsm.size > 0 and (gain >= 0).all()
    assert gain_ds.GetGeoTransform() == dsm_ds.GetGeoTransform() and gain_ds.GetProjection() == dsm_ds.GetProjection()
    assert gain_ds.GetMetadata()["GEORAY_PRODUCT"] == "NEXT_VIEW_GAIN"
    layer = layer_named(NAME)
    shader, _ = ramp(layer)
    assert shader.minimumValue() == 0.0
    high = float(np.percentile(gain, 98))
    assert shader.maximumValue() == pytest.approx(high if high > 0 else 1.0, rel=1e-3)  # 0 to a high percentile
    assert gdal.Open(str(tmp_path / "sigma.tif")) is not None
