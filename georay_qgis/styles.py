"""Result layers, loaded styled from the QML files in ``resources/styles/`` and grouped.

The QML files carry the colour ramps, legends and blending; their value range is a template
that :func:`apply_style` replaces with the layer's own range: a 2–98 % cut for the DSM and σ,
a range symmetric about 0 for an error raster (so that 0 is the ramp's neutral centre).
"""

import time
from pathlib import Path

import numpy as np
from osgeo import gdal
from qgis.core import (
    QgsColorRampShader,
    QgsLayerTreeLayer,
    QgsProcessingLayerPostProcessorInterface,
    QgsProject,
    QgsRasterLayer,
    QgsVectorLayer,
)

PACKAGED_STYLES = Path(__file__).resolve().parent / "styles"  # inside a plugin zip
SOURCE_STYLES = Path(__file__).resolve().parent.parent / "resources" / "styles"  # in the source tree

DSM, HILLSHADE, SIGMA, ERROR = "dsm", "dsm_hillshade", "sigma", "error"
CUT_PERCENT = (2.0, 98.0)
SAMPLE_PIXELS = 1_000_000
RANK_PROPERTY = "georay/rank"


def style_path(style):
    """The QML file of ``style`` (``dsm``, ``dsm_hillshade``, ``sigma``, ``error``)."""
    for folder in (PACKAGED_STYLES, SOURCE_STYLES):
        path = folder / f"{style}.qml"
        if path.exists():
            return path
    raise FileNotFoundError(f"GeoRay style {style}.qml is missing from {PACKAGED_STYLES} and {SOURCE_STYLES}")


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


def value_range(path, style):
    """The ``(min, max)`` a style's ramp should span for the raster at ``path``."""
    values = valid_values(path)
    if values.size == 0:
        return (-1.0, 1.0) if style == ERROR else (0.0, 1.0)
    low, high = (float(v) for v in np.percentile(values, CUT_PERCENT))
    if style == ERROR:
        bound = max(abs(low), abs(high)) or 1.0
        return -bound, bound
    if style == SIGMA:
        low = max(low, 0.0)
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


def apply_style(layer, style):
    """Load ``style``'s QML into ``layer`` and fit its ramp to the layer's values.

    Returns an error message, or "" on success.
    """
    message, ok = layer.loadNamedStyle(str(style_path(style)))
    if not ok:
        return f"could not load the GeoRay style {style}: {message}"
    if layer.renderer() is not None and layer.renderer().type() == "singlebandpseudocolor":
        _rescale_pseudocolor(layer, *value_range(layer.source(), style))
    layer.triggerRepaint()
    return ""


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


class ResultGroup:
    """One layer-tree group per run; members are kept in ``rank`` order (0 on top)."""

    def __init__(self, title):
        self.name = f"{title} {time.strftime('%H:%M:%S')}"

    def adopt(self, layer, project, rank):
        root = project.layerTreeRoot()
        group = root.findGroup(self.name) or root.insertGroup(_below_top_vectors(root, layer), self.name)
        node = root.findLayer(layer.id())
        if node is None:
            project.addMapLayer(layer, False)
        position = 0
        for child in group.children():
            if int(child.customProperty(RANK_PROPERTY, 0)) <= rank:
                position += 1
        new_node = group.insertLayer(position, layer) if node is None else None
        if node is not None:
            new_node = node.clone()
            group.insertChildNode(position, new_node)
            node.parent().removeChildNode(node)
        new_node.setCustomProperty(RANK_PROPERTY, rank)
        return new_node


_LIVE = []  # Processing does not own Python post-processors: keep them alive here


class StyledResult(QgsProcessingLayerPostProcessorInterface):
    """Styles a loaded result, names it and moves it into its run's group.

    Args:
        style: the QML style name (None: keep the layer as loaded, e.g. a table).
        name: the layer name in the legend.
        group: the run's :class:`ResultGroup`.
        rank: position in the group (0 on top).
        visible: whether the layer starts checked.
        with_hillshade: also add a hillshade copy of the layer just below it (for DSMs).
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

    def _style_and_group(self, layer, context, feedback):
        project = context.project() or QgsProject.instance()
        layer.setName(self.name)
        if isinstance(layer, QgsRasterLayer) and self.style:
            problem = apply_style(layer, self.style)
            if problem and feedback is not None:
                feedback.pushWarning(problem)
        node = self.group.adopt(layer, project, self.rank)
        node.setItemVisibilityChecked(self.visible)
        node.setExpanded(self.visible)  # hidden layers keep their legend folded
        if self.with_hillshade:
            shade = QgsRasterLayer(layer.source(), f"{self.name} hillshade", "gdal")
            problem = apply_style(shade, HILLSHADE)
            if problem and feedback is not None:
                feedback.pushWarning(problem)
            shade_node = self.group.adopt(shade, project, self.rank + 1)
            shade_node.setItemVisibilityChecked(self.visible)
            shade_node.setExpanded(False)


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
