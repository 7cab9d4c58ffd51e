"""Score Against Reference (``georay:scoreagainstreference``): SatGauge metrics of a DSM."""

import json
from pathlib import Path

from qgis.core import (
    QgsProcessingException,
    QgsProcessingOutputNumber,
    QgsProcessingParameterBoolean,
    QgsProcessingParameterCrs,
    QgsProcessingParameterDefinition,
    QgsProcessingParameterEnum,
    QgsProcessingParameterFile,
    QgsProcessingParameterFileDestination,
    QgsProcessingParameterNumber,
    QgsProcessingParameterRasterDestination,
    QgsProcessingParameterRasterLayer,
    QgsProject,
)

from ..dsm_inputs import dsm_input, latest_dsm_id, sigma_input
from ..pickers import without_hillshade_twins
from ..score_lines import HEADLINE, field_lines, headline_lines
from ..styles import ERROR, ResultGroup, StyledResult, load_on_completion
from .base import GeoRayAlgorithm, layer_path, number_outputs, option_value, refuse_overwrite, require_file

try:  # QGIS ≥ 3.22 has the parameter type; the build may still lack a point-cloud provider
    from qgis.core import QgsProcessingParameterPointCloudLayer
except ImportError:  # pragma: no cover - older or trimmed builds
    QgsProcessingParameterPointCloudLayer = None

REFERENCE_DATUMS = [("", "as recorded in the reference (else ellipsoid)"),
                    ("ellipsoid", "WGS84 ellipsoid"), ("egm96", "EGM96 geoid")]
DSM_DATUMS = [("", "as recorded in the DSM (else ellipsoid)"), ("ellipsoid", "WGS84 ellipsoid"), ("egm96", "EGM96 geoid")]
# The codes of a land-cover class raster (georay.evaluation.land_cover.CONVENTIONS).
CLASS_CONVENTIONS = [("", "as recorded in the raster (else DFC2019)"), ("dfc2019", "DFC2019 (*_CLS.tif LAS codes)"),
                     ("georay-synth", "GeoRay synthetic labels (truth_classes.tif)")]

def output_name(key):
    """Algorithm output name of a headline key: ``pag_c_2.5_pct`` → ``PAG_C_2_5_PCT``."""
    return key.upper().replace(".", "_")
POINT_CLOUD_SUFFIXES = (".las", ".laz")


def classes_problem(classes, classes_convention=None, mask_water=False):
    """Why the land-cover options cannot run (the water mask or a convention without a class raster), or None."""
    if mask_water and not classes:
        return ("Leave water out (Sat-NeRF protocol) needs a land-cover class raster: it says which cells are water "
                "(class 9 in DFC2019's *_CLS.tif). Give one under 'Land-cover classes (raster layer)', or untick the option.")
    if classes_convention and not classes:
        return (f"The class codes {classes_convention!r} are those of a land-cover class raster, and none is given: "
                "give one under 'Land-cover classes (raster layer)', or leave the codes as recorded in the raster.")
    return None


def score_args(dsm, reference, out_json, out_html, out_error, sigma=None, reference_crs=None,
               reference_datum=None, dsm_datum=None, k=None, classes=None, classes_convention=None, mask_water=False):
    """The ``georay score`` argument list (``k`` None: the backend reads it from the DSM's tags).

    ``classes``: a land-cover class raster (metrics per cover group), ``classes_convention`` its
    codes (None: as its tag says), ``mask_water`` leaves its water cells out of every metric. A
    convention or the water mask without a class raster raises a QgsProcessingException.
    """
    problem = classes_problem(classes, classes_convention, mask_water)
    if problem:
        raise QgsProcessingException(problem)
    args = ["--dsm", str(dsm)]
    if sigma:
        args += ["--sigma", str(sigma)]
    args += ["--reference", str(reference)]
    if reference_crs:
        args += ["--reference-crs", reference_crs]
    if reference_datum:
        args += ["--reference-datum", reference_datum]
    if dsm_datum:
        args += ["--dsm-datum", dsm_datum]
    if k is not None:
        args += ["--k", str(int(k))]
    if classes:
        args += ["--classes", str(classes)]
    if classes_convention:
        args += ["--classes-convention", classes_convention]
    if mask_water:
        args.append("--mask-water")
    return args + ["--out-json", str(out_json), "--out-html", str(out_html), "--out-error", str(out_error)]


