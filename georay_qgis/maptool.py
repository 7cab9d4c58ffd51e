"""The GeoRay control-point map tool: click the map, give a height and an id, get a point.

The height is typed, or sampled under the click from a reference raster the user picks (a
lidar DSM, a survey grid). The question is asked through ``ask`` — a callable that tests
replace — so the tool itself is driven by plain canvas events.
"""

from qgis.core import QgsMapLayerProxyModel, QgsProject, QgsRasterLayer
from qgis.gui import QgsMapLayerComboBox, QgsMapToolEmitPoint
from qgis.PyQt.QtCore import Qt
from qgis.PyQt.QtWidgets import (
    QButtonGroup,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFormLayout,
    QLabel,
    QLineEdit,
    QRadioButton,
)

from .control_points import add_control_point, control_points_layer, next_point_id, sample_height

TYPED = "typed"


class HeightAnswer:
    """What the user said about one click.

    Args:
        point_id: the control point's id.
        sigma_m: its 1-sigma height uncertainty (metres).
        height_m: the typed height (metres), or None when sampling.
        reference_layer: the raster to sample under the click, or None when typed.
    """

    def __init__(self, point_id, sigma_m, height_m=None, reference_layer=None):
        if (height_m is None) == (reference_layer is None):
            raise ValueError("give either a typed height or a reference layer to sample")
        self.point_id, self.sigma_m = point_id, sigma_m
        self.height_m, self.reference_layer = height_m, reference_layer


class HeightDialog(QDialog):
    """Asks for a control point's id and height (typed, or sampled from a reference raster)."""

    def __init__(self, default_id, preview, parent=None):
        super().__init__(parent)
        self.setWindowTitle("GeoRay control point")
        self.preview = preview
        form = QFormLayout(self)
        self.point_id = QLineEdit(default_id)
        form.addRow("Id", self.point_id)
        self.typed = QRadioButton("Type the height")
        self.sampled = QRadioButton("Sample it from a reference layer")
        group = QButtonGroup(self)
        group.addButton(self.typed)
        group.addButton(self.sampled)
        self.typed.setChecked(True)
        form.addRow(self.typed)
        self.height = QDoubleSpinBox()
        self.height.setRange(-500.0, 9000.0)
        self.height.setDecimals(3)
        self.height.setSuffix(" m")
        form.addRow("Height", self.height)
        form.addRow(self.sampled)
        self.layer = QgsMapLayerComboBox()
        self.layer.setFilters(QgsMapLayerProxyModel.RasterLayer)
        form.addRow("Reference layer", self.layer)
        self.sampled_value = QLabel()
        form.addRow("Value under the click", self.sampled_value)
        self.sigma = QDoubleSpinBox()
        self.sigma.setRange(0.001, 100.0)
        self.sigma.setDecimals(3)
        self.sigma.setValue(0.1)
        self.sigma.setSuffix(" m")
        form.addRow("σ (1-sigma)", self.sigma)
        buttons = QDialogButtonBox(QDialogButtonBox.Ok | QDialogButtonBox.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        form.addRow(buttons)
        self.ok_button = buttons.button(QDialogButtonBox.Ok)
        for signal in (self.typed.toggled, self.layer.layerChanged):
            signal.connect(self._update)
        self._update()

    def _update(self, *_):
        sampling = self.sampled.isChecked()
        self.height.setEnabled(not sampling)
        self.layer.setEnabled(sampling)
        value = self.preview(self.layer.currentLayer()) if sampling and self.layer.currentLayer() else None
        if sampling:
            self.sampled_value.setText("no value here (off the layer or nodata)" if value is None else f"{value:.3f} m")
        else:
            self.sampled_value.setText("")
        self.ok_button.setEnabled(bool(self.point_id.text().strip()) and (not sampling or value is not None))

    def answer(self):
        if self.sampled.isChecked():
            return HeightAnswer(self.point_id.text().strip(), self.sigma.value(), reference_layer=self.layer.currentLayer())
        return HeightAnswer(self.point_id.text().strip(), self.sigma.value(), height_m=self.height.value())


def ask_with_dialog(default_id, preview, parent=None):
    """The tool's default ``ask``: a modal :class:`HeightDialog`; None when cancelled."""
    dialog = HeightDialog(default_id, preview, parent)
    return dialog.answer() if dialog.exec_() == QDialog.Accepted else None


class ControlPointTool(QgsMapToolEmitPoint):
    """Map tool: each left click adds a point to the "GeoRay control points" layer.

    Args:
        canvas: the map canvas.
        ask: ``ask(default_id, preview) -> HeightAnswer | None``; ``preview(raster)`` gives the
            value under the click. Default: :func:`ask_with_dialog`.
        notify: ``notify(message)`` for problems (default: nothing; the plugin passes the
            message bar).
        project: the project whose control-point layer receives the points.
    """

    def __init__(self, canvas, ask=None, notify=None, project=None):
        super().__init__(canvas)
        self.ask = ask or (lambda default_id, preview: ask_with_dialog(default_id, preview, canvas.window()))
        self.notify = notify or (lambda message: None)
        self.project = project or QgsProject.instance()
        self.setCursor(Qt.CrossCursor)

    def canvasReleaseEvent(self, event):  # noqa: N802 (QGIS' name)
        if event.button() != Qt.LeftButton:
            return
        try:
            self.add_point_at(self.toMapCoordinates(event.pos()))
        except Exception as exc:  # a map tool must not throw into QGIS' event loop
            self.notify(f"GeoRay control point not added: {type(exc).__name__}: {exc}")

    def add_point_at(self, map_point):
        """Ask about ``map_point`` (canvas CRS) and add the point; returns the feature or None."""
        map_crs = self.canvas().mapSettings().destinationCrs()
        context = self.project.transformContext()
        layer = control_points_layer(self.project, map_crs)

        def preview(raster):
            return sample_height(raster, map_point, map_crs, context) if isinstance(raster, QgsRasterLayer) else None

        answer = self.ask(next_point_id(layer), preview)
        if answer is None:
            return None
        if answer.reference_layer is not None:
            height = preview(answer.reference_layer)
            if height is None:
                self.notify(f"No height under the click in '{answer.reference_layer.name()}' (off the layer or nodata); no point added.")
                return None
            source = f"sampled from {answer.reference_layer.name()}"
        else:
            height, source = answer.height_m, TYPED
        return add_control_point(layer, map_point, map_crs, answer.point_id, height, answer.sigma_m, source, context)
