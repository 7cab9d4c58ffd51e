"""Generate Synthetic Scene (``georay:generatesyntheticscene``): views with RPCs and their truth DSM."""

import json
from pathlib import Path

from qgis.core import (
    QgsProcessingException,
    QgsProcessingOutputFile,
    QgsProcessingOutputMultipleLayers,
    QgsProcessingOutputRasterLayer,
    QgsProcessingParameterDefinition,
    QgsProcessingParameterEnum,
    QgsProcessingParameterFolderDestination,
    QgsProcessingParameterNumber,
)

from ..styles import DSM, ResultGroup, StyledResult, load_on_completion
from .base import GeoRayAlgorithm, require_file

TIERS = [("L1", "L1 — in-domain style"), ("L2", "L2 — new region style, weaker convergence"),
         ("L3", "L3 — other GSD, city style, strongly oblique views")]
TRUTH_NAME = "truth_dsm.tif"
SCENE_NAME = "scene.json"


def synth_args(tier, seed, out_dir, size_px=None, views=3):
    """The ``georay synth`` argument list."""
    args = ["--tier", tier, "--seed", str(int(seed))]
    if size_px:
        args += ["--size", str(int(size_px))]
    return args + ["--views", str(int(views)), "--out", str(out_dir)]


def scene_views(out_dir, count):
    """The view images of a scene folder, in view order."""
    return [str(Path(out_dir) / f"view_{i}.tif") for i in range(count)]


class GenerateSyntheticSceneAlgorithm(GeoRayAlgorithm):
    """A synthetic SatGauge tile: N views with RPC cameras, the truth DSM and the scene description."""

    TIER = "TIER"
    SEED = "SEED"
    SIZE = "SIZE"
    VIEW_COUNT = "VIEW_COUNT"
    OUTPUT_FOLDER = "OUTPUT_FOLDER"
    OUTPUT_VIEWS = "OUTPUT_VIEWS"
    OUTPUT_TRUTH_DSM = "OUTPUT_TRUTH_DSM"
    OUTPUT_SCENE = "OUTPUT_SCENE"

    COMMAND = "synth"
    DISPLAY = "Generate Synthetic Scene"
    GROUP = "Data"
    GROUP_ID = "data"
    HELP = (
        "Makes a synthetic tile the way a vendor would: a surface (terrain, buildings, trees), "
        "views rendered by a rigorous pushbroom sensor with RPC cameras fitted to it, and the "
        "truth DSM on a UTM grid. Try the whole flow with no data of your own: Reconstruct the "
        "views, then Score Against Reference with the truth DSM.\n\n"
        "Seeds below 9000 are the training range; use 9000 and above for held-out scenes."
    )

    def name(self):
        return "generatesyntheticscene"

    def initAlgorithm(self, config=None):  # noqa: N802 (QGIS' name)
        self.addParameter(QgsProcessingParameterEnum(self.TIER, self.tr("Tier"), [label for _, label in TIERS], defaultValue=0))
        self.addParameter(QgsProcessingParameterNumber(
            self.SEED, self.tr("Seed"), QgsProcessingParameterNumber.Integer, 9000, False, 0))
        size = QgsProcessingParameterNumber(
            self.SIZE, self.tr("View size (px; empty = the tier's default)"), QgsProcessingParameterNumber.Integer, None, True, 32, 8192)
        size.setFlags(size.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
        self.addParameter(size)
        self.addParameter(QgsProcessingParameterNumber(
            self.VIEW_COUNT, self.tr("Number of views"), QgsProcessingParameterNumber.Integer, 3, False, 2, 6))
        self.addParameter(QgsProcessingParameterFolderDestination(self.OUTPUT_FOLDER, self.tr("Scene folder")))
        self.addOutput(QgsProcessingOutputMultipleLayers(self.OUTPUT_VIEWS, self.tr("Views")))
        self.addOutput(QgsProcessingOutputRasterLayer(self.OUTPUT_TRUTH_DSM, self.tr("Truth DSM")))
        self.addOutput(QgsProcessingOutputFile(self.OUTPUT_SCENE, self.tr("Scene description (JSON)")))

    def process(self, parameters, context, feedback):
        tier = TIERS[self.parameterAsEnum(parameters, self.TIER, context)][0]
        seed = self.parameterAsInt(parameters, self.SEED, context)
        count = self.parameterAsInt(parameters, self.VIEW_COUNT, context)
        size = parameters.get(self.SIZE)
        size = None if size in (None, "") else self.parameterAsInt(parameters, self.SIZE, context)
        out_dir = self.parameterAsString(parameters, self.OUTPUT_FOLDER, context)
        if Path(out_dir).exists() and not Path(out_dir).is_dir():
            raise QgsProcessingException(f"Scene folder {out_dir} is a file, not a folder: give a new or empty folder.")
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        views = scene_views(out_dir, count)
        truth = str(Path(out_dir) / TRUTH_NAME)
        scene = str(Path(out_dir) / SCENE_NAME)
        self.run_backend(synth_args(tier, seed, out_dir, size, count), feedback, outputs=[*views, truth, scene])
        for path in views:
            require_file(path, "view image")
        require_file(truth, "truth DSM")
        require_file(scene, "scene description")
        feedback.pushInfo(f"Scene {tier} seed {seed}: {count} views in {out_dir}")
        description = json.loads(Path(scene).read_text())
        if isinstance(description, dict):
            for key, value in description.items():
                if isinstance(value, (str, int, float)):
                    feedback.pushInfo(f"{key}: {value}")
        group = ResultGroup(f"GeoRay synthetic {tier} seed {seed}")
        load_on_completion(context, truth, StyledResult.create(DSM, "Truth DSM", group, 10, with_hillshade=True))
        for i, path in enumerate(views):
            load_on_completion(context, path, StyledResult.create(None, f"View {i}", group, 20 + i, visible=False))
        return {self.OUTPUT_FOLDER: out_dir, self.OUTPUT_VIEWS: views, self.OUTPUT_TRUTH_DSM: truth, self.OUTPUT_SCENE: scene}
