"""Result layers, loaded styled from the QML files in ``resources/styles/`` and grouped.

The QML files carry the colour ramps, legends and blending; their value range is a template
that :func:`apply_style` replaces:

- heights (DSM, corrected DSM, truth): one range per comparison, the 2–98 % cut of the first
  height layer loaded over that ground, which later overlapping height layers reuse (stored in
  the layer property ``georay/height_range``), so one colour is one height across them;
- σ: its own 2–98 % cut; the next-view gain (σ reduction with one more view): 0 to its P98;
- error: ±``GEORAY_ERROR_RANGE_M`` from the error GeoTIFF, else :func:`error_range_m` (the
  backend report's rule, repeated here because the plugin never imports the backend).

A DSM is drawn opaque with its hillshade on top in multiply blend: the hillshade only has pixels
where the DSM has, so it shades the DSM and nothing under it. The hillshade is a private twin
layer of the same file (hidden from the legend, toggled with its run's group, removed with its DSM).
"""

import itertools
import math
import time
from pathlib import Path

import numpy as np
from osgeo import gdal
from qgis.core import (
    QgsColorRampShader,
    QgsCoordinateTransform,
    QgsCsException,
    QgsLayerTreeGroup,
    QgsLayerTreeLayer,
    QgsMapLayer,
    QgsMapLayerLegendUtils,
    QgsProcessingLayerPostProcessorInterface,
    QgsProject,
    QgsRasterLayer,
    QgsUnitTypes,
    QgsVectorLayer,
)

PACKAGED_STYLES = Path(__file__).resolve().parent / "styles"  # inside a plugin zip
SOURCE_STYLES = Path(__file__).resolve().parent.parent / "resources" / "styles"  # in the source tree

DSM, HILLSHADE, SIGMA, ERROR, NEXT_VIEW = "dsm", "dsm_hillshade", "sigma", "error", "next_view_gain"
CUT_PERCENT = (2.0, 98.0)
SAMPLE_PIXELS = 1_000_000
RANK_PROPERTY = "georay/rank"
RUN_PROPERTY = "georay/run"  # on a run's layer-tree group
ROLE_PROPERTY = "georay/role"  # "hillshade" on a DSM's hillshade twin
TWIN_PROPERTY = "georay/twin_of"  # the hillshade twin's DSM layer id
RANGE_PROPERTY = "georay/height_range"  # "low,high" metres of a height layer's ramp
PRODUCT_TAG = "GEORAY_PRODUCT"  # DSM, SIGMA, NEXT_VIEW_GAIN (backend/georay/reconstruct/writer.py)
ERROR_TAG = "GEORAY_ERROR"  # on the error raster of georay score
ERROR_RANGE_TAG = "GEORAY_ERROR_RANGE_M"
ERROR_FLOOR_M, ERROR_PERCENTILE = 1.0, 95.0
NICE_STEPS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
LEGEND_TITLES = {DSM: "height (m)", SIGMA: "σ, 1-sigma height uncertainty (m)", ERROR: "DSM − reference (m)",
                 NEXT_VIEW: "σ reduction with one more view (m)"}


def style_path(style):
    """The QML file of ``style`` (``dsm``, ``dsm_hillshade``, ``sigma``, ``error``, ``next_view_gain``)."""
    for folder in (PACKAGED_STYLES, SOURCE_STYLES):
        path = folder / f"{style}.qml"
        if path.exists():
            return path
    raise FileNotFoundError(f"GeoRay style {style}.qml is missing from {PACKAGED_STYLES} and {SOURCE_STYLES}")


def raster_tags(layer):
    """The GDAL metadata (default domain) of a raster layer's file; {} when it has none."""
    if not isinstance(layer, QgsRasterLayer) or layer.providerType() != "gdal":
        return {}
    ds = gdal.Open(layer.source().split("|")[0])
    return dict(ds.GetMetadata() or {}) if ds is not None else {}


def georay_product(layer):
    """What GeoRay output ``layer`` is: ``DSM``, ``SIGMA``, ``NEXT_VIEW_GAIN``, ``ERROR``, ``HILLSHADE``, or ""."""
    if not isinstance(layer, QgsRasterLayer):
        return ""
    if layer.customProperty(ROLE_PROPERTY) == "hillshade":
        return "HILLSHADE"
    tags = raster_tags(layer)
    if ERROR_TAG in tags:
        return "ERROR"
    return str(tags.get(PRODUCT_TAG, "")).upper()


