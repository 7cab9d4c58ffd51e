"""The GeoRay control-point map tool: click the map, give a height and an id, get a point.

The height is typed (there is no default: OK waits for one), or sampled under the click from a
reference raster the user picks (a lidar DSM, a survey grid; never a GeoRay output, so never the
DSM being corrected). The dialog shows where the click is, the DSM under it and that DSM's vertical
datum, and warns when the click is off the DSM. The question is asked through ``ask`` — a
callable that tests replace — so the tool itself is driven by plain canvas events.
"""

from qgis.core import (
    QgsCoordinateTransform,
    QgsCsException,
    QgsMapLayerProxyModel,
    QgsPointXY,
    QgsProject,
    QgsRasterLayer,
)
from qgis.gui import QgsMapLayerComboBox, QgsMapToolEmitPoint
from qgis.PyQt.QtCore import QLocale, Qt
from qgis.PyQt.QtGui import QDoubleValidator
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

from .control_points import (
    UNSAVED_PROJECTS_FOLDER,
    add_control_point,
    control_points_layer,
    keep_control_points,
    next_point_id,
    sample_height,
)
from .styles import georay_product, raster_tags

TYPED = "typed"
HEIGHT_RANGE_M = (-500.0, 9000.0)
DATUM_NAMES = {"ellipsoid": "WGS84 ellipsoid", "wgs84": "WGS84 ellipsoid", "egm96": "EGM96 geoid"}
WARNING_STYLE = "color:#b42318"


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


class Click:
    """Where the user clicked, and the GeoRay DSM there.

    Args:
        point: the click, in ``crs`` (the canvas CRS).
        crs: the canvas CRS.
        dsm: the GeoRay DSM the point is for (the topmost visible one under the click, else the
            topmost visible one), or None when no GeoRay DSM is shown.
        dsm_height_m: the DSM's height under the click; None when off it or on nodata.
        inside: whether the click is inside the DSM's extent.
    """

    def __init__(self, point, crs, dsm=None, dsm_height_m=None, inside=False):
        self.point, self.crs, self.dsm = point, crs, dsm
        self.dsm_height_m, self.inside = dsm_height_m, inside

    def where(self):
        """The click's coordinates in words."""
        if self.crs.isGeographic():
            return f"lon {self.point.x():.6f}°, lat {self.point.y():.6f}° ({self.crs.authid()})"
        return f"E {self.point.x():,.2f}, N {self.point.y():,.2f} ({self.crs.authid() or self.crs.description()})"

    def datum(self):
        """The DSM's vertical datum in words (from its ``VERTICAL_DATUM`` tag)."""
        if self.dsm is None:
            return "no GeoRay DSM shown: give the height in the datum of the DSM you will correct"
        tag = str(raster_tags(self.dsm).get("VERTICAL_DATUM", "")).strip()
        if not tag:
            return "not recorded in the DSM (GeoRay then takes the WGS84 ellipsoid)"
        return f"{DATUM_NAMES.get(tag.lower(), tag)}: give the height in this datum"

    def warning(self):
        """Why the point cannot correct the DSM, or ""."""
        if self.dsm is None or self.dsm_height_m is not None:
            return ""
        where = "outside its extent" if not self.inside else "on nodata"
        return f"The click is off the DSM '{self.dsm.name()}' ({where}): Apply Control will leave this point out."


def _visible_dsms(project):
    root = project.layerTreeRoot()
    return [layer for layer in root.layerOrder() if georay_product(layer) == "DSM"
            and root.findLayer(layer.id()) is not None and root.findLayer(layer.id()).isVisible()]


def describe_click(project, point, crs):
    """The :class:`Click` at ``point`` (in ``crs``)."""
    dsms = _visible_dsms(project)
    for dsm in dsms:
        try:
            xy = QgsCoordinateTransform(crs, dsm.crs(), project.transformContext()).transform(QgsPointXY(point))
        except QgsCsException:
            continue
        if dsm.extent().contains(xy):
            return Click(point, crs, dsm, sample_height(dsm, point, crs, project.transformContext()), inside=True)
    return Click(point, crs, dsms[0] if dsms else None)


def reference_candidates(project):
    """The rasters offered for sampling: every raster layer but GeoRay's own outputs."""
    return [layer for layer in project.mapLayers().values() if isinstance(layer, QgsRasterLayer) and not georay_product(layer)]


