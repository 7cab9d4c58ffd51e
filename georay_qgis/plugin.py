"""The plugin class: adds and removes the GeoRay Processing provider and the control-point tool."""

from pathlib import Path

from qgis.core import QgsApplication, QgsProject
from qgis.PyQt.QtGui import QIcon
from qgis.PyQt.QtWidgets import QAction

from .provider import GeoRayProvider

TOOL_ICON = Path(__file__).resolve().parent / "icons" / "control_point.svg"


class GeoRayPlugin:
    """Registered by ``classFactory``; owns the provider's and the map tool's lifetime."""

    def __init__(self, iface):
        self.iface = iface
        self.provider = None
        self.action = None
        self.tool = None

    def initProcessing(self):  # noqa: N802 (QGIS' name)
        provider = GeoRayProvider()
        # addProvider refuses a second "georay" (the plugin loaded twice): then this copy owns none
        self.provider = provider if QgsApplication.processingRegistry().addProvider(provider) else None

    def initGui(self):  # noqa: N802 (QGIS' name)
        self.initProcessing()
        if self.iface is None:
            return
        from .maptool import ControlPointTool
        from .styles import watch_hillshade_twins

        watch_hillshade_twins(QgsProject.instance())  # a reopened project's DSMs take their hillshades along
        canvas = self.iface.mapCanvas()
        self.action = QAction(QIcon(str(TOOL_ICON)), "GeoRay control points", self.iface.mainWindow())
        self.action.setCheckable(True)
        self.action.setToolTip("GeoRay control points: click the map to add a point with its height")
        bar = self.iface.messageBar()
        self.tool = ControlPointTool(canvas, notify=lambda text: bar.pushWarning("GeoRay", text),
                                     inform=lambda text: bar.pushInfo("GeoRay", text))
        self.tool.setAction(self.action)
        self.action.triggered.connect(lambda: canvas.setMapTool(self.tool))
        self.iface.addToolBarIcon(self.action)
        self.iface.addPluginToRasterMenu("GeoRay", self.action)

    def unload(self):
        if self.action is not None:
            if self.iface.mapCanvas().mapTool() is self.tool:
                self.iface.mapCanvas().unsetMapTool(self.tool)
            self.iface.removeToolBarIcon(self.action)
            self.iface.removePluginRasterMenu("GeoRay", self.action)
            self.action = self.tool = None
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
