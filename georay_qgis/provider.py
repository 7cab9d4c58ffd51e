"""The GeoRay Processing provider: algorithms and the backend settings."""

from pathlib import Path

from processing.core.ProcessingConfig import ProcessingConfig
from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from . import settings
from .algorithms import all_algorithms

ICON = Path(__file__).resolve().parent / "icons" / "georay.svg"


class GeoRayProvider(QgsProcessingProvider):
    """Processing provider ``georay``; its settings live in Options → Processing → GeoRay."""

    def id(self):
        return "georay"

    def name(self):
        return "GeoRay"

    def longName(self):  # noqa: N802 (QGIS' name)
        return "GeoRay — surface models from satellite RPC images"

    def icon(self):
        return QIcon(str(ICON))

    def svgIconPath(self):  # noqa: N802 (QGIS' name)
        return str(ICON)

    def load(self):
        ProcessingConfig.settingIcons[self.name()] = self.icon()
        settings.register(self.name())
        self.refreshAlgorithms()
        return True

    def unload(self):
        settings.unregister()

    def supportedOutputRasterLayerExtensions(self):  # noqa: N802 (QGIS' name)
        return ["tif"]

    def defaultRasterFileExtension(self):  # noqa: N802 (QGIS' name)
        return "tif"

    def loadAlgorithms(self):  # noqa: N802 (QGIS' name)
        for alg in all_algorithms():
            self.addAlgorithm(alg)
