"""The GeoRay Processing provider: algorithms and the backend settings."""

from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from .algorithms import all_algorithms


class GeoRayProvider(QgsProcessingProvider):
    """Processing provider ``georay``."""

    def id(self):
        return "georay"

    def name(self):
        return "GeoRay"

    def longName(self):  # noqa: N802 (QGIS' name)
        return "GeoRay — surface models from satellite RPC images"

    def icon(self):
        return QIcon()

    def loadAlgorithms(self):  # noqa: N802 (QGIS' name)
        for alg in all_algorithms():
            self.addAlgorithm(alg)
