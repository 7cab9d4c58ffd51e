"""The control-point dialog says where the click is, on which DSM and in which datum, offers only
real references to sample, and the points are kept in a GeoPackage that loads back with the project."""

import numpy as np
import pytest

from .conftest import make_raster, surface
from .test_maptool import canvas, click, features  # noqa: F401 (fixture)

UTM = {"origin": (500000.0, 4000000.0), "pixel_m": 1.0}


@pytest.fixture()
def layers(canvas, tmp_path):  # noqa: F811 (the fixture above)
    """A GeoRay DSM (EGM96, nodata strip), its σ, an error raster, a hillshade twin and a lidar DSM."""
    from qgis.core import QgsProject, QgsRasterLayer

    from georay_qgis.styles import ROLE_PROPERTY

    values = surface(100)
    values[:, 90:] = -9999.0
    made = {
        "dsm": make_raster(tmp_path / "dsm.tif", values, tags={"GEORAY_PRODUCT": "DSM", "VERTICAL_DATUM": "egm96"}, **UTM),
        "sigma": make_raster(tmp_path / "sigma.tif", np.ones((100, 100)), tags={"GEORAY_PRODUCT": "SIGMA"}, **UTM),
        "error": make_raster(tmp_path / "error.tif", np.zeros((100, 100)), tags={"GEORAY_ERROR": "DSM - reference, metres"}, **UTM),
        "lidar": make_raster(tmp_path / "lidar.tif", values + 0.5, **UTM),
    }
    found = {name: QgsRasterLayer(path, name) for name, path in made.items()}
    found["hillshade"] = QgsRasterLayer(made["dsm"], "dsm hillshade")
    found["hillshade"].setCustomProperty(ROLE_PROPERTY, "hillshade")
    for layer in found.values():
        assert layer.isValid()
        QgsProject.instance().addMapLayer(layer)
    return found


def dialog_at(canvas, x, y, **kwargs):  # noqa: F811
    from qgis.core import QgsProject

    from georay_qgis.maptool import HeightDialog, describe_click

    point = canvas.getCoordinateTransform().toMapCoordinates(x, y)
    where = describe_click(QgsProject.instance(), point, canvas.mapSettings().destinationCrs())
    return HeightDialog("GCP1", lambda layer: 1.0, where, **kwargs), where


def test_reference_picker_offers_no_georay_output_and_defaults_to_the_lidar(canvas, layers):  # noqa: F811
    dialog, _ = dialog_at(canvas, 100, 100)
    offered = [dialog.layer.layer(i) for i in range(dialog.layer.count())]
    assert [layer.name() for layer in offered if layer is not None] == ["lidar"]
    assert dialog.layer.currentLayer() is layers["lidar"]


def test_without_a_reference_sampling_cannot_be_confirmed(canvas, layers):  # noqa: F811
    from qgis.core import QgsProject

    QgsProject.instance().removeMapLayer(layers["lidar"].id())
    dialog, _ = dialog_at(canvas, 100, 100)
    assert dialog.layer.currentLayer() is None
    dialog.sampled.setChecked(True)
    assert not dialog.ok_button.isEnabled() and "no reference raster loaded" in dialog.sampled_value.text()


def test_dialog_shows_the_click_the_dsm_and_its_datum(canvas, layers):  # noqa: F811
    dialog, where = dialog_at(canvas, 100, 100)
    assert where.dsm is layers["dsm"] and where.inside and where.dsm_height_m is not None
    assert dialog.where.text().startswith("E 500,0") and "(EPSG:32631)" in dialog.where.text()
    assert dialog.datum.text() == "EGM96 geoid: give the height in this datum"
    assert not dialog.warning.isVisibleTo(dialog)


@pytest.mark.parametrize("x, why", [(390, "on nodata"), (10, "outside its extent")])
def test_dialog_warns_when_the_click_is_off_the_dsm(canvas, layers, x, why):  # noqa: F811
    from qgis.core import QgsRectangle

    canvas.setExtent(QgsRectangle(499950.0, 3999900.0, 500100.0, 4000000.0))  # x = 10 px lies west of the DSM
    dialog, where = dialog_at(canvas, x, 150)
    assert where.dsm is layers["dsm"] and where.dsm_height_m is None
    assert dialog.warning.isVisibleTo(dialog) and f"off the DSM 'dsm' ({why})" in dialog.warning.text()


def test_typed_height_must_be_a_number(canvas, layers):  # noqa: F811
    dialog, _ = dialog_at(canvas, 100, 100)
    for text, ok in (("", False), ("abc", False), ("12000", False), ("-12.5", True), ("2301.125", True)):
        dialog.height.setText(text)
        assert dialog.ok_button.isEnabled() is ok, text
    assert dialog.answer().height_m == 2301.125


def test_points_of_an_unsaved_project_are_kept_and_load_back_with_it(canvas, layers, tmp_path):  # noqa: F811
    from qgis.core import QgsProject

    from georay_qgis.control_points import control_points_layer
    from georay_qgis.maptool import ControlPointTool, HeightAnswer

    news = []
    tool = ControlPointTool(canvas, ask=lambda i, p, w: HeightAnswer(i, 0.2, height_m=123.25), inform=news.append,
                            folder=tmp_path / "kept")
    click(tool, canvas, 100, 100)
    click(tool, canvas, 200, 100)
    layer = control_points_layer(create=False)
    assert layer.providerType() == "ogr" and layer.source().startswith(str(tmp_path / "kept" / "control_points_"))
    assert len(news) == 1 and "kept in" in news[0] and ".gpkg" in news[0]
    assert layer.labelsEnabled() and layer.renderer().symbol().size() == pytest.approx(3.4)  # style kept

    project = QgsProject.instance()
    assert project.write(str(tmp_path / "site.qgz"))
    project.clear()
    assert project.read(str(tmp_path / "site.qgz"))
    back = control_points_layer(create=False)
    assert back is not None and back.providerType() == "ogr"
    assert [(f["id"], f["height_m"], f["sigma_m"], f["source"]) for f in features(back)] == [
        ("GCP1", 123.25, 0.2, "typed"), ("GCP2", 123.25, 0.2, "typed")]


def test_points_of_a_saved_project_go_beside_it(canvas, layers, tmp_path):  # noqa: F811
    from qgis.core import QgsProject

    from georay_qgis.control_points import control_points_layer
    from georay_qgis.maptool import ControlPointTool, HeightAnswer

    project = QgsProject.instance()
    assert project.write(str(tmp_path / "site.qgz"))
    (tmp_path / "site_georay_control_points.gpkg").write_bytes(b"someone else's file")
    tool = ControlPointTool(canvas, ask=lambda i, p, w: HeightAnswer(i, 0.1, height_m=5.0), folder=tmp_path / "unused")
    click(tool, canvas, 100, 100)
    layer = control_points_layer(create=False)
    assert layer.source() == f"{tmp_path / 'site_georay_control_points_2.gpkg'}|layername=control_points"
    assert layer.featureCount() == 1 and not (tmp_path / "unused").exists()


def test_a_click_with_no_georay_dsm_says_so(canvas, tmp_path):  # noqa: F811
    dialog, where = dialog_at(canvas, 100, 100)
    assert where.dsm is None and "no GeoRay DSM shown" in dialog.datum.text()
    assert not dialog.warning.isVisibleTo(dialog)