class ScoreAgainstReferenceAlgorithm(GeoRayAlgorithm):
    """DSM (+ σ) against a raster DSM or a LAS/LAZ lidar reference: HTML report, JSON, error raster."""

    DSM = "DSM"
    SIGMA = "SIGMA"
    REFERENCE = "REFERENCE"
    REFERENCE_POINTS = "REFERENCE_POINTS"
    REFERENCE_FILE = "REFERENCE_FILE"
    REFERENCE_CRS = "REFERENCE_CRS"
    REFERENCE_DATUM = "REFERENCE_DATUM"
    DSM_DATUM = "DSM_DATUM"
    CONTROL_K = "CONTROL_K"
    CLASSES = "CLASSES"
    CLASSES_CONVENTION = "CLASSES_CONVENTION"
    MASK_WATER = "MASK_WATER"
    OUTPUT_HTML = "OUTPUT_HTML"
    OUTPUT_JSON = "OUTPUT_JSON"
    OUTPUT_ERROR = "OUTPUT_ERROR"

    COMMAND = "score"
    DISPLAY = "Score Against Reference"
    GROUP = "Evaluation"
    GROUP_ID = "evaluation"
    HELP = (
        "Scores a DSM (and optionally its σ raster) against a reference in the absolute frame, "
        "with the SatGauge metrics: Abs. MAE, Aln. MAE after a bounded 3-DoF alignment (and "
        "whether it was accepted), PAG^c at 2.5 and 7.5 m, coverage, relief fidelity, error on "
        "height discontinuities and, with σ, Gaussian NLL, interval coverage at 68.3 / 95 % and "
        "AUSE.\n\nReference: one of a raster DSM layer, a point cloud layer or a LAS/LAZ file "
        "(gridded onto the DSM grid, highest return per cell). Vertical datums as recorded: the VERTICAL_DATUM "
        "tag or a compound CRS, else the WGS84 ellipsoid. "
        "DSM: defaults to the project's newest GeoRay DSM; a σ or error raster given as the DSM is "
        "refused. Reference CRS: only for a lidar "
        "file without a CRS in its header. Control budget k (how many control points corrected "
        "the DSM) is read from the DSM itself: Apply Control records it; the advanced parameter "
        "overrides it.\n\nThe field's figures (bias, RMSE, NMAD, LE90, completeness / correctness at "
        "0.5 / 1 / 3 m, absolute and aligned) come per terrain-slope bin and, with a land-cover class "
        "raster (advanced; DFC2019 *_CLS.tif codes or GeoRay synthetic labels, any grid or CRS), per "
        "land-cover class; 'Leave water out' drops the water cells from every metric (the Sat-NeRF "
        "protocol) and needs the class raster. The log gives them in words after the run."
        "\n\nThe HTML report opens in the results "
        "viewer; the error raster (DSM − reference, metres) loads with a diverging ramp centred on 0."
    )

    def name(self):
        return "scoreagainstreference"

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS' name)
        # The newest GeoRay DSM of the project (a corrected one once Apply Control ran), not its first raster.
        # The dialog's raster pickers leave out the DSMs' hidden hillshade twins (georay_qgis.pickers).
        self.addParameter(without_hillshade_twins(QgsProcessingParameterRasterLayer(
            self.DSM, self.tr("DSM"), defaultValue=latest_dsm_id(QgsProject.instance()))))
        self.addParameter(without_hillshade_twins(QgsProcessingParameterRasterLayer(self.SIGMA, self.tr("σ raster"), optional=True)))
        self.addParameter(without_hillshade_twins(QgsProcessingParameterRasterLayer(
            self.REFERENCE, self.tr("Reference DSM (raster layer)"), optional=True)))
        if QgsProcessingParameterPointCloudLayer is not None:
            self.addParameter(QgsProcessingParameterPointCloudLayer(
                self.REFERENCE_POINTS, self.tr("Reference point cloud (layer)"), optional=True))
        self.addParameter(QgsProcessingParameterFile(
            self.REFERENCE_FILE, self.tr("Reference point cloud (LAS/LAZ file)"), optional=True,
            fileFilter="LAS/LAZ point clouds (*.las *.laz *.LAS *.LAZ)"))
        crs = QgsProcessingParameterCrs(self.REFERENCE_CRS, self.tr("Reference CRS (lidar file without one)"), optional=True)
        crs.setFlags(crs.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(crs)
        self.addParameter(QgsProcessingParameterEnum(
            self.REFERENCE_DATUM, self.tr("Reference vertical datum"), [label for _, label in REFERENCE_DATUMS], defaultValue=0))
        self.addParameter(QgsProcessingParameterEnum(
            self.DSM_DATUM, self.tr("DSM vertical datum"), [label for _, label in DSM_DATUMS], defaultValue=0))
        control_k = QgsProcessingParameterNumber(  # an override: the DSM's tags say how many points corrected it
            self.CONTROL_K, self.tr("Control budget k (empty = read from the DSM)"),
            QgsProcessingParameterNumber.Integer, None, True, 0)
        control_k.setFlags(control_k.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(control_k)
        classes = without_hillshade_twins(QgsProcessingParameterRasterLayer(
            self.CLASSES, self.tr("Land-cover classes (raster layer)"), optional=True))
        convention = QgsProcessingParameterEnum(
            self.CLASSES_CONVENTION, self.tr("Land-cover class codes"), [label for _, label in CLASS_CONVENTIONS], defaultValue=0)
        mask_water = QgsProcessingParameterBoolean(
            self.MASK_WATER, self.tr("Leave water out (Sat-NeRF protocol; needs the class raster)"), defaultValue=False)
        for parameter in (classes, convention, mask_water):
            parameter.setFlags(parameter.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
            self.addParameter(parameter)
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT_HTML, self.tr("Report"), "HTML files (*.html)"))
        self.addParameter(QgsProcessingParameterFileDestination(self.OUTPUT_JSON, self.tr("Metrics (JSON)"), "JSON files (*.json)"))
        self.addParameter(QgsProcessingParameterRasterDestination(self.OUTPUT_ERROR, self.tr("Error (DSM − reference)")))
        for key, label in HEADLINE.items():
            self.addOutput(QgsProcessingOutputNumber(output_name(key), self.tr(label)))

    def _references(self, parameters, context):
        """Every reference the user gave, as ``(label, path)``."""
        found = []
        raster = dsm_input(self.parameterAsRasterLayer(parameters, self.REFERENCE, context), context.project(), "Reference DSM")
        if raster is not None:
            found.append(("raster layer", layer_path(raster)))
        if QgsProcessingParameterPointCloudLayer is not None and parameters.get(self.REFERENCE_POINTS) not in (None, ""):
            cloud = self.parameterAsPointCloudLayer(parameters, self.REFERENCE_POINTS, context)
            if cloud is not None:
                found.append(("point cloud layer", layer_path(cloud)))
        path = self.parameterAsFile(parameters, self.REFERENCE_FILE, context)
        if path:
            found.append(("LAS/LAZ file", path))
        return found

    def checkParameterValues(self, parameters, context):  # noqa: N802 (QGIS' name)
        ok, message = super().checkParameterValues(parameters, context)
        if not ok:
            return ok, message
        try:  # a σ or error raster given as the DSM (or heights as σ) is refused before the run
            dsm_input(self.parameterAsRasterLayer(parameters, self.DSM, context), context.project())
            sigma_input(self.parameterAsRasterLayer(parameters, self.SIGMA, context), context.project())
            references = self._references(parameters, context)
        except QgsProcessingException as exc:
            return False, str(exc)
        if len(references) != 1:
            given = ", ".join(label for label, _ in references) or "none"
            return False, ("Give exactly one reference: a raster DSM layer, a point cloud layer or a "
                           f"LAS/LAZ file (given: {given}).")
        label, path = references[0]
        if label != "raster layer" and Path(path).suffix.lower() not in POINT_CLOUD_SUFFIXES:
            return False, f"The reference point cloud must be a LAS or LAZ file; {path} is not."
        if label == "LAS/LAZ file" and not Path(path).is_file():
            return False, f"The reference file {path} does not exist."
        problem = classes_problem(*self._classes(parameters, context))  # the water mask without a class raster
        if problem:
            return False, problem
        return True, ""

    def _classes(self, parameters, context):
        """``(classes path or None, convention or None, mask_water)`` as the user gave them."""
        layer = self.parameterAsRasterLayer(parameters, self.CLASSES, context)
        classes = layer_path(layer) if layer is not None else None
        convention = option_value(CLASS_CONVENTIONS, self.parameterAsEnum(parameters, self.CLASSES_CONVENTION, context)) or None
        mask_water = self.parameterAsBoolean(parameters, self.MASK_WATER, context)
        return classes, convention, mask_water

    def process(self, parameters, context, feedback):
        dsm = layer_path(dsm_input(self.parameterAsRasterLayer(parameters, self.DSM, context), context.project()))
        sigma_layer = sigma_input(self.parameterAsRasterLayer(parameters, self.SIGMA, context), context.project())
        references = self._references(parameters, context)
        if len(references) != 1:
            raise QgsProcessingException("Give exactly one reference: a raster DSM layer, a point cloud layer or a LAS/LAZ file.")
        crs = self.parameterAsCrs(parameters, self.REFERENCE_CRS, context)
        out_html = self.parameterAsFileOutput(parameters, self.OUTPUT_HTML, context)
        out_json = self.parameterAsFileOutput(parameters, self.OUTPUT_JSON, context)
        out_error = self.parameterAsOutputLayer(parameters, self.OUTPUT_ERROR, context)
        sigma = layer_path(sigma_layer) if sigma_layer is not None else None
        classes, convention, mask_water = self._classes(parameters, context)
        refuse_overwrite({"metrics JSON": out_json, "report": out_html, "error raster": out_error},
                         {"DSM": dsm, "σ raster": sigma, "reference": references[0][1], "land-cover classes": classes},
                         with_companions=("DSM", "σ raster", "reference", "land-cover classes"))
        args = score_args(
            dsm, references[0][1], out_json, out_html, out_error,
            sigma=sigma,
            reference_crs=crs.authid() if crs.isValid() else None,
            reference_datum=option_value(REFERENCE_DATUMS, self.parameterAsEnum(parameters, self.REFERENCE_DATUM, context)) or None,
            dsm_datum=option_value(DSM_DATUMS, self.parameterAsEnum(parameters, self.DSM_DATUM, context)) or None,
            k=self.parameterAsInt(parameters, self.CONTROL_K, context) if parameters.get(self.CONTROL_K) not in (None, "") else None,
            classes=classes, classes_convention=convention, mask_water=mask_water,
        )
        self.run_backend(args, feedback, outputs=[out_json, out_html, out_error])
        for path, what in ((out_json, "metrics JSON"), (out_html, "HTML report"), (out_error, "error raster")):
            require_file(path, what)
        metrics = json.loads(Path(out_json).read_text())
        headline = metrics.get("headline") if isinstance(metrics, dict) else None
        feedback.pushInfo("Metrics:\n" + "\n".join(headline_lines(headline or metrics)))
        field = field_lines(metrics)
        if field:
            feedback.pushInfo("Field figures:\n" + "\n".join(field))
        group = ResultGroup("GeoRay Score")
        load_on_completion(context, out_error, StyledResult.create(ERROR, "Error DSM − reference", group, 0), self.OUTPUT_ERROR)
        results = {self.OUTPUT_HTML: out_html, self.OUTPUT_JSON: out_json, self.OUTPUT_ERROR: out_error}
        return {**results, **number_outputs(headline, HEADLINE, output_name)}
