"""Reconstruct (``georay:reconstruct``): RPC views → DSM and σ rasters (and, optionally, where another view would help)."""

import json
import os
import re
from pathlib import Path

from qgis.core import (
    QgsCoordinateReferenceSystem,
    QgsCoordinateTransform,
    QgsFeatureRequest,
    QgsGeometry,
    QgsProcessing,
    QgsProcessingException,
    QgsProcessingParameterDefinition,
    QgsProcessingParameterEnum,
    QgsProcessingParameterExtent,
    QgsProcessingParameterFeatureSource,
    QgsProcessingParameterFile,
    QgsProcessingParameterMultipleLayers,
    QgsProcessingParameterNumber,
    QgsProcessingParameterRasterDestination,
    QgsProcessingParameterRasterLayer,
    QgsProcessingParameterString,
    QgsProcessingUtils,
)

from .. import settings
from ..footprints import footprint_problem
from ..pickers import without_hillshade_twins
from ..rpc_check import rpc_problem
from ..styles import DSM, NEXT_VIEW, SIGMA, ResultGroup, StyledResult, load_on_completion
from .base import GeoRayAlgorithm, layer_path, option_value, refuse_overwrite, require_file

MAX_VIEWS = 6  # the backend refuses more; checked here so the dialog says so before running
DEVICES = [("auto", "auto (CUDA when the backend has it, else CPU)"), ("cpu", "CPU"), ("cuda", "CUDA GPU")]
DATUMS = [("ellipsoid", "WGS84 ellipsoid (the RPC frame)"), ("egm96", "EGM96 geoid (orthometric)")]
SCHEDULER_PATTERN = re.compile(r"^(local|threads|tcp://[^\s:/]+:\d+)$")
WGS84 = "EPSG:4326"


def reconstruct_args(
    views,
    out_dsm,
    out_sigma,
    reference_view=None,
    aoi_lonlat=None,
    aoi_file=None,
    resolution_m=None,
    band=None,
    device=None,
    model=None,
    vertical_datum=None,
    scheduler=None,
    out_next_view=None,
):
    """The ``georay reconstruct`` argument list.

    An option left None is not passed: the backend's default applies (this side holds no copy).

    Args:
        views: image paths (2..6), each with its RPC camera.
        out_dsm, out_sigma: GeoTIFF paths to write.
        reference_view: index into ``views`` (0 = first); None = the backend's (the first).
        aoi_lonlat: ``(min_lon, min_lat, max_lon, max_lat)`` degrees, or None.
        aoi_file: a GeoJSON polygon (EPSG:4326) instead of ``aoi_lonlat``.
        resolution_m: output cell size in metres; None = the backend's (the reference view's GSD).
        band: image band to match, 1-based; None = the backend's (the first).
        device: ``auto``, ``cpu`` or ``cuda``; None = the backend's (auto).
        model: a model file; None = the backend's embedded default.
        vertical_datum: ``ellipsoid`` or ``egm96``; None = the backend's (the ellipsoid).
        scheduler: None (in-process), ``local``, ``threads`` or ``tcp://host:port``.
        out_next_view: GeoTIFF path of the expected σ reduction with one more view; None = not written.
    """
    if len(views) < 2:
        raise ValueError("reconstruct needs at least two views")
    if aoi_lonlat is not None and aoi_file is not None:
        raise ValueError("give either an AOI extent or an AOI file, not both")
    args = ["--images", *[str(v) for v in views]]
    if reference_view is not None:
        args += ["--reference-view", str(int(reference_view))]
    if aoi_lonlat is not None:
        args += ["--aoi", ",".join(f"{float(v):.9f}" for v in aoi_lonlat)]
    if aoi_file is not None:
        args += ["--aoi-file", str(aoi_file)]
    if resolution_m is not None:
        args += ["--resolution", f"{float(resolution_m):g}"]
    if band is not None:
        args += ["--band", str(int(band))]
    if device:
        args += ["--device", device]
    if model:
        args += ["--model", str(model)]
    if vertical_datum:
        args += ["--vertical-datum", vertical_datum]
    if scheduler:
        args += ["--scheduler", scheduler]
    args += ["--out-dsm", str(out_dsm), "--out-sigma", str(out_sigma)]
    return args + (["--out-next-view", str(out_next_view)] if out_next_view else [])


