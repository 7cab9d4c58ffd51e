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
    QgsProject,
)

from ..control_points import CONTROL_POINTS_LAYER_NAME, HEIGHT_FIELD, control_points_layer
from ..dsm_inputs import dsm_input, latest_dsm_id
from ..pickers import without_hillshade_twins
from ..styles import DSM, ResultGroup, StyledResult, load_on_completion
from .base import GeoRayAlgorithm, layer_path, number_outputs, option_value, refuse_overwrite, require_file

MODES = [
    ("auto", "auto (scalar for 1–2 points, affine for 3+)"),
    ("scalar", "scalar (a constant height offset)"),
    ("affine", "affine (a + b·x + c·y)"),
]
FITS = [
    ("robust", "robust (blunders get zero weight)"),
    ("least-squares", "least squares (every point alike)"),
]
DEFAULT_HEIGHT_FIELD = HEIGHT_FIELD  # the algorithm class has its own HEIGHT_FIELD (a parameter key)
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


LOO_NONE = "none (nothing left to check with)"


def fit_lines(report):
    """``(info lines, warning lines)`` that say plainly which fit was used and what could be checked.

    Reads the report's ``fit``, ``fit_requested``, ``fit_reason`` and ``loo_note`` (georay control).
    """
    fit, requested = report.get("fit"), report.get("fit_requested")
    info, warnings = [], []
    if fit:
        line = f"Fit used: {report.get('fit_reason') or fit}."
        if requested and requested != fit:
            line += f" You asked for the {requested} fit; it is not what was applied."
            warnings.append(line)
        else:
            info.append(line)
    if report.get("loo_note"):
        shape = "plane" if report.get("mode") == "affine" else "constant"
        need = "5+" if shape == "plane" else "3+"
        warnings.append(
            f"Nothing is left to check the {shape} with: the points fit it exactly, so the leave-one-out "
            f"column says '{LOO_NONE}' ({report['loo_note']}). The robust fit, which finds blunders, needs "
            f"{need} points for a {shape}.")
    return info, warnings


def mark_unchecked(rows, report):
    """The rows with an explicit leave-one-out text where the report says none could be computed."""
    if not report.get("loo_note"):
        return rows
    return [{**row, "loo_m": LOO_NONE} if row.get("loo_m") is None else row for row in rows]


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
    FIT_USED = "FIT_USED"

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
        "GeoRay control-point tool fills (empty = that layer). Height field: empty = "
        f"{DEFAULT_HEIGHT_FIELD}. Inputs: the DSM defaults to the project's newest GeoRay DSM; a σ or error "
        "raster given as the DSM is refused. The residual of each point (and its leave-one-out "
        "error) goes to the log and to the residual table; with only the points a fit needs (three for "
        "a plane) nothing is left to check it with, and the log and the table say so, with the fit used."
    )

    def name(self):
        return "applycontrol"

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS' name)
        # The newest uncorrected GeoRay DSM of the project, not its first raster (which may be a σ).
        # Its picker leaves out the DSMs' hidden hillshade twins (georay_qgis.pickers).
        self.addParameter(without_hillshade_twins(QgsProcessingParameterRasterLayer(
            self.DSM, self.tr("DSM"), defaultValue=latest_dsm_id(QgsProject.instance(), uncorrected=True))))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.CONTROL_POINTS, self.tr("Control points"), [QgsProcessing.TypeVectorPoint], optional=True,
            defaultValue=CONTROL_POINTS_LAYER_NAME if control_points_layer(QgsProject.instance(), create=False) else None))
        self.addParameter(QgsProcessingParameterField(
            self.HEIGHT_FIELD, self.tr("Height field (m)"), HEIGHT_FIELD, self.CONTROL_POINTS,
            QgsProcessingParameterField.Numeric, optional=True))
        self.addParameter(QgsProcessingParameterEnum(self.MODE, self.tr("Correction"), [label for _, label in MODES], defaultValue=0))
        fit = QgsProcessingParameterEnum(self.FIT, self.tr("Fit"), [label for _, label in FITS], defaultValue=0)
        fit.setFlags(fit.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(fit)
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT, self.tr("Corrected DSM")))
        # Secondary outputs: optional, a temporary file when not given (qgis_process needs only OUTPUT).
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_RESIDUALS, self.tr("Residuals per control point"), "CSV files (*.csv)",
            optional=True, createByDefault=True))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT_REPORT, self.tr("Correction report (JSON)"), "JSON files (*.json)",
            optional=True, createByDefault=True))
        self.addOutput(QgsProcessingOutputString(self.MODE_USED, self.tr("Correction applied")))
        self.addOutput(QgsProcessingOutputString(self.FIT_USED, self.tr("Fit applied")))
        for key, label in NUMBERS.items():
            self.addOutput(QgsProcessingOutputNumber(key.upper(), self.tr(label)))

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS' name)
        ok, message = super().checkParameterValues(parameters, context)
        if not ok:
            return ok, message
        try:  # a σ or error raster given as the DSM is refused before the run
            dsm_input(self.parameterAsRasterLayer(parameters, self.DSM, context), context.project())
        except QgsProcessingException as exc:
            return False, str(exc)
        return True, ""

    def process(self, parameters, context, feedback):
        dsm_layer = dsm_input(self.parameterAsRasterLayer(parameters, self.DSM, context), context.project())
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
        out_csv = (self.parameterAsFileOutput(parameters, self.OUTPUT_RESIDUALS, context)
                   or QgsProcessingUtils.generateTempFilename("georay_residuals.csv"))
        out_report = (self.parameterAsFileOutput(parameters, self.OUTPUT_REPORT, context)
                      or QgsProcessingUtils.generateTempFilename("georay_control_report.json"))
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
        info, warnings = fit_lines(report)
        for line in info:
            feedback.pushInfo(line)
        for line in warnings:
            feedback.pushWarning(line)
        columns, cells = residual_table(mark_unchecked(residual_rows(report) or residual_rows(outputs), report))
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
        results[self.FIT_USED] = str(report.get("fit") or outputs.get("fit") or "")
        return {**results, **number_outputs(outputs, NUMBERS)}
