"""The "GeoRay control points" layer: a labelled point layer that Apply Control reads.

Fields: ``id`` (text), ``height_m`` (metres, in the DSM's vertical datum), ``sigma_m`` (the
point's own 1-sigma uncertainty, metres) and ``source`` (``typed`` or ``sampled from <layer>``).

The layer starts in memory; :func:`keep_control_points` moves it into a GeoPackage (beside the
project file, or in :data:`UNSAVED_PROJECTS_FOLDER` while the project is unsaved) when its first
point is added, so that the points are kept and load back with the project.
"""

import time
from pathlib import Path

from qgis.core import (
    QgsCoordinateTransform,
    QgsFeature,
    QgsField,
    QgsGeometry,
    QgsMarkerSymbol,
    QgsPalLayerSettings,
    QgsPointXY,
    QgsProject,
    QgsSingleSymbolRenderer,
    QgsTextBufferSettings,
    QgsTextFormat,
    QgsVectorFileWriter,
    QgsVectorLayer,
    QgsVectorLayerSimpleLabeling,
)
from qgis.PyQt.QtCore import QVariant
from qgis.PyQt.QtGui import QColor

CONTROL_POINTS_LAYER_NAME = "GeoRay control points"
GPKG_LAYER = "control_points"
UNSAVED_PROJECTS_FOLDER = Path.home() / "GeoRay" / "control_points"
HEIGHT_FIELD = "height_m"
FIELDS = (("id", QVariant.String), (HEIGHT_FIELD, QVariant.Double), ("sigma_m", QVariant.Double), ("source", QVariant.String))
LABEL_EXPRESSION = "\"id\" || ': ' || format_number(\"height_m\", 2) || ' m'"


def _style(layer):
    symbol = QgsMarkerSymbol.createSimple({
        "name": "circle", "color": "227,26,28,255", "outline_color": "26,26,26,255",
        "outline_width": "0.6", "size": "3.4",
    })
    layer.setRenderer(QgsSingleSymbolRenderer(symbol))
    text = QgsTextFormat()
    text.setSize(9)
    text.setColor(QColor("#202020"))
    buffer = QgsTextBufferSettings()
    buffer.setEnabled(True)
    buffer.setSize(1.2)
    buffer.setColor(QColor(255, 255, 255, 230))
    text.setBuffer(buffer)
    labels = QgsPalLayerSettings()
    labels.fieldName = LABEL_EXPRESSION
    labels.isExpression = True
    labels.setFormat(text)
    labels.placement = QgsPalLayerSettings.OverPoint
    labels.quadOffset = QgsPalLayerSettings.QuadrantAboveRight
    labels.xOffset, labels.yOffset = 1.5, -1.5
    layer.setLabeling(QgsVectorLayerSimpleLabeling(labels))
    layer.setLabelsEnabled(True)


def create_control_points_layer(crs):
    """A new, empty, labelled control-point memory layer in ``crs``."""
    layer = QgsVectorLayer(f"Point?crs={crs.authid() or 'EPSG:4326'}", CONTROL_POINTS_LAYER_NAME, "memory")
    if not crs.authid():
        layer.setCrs(crs)
    layer.dataProvider().addAttributes([QgsField(name, kind) for name, kind in FIELDS])
    layer.updateFields()
    _style(layer)
    return layer


def control_points_layer(project=None, crs=None, create=True):
    """The project's control-point layer, added (in ``crs``) when there is none yet."""
    project = project or QgsProject.instance()
    for layer in project.mapLayersByName(CONTROL_POINTS_LAYER_NAME):
        if isinstance(layer, QgsVectorLayer) and all(layer.fields().indexOf(n) >= 0 for n, _ in FIELDS):
            return layer
    if not create:
        return None
    layer = create_control_points_layer(crs if crs is not None else project.crs())
    project.addMapLayer(layer, False)
    project.layerTreeRoot().insertLayer(0, layer)  # on top, outside any result group
    return layer


def control_points_file(project, folder=UNSAVED_PROJECTS_FOLDER):
    """A new GeoPackage path for ``project``'s control points: ``<project>_georay_control_points.gpkg``
    beside a saved project, else ``control_points_<date>_<time>.gpkg`` in ``folder``."""
    if project.fileName():
        where, stem = Path(project.fileName()).parent, f"{Path(project.fileName()).stem}_georay_control_points"
    else:
        where, stem = Path(folder), f"control_points_{time.strftime('%Y%m%d_%H%M%S')}"
    path, n = where / f"{stem}.gpkg", 2
    while path.exists():  # never write into another layer's file
        path, n = where / f"{stem}_{n}.gpkg", n + 1
    return path


def keep_control_points(layer, project, folder=UNSAVED_PROJECTS_FOLDER):
    """Write the memory layer ``layer`` to a GeoPackage (:func:`control_points_file`) and switch it
    onto the file: same layer, style and place in the legend. Returns the file's path.

    Raises:
        OSError: the GeoPackage could not be written (the layer stays in memory).
    """
    path = control_points_file(project, folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    options = QgsVectorFileWriter.SaveVectorOptions()
    options.driverName, options.layerName = "GPKG", GPKG_LAYER
    error, message, _, _ = QgsVectorFileWriter.writeAsVectorFormatV3(layer, str(path), project.transformContext(), options)
    if error != QgsVectorFileWriter.NoError:
        raise OSError(f"could not write the control points to {path}: {message}")
    layer.setDataSource(f"{path}|layername={GPKG_LAYER}", layer.name(), "ogr")
    if not layer.isValid():
        raise OSError(f"the control points were written to {path}, but QGIS cannot open that file")
    return path


def next_point_id(layer):
    """``GCP<n>`` with n one more than the largest number already used in ``layer`` (None: GCP1)."""
    numbers = [0]
    for feature in layer.getFeatures() if layer is not None else ():
        text = str(feature["id"] or "")
        if text.upper().startswith("GCP") and text[3:].isdigit():
            numbers.append(int(text[3:]))
    return f"GCP{max(numbers) + 1}"


def add_control_point(layer, point, point_crs, point_id, height_m, sigma_m, source, transform_context=None):
    """Append one control point (``point`` in ``point_crs``) to ``layer``; returns the feature."""
    transform_context = transform_context or QgsProject.instance().transformContext()
    xy = QgsCoordinateTransform(point_crs, layer.crs(), transform_context).transform(QgsPointXY(point))
    feature = QgsFeature(layer.fields())
    feature.setGeometry(QgsGeometry.fromPointXY(xy))
    feature["id"] = point_id
    feature[HEIGHT_FIELD] = float(height_m)
    feature["sigma_m"] = float(sigma_m)
    feature["source"] = source
    ok, added = layer.dataProvider().addFeatures([feature])
    if not ok:
        raise RuntimeError(f"could not add control point {point_id} to {layer.name()}")
    layer.updateExtents()
    layer.triggerRepaint()
    return added[0]


def sample_height(raster, point, point_crs, transform_context=None):
    """The value of ``raster`` band 1 under ``point`` (in ``point_crs``), or None (off it / nodata)."""
    transform_context = transform_context or QgsProject.instance().transformContext()
    xy = QgsCoordinateTransform(point_crs, raster.crs(), transform_context).transform(QgsPointXY(point))
    if not raster.extent().contains(xy):
        return None
    value, ok = raster.dataProvider().sample(xy, 1)
    if not ok or value != value:  # NaN
        return None
    return float(value)
