"""The control-point map tool driven by simulated canvas clicks."""

import numpy as np
import pytest

from .conftest import make_raster


@pytest.fixture()
def canvas(qgis_app):
    from qgis.core import QgsCoordinateReferenceSystem, QgsProject, QgsRectangle
    from qgis.gui import QgsMapCanvas

    QgsProject.instance().clear()
    canvas = QgsMapCanvas()
    canvas.resize(400, 300)
    canvas.show()
    canvas.setDestinationCrs(QgsCoordinateReferenceSystem("EPSG:32631"))
    canvas.setExtent(QgsRectangle(500000.0, 3999900.0, 500100.0, 4000000.0))
    canvas.refresh()
    yield canvas
    canvas.hide()
    QgsProject.instance().clear()


@pytest.fixture()
def reference_layer(tmp_path, qgis_app):
    from qgis.core import QgsProject, QgsRasterLayer

    rows, cols = np.mgrid[0:100, 0:100]
    values = 1000.0 + 2.0 * cols + 0.5 * rows  # easy to check: x and y are readable from the height
    values[:, 90:] = -9999.0
    layer = QgsRasterLayer(make_raster(tmp_path / "lidar.tif", values), "lidar DSM")
    assert layer.isValid()
    QgsProject.instance().addMapLayer(layer)
    return layer


@pytest.fixture()
def tool_for(canvas, tmp_path):
    """``tool_for(ask, **kwargs)``: a control-point tool keeping unsaved projects' points under tmp_path."""
    from georay_qgis.maptool import ControlPointTool

    def make(ask, **kwargs):
        return ControlPointTool(canvas, ask=ask, folder=tmp_path / "kept", **kwargs)

    return make


def click(tool, canvas, x, y, button=None):
    from qgis.gui import QgsMapMouseEvent
    from qgis.PyQt.QtCore import QEvent, QPoint, Qt

    button = button or Qt.LeftButton
    tool.canvasReleaseEvent(QgsMapMouseEvent(canvas, QEvent.MouseButtonRelease, QPoint(x, y), button, button))
    return canvas.getCoordinateTransform().toMapCoordinates(x, y)


def features(layer):
    return sorted(layer.getFeatures(), key=lambda f: f.id())


def test_typed_heights_land_at_the_clicked_coordinates(canvas, tool_for):
    from georay_qgis.control_points import CONTROL_POINTS_LAYER_NAME, control_points_layer
    from georay_qgis.maptool import HeightAnswer

    asked = []

    def ask(default_id, preview, where):
        asked.append(default_id)
        return HeightAnswer(default_id, 0.25, height_m=2300.0 + len(asked))

    tool = tool_for(ask)
    canvas.setMapTool(tool)
    first = click(tool, canvas, 50, 60)
    second = click(tool, canvas, 300, 220)
    layer = control_points_layer(create=False)
    assert layer is not None and layer.name() == CONTROL_POINTS_LAYER_NAME
    assert layer.fields().names() == ["fid", "id", "height_m", "sigma_m", "source"]  # kept in a GeoPackage
    got = features(layer)
    assert [f["id"] for f in got] == ["GCP1", "GCP2"] == asked
    assert [f["height_m"] for f in got] == [2301.0, 2302.0]
    assert all(f["sigma_m"] == 0.25 and f["source"] == "typed" for f in got)
    for feature, expected in zip(got, (first, second)):
        point = feature.geometry().asPoint()
        assert point.x() == pytest.approx(expected.x(), abs=1e-6) and point.y() == pytest.approx(expected.y(), abs=1e-6)
    assert 500000 < first.x() < second.x() < 500100 and first.y() > second.y()
    assert layer.labelsEnabled() and "height_m" in layer.labeling().settings().fieldName
    from qgis.core import QgsProject

    assert QgsProject.instance().layerTreeRoot().children()[0].layerId() == layer.id()  # on top of the legend


def test_sampled_height_comes_from_the_reference_under_the_click(canvas, reference_layer, tool_for):
    from georay_qgis.control_points import control_points_layer
    from georay_qgis.maptool import HeightAnswer

    previews = []

    def ask(default_id, preview, where):
        previews.append(preview(reference_layer))
        return HeightAnswer("tower", 0.05, reference_layer=reference_layer)

    tool = tool_for(ask)
    where = click(tool, canvas, 120, 90)
    (feature,) = features(control_points_layer(create=False))
    col, row = int(where.x() - 500000.0), int(4000000.0 - where.y())
    expected = 1000.0 + 2.0 * col + 0.5 * row
    assert feature["height_m"] == pytest.approx(expected)
    assert previews == [pytest.approx(expected)]
    assert feature["id"] == "tower" and feature["source"] == "sampled from lidar DSM"


