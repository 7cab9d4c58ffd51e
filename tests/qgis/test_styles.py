"""Results load styled (QML from resources/styles) and grouped, the way Processing loads them."""

import numpy as np
import pytest
from osgeo import gdal

from .conftest import make_raster, require_backend, surface


def load_like_processing(path, post_processor):
    """Queue ``path`` for loading with ``post_processor`` and let Processing load it."""
    from processing.gui.Postprocessing import handleAlgorithmResults
    from qgis.core import QgsApplication, QgsProcessingContext, QgsProject

    from georay_qgis.styles import load_on_completion

    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    load_on_completion(context, path, post_processor)
    alg = QgsApplication.processingRegistry().createAlgorithmById("georay:reconstruct")
    assert handleAlgorithmResults(alg, context)


def layer_named(name, hillshade=False):
    """The one layer whose legend name starts with ``name`` (a DSM's hidden hillshade twin with ``hillshade``)."""
    from qgis.core import QgsProject

    from georay_qgis.styles import ROLE_PROPERTY

    layers = [layer for layer in QgsProject.instance().mapLayers().values() if layer.name().startswith(name)
              and (layer.customProperty(ROLE_PROPERTY) == "hillshade") == hillshade]
    assert len(layers) == 1, (name, [l.name() for l in QgsProject.instance().mapLayers().values()])
    return layers[0]


def ramp(layer):
    shader = layer.renderer().shader().rasterShaderFunction()
    return shader, shader.colorRampItemList()


@pytest.fixture(autouse=True)
def clean_project(qgis_app):
    from qgis.core import QgsProject

    QgsProject.instance().clear()
    yield
    QgsProject.instance().clear()


def test_dsm_gets_elevation_ramp_from_2_98_cut_and_hillshade(georay_provider, tmp_path):
    from qgis.core import QgsMapLayer, QgsProject
    from qgis.PyQt.QtGui import QPainter

    from georay_qgis.styles import DSM, ResultGroup, StyledResult

    values = surface(64)
    values[:4, :4] = -9999.0  # nodata must not enter the cut
    path = make_raster(tmp_path / "dsm.tif", values)
    group = ResultGroup("GeoRay Reconstruct")
    load_like_processing(path, StyledResult.create(DSM, "DSM", group, 10, with_hillshade=True))

    dsm, shade = layer_named("DSM"), layer_named("DSM", hillshade=True)
    assert dsm.renderer().type() == "singlebandpseudocolor"
    shader, items = ramp(dsm)
    valid = values[values != -9999.0]
    low, high = np.percentile(valid, [2, 98])
    assert shader.minimumValue() == pytest.approx(low, abs=1e-6)
    assert shader.maximumValue() == pytest.approx(high, abs=1e-6)
    assert items[0].value == pytest.approx(low) and items[-1].value == pytest.approx(high)
    assert items[0].color.name() == "#1b5e3a" and len(items) == 8
    assert shader.colorRampType() == shader.Interpolated
    assert shader.legendSettings().suffix() == " m"
    # the DSM is opaque; its hillshade multiplies over it only (it has pixels where the DSM has)
    assert dsm.blendMode() == QPainter.CompositionMode_SourceOver
    assert shade.blendMode() == QPainter.CompositionMode_Multiply
    assert shade.renderer().type() == "hillshade" and shade.source() == dsm.source()
    assert shade.flags() & QgsMapLayer.Private  # not in the legend: drawn with its DSM

    root = QgsProject.instance().layerTreeRoot()
    tree_group = root.findGroup(group.name)
    assert tree_group is not None and group.name.startswith("GeoRay Reconstruct")
    assert [node.layerId() for node in tree_group.findLayers()] == [shade.id(), dsm.id()]  # hillshade over its DSM


def test_sigma_gets_sequential_ramp_with_metre_legend(georay_provider, tmp_path):
    from qgis.core import QgsProject

    from georay_qgis.styles import SIGMA, ResultGroup, StyledResult

    values = np.linspace(0.2, 4.0, 48 * 48).reshape(48, 48)
    path = make_raster(tmp_path / "sigma.tif", values)
    group = ResultGroup("GeoRay Reconstruct")
    load_like_processing(path, StyledResult.create(SIGMA, "σ height uncertainty", group, 0, visible=False))
    sigma = layer_named("σ height uncertainty")
    shader, items = ramp(sigma)
    low, high = np.percentile(values, [2, 98])
    assert shader.minimumValue() == pytest.approx(low, abs=1e-6) and shader.maximumValue() == pytest.approx(high, abs=1e-6)
    lightness = [item.color.lightness() for item in items]
    assert lightness == sorted(lightness, reverse=True)  # sequential: light = confident, dark = uncertain
    assert shader.legendSettings().suffix() == " m" and shader.legendSettings().useContinuousLegend()
    assert all(item.label.endswith(" m") for item in items)
    node = QgsProject.instance().layerTreeRoot().findLayer(sigma.id())
    assert node.parent().name() == group.name and not node.itemVisibilityChecked()


