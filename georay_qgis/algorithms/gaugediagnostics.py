"""Gauge Diagnostics (``georay:gaugediagnostics``): how far a pointing-bias update absorbs datum changes."""

import json
from pathlib import Path

from qgis.core import (
    QgsProcessing,
    QgsProcessingOutputNumber,
    QgsProcessingOutputString,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterMultipleLayers,
    QgsProcessingParameterNumber,
)

from ..rpc_check import rpc_problem
from .base import GeoRayAlgorithm, layer_path, number_outputs, refuse_overwrite, require_file

# The backend's result numbers (georay gauge), given as algorithm outputs.
NUMBERS = {
    "constant_residual_max_px": "Constant datum shift: largest residual (px)",
    "plane_residual_max_px": "Planar datum change: largest residual (px)",
    "plane_residual_max_m": "Planar datum change: largest residual (m)",
    "bump_residual_min_px": "Change outside the gauge (bump): smallest residual (px)",
    "constant_bump_ratio": "Bump / constant residual ratio",
    "plane_bump_ratio": "Bump / planar residual ratio",
    "displacement_max_px": "Largest injected displacement (px)",
}


def gauge_args(views, out_json, height_m=None):
    """The ``georay gauge`` argument list."""
    args = ["--images", *[str(v) for v in views]]
    if height_m is not None:
        args += ["--height", f"{float(height_m):g}"]
    return args + ["--out-json", str(out_json)]


class GaugeDiagnosticsAlgorithm(GeoRayAlgorithm):
    """Per view: residual of the admissible bias update for constant and planar datum changes."""

    VIEWS = "VIEWS"
    HEIGHT = "HEIGHT"
    OUTPUT_JSON = "OUTPUT_JSON"
    ANSWER = "ANSWER"
    SUMMARY = "SUMMARY"

    COMMAND = "gauge"
    DISPLAY = "Gauge Diagnostics"
    GROUP = "Evaluation"
    GROUP_ID = "evaluation"
    HELP = (
        "Answers how many ground control points these views need: typically 1 control point fixes "
        "their height datum, and 3 well-spread points also fix its tilt; the images cannot.\n\n"
        "How: it measures, for each view's RPC camera, how completely an image-space pointing-bias update "
        "(constant + linear terms) absorbs a change of the height datum: a constant shift and a "
        "plane (the gauge, span{1, x, y}) should leave residuals orders of magnitude below a "
        "smooth bump outside it. In plain words: the gauge tells how many control points are "
        "needed — one fixes a constant datum, three well-spread fix a plane — and that more "
        "points cannot be replaced by the images themselves.\n\n"
        "Height: ground height in metres above the ellipsoid (empty = each RPC's height offset)."
    )

    def name(self):
        return "gaugediagnostics"

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS' name)
        self.addParameter(QgsProcessingParameterMultipleLayers(self.VIEWS, self.tr("Views (images with RPC cameras)"), QgsProcessing.TypeRaster))
        self.addParameter(QgsProcessingParameterNumber(
            self.HEIGHT, self.tr("Ground height (m; empty = RPC height offset)"),
            QgsProcessingParameterNumber.Double, None, True))
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT_JSON, self.tr("Gauge report (JSON)"), "JSON files (*.json)"))
        self.addOutput(QgsProcessingOutputString(self.ANSWER, self.tr("Answer: control points needed")))
        self.addOutput(QgsProcessingOutputString(self.SUMMARY, self.tr("Summary (the answer, then the numbers)")))
        for key, label in NUMBERS.items():
            self.addOutput(QgsProcessingOutputNumber(key.upper(), self.tr(label)))

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS' name)
        ok, message = super().checkParameterValues(parameters, context)
        if not ok:
            return ok, message
        views = self.parameterAsLayerList(parameters, self.VIEWS, context)
        if not views:
            return False, "Give at least one view with an RPC camera."
        for layer in views:
            problem = rpc_problem(layer_path(layer), layer.name())
            if problem:
                return False, problem
        return True, ""

    def process(self, parameters, context, feedback):
        views = [layer_path(layer) for layer in self.parameterAsLayerList(parameters, self.VIEWS, context)]
        height = parameters.get(self.HEIGHT)
        out_json = self.parameterAsFileOutput(parameters, self.OUTPUT_JSON, context)
        refuse_overwrite({"gauge report": out_json}, {"view": views}, with_companions=("view",))
        args = gauge_args(views, out_json, None if height in (None, "") else self.parameterAsDouble(parameters, self.HEIGHT, context))
        outputs = self.run_backend(args, feedback, outputs=[out_json])
        require_file(out_json, "gauge report")
        report = json.loads(Path(out_json).read_text())
        summary = str(outputs.get("summary") or report.get("summary") or "")
        answer = str(outputs.get("answer") or report.get("answer") or "")
        results = {self.OUTPUT_JSON: out_json, self.ANSWER: answer, self.SUMMARY: summary}
        numbers = number_outputs({**report, **outputs}, NUMBERS)
        if answer:
            feedback.pushInfo(f"Answer: {answer}")  # first; the numbers after
        feedback.pushInfo("The numbers behind it:")
        for key, label in NUMBERS.items():
            if key.upper() in numbers:
                feedback.pushInfo(f"{label}: {numbers[key.upper()]:.3g}")
        return {**results, **numbers}