class HeightDialog(QDialog):
    """Asks for a control point's id and height (typed, or sampled from a reference raster)."""

    def __init__(self, default_id, preview, click=None, parent=None, project=None):
        super().__init__(parent)
        self.setWindowTitle("GeoRay control point")
        self.preview = preview
        project = project or QgsProject.instance()
        form = QFormLayout(self)
        if click is not None:
            self._describe(form, click)
        self.point_id = QLineEdit(default_id)
        form.addRow("Id", self.point_id)
        self.typed = QRadioButton("Type the height")
        self.sampled = QRadioButton("Sample it from a reference layer")
        group = QButtonGroup(self)
        group.addButton(self.typed)
        group.addButton(self.sampled)
        self.typed.setChecked(True)
        form.addRow(self.typed)
        self.height = QLineEdit()
        self.height.setPlaceholderText("height in metres, e.g. 1234.56")
        validator = QDoubleValidator(*HEIGHT_RANGE_M, 3, self.height)
        validator.setLocale(QLocale.c())
        validator.setNotation(QDoubleValidator.StandardNotation)
        self.height.setValidator(validator)
        form.addRow("Height (m)", self.height)
        form.addRow(self.sampled)
        self.layer = QgsMapLayerComboBox()
        self.layer.setFilters(QgsMapLayerProxyModel.RasterLayer)
        self.layer.setAllowEmptyLayer(True)
        offered = set(reference_candidates(project))
        self.layer.setExceptedLayerList([layer for layer in project.mapLayers().values() if layer not in offered])
        self.layer.setLayer(next(iter(sorted(offered, key=lambda layer: layer.name())), None))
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
        for signal in (self.typed.toggled, self.layer.layerChanged, self.height.textChanged, self.point_id.textChanged):
            signal.connect(self._update)
        self._update()

    def _describe(self, form, click):
        self.where = QLabel(click.where())
        form.addRow("Clicked at", self.where)
        on_dsm = "no GeoRay DSM shown" if click.dsm is None else (
            f"{click.dsm_height_m:.2f} m here in '{click.dsm.name()}'" if click.dsm_height_m is not None else f"'{click.dsm.name()}'")
        form.addRow("DSM", QLabel(on_dsm))
        self.datum = QLabel(click.datum())
        form.addRow("Vertical datum", self.datum)
        self.warning = QLabel(click.warning())
        self.warning.setStyleSheet(WARNING_STYLE)
        self.warning.setWordWrap(True)
        self.warning.setVisible(bool(click.warning()))
        form.addRow(self.warning)

    def typed_height(self):
        """The typed height (metres), or None while the field does not hold one."""
        text = self.height.text().strip()
        if self.height.validator().validate(text, 0)[0] != QDoubleValidator.Acceptable:
            return None
        return float(text)

    def _update(self, *_):
        sampling = self.sampled.isChecked()
        self.height.setEnabled(not sampling)
        self.layer.setEnabled(sampling)
        value = self.preview(self.layer.currentLayer()) if sampling and self.layer.currentLayer() else None
        if not sampling:
            self.sampled_value.setText("")
        elif self.layer.currentLayer() is None:
            self.sampled_value.setText("no reference raster loaded (GeoRay's own outputs are not offered)")
        else:
            self.sampled_value.setText("no value here (off the layer or nodata)" if value is None else f"{value:.3f} m")
        height_given = value is not None if sampling else self.typed_height() is not None
        self.ok_button.setEnabled(bool(self.point_id.text().strip()) and height_given)

    def answer(self):
        if self.sampled.isChecked():
            return HeightAnswer(self.point_id.text().strip(), self.sigma.value(), reference_layer=self.layer.currentLayer())
        return HeightAnswer(self.point_id.text().strip(), self.sigma.value(), height_m=self.typed_height())


def ask_with_dialog(default_id, preview, click=None, parent=None):
    """The tool's default ``ask``: a modal :class:`HeightDialog`; None when cancelled."""
    dialog = HeightDialog(default_id, preview, click, parent)
    return dialog.answer() if dialog.exec_() == QDialog.Accepted else None


class ControlPointTool(QgsMapToolEmitPoint):
    """Map tool: each left click adds a point to the "GeoRay control points" layer.

    Args:
        canvas: the map canvas.
        ask: ``ask(default_id, preview, click) -> HeightAnswer | None``; ``preview(raster)``
            gives the value under the click, ``click`` is the :class:`Click`. Default:
            :func:`ask_with_dialog`.
        notify: ``notify(message)`` for problems (default: nothing; the plugin passes the
            message bar).
        inform: ``inform(message)`` for news, e.g. where the points are kept (default: nothing).
        project: the project whose control-point layer receives the points.
        folder: where the points of an unsaved project are kept.
    """

    def __init__(self, canvas, ask=None, notify=None, project=None, inform=None, folder=UNSAVED_PROJECTS_FOLDER):
        super().__init__(canvas)
        self.ask = ask or (lambda default_id, preview, click: ask_with_dialog(default_id, preview, click, canvas.window()))
        self.notify = notify or (lambda message: None)
        self.inform = inform or (lambda message: None)
        self.project = project or QgsProject.instance()
        self.folder = folder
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

        def preview(raster):
            return sample_height(raster, map_point, map_crs, context) if isinstance(raster, QgsRasterLayer) else None

        layer = control_points_layer(self.project, create=False)
        answer = self.ask(next_point_id(layer), preview, describe_click(self.project, map_point, map_crs))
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
        layer = layer or control_points_layer(self.project, map_crs)
        feature = add_control_point(layer, map_point, map_crs, answer.point_id, height, answer.sigma_m, source, context)
        if layer.providerType() == "memory":
            self._keep(layer)
        return feature

    def _keep(self, layer):
        try:
            path = keep_control_points(layer, self.project, self.folder)
        except OSError as exc:
            self.notify(f"{exc}. The control points are in memory only: save the layer before closing QGIS.")
            return
        where = "beside the project" if self.project.fileName() else "(the project is not saved yet)"
        self.inform(f"GeoRay control points are kept in {path} {where}; they load back with the project.")