def test_sampling_in_another_canvas_crs(canvas, reference_layer, tool_for):
    from qgis.core import QgsCoordinateReferenceSystem, QgsCoordinateTransform, QgsProject, QgsRectangle

    from georay_qgis.control_points import control_points_layer
    from georay_qgis.maptool import HeightAnswer

    wgs84 = QgsCoordinateReferenceSystem("EPSG:4326")
    to_wgs84 = QgsCoordinateTransform(QgsCoordinateReferenceSystem("EPSG:32631"), wgs84, QgsProject.instance())
    canvas.setDestinationCrs(wgs84)
    canvas.setExtent(to_wgs84.transformBoundingBox(QgsRectangle(500000.0, 3999900.0, 500100.0, 4000000.0)))
    tool = tool_for(lambda i, p, w: HeightAnswer(i, 0.1, reference_layer=reference_layer))
    where = click(tool, canvas, 200, 150)
    (feature,) = features(control_points_layer(create=False))
    utm = to_wgs84.transform(where, QgsCoordinateTransform.ReverseTransform)
    col, row = int(utm.x() - 500000.0), int(4000000.0 - utm.y())
    assert feature["height_m"] == pytest.approx(1000.0 + 2.0 * col + 0.5 * row)
    assert feature.geometry().asPoint().x() == pytest.approx(where.x())


def test_nodata_cancel_and_right_click_add_nothing(canvas, reference_layer, tool_for):
    from qgis.PyQt.QtCore import Qt

    from georay_qgis.control_points import control_points_layer
    from georay_qgis.maptool import HeightAnswer

    messages = []
    tool = tool_for(lambda i, p, w: HeightAnswer(i, 0.1, reference_layer=reference_layer), notify=messages.append)
    click(tool, canvas, 390, 150)  # x ≈ 500097: the nodata strip
    assert messages and "No height under the click in 'lidar DSM'" in messages[0]
    tool.ask = lambda i, p, w: None
    click(tool, canvas, 100, 100)
    tool.ask = lambda i, p, w: HeightAnswer(i, 0.1, height_m=1.0)
    click(tool, canvas, 100, 100, Qt.RightButton)
    assert control_points_layer(create=False) is None  # nothing asked for a layer yet


def test_height_dialog_answers(canvas, reference_layer):
    from georay_qgis.maptool import HeightDialog

    dialog = HeightDialog("GCP7", lambda layer: 1234.5 if layer is reference_layer else None)
    assert dialog.height.text() == "" and not dialog.ok_button.isEnabled()  # no default height: Enter adds nothing
    dialog.height.setText("88.25")
    assert dialog.ok_button.isEnabled()
    answer = dialog.answer()
    assert (answer.point_id, answer.height_m, answer.reference_layer) == ("GCP7", 88.25, None)
    dialog.sampled.setChecked(True)
    dialog.layer.setLayer(reference_layer)
    assert dialog.sampled_value.text() == "1234.500 m" and dialog.ok_button.isEnabled()
    answer = dialog.answer()
    assert answer.reference_layer is reference_layer and answer.height_m is None
    dialog.point_id.setText("")
    dialog._update()
    assert not dialog.ok_button.isEnabled()


def test_apply_control_reads_the_tool_layer(canvas, tmp_path, run_alg, tool_for):
    from .conftest import require_backend

    require_backend("control")
    from georay_qgis.maptool import HeightAnswer

    base = np.full((100, 100), 50.0)
    dsm = make_raster(tmp_path / "dsm.tif", base)
    tool = tool_for(lambda i, p, w: HeightAnswer(i, 0.1, height_m=53.0))
    click(tool, canvas, 200, 150)
    results = run_alg("georay:applycontrol", {"DSM": dsm, "OUTPUT": str(tmp_path / "o.tif"),  # CONTROL_POINTS: default
                                              "OUTPUT_RESIDUALS": "TEMPORARY_OUTPUT", "OUTPUT_REPORT": "TEMPORARY_OUTPUT"})
    assert results["K"] == 1 and results["MODE_USED"] == "scalar"
    from osgeo import gdal

    assert np.allclose(gdal.Open(results["OUTPUT"]).ReadAsArray(), 53.0, atol=1e-4)
