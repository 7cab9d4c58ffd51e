"""The algorithm dialog's raster pickers do not list the DSMs' hidden hillshade twins."""

import subprocess
import sys

import pytest

from .conftest import ROOT, make_raster, surface
from .test_dsm_inputs import project_layers  # noqa: F401 (a fixture: σ, truth, DSMs, a hillshade twin)


def picker_layer_ids(wrapper):
    """The ids of the layers a dialog wrapper's picker offers (the rows of its QgsMapLayerComboBox)."""
    from qgis.gui import QgsMapLayerComboBox
    from qgis.PyQt import sip
    from qgis.PyQt.QtWidgets import QComboBox

    widget = getattr(wrapper, "widget", None) or wrapper.wrappedWidget()  # Python wrapper, or QGIS' C++ one
    inner = next(child for child in widget.findChildren(QComboBox) if child.inherits("QgsMapLayerComboBox"))
    inner = sip.cast(inner, QgsMapLayerComboBox)  # PyQt sees it as a plain QComboBox
    return [inner.layer(row).id() for row in range(inner.count()) if inner.layer(row) is not None]


def add_dsm_with_twin(project, folder, name):
    from qgis.core import QgsMapLayer, QgsRasterLayer

    from georay_qgis.styles import ROLE_PROPERTY, TWIN_PROPERTY

    path = make_raster(folder / f"{name}.tif", surface(16), tags={"GEORAY_PRODUCT": "DSM"})
    dsm = QgsRasterLayer(path, name, "gdal")
    shade = QgsRasterLayer(path, f"{name} hillshade", "gdal")
    shade.setCustomProperty(ROLE_PROPERTY, "hillshade")
    shade.setCustomProperty(TWIN_PROPERTY, dsm.id())
    shade.setFlags(shade.flags() | QgsMapLayer.Private)
    project.addMapLayers([dsm, shade])
    return dsm, shade


@pytest.mark.parametrize("alg, param", [
    ("georay:applycontrol", "DSM"), ("georay:scoreagainstreference", "DSM"),
    ("georay:scoreagainstreference", "SIGMA"), ("georay:scoreagainstreference", "REFERENCE")])
def test_dialog_raster_pickers_leave_out_hillshade_twins(georay_provider, project_layers, tmp_path, alg, param):  # noqa: F811
    from processing.gui.AlgorithmDialog import AlgorithmDialog
    from qgis.core import QgsApplication, QgsProject
    from qgis.PyQt import sip

    from georay_qgis.pickers import NoHillshadeTwinsWrapper

    dialog = AlgorithmDialog(QgsApplication.processingRegistry().createAlgorithmById(alg))
    try:
        wrapper = dialog.mainWidget().wrappers[param]
        listed = picker_layer_ids(wrapper)
        assert project_layers["hillshade"].id() not in listed  # the twin of 'corrected'
        for name in ("corrected", "dsm", "sigma", "truth"):
            assert project_layers[name].id() in listed, name
        assert isinstance(wrapper, NoHillshadeTwinsWrapper)
        if param == "DSM":  # the default is still the newest (uncorrected, for Apply Control) DSM
            expected = project_layers["dsm" if alg == "georay:applycontrol" else "corrected"]
            assert wrapper.parameterValue() in (expected.id(), expected.source())
        # a run that loads a DSM and its twin while the dialog is open: the new twin stays out too
        dsm, shade = add_dsm_with_twin(QgsProject.instance(), tmp_path, "later")
        listed = picker_layer_ids(wrapper)
        assert dsm.id() in listed and shade.id() not in listed
        dsm_id = dsm.id()
        QgsProject.instance().removeMapLayer(dsm_id)
        assert dsm_id not in picker_layer_ids(wrapper)
    finally:
        dialog.close()
        sip.delete(dialog)
    # the closed dialog's picker no longer follows the project (nor breaks when layers come and go)
    add_dsm_with_twin(QgsProject.instance(), tmp_path, "after")
    assert wrapper._layer_combo is None


def test_a_twin_given_as_value_shows_as_its_dsm(georay_provider, project_layers):  # noqa: F811
    from processing.gui.AlgorithmDialog import AlgorithmDialog
    from qgis.core import QgsApplication

    dialog = AlgorithmDialog(QgsApplication.processingRegistry().createAlgorithmById("georay:scoreagainstreference"))
    try:
        wrapper = dialog.mainWidget().wrappers["DSM"]
        wrapper.setValue(project_layers["hillshade"].id())  # e.g. a rerun from the history of an older run
        dsm = project_layers["corrected"]
        assert wrapper.parameterValue() in (dsm.id(), dsm.source())
    finally:
        dialog.close()


def test_batch_and_modeler_dialogs_keep_qgis_widgets(georay_provider, project_layers):  # noqa: F811
    from processing.gui.BatchAlgorithmDialog import BatchAlgorithmDialog
    from processing.modeler.ModelerParametersDialog import ModelerParametersDialog
    from qgis.core import QgsApplication, QgsProcessingModelAlgorithm
    from qgis.gui import QgsProcessingModelerParameterWidget

    from georay_qgis.pickers import NoHillshadeTwinsWrapper

    registry = QgsApplication.processingRegistry()
    batch = BatchAlgorithmDialog(registry.createAlgorithmById("georay:scoreagainstreference"))
    try:
        assert not any(isinstance(w, NoHillshadeTwinsWrapper) for row in batch.mainWidget().wrappers for w in row)
    finally:
        batch.close()
    modeler = ModelerParametersDialog(registry.createAlgorithmById("georay:scoreagainstreference"),
                                      QgsProcessingModelAlgorithm("model", "group"))
    try:
        assert isinstance(modeler.widget.widget.wrappers["DSM"], QgsProcessingModelerParameterWidget)
    finally:
        modeler.close()


HEADLESS = """
import sys
sys.path.insert(0, sys.argv[1]); sys.path.append('/usr/share/qgis/python/plugins')
from qgis.core import QgsApplication
app = QgsApplication([], False); app.initQgis()
import processing  # QGIS' own Processing imports its wrappers: block them for what is imported next
sys.modules['processing.gui.wrappers'] = None  # importing it now raises ImportError, as without the GUI
from georay_qgis.algorithms.applycontrol import ApplyControlAlgorithm
from georay_qgis.algorithms.scoreagainstreference import ScoreAgainstReferenceAlgorithm
from georay_qgis.pickers import RasterWidgetWrapper
assert RasterWidgetWrapper is None
for cls in (ApplyControlAlgorithm, ScoreAgainstReferenceAlgorithm):
    alg = cls(); alg.initAlgorithm()
    assert 'widget_wrapper' not in alg.parameterDefinition('DSM').metadata(), cls
print('ok')
"""


def test_algorithms_load_without_the_processing_gui(tmp_path):
    done = subprocess.run([sys.executable, "-c", HEADLESS, str(ROOT)], capture_output=True, text=True, timeout=120,
                          env={"QT_QPA_PLATFORM": "offscreen", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]
