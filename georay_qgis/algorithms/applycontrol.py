"""Apply Control (``georay:applycontrol``): fix a DSM's height datum with ground control points."""

import csv
import json
import math
from pathlib import Path

from qgis.core import (
    QgsCoordinateReferenceSystem,
    QgsCoordinateTransform,
    QgsProcessing,
    QgsProcessingException,
    QgsProcessingFeatureSource,
    QgsProcessingOutputNumber,
    QgsProcessingOutputString,
    QgsProcessingParameterDefinition,
    QgsProcessingParameterEnum,
    QgsProcessingParameterFeatureSource,
    QgsProcessingParameterField,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterRasterDestination,
    QgsProcessingParameterRasterLayer,
    QgsProcessingUtils,
)

from ..control_points import CONTROL_POINTS_LAYER_NAME, HEIGHT_FIELD, control_points_layer
from ..styles import DSM, ResultGroup, StyledResult, load_on_completion
from .base import GeoRayAlgorithm, layer_path, number_outputs, option_value, refuse_overwrite, require_file

MODES = [
    ("auto", "auto (scalar for 1–2 points, affine for 3+ well-spread points)"),
    ("scalar", "scalar (a constant height offset)"),
    ("affine", "affine (a + b·x + c·y)"),
]
FITS = [
    ("robust", "robust (blunders get zero weight; needs 3+ points for scalar, 5+ for affine)"),
    ("least-squares", "least squares (every point alike)"),
]
ROW_KEYS = ("points",)  # the per-point table of the ``georay control`` report
# Numbers of the backend's result event, given as algorithm outputs.
NUMBERS = {
    "k": "Control points used (k)",
    "rms_before_m": "RMS height difference before (m)",
    "rms_residual_m": "RMS residual after (m)",
    "loo_rms_m": "RMS leave-one-out error (m)",
    "left_out": "Points left out (off the DSM or on nodata)",
}


def control_args(dsm, gcps, height_field, mode, out_dsm, report, fit="robust"):
    """The ``georay control`` argument list."""
    return ["--dsm", str(dsm), "--gcps", str(gcps), "--height-field", str(height_field),
            "--mode", mode, "--fit", fit, "--out", str(out_dsm), "--report", str(report)]


def _plain(value):
    """A JSON-ready Python value from a QGIS attribute (NULL → None)."""
    if value is None or (hasattr(value, "isNull") and value.isNull()):
        return None
    if isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return str(value)


def write_points_geojson(source, context, path):
    """Write a point source (any CRS) as GeoJSON in EPSG:4326 with all its attributes."""
    to_wgs84 = QgsCoordinateTransform(source.sourceCrs(), QgsCoordinateReferenceSystem("EPSG:4326"), context.transformContext())
    names = source.fields().names()
    features = []
    for feature in source.getFeatures():
        geometry = feature.geometry()
        if geometry is None or geometry.isEmpty():
            continue
        geometry.transform(to_wgs84)
        point = geometry.asPoint() if not geometry.isMultipart() else geometry.asMultiPoint()[0]
        features.append({
            "type": "Feature",
            "properties": {name: _plain(feature[name]) for name in names},
            "geometry": {"type": "Point", "coordinates": [point.x(), point.y()]},
        })
    Path(path).write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return len(features)


def residual_rows(report):
    """The per-point rows (list of dicts) of a ``georay control`` report, or []."""
    candidates = [report] if isinstance(report, dict) else []
    for container in candidates + [v for v in (report or {}).values() if isinstance(v, dict)]:
        for key in ROW_KEYS:
            rows = container.get(key)
            if isinstance(rows, list) and rows and all(isinstance(r, dict) for r in rows):
                return rows
    return []


def _cell(value):
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return "" if value is None else str(value)


def residual_table(rows):
    """``(columns, rows of strings)`` for the log and the CSV output."""
    columns = []
    for row in rows:
        columns += [key for key in row if key not in columns]
    return columns, [[_cell(row.get(c)) for c in columns] for row in rows]


def format_table(columns, cells):
    """One line per point, ``id: column value, ...`` (the log uses a proportional font)."""
    return "\n".join(
        f"{row[0]}: " + ", ".join(f"{c} {v}" for c, v in zip(columns[1:], row[1:]) if v != "") for row in cells
    )