def valid_values(path, band=1, max_pixels=SAMPLE_PIXELS):
    """Finite, non-nodata values of a raster band (decimated to about ``max_pixels``)."""
    ds = gdal.Open(str(path))
    if ds is None:
        return np.empty(0)
    rb = ds.GetRasterBand(band)
    step = max(1, int(np.ceil(np.sqrt(ds.RasterXSize * ds.RasterYSize / max_pixels))))
    values = rb.ReadAsArray(
        buf_xsize=max(1, ds.RasterXSize // step), buf_ysize=max(1, ds.RasterYSize // step)
    ).astype("float64")
    nodata = rb.GetNoDataValue()
    keep = np.isfinite(values)
    if nodata is not None:
        keep &= values != nodata
    return values[keep]


def error_range_m(errors):
    """Half-width of the symmetric error colour scale, metres: max(1 m, P95 |error|) rounded up
    to 1, 1.5, 2, 2.5, 3, 4, 5, 6 or 8 × 10^k. The same rule as ``georay.evaluation.report.error_range_m``."""
    errors = np.abs(np.asarray(errors, dtype="float64"))
    errors = errors[np.isfinite(errors)]
    bound = max(ERROR_FLOOR_M, float(np.percentile(errors, ERROR_PERCENTILE)) if errors.size else 0.0)
    decade = 10.0 ** math.floor(math.log10(bound))
    return next(step * decade for step in NICE_STEPS if step * decade >= bound * (1 - 1e-9))


def tagged_error_range(path):
    """``GEORAY_ERROR_RANGE_M`` of the error GeoTIFF at ``path`` (metres), or None."""
    ds = gdal.Open(str(path))
    try:
        value = float((ds.GetMetadata() or {}).get(ERROR_RANGE_TAG, "nan")) if ds is not None else math.nan
    except ValueError:
        return None
    return value if math.isfinite(value) and value > 0 else None


def value_range(path, style):
    """The ``(min, max)`` a style's ramp spans for the raster at ``path`` on its own."""
    if style == ERROR:
        bound = tagged_error_range(path) or error_range_m(valid_values(path))
        return -bound, bound
    values = valid_values(path)
    if values.size == 0:
        return 0.0, 1.0
    low, high = (float(v) for v in np.percentile(values, CUT_PERCENT))
    if style in (SIGMA, NEXT_VIEW):
        low = 0.0 if style == NEXT_VIEW else max(low, 0.0)  # the gain's ramp starts at "no reduction"
    if high <= low:
        high = low + 1.0
    return low, high


def _rescale_pseudocolor(layer, low, high):
    renderer = layer.renderer()
    shader_fn = renderer.shader().rasterShaderFunction()
    items = shader_fn.colorRampItemList()
    old_low, old_high = shader_fn.minimumValue(), shader_fn.maximumValue()
    span = (old_high - old_low) or 1.0
    decimals = shader_fn.legendSettings().numericFormat().numberDecimalPlaces() if hasattr(
        shader_fn.legendSettings().numericFormat(), "numberDecimalPlaces") else 2
    suffix = shader_fn.legendSettings().suffix()
    rescaled = []
    for item in items:
        value = low + (item.value - old_low) / span * (high - low)
        rescaled.append(QgsColorRampShader.ColorRampItem(value, item.color, f"{value:.{decimals}f}{suffix}"))
    shader_fn.setColorRampItemList(rescaled)
    shader_fn.setMinimumValue(low)
    shader_fn.setMaximumValue(high)
    renderer.shader().setMinimumValue(low)
    renderer.shader().setMaximumValue(high)
    renderer.setClassificationMin(low)
    renderer.setClassificationMax(high)


def apply_style(layer, style, value_span=None):
    """Load ``style``'s QML into ``layer`` and fit its ramp to ``value_span`` (default: the
    layer's own :func:`value_range`). Returns an error message, or "" on success."""
    message, ok = layer.loadNamedStyle(str(style_path(style)))
    if not ok:
        return f"could not load the GeoRay style {style}: {message}"
    if layer.renderer() is not None and layer.renderer().type() == "singlebandpseudocolor":
        low, high = value_span or value_range(layer.source(), style)
        _rescale_pseudocolor(layer, low, high)
        if style == DSM:
            layer.setCustomProperty(RANGE_PROPERTY, f"{low!r},{high!r}")
    layer.triggerRepaint()
    return ""


def _overlaps(layer, other, project):
    try:
        extent = QgsCoordinateTransform(other.crs(), layer.crs(), project.transformContext()).transformBoundingBox(other.extent())
    except QgsCsException:
        return False
    return extent.intersects(layer.extent())


def shared_height_range(layer, project):
    """``((low, high), other)``: the height range of a styled height layer over the same ground
    as ``layer`` (the first one loaded set it), or ``(None, None)``."""
    for other in project.mapLayers().values():
        stored = other.customProperty(RANGE_PROPERTY) if other is not layer else None
        if stored and isinstance(other, QgsRasterLayer) and _overlaps(layer, other, project):
            try:
                low, high = (float(v) for v in str(stored).split(","))
            except ValueError:
                continue
            return (low, high), other
    return None, None


def result_title(base, layer, clock):
    """``base · n views · k control points · pixel · clock`` from the GeoTIFF's tags and grid."""
    tags = raster_tags(layer)
    parts = [base]
    views = [v for v in str(tags.get("GEORAY_VIEWS", "")).split(",") if v.strip()]
    if views:
        parts.append(f"{len(views)} views")
    points = str(tags.get("GEORAY_CONTROL_POINTS", "0"))
    if points.isdigit() and int(points):
        parts.append(f"{int(points)} control point{'s' if int(points) > 1 else ''}")
    if tags.get("GEORAY_SYNTH"):
        parts.append(str(tags["GEORAY_SYNTH"]))
    if isinstance(layer, QgsRasterLayer) and layer.crs().mapUnits() == QgsUnitTypes.DistanceMeters:
        parts.append(f"{layer.rasterUnitsPerPixelX():.3g} m")
    parts.append(clock)
    return " · ".join(parts)


def _below_top_vectors(root, incoming):
    """Index under the vector layers at the top of the legend (control points stay visible),
    not counting the node of the ``incoming`` layer that Processing just put there."""
    index = 0
    for node in root.children():
        if isinstance(node, QgsLayerTreeLayer) and node.layer() is incoming:
            index += 1
            continue
        if not isinstance(node, QgsLayerTreeLayer) or not isinstance(node.layer(), QgsVectorLayer):
            break
        index += 1
    return index


_RUNS = itertools.count(1)


class ResultGroup:
    """One layer-tree group per run; members are kept in ``rank`` order (0 on top). When the
    group is made, the earlier GeoRay run groups are unchecked: the new run is what is shown."""

    def __init__(self, title):
        self.name = f"{title} {time.strftime('%H:%M:%S')}"
        self.clock = time.strftime("%H:%M")
        self.token = f"{self.name} #{next(_RUNS)}"  # names can repeat within a second; tokens do not

    def node(self, root):
        """This run's group under ``root``, or None before its first layer."""
        return next((node for node in root.children() if isinstance(node, QgsLayerTreeGroup)
                     and node.customProperty(RUN_PROPERTY) == self.token), None)

    def _group(self, root, layer):
        group = self.node(root)
        if group is None:
            for node in root.children():
                if isinstance(node, QgsLayerTreeGroup) and node.customProperty(RUN_PROPERTY):
                    node.setItemVisibilityChecked(False)
                    node.setExpanded(False)
            group = root.insertGroup(_below_top_vectors(root, layer), self.name)
            group.setCustomProperty(RUN_PROPERTY, self.token)
        return group

    def adopt(self, layer, project, rank):
        root = project.layerTreeRoot()
        group = self._group(root, layer)
        node = root.findLayer(layer.id())
        if node is None:
            project.addMapLayer(layer, False)
        position = sum(1 for child in group.children() if float(child.customProperty(RANK_PROPERTY, 0)) <= rank)
        new_node = group.insertLayer(position, layer) if node is None else None
        if node is not None:
            new_node = node.clone()
            group.insertChildNode(position, new_node)
            node.parent().removeChildNode(node)
        new_node.setCustomProperty(RANK_PROPERTY, rank)
        return new_node


def _twins(project, layer_ids):
    return [layer for layer in project.mapLayers().values() if layer.customProperty(TWIN_PROPERTY) in layer_ids]


def _follow_dsm(project, node):
    """A hidden hillshade twin is drawn exactly when its DSM is."""
    if isinstance(node, QgsLayerTreeLayer):
        for twin in _twins(project, {node.layerId()}):
            twin_node = project.layerTreeRoot().findLayer(twin.id())
            if twin_node is not None:
                twin_node.setItemVisibilityChecked(node.itemVisibilityChecked())


_WATCHED = set()


def watch_hillshade_twins(project):
    """Have ``project`` show, hide and remove a DSM's hidden hillshade twin with the DSM (once per project)."""
    if id(project) in _WATCHED:
        return
    _WATCHED.add(id(project))
    project.layersWillBeRemoved.connect(
        lambda ids: project.removeMapLayers([t.id() for t in _twins(project, set(ids)) if t.id() not in ids]))
    project.layerTreeRoot().visibilityChanged.connect(lambda node: _follow_dsm(project, node))


def adopt_dsm_crs(layer, project, canvas=None):
    """On the first result in an empty project, or one in a geographic CRS, take the result's
    projected CRS as the project's (so that a UTM DSM is drawn north-up) and zoom to it.

    Returns the log line saying so, or "" when the project CRS was kept.
    """
    crs, own = project.crs(), layer.crs()
    empty = all(other is layer for other in project.mapLayers().values())
    if not own.isValid() or own.isGeographic() or own == crs or not (empty or not crs.isValid() or crs.isGeographic()):
        return ""
    before = crs.authid() or "none"
    project.setCrs(own)
    if canvas is not None:
        canvas.setDestinationCrs(own)
        canvas.setExtent(layer.extent())
        canvas.refresh()
    return f"Project CRS set from {before} to {own.authid()} ({own.description()}), the CRS of {layer.name()}, so that it is drawn north-up in metres."


_LIVE = []  # Processing does not own Python post-processors: keep them alive here


class StyledResult(QgsProcessingLayerPostProcessorInterface):
    """Styles a loaded result, names it and moves it into its run's group.

    Args:
        style: the QML style name (None: keep the layer as loaded, e.g. a table).
        name: what the layer is (e.g. "DSM"); the legend name adds the views, control points,
            pixel size and time from the file.
        group: the run's :class:`ResultGroup`.
        rank: position in the group (0 on top).
        visible: whether the layer starts checked.
        with_hillshade: also draw the layer's hillshade over it (for DSMs).
    """

    def __init__(self, style, name, group, rank, visible=True, with_hillshade=False):
        super().__init__()
        self.style, self.name, self.group, self.rank = style, name, group, rank
        self.visible, self.with_hillshade = visible, with_hillshade

    @classmethod
    def create(cls, *args, **kwargs):
        instance = cls(*args, **kwargs)
        _LIVE.append(instance)
        return instance

    def postProcessLayer(self, layer, context, feedback):  # noqa: N802 (QGIS' name)
        try:
            self._style_and_group(layer, context, feedback)
        except Exception as exc:  # the layer stays loaded, unstyled: say so plainly
            message = f"GeoRay could not style or group {layer.name()}: {type(exc).__name__}: {exc}"
            if feedback is not None:
                feedback.pushWarning(message)

    def _say(self, feedback, text, warning=False):
        if feedback is not None and text:
            (feedback.pushWarning if warning else feedback.pushInfo)(text)

    def _style_and_group(self, layer, context, feedback):
        project = context.project() or QgsProject.instance()
        raster = isinstance(layer, QgsRasterLayer)
        layer.setName(result_title(self.name, layer, self.group.clock) if raster else self.name)
        if raster and self.style:
            span, other = shared_height_range(layer, project) if self.style == DSM else (None, None)
            self._say(feedback, apply_style(layer, self.style, span), warning=True)
            if other is not None:
                self._say(feedback, f"{layer.name()}: height colours {span[0]:.1f}–{span[1]:.1f} m, "
                                    f"shared with {other.name()} (one colour is one height)")
        if raster:
            self._say(feedback, adopt_dsm_crs(layer, project, _canvas()))
        node = self.group.adopt(layer, project, self.rank)
        node.setItemVisibilityChecked(self.visible)
        node.setExpanded(self.visible)  # hidden layers keep their legend folded
        if raster and self.style in LEGEND_TITLES:  # instead of "Band 1: height (Gray)"
            QgsMapLayerLegendUtils.setLegendNodeUserLabel(node, 0, LEGEND_TITLES[self.style])
            layer.legendChanged.emit()  # the Layers panel has built the legend already
        if raster and self.with_hillshade:
            self._add_hillshade(layer, project, feedback)

    def _add_hillshade(self, layer, project, feedback):
        shade = QgsRasterLayer(layer.source(), f"{layer.name()} hillshade", "gdal")
        self._say(feedback, apply_style(shade, HILLSHADE), warning=True)
        shade.setCustomProperty(ROLE_PROPERTY, "hillshade")
        shade.setCustomProperty(TWIN_PROPERTY, layer.id())
        shade.setFlags(shade.flags() | QgsMapLayer.Private)
        self.group.adopt(shade, project, self.rank - 0.5).setItemVisibilityChecked(self.visible)  # just above its DSM
        watch_hillshade_twins(project)


def _canvas():
    try:
        from qgis.utils import iface
    except ImportError:
        return None
    return iface.mapCanvas() if iface is not None else None


def load_on_completion(context, path, post_processor, output_name=""):
    """Have Processing load ``path`` when the run ends (unless the user opted out for an output)."""
    from qgis.core import QgsProcessingContext

    if context.willLoadLayerOnCompletion(path):
        context.layerToLoadOnCompletionDetails(path).setPostProcessor(post_processor)
        return
    if output_name:
        return  # a destination parameter the user chose not to open
    details = QgsProcessingContext.LayerDetails(post_processor.name, context.project(), output_name)
    details.setPostProcessor(post_processor)
    context.addLayerToLoadOnCompletion(path, details)
