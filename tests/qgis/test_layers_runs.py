"""A run is one readable picture: named from its file, its own legend words, the earlier runs
hidden, the hillshade drawn with (and removed with) its DSM, and the project in the DSM's CRS."""

import pytest

from .conftest import make_raster, surface
from .test_styles import layer_named, load_like_processing

TAGS = {"GEORAY_PRODUCT": "DSM", "GEORAY_VIEWS": "img_01.tif,img_02.tif,img_03.tif", "VERTICAL_DATUM": "egm96"}


@pytest.fixture(autouse=True)
def clean_project(qgis_app):
    from qgis.core import QgsCoordinateReferenceSystem, QgsProject

    QgsProject.instance().clear()
    QgsProject.instance().setCrs(QgsCoordinateReferenceSystem("EPSG:4326"))  # as a new QGIS project starts
    yield
    QgsProject.instance().clear()


def load_run(tmp_path, name, title="GeoRay Reconstruct", values=None, tags=TAGS, pixel_m=0.5):
    from georay_qgis.styles import DSM, ResultGroup, StyledResult

    path = make_raster(tmp_path / f"{name}.tif", surface(32) if values is None else values, pixel_m=pixel_m, tags=tags)
    group = ResultGroup(title)
    load_like_processing(path, StyledResult.create(DSM, name, group, 10, with_hillshade=True))
    return layer_named(name), layer_named(name, hillshade=True), group


def legend_texts(layer):
    from qgis.core import QgsLayerTreeModel, QgsProject

    model = QgsLayerTreeModel(QgsProject.instance().layerTreeRoot())
    node = QgsProject.instance().layerTreeRoot().findLayer(layer.id())
    return [legend.data(0) for legend in model.layerLegendNodes(node)]


def test_name_says_what_and_where_from_and_legend_says_height(georay_provider, tmp_path):
    from qgis.core import QgsLayerTreeModel, QgsProject

    panel = QgsLayerTreeModel(QgsProject.instance().layerTreeRoot())  # built before the layer loads, as in QGIS
    dsm, _, group = load_run(tmp_path, "DSM")
    assert dsm.name() == f"DSM · 3 views · 0.5 m · {group.clock}"
    node = QgsProject.instance().layerTreeRoot().findLayer(dsm.id())
    texts = [legend.data(0) for legend in panel.layerLegendNodes(node)]
    assert texts[0] == "height (m)" and not any("Band 1" in str(t) for t in texts)


def test_corrected_dsm_name_counts_its_control_points(georay_provider, tmp_path):
    corrected, _, group = load_run(tmp_path, "DSM corrected", "GeoRay Apply Control",
                                   tags={**TAGS, "GEORAY_CONTROL_POINTS": "4", "CONTROL_BUDGET_K": "4"})
    assert corrected.name() == f"DSM corrected · 3 views · 4 control points · 0.5 m · {group.clock}"


def test_a_new_run_hides_the_previous_one_and_is_not_darkened_by_it(georay_provider, tmp_path):
    from qgis.core import QgsProject

    first, _, first_group = load_run(tmp_path, "first")
    second, second_shade, second_group = load_run(tmp_path, "second")
    root = QgsProject.instance().layerTreeRoot()
    assert not first_group.node(root).itemVisibilityChecked() and second_group.node(root).itemVisibilityChecked()
    assert root.children() == [second_group.node(root), first_group.node(root)]  # newest on top
    drawn = root.checkedLayers()
    assert first not in drawn and second in drawn and second_shade in drawn


def test_hillshade_twin_follows_its_dsm_and_leaves_with_it(georay_provider, tmp_path):
    from qgis.core import QgsProject

    dsm, shade, _ = load_run(tmp_path, "DSM")
    project = QgsProject.instance()
    dsm_node = project.layerTreeRoot().findLayer(dsm.id())
    dsm_node.setItemVisibilityChecked(False)
    assert not project.layerTreeRoot().findLayer(shade.id()).itemVisibilityChecked()  # no grey shade alone
    dsm_node.setItemVisibilityChecked(True)
    assert project.layerTreeRoot().findLayer(shade.id()).itemVisibilityChecked()
    shade_id = shade.id()
    project.removeMapLayer(dsm.id())
    assert project.mapLayer(shade_id) is None


def test_hillshade_twin_is_not_in_the_legend(georay_provider, tmp_path):
    from qgis.core import QgsLayerTreeModel, QgsProject
    from qgis.gui import QgsLayerTreeView

    dsm, shade, group = load_run(tmp_path, "DSM")
    model = QgsLayerTreeModel(QgsProject.instance().layerTreeRoot())  # the view does not own it
    view = QgsLayerTreeView()
    view.setModel(model)  # as the Layers panel: private layers filtered out
    group_index = view.model().index(0, 0)
    shown = [view.model().index(row, 0, group_index).data() for row in range(view.model().rowCount(group_index))]
    assert shown == [dsm.name()]


def test_first_result_in_a_geographic_project_sets_the_project_crs(georay_provider, tmp_path):
    from qgis.core import QgsCoordinateReferenceSystem, QgsProject

    messages = []

    class Feedback:
        pushInfo = pushWarning = staticmethod(messages.append)  # noqa: N815 (QGIS' names)

    from qgis.core import QgsProcessingContext, QgsRasterLayer

    from georay_qgis.styles import DSM, ResultGroup, StyledResult

    layer = QgsRasterLayer(make_raster(tmp_path / "dsm.tif", surface(16), epsg=32640), "x")
    QgsProject.instance().addMapLayer(layer)
    context = QgsProcessingContext()
    context.setProject(QgsProject.instance())
    StyledResult.create(DSM, "DSM", ResultGroup("GeoRay Reconstruct"), 10).postProcessLayer(layer, context, Feedback())
    assert QgsProject.instance().crs().authid() == "EPSG:32640"
    assert any("Project CRS set from EPSG:4326 to EPSG:32640" in m for m in messages)

    QgsProject.instance().setCrs(QgsCoordinateReferenceSystem("EPSG:32631"))  # the analyst's choice stays
    other = QgsRasterLayer(make_raster(tmp_path / "other.tif", surface(16), epsg=32640), "y")
    QgsProject.instance().addMapLayer(other)
    StyledResult.create(DSM, "DSM", ResultGroup("GeoRay Reconstruct"), 10).postProcessLayer(other, context, Feedback())
    assert QgsProject.instance().crs().authid() == "EPSG:32631"


def test_a_run_survives_save_and_reload(georay_provider, tmp_path):
    from qgis.core import QgsMapLayer, QgsProject

    from georay_qgis.styles import ROLE_PROPERTY

    dsm, shade, group = load_run(tmp_path, "DSM")
    project = QgsProject.instance()
    assert project.write(str(tmp_path / "p.qgz"))
    project.clear()
    assert project.read(str(tmp_path / "p.qgz"))
    (shade,) = [layer for layer in project.mapLayers().values() if layer.customProperty(ROLE_PROPERTY) == "hillshade"]
    assert shade.flags() & QgsMapLayer.Private
    (dsm,) = [layer for layer in project.mapLayers().values() if layer is not shade]
    assert legend_texts(dsm)[0] == "height (m)"
    project.removeMapLayer(dsm.id())  # the plugin watches the reloaded project too (see plugin.initGui)
    assert not project.mapLayers()