def given(parameters, name):
    """True when an optional parameter was set (not None, not empty)."""
    return parameters.get(name) not in (None, "")


def resolve_model(value, models_folder):
    """A model path: as given, or a bare file name looked up in the models folder."""
    if not value:
        return None
    path = Path(value).expanduser()
    if not path.is_absolute() and not path.exists() and models_folder:
        return str(Path(models_folder) / path)
    return str(path)


def write_aoi_geojson(source, context, path):
    """Write the union of a polygon source's features (in EPSG:4326) as a GeoJSON file."""
    to_wgs84 = QgsCoordinateTransform(source.sourceCrs(), QgsCoordinateReferenceSystem(WGS84), context.transformContext())
    geometries = []
    for feature in source.getFeatures(QgsFeatureRequest().setNoAttributes()):
        geometry = QgsGeometry(feature.geometry())
        if geometry.isEmpty():
            continue
        geometry.transform(to_wgs84)
        geometries.append(geometry)
    if not geometries:
        raise QgsProcessingException("The AOI polygon layer has no polygon to use (empty, or nothing selected).")
    union = QgsGeometry.unaryUnion(geometries)
    collection = {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "properties": {}, "geometry": json.loads(union.asJson(9))}],
    }
    Path(path).write_text(json.dumps(collection))
    return path


