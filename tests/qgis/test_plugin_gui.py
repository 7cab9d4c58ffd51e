"""The plugin with a (mocked) QGIS interface: the toolbar action and the map tool's lifetime."""

from unittest import mock


def mocked_iface():
    """A QgisInterface stand-in with a real main window and map canvas (as qgis.testing.mocked)."""
    from qgis.gui import QgisInterface, QgsMapCanvas
    from qgis.PyQt.QtWidgets import QMainWindow

    iface = mock.Mock(spec=QgisInterface)
    window = QMainWindow()
    canvas = QgsMapCanvas(window)
    canvas.resize(400, 400)
    iface.mainWindow.return_value = window
    iface.mapCanvas.return_value = canvas
    return iface


def test_init_gui_adds_control_point_tool_and_unload_removes_it(georay_provider):
    from qgis.core import QgsApplication

    from georay_qgis.maptool import ControlPointTool
    from georay_qgis.plugin import GeoRayPlugin

    iface = mocked_iface()
    plugin = GeoRayPlugin(iface)
    plugin.initGui()
    assert plugin.provider is None  # the session's provider is already registered: not taken over
    iface.addToolBarIcon.assert_called_once_with(plugin.action)
    assert plugin.action.isCheckable() and not plugin.action.icon().isNull()
    plugin.action.trigger()
    canvas = iface.mapCanvas()
    assert isinstance(canvas.mapTool(), ControlPointTool) and plugin.action.isChecked()
    plugin.tool.inform("GeoRay control points are kept in x.gpkg")  # news and problems go to the message bar
    plugin.tool.notify("no height here")
    iface.messageBar().pushInfo.assert_called_once_with("GeoRay", "GeoRay control points are kept in x.gpkg")
    iface.messageBar().pushWarning.assert_called_once_with("GeoRay", "no height here")
    action = plugin.action
    plugin.unload()
    iface.removeToolBarIcon.assert_called_once_with(action)
    assert canvas.mapTool() is None
    assert QgsApplication.processingRegistry().providerById("georay") is georay_provider
