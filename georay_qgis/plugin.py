"""The plugin class: adds and removes the GeoRay Processing provider, nothing else."""

from qgis.core import QgsApplication

from .provider import GeoRayProvider


class GeoRayPlugin:
    """Registered by ``classFactory``; owns the provider's lifetime."""

    def __init__(self, iface):
        self.iface = iface
        self.provider = None

    def initProcessing(self):  # noqa: N802 (QGIS' name)
        self.provider = GeoRayProvider()
        QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):  # noqa: N802 (QGIS' name)
        self.initProcessing()

    def unload(self):
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