class ReconstructAlgorithm(GeoRayAlgorithm):
    """Views with RPC cameras → DSM (metres, UTM) and σ (1-sigma height uncertainty, metres)."""

    VIEWS = "VIEWS"
    REFERENCE_VIEW = "REFERENCE_VIEW"
    AOI = "AOI"
    AOI_LAYER = "AOI_LAYER"
    RESOLUTION = "RESOLUTION"
    DEVICE = "DEVICE"
    MODEL = "MODEL"
    BAND = "BAND"
    VERTICAL_DATUM = "VERTICAL_DATUM"
    SCHEDULER = "SCHEDULER"
    OUTPUT_DSM = "OUTPUT_DSM"
    OUTPUT_SIGMA = "OUTPUT_SIGMA"
    OUTPUT_NEXT_VIEW = "OUTPUT_NEXT_VIEW"

    COMMAND = "reconstruct"
    DISPLAY = "Reconstruct"
    GROUP = "Surface models"
    GROUP_ID = "surfacemodels"
    HELP = (
        "Turns two to six satellite views with RPC camera metadata into a digital surface model "
        "(heights in metres, absolute geodetic frame, UTM grid) and a σ raster (predicted 1-sigma "
        "height uncertainty in metres) on the same grid.\n\n"
        "Views: the images as delivered, with RPC tags, .RPB, _RPC.TXT or RPC XML next to them; "
        "they must see the same ground (checked from their RPC footprints before the run). "
        "Reference view: one of the views, whose grid and footprint the DSM follows; empty = the first. "
        "Area of interest: an extent, or a polygon layer (use one, not both); empty = the reference "
        "view's footprint. Resolution: the output cell size in metres; empty = the reference view's "
        "ground sample distance. Vertical datum: empty = the WGS84 ellipsoid (the RPC frame).\n\n"
        "Advanced: the model file (empty = the embedded default; a bare file name is looked up in "
        "the GeoRay models folder), the image band to match (the same in every view; empty = 1) "
        "and a scheduler (empty = in-process; local, threads or tcp://host:port of a Dask cluster).\n\n"
        "Would another view help? (optional): a raster on the DSM grid of the expected reduction of σ, in "
        "metres, if one more view like the present ones were added: where tasking the satellite again, or "
        "adding an archive image, would help most. It needs the model's own fusion.\n\n"
        "The heights are only as absolute as the RPCs: correct the datum with Apply Control when "
        "you have ground control points."
    )

    def name(self):
        return "reconstruct"

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS' name)
        self.addParameter(QgsProcessingParameterMultipleLayers(self.VIEWS, self.tr("Views (images with RPC cameras)"), QgsProcessing.TypeRaster))
        self.addParameter(without_hillshade_twins(QgsProcessingParameterRasterLayer(  # no DSM hillshade twins listed
            self.REFERENCE_VIEW, self.tr("Reference view (empty = the first view)"), optional=True)))
        self.addParameter(QgsProcessingParameterExtent(self.AOI, self.tr("Area of interest (extent)"), optional=True))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.AOI_LAYER, self.tr("Area of interest (polygon layer)"), [QgsProcessing.TypeVectorPolygon], optional=True))
        self.addParameter(QgsProcessingParameterNumber(
            self.RESOLUTION, self.tr("Resolution (m; empty = the view's GSD)"),
            QgsProcessingParameterNumber.Double, None, True, 0.05, 100.0))
        device_default = [value for value, _ in DEVICES].index(settings.default_device())
        self.addParameter(QgsProcessingParameterEnum(
            self.DEVICE, self.tr("Device"), [label for _, label in DEVICES], defaultValue=device_default))
        model = QgsProcessingParameterFile(
            self.MODEL, self.tr("Model file (empty = embedded default)"),
            optional=True, fileFilter="Model files (*.safetensors *.pt *.pth);;All files (*)")
        model.setFlags(model.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(model)
        band = QgsProcessingParameterNumber(
            self.BAND, self.tr("Image band to match (empty = 1)"),
            QgsProcessingParameterNumber.Integer, None, True, 1)
        band.setFlags(band.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(band)
        self.addParameter(QgsProcessingParameterEnum(
            self.VERTICAL_DATUM, self.tr("Vertical datum (empty = ellipsoid)"),
            [label for _, label in DATUMS], optional=True))
        scheduler = QgsProcessingParameterString(
            self.SCHEDULER, self.tr("Scheduler (empty = in-process)"),
            optional=True)
        scheduler.setFlags(scheduler.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(scheduler)
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT_DSM, self.tr("DSM")))
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT_SIGMA, self.tr("σ (height uncertainty)")))
        self.addParameter(QgsProcessingParameterRasterDestination(
            self.OUTPUT_NEXT_VIEW, self.tr("Would another view help? (σ reduction, m)"), optional=True,
            createByDefault=False))

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS' name)
        ok, message = super().checkParameterValues(parameters, context)
        if not ok:
            return ok, message
        problem = self._problem(parameters, context)
        return (False, problem) if problem else (True, "")

    def _problem(self, parameters, context):
        views = self.parameterAsLayerList(parameters, self.VIEWS, context)
        if len(views) < 2:
            return (f"Reconstruct needs at least two views of the same area; got {len(views)}. "
                    "Add another image of the scene with its RPC camera.")
        if len(views) > MAX_VIEWS:
            return f"Reconstruct takes at most {MAX_VIEWS} views; got {len(views)}."
        reference = self._reference_index(parameters, context, views)
        if reference is None:
            names = ", ".join(f"'{layer.name()}'" for layer in views)
            return f"The reference view must be one of the views ({names}); pick it from them or leave it empty."
        for layer in views:
            problem = rpc_problem(layer_path(layer), layer.name())
            if problem:
                return problem
        problem = footprint_problem([(layer_path(layer), layer.name()) for layer in views], reference)
        if problem:
            return problem
        if given(parameters, self.AOI) and given(parameters, self.AOI_LAYER):
            return "Give the area of interest either as an extent or as a polygon layer, not both."
        scheduler = (self.parameterAsString(parameters, self.SCHEDULER, context) or "").strip()
        if scheduler and not SCHEDULER_PATTERN.match(scheduler):
            return f"Scheduler '{scheduler}' is not understood: leave it empty, or use local, threads or tcp://host:port."
        model = resolve_model(self.parameterAsFile(parameters, self.MODEL, context), settings.models_folder())
        if model and not Path(model).is_file():
            return f"Model file {model} does not exist (a bare name is looked up in the GeoRay models folder)."
        return ""

    def _reference_index(self, parameters, context, views):
        """Position of the reference view in ``views`` (0 when not given); None when it is not one of them."""
        if not given(parameters, self.REFERENCE_VIEW):
            return 0
        layer = self.parameterAsRasterLayer(parameters, self.REFERENCE_VIEW, context)
        paths = [os.path.realpath(layer_path(view)) for view in views]
        path = os.path.realpath(layer_path(layer)) if layer is not None else None
        return paths.index(path) if path in paths else None

    def _aoi(self, parameters, context):
        """``(aoi_lonlat, aoi_file)`` from the AOI parameters."""
        if given(parameters, self.AOI):
            rect = self.parameterAsExtent(parameters, self.AOI, context, QgsCoordinateReferenceSystem(WGS84))
            if not rect.isNull() and not rect.isEmpty():
                return (rect.xMinimum(), rect.yMinimum(), rect.xMaximum(), rect.yMaximum()), None
        if given(parameters, self.AOI_LAYER):
            source = self.parameterAsSource(parameters, self.AOI_LAYER, context)
            if source is not None:
                path = QgsProcessingUtils.generateTempFilename("georay_aoi.geojson")
                return None, write_aoi_geojson(source, context, path)
        return None, None

    def process(self, parameters, context, feedback):
        layers = self.parameterAsLayerList(parameters, self.VIEWS, context)
        views = [layer_path(layer) for layer in layers]
        reference = self._reference_index(parameters, context, layers)
        if reference is None:
            raise QgsProcessingException(self._problem(parameters, context))
        aoi_lonlat, aoi_file = self._aoi(parameters, context)
        out_dsm = self.parameterAsOutputLayer(parameters, self.OUTPUT_DSM, context)
        out_sigma = self.parameterAsOutputLayer(parameters, self.OUTPUT_SIGMA, context)
        out_next = self._next_view_output(parameters, context)
        model = resolve_model(self.parameterAsFile(parameters, self.MODEL, context), settings.models_folder())
        args = reconstruct_args(
            views,
            out_dsm,
            out_sigma,
            reference_view=reference if given(parameters, self.REFERENCE_VIEW) else None,
            aoi_lonlat=aoi_lonlat,
            aoi_file=aoi_file,
            resolution_m=self.parameterAsDouble(parameters, self.RESOLUTION, context)
            if given(parameters, self.RESOLUTION) else None,
            band=self.parameterAsInt(parameters, self.BAND, context) if given(parameters, self.BAND) else None,
            device=option_value(DEVICES, self.parameterAsEnum(parameters, self.DEVICE, context)),
            model=model,
            vertical_datum=option_value(DATUMS, self.parameterAsEnum(parameters, self.VERTICAL_DATUM, context))
            if given(parameters, self.VERTICAL_DATUM) else None,
            scheduler=(self.parameterAsString(parameters, self.SCHEDULER, context) or "").strip() or None,
            out_next_view=out_next,
        )
        outputs = [out_dsm, out_sigma] + ([out_next] if out_next else [])
        refuse_overwrite({"DSM output": out_dsm, "σ output": out_sigma, "σ-reduction output": out_next},
                         {"view": views, "model file": model}, with_companions=("view",))
        for directory in {os.path.dirname(path) for path in outputs}:
            if directory:
                os.makedirs(directory, exist_ok=True)
        self.run_backend(args, feedback, outputs=outputs)
        require_file(out_dsm, "DSM")
        require_file(out_sigma, "σ raster")
        group = ResultGroup("GeoRay Reconstruct")
        load_on_completion(context, out_dsm, StyledResult.create(DSM, "DSM", group, 10, with_hillshade=True), self.OUTPUT_DSM)
        load_on_completion(context, out_sigma, StyledResult.create(SIGMA, "σ height uncertainty", group, 0, visible=False), self.OUTPUT_SIGMA)
        results = {self.OUTPUT_DSM: out_dsm, self.OUTPUT_SIGMA: out_sigma}
        if out_next:
            require_file(out_next, "σ-reduction raster")
            load_on_completion(context, out_next, StyledResult.create(
                NEXT_VIEW, "Would another view help? σ reduction", group, 1, visible=False), self.OUTPUT_NEXT_VIEW)
            results[self.OUTPUT_NEXT_VIEW] = out_next
        return results

    def _next_view_output(self, parameters, context):
        """The next-view raster's path, or None when the optional output was left empty."""
        if not given(parameters, self.OUTPUT_NEXT_VIEW):
            return None
        return self.parameterAsOutputLayer(parameters, self.OUTPUT_NEXT_VIEW, context) or None