def test_error_raster_ramp_is_centred_on_zero(georay_provider, tmp_path):
    from georay_qgis.styles import ERROR, ResultGroup, StyledResult

    values = np.linspace(-1.0, 6.0, 40 * 40).reshape(40, 40)  # P95 |e| = 5.65 m: the scale is ±6 m
    path = make_raster(tmp_path / "error.tif", values)
    load_like_processing(path, StyledResult.create(ERROR, "Error (m)", ResultGroup("GeoRay Score"), 0))
    shader, items = ramp(layer_named("Error (m)"))
    assert shader.minimumValue() == pytest.approx(-6.0) and shader.maximumValue() == pytest.approx(6.0)
    middle = items[len(items) // 2]
    assert middle.value == pytest.approx(0.0, abs=1e-9) and middle.color.name() == "#f7f7f7"
    assert items[0].color.blue() > items[0].color.red() and items[-1].color.red() > items[-1].color.blue()


def test_apply_control_result_loads_styled_in_its_group(georay_provider, tmp_path):
    require_backend("control")
    import processing
    from qgis.core import QgsProject

    from .test_algorithms import points_layer

    base = surface(32)
    dsm = make_raster(tmp_path / "dsm.tif", base)
    layer = points_layer([(500010.5, 3999989.5, float(base[10, 10]) + 1.0)])
    processing.runAndLoadResults("georay:applycontrol", {
        "DSM": dsm, "CONTROL_POINTS": layer, "OUTPUT": str(tmp_path / "o.tif"),
        "OUTPUT_RESIDUALS": str(tmp_path / "r.csv"), "OUTPUT_REPORT": str(tmp_path / "r.json")})
    corrected = layer_named("DSM corrected")
    assert corrected.renderer().type() == "singlebandpseudocolor"
    assert layer_named("DSM corrected", hillshade=True).renderer().type() == "hillshade"
    node = QgsProject.instance().layerTreeRoot().findLayer(corrected.id())
    assert node.parent().name().startswith("GeoRay Apply Control")
    residuals = layer_named("Control residuals")
    assert residuals.featureCount() == 1 and "residual_m" in residuals.fields().names()
    assert QgsProject.instance().layerTreeRoot().findLayer(residuals.id()).parent() is node.parent()


def test_score_error_raster_loads_with_diverging_ramp(georay_provider, tmp_path):
    require_backend("score")
    import processing

    truth = surface(40)
    reference = make_raster(tmp_path / "ref.tif", truth)
    dsm = make_raster(tmp_path / "dsm.tif", truth + np.linspace(-2, 2, truth.size).reshape(truth.shape))
    processing.runAndLoadResults("georay:scoreagainstreference", {
        "DSM": dsm, "REFERENCE": reference, "OUTPUT_JSON": str(tmp_path / "m.json"),
        "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")})
    shader, items = ramp(layer_named("Error DSM − reference"))
    assert shader.minimumValue() == pytest.approx(-shader.maximumValue())
    assert items[len(items) // 2].color.name() == "#f7f7f7"


def test_next_view_gain_gets_a_ramp_from_zero_with_its_own_legend_title(georay_provider, tmp_path):
    from qgis.core import QgsMapLayerLegendUtils, QgsProject

    from georay_qgis.styles import NEXT_VIEW, SIGMA, ResultGroup, StyledResult, style_path

    values = np.linspace(0.3, 1.8, 48 * 48).reshape(48, 48)
    values[:3, :3] = -9999.0
    path = make_raster(tmp_path / "gain.tif", values, tags={"GEORAY_PRODUCT": "NEXT_VIEW_GAIN"})
    group = ResultGroup("GeoRay Reconstruct")
    load_like_processing(path, StyledResult.create(NEXT_VIEW, "Would another view help? σ reduction", group, 1,
                                                   visible=False))
    gain = layer_named("Would another view help? σ reduction")
    shader, items = ramp(gain)
    high = np.percentile(values[values != -9999.0], 98)
    assert shader.minimumValue() == 0.0 and shader.maximumValue() == pytest.approx(high, abs=1e-6)
    assert items[0].value == 0.0 and items[-1].value == pytest.approx(high)
    lightness = [item.color.lightness() for item in items]
    assert lightness == sorted(lightness, reverse=True)  # sequential: light = little to gain
    assert shader.legendSettings().suffix() == " m"
    assert style_path(NEXT_VIEW).read_text() != style_path(SIGMA).read_text()  # not mistaken for σ on the map
    node = QgsProject.instance().layerTreeRoot().findLayer(gain.id())
    assert QgsMapLayerLegendUtils.legendNodeUserLabel(node, 0) == "σ reduction with one more view (m)"
    assert not node.itemVisibilityChecked()


def test_every_style_file_loads(georay_provider, tmp_path):
    from qgis.core import QgsRasterLayer

    from georay_qgis.styles import DSM, ERROR, HILLSHADE, NEXT_VIEW, SIGMA, apply_style, style_path

    path = make_raster(tmp_path / "x.tif", surface(16))
    for style in (DSM, HILLSHADE, SIGMA, ERROR, NEXT_VIEW):
        assert style_path(style).parent.name == "styles"
        layer = QgsRasterLayer(path, style)
        assert apply_style(layer, style) == ""
    assert gdal.Open(path) is not None


def test_result_groups_go_below_the_control_points(georay_provider, tmp_path):
    from qgis.core import QgsCoordinateReferenceSystem, QgsProject

    from georay_qgis.control_points import control_points_layer
    from georay_qgis.styles import DSM, ResultGroup, StyledResult

    points = control_points_layer(QgsProject.instance(), QgsCoordinateReferenceSystem("EPSG:32631"))
    path = make_raster(tmp_path / "dsm.tif", surface(16))
    group = ResultGroup("GeoRay Apply Control")
    load_like_processing(path, StyledResult.create(DSM, "DSM corrected (m)", group, 10, with_hillshade=True))
    top = QgsProject.instance().layerTreeRoot().children()
    assert top[0].layerId() == points.id() and top[1].name() == group.name
