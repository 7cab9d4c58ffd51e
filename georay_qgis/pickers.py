"""Raster-layer pickers of the Processing dialog that do not list the DSMs' hidden hillshade twins.

Every GeoRay DSM layer has a private hillshade twin (the same file, custom property
``georay/role`` = hillshade; see :mod:`georay_qgis.styles`). QGIS 3.22's layer pickers list
private layers too, so a DSM showed up twice in the DSM, σ and reference pickers. A raster
parameter passed through :func:`without_hillshade_twins` gets, through its ``widget_wrapper``
metadata, :class:`NoHillshadeTwinsWrapper` in the algorithm dialog: the QGIS raster picker with
the project's hillshade twins excepted, kept current as layers are added and removed.

Only the algorithm dialog uses the wrapper. Batch and modeler dialogs keep QGIS' own widgets, and
where ``processing.gui`` cannot be imported (headless ``qgis_process``) the parameter has no
wrapper metadata at all. A twin given as a value anyway still stands for its DSM
(:func:`georay_qgis.dsm_inputs.dsm_input`).
"""

import warnings

from qgis.core import QgsMapLayer, QgsProject

from .styles import ROLE_PROPERTY, TWIN_PROPERTY

try:  # the Processing GUI: absent in headless qgis_process and in trimmed builds
    from processing.gui.wrappers import DIALOG_STANDARD, RasterWidgetWrapper, dialogTypes
    from qgis.gui import QgsGui, QgsMapLayerComboBox
    from qgis.PyQt import sip
    from qgis.PyQt.QtWidgets import QComboBox
except Exception:  # ImportError, or a GUI module that cannot initialise without a display
    RasterWidgetWrapper = None


def hillshade_twins(project):
    """The hillshade twin layers of ``project`` (``georay/role`` = hillshade)."""
    if project is None:
        return []
    return [layer for layer in project.mapLayers().values() if layer.customProperty(ROLE_PROPERTY) == "hillshade"]


def without_hillshade_twins(param):
    """``param`` (a QgsProcessingParameterRasterLayer), its dialog picker hiding hillshade twins."""
    if RasterWidgetWrapper is not None:
        metadata = dict(param.metadata() or {})
        metadata["widget_wrapper"] = {"class": NoHillshadeTwinsWrapper}
        param.setMetadata(metadata)
    return param


if RasterWidgetWrapper is not None:

    def _qgis_wrapper(param, dialog):
        """The widget wrapper QGIS itself would give ``param`` in ``dialog`` (batch, modeler)."""
        if dialog.__class__.__name__ == "ModelerParametersDialog":
            wrapper = QgsGui.processingGuiRegistry().createModelerParameterWidget(
                dialog.model, dialog.childId, param, dialog.context)
        else:
            wrapper = QgsGui.processingGuiRegistry().createParameterWidgetWrapper(
                param, dialogTypes.get(dialog.__class__.__name__, DIALOG_STANDARD))
        if wrapper is not None:
            wrapper.setDialog(dialog)
        return wrapper

    class NoHillshadeTwinsWrapper(RasterWidgetWrapper):
        """QGIS' raster-layer picker (RasterWidgetWrapper) without the project's hillshade twins."""

        def __new__(cls, param, dialog, row=0, col=0, **kwargs):
            # Batch and modeler dialogs: QGIS' own wrapper (the legacy Python one would replace the
            # modeler's value / input / output choice with a plain combo box).
            if dialogTypes.get(dialog.__class__.__name__, DIALOG_STANDARD) != DIALOG_STANDARD:
                wrapper = _qgis_wrapper(param, dialog)
                if wrapper is not None:
                    return wrapper  # not an instance of cls, so __init__ is not called
            return super().__new__(cls)

        def __init__(self, param, dialog, row=0, col=0, **kwargs):
            self._layer_combo = None
            self._project = None
            with warnings.catch_warnings():  # RasterWidgetWrapper is deprecated (QGIS 4 removes it): chosen knowingly
                warnings.simplefilter("ignore", DeprecationWarning)
                super().__init__(param, dialog, row, col, **kwargs)

        def createWidget(self, **kwargs):  # noqa: N802 (QGIS' name)
            widget = super().createWidget(**kwargs)
            if self.dialogType != DIALOG_STANDARD:
                return widget
            # QgsProcessingMapLayerComboBox has no excepted-layer list in 3.22; its QgsMapLayerComboBox has.
            # PyQt sees that child as a plain QComboBox, hence the class-name check and the cast.
            inner = next((child for child in widget.findChildren(QComboBox) if child.inherits("QgsMapLayerComboBox")), None)
            if inner is None:
                return widget
            self._layer_combo = sip.cast(inner, QgsMapLayerComboBox)
            self._project = QgsProject.instance()
            self._project.layersAdded.connect(self.hide_twins)
            self._project.layersRemoved.connect(self.hide_twins)
            widget.destroyed.connect(self._stop_watching)
            self.hide_twins()
            return widget

        def hide_twins(self, *_):
            """Except the project's current hillshade twins from the picker."""
            combo = self._layer_combo
            if combo is None or sip.isdeleted(combo):
                self._stop_watching()
                return
            # The previous list may hold removed (deleted) layers: replaced, never read.
            combo.setExceptedLayerList(hillshade_twins(self._project))

        def _stop_watching(self, *_):
            if self._project is not None and not sip.isdeleted(self._project):
                for signal in (self._project.layersAdded, self._project.layersRemoved):
                    try:
                        signal.disconnect(self.hide_twins)
                    except (TypeError, RuntimeError):
                        pass
            self._project = None
            self._layer_combo = None

        def setValue(self, value):  # noqa: N802 (QGIS' name)
            """A hillshade twin given as the value (a rerun from history, say) shows as its DSM."""
            super().setValue(_twin_to_dsm(value))

    def _twin_to_dsm(value):
        project = QgsProject.instance()
        layer = value if isinstance(value, QgsMapLayer) else (
            project.mapLayer(value) if isinstance(value, str) else None)
        if layer is not None and layer.customProperty(ROLE_PROPERTY) == "hillshade":
            dsm = project.mapLayer(layer.customProperty(TWIN_PROPERTY) or "")
            if dsm is not None:
                return dsm.id()
        return value