class ApplyControlAlgorithm(GeoRayAlgorithm):
    """DSM + control points with heights → DSM with its height datum (scalar or affine) corrected."""

    DSM = "DSM"
    CONTROL_POINTS = "CONTROL_POINTS"
    HEIGHT_FIELD = "HEIGHT_FIELD"
    MODE = "MODE"
    FIT = "FIT"
    OUTPUT = "OUTPUT"
    OUTPUT_RESIDUALS = "OUTPUT_RESIDUALS"
    OUTPUT_REPORT = "OUTPUT_REPORT"
    MODE_USED = "MODE_USED"

    COMMAND = "control"
    DISPLAY = "Apply Control"
    GROUP = "Surface models"
    GROUP_ID = "surfacemodels"
    HELP = (
        "Corrects the height datum of a DSM with ground control points (heights in metres, same "
        "vertical datum as the DSM). One or two points fix a constant offset; three or more "
        "well-spread points fix an affine height field a + b·x + c·y. Collinear or coincident "
        "points cannot fix a plane and are refused; points off the DSM or on nodata are reported "
        "and left out. The fit is robust by default (advanced parameter Fit): a point far from what "
        "the others say — on a DSM spike, or with a mistyped height — gets zero weight and is marked "
        "rejected (needs 3+ points for a constant, 5+ for a plane).\n\nControl points: by default the 'GeoRay control points' layer that the "
        "GeoRay control-point tool fills. The residual of each point (and its leave-one-out "
        "error) goes to the log and to the residual table."
    )

    def name(self):
        return "applycontrol"

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS' name)
        self.addParameter(QgsProcessingParameterRasterLayer(self.DSM, self.tr("DSM")))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.CONTROL_POINTS, self.tr(f"Control points (empty = the '{CONTROL_POINTS_LAYER_NAME}' layer)"),
            [QgsProcessing.TypeVectorPoint], defaultValue=CONTROL_POINTS_LAYER_NAME, optional=True))
        self.addParameter(QgsProcessingParameterField(
            self.HEIGHT_FIELD, self.tr(f"Height field (m; empty = {HEIGHT_FIELD})"), HEIGHT_FIELD, self.CONTROL_POINTS,
            QgsProcessingParameterField.Numeric, optional=True))
        self.addParameter(QgsProcessingParameterEnum(self.MODE, self.tr("Correction"), [label for _, label in MODES], defaultValue=0))
        fit = QgsProcessingParameterEnum(self.FIT, self.tr("Fit"), [label for _, label in FITS], defaultValue=0)
        fit.setFlags(fit.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(fit)
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT, self.tr("Corrected DSM")))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_RESIDUALS, self.tr("Residuals per control point"), "CSV files (*.csv)"))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_REPORT, self.tr("Correction report (JSON)"), "JSON files (*.json)"))
        self.addOutput(QgsProcessingOutputString(self.MODE_USED, self.tr("Correction applied")))
        for key, label in NUMBERS.items():
            self.addOutput(QgsProcessingOutputNumber(key.upper(), self.tr(label)))

    def process(self, parameters, context, feedback):
        dsm_layer = self.parameterAsRasterLayer(parameters, self.DSM, context)
        source = self.parameterAsSource(parameters, self.CONTROL_POINTS, context)
        if source is None and context.project() is not None:
            layer = control_points_layer(context.project(), create=False)
            source = QgsProcessingFeatureSource(layer, context) if layer is not None else None
        if source is None:
            raise QgsProcessingException(
                f"No control-point layer: pick one, or add points with the GeoRay control-point tool "
                f"(they go into the '{CONTROL_POINTS_LAYER_NAME}' layer).")
        height_field = self.parameterAsString(parameters, self.HEIGHT_FIELD, context) or HEIGHT_FIELD
        mode = option_value(MODES, self.parameterAsEnum(parameters, self.MODE, context))
        out_dsm = self.parameterAsOutputLayer(parameters, self.OUTPUT, context)
        out_csv = self.parameterAsFileOutput(parameters, self.OUTPUT_RESIDUALS, context)
        out_report = self.parameterAsFileOutput(parameters, self.OUTPUT_REPORT, context)
        points_layer = self.parameterAsVectorLayer(parameters, self.CONTROL_POINTS, context)
        refuse_overwrite({"corrected DSM": out_dsm, "residuals table": out_csv, "correction report": out_report},
                         {"DSM": layer_path(dsm_layer), "control points": layer_path(points_layer) if points_layer else None},
                         with_companions=("DSM",))
        gcps = QgsProcessingUtils.generateTempFilename("georay_gcps.geojson")
        count = write_points_geojson(source, context, gcps)
        feedback.pushInfo(f"{count} control points, heights from field '{height_field}', mode {mode}.")
        fit = option_value(FITS, self.parameterAsEnum(parameters, self.FIT, context))
        args = control_args(layer_path(dsm_layer), gcps, height_field, mode, out_dsm, out_report, fit)
        try:
            outputs = self.run_backend(args, feedback, outputs=[out_dsm, out_report])
        except QgsProcessingException as exc:  # name the layer, not the temporary export
            raise QgsProcessingException(str(exc).replace(gcps, f"'{source.sourceName()}'")) from None
        require_file(out_dsm, "corrected DSM")
        report = json.loads(Path(out_report).read_text()) if Path(out_report).is_file() else dict(outputs)
        columns, cells = residual_table(residual_rows(report) or residual_rows(outputs))
        if columns:
            feedback.pushInfo("Residuals per control point (m):\n" + format_table(columns, cells))
        else:
            feedback.pushWarning("The backend's report has no per-point residual table.")
        with open(out_csv, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(columns)
            writer.writerows(cells)
        group = ResultGroup("GeoRay Apply Control")
        load_on_completion(context, out_dsm, StyledResult.create(DSM, "DSM corrected", group, 10, with_hillshade=True), self.OUTPUT)
        if columns:
            load_on_completion(context, out_csv, StyledResult.create(None, "Control residuals", group, 0))
        results = {self.OUTPUT: out_dsm, self.OUTPUT_RESIDUALS: out_csv, self.OUTPUT_REPORT: out_report}
        results[self.MODE_USED] = str(outputs.get("mode", ""))
        return {**results, **number_outputs(outputs, NUMBERS)}
