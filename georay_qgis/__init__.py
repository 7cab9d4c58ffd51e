"""GeoRay for QGIS: the plugin entry point (QGIS calls ``classFactory``)."""


def classFactory(iface):  # noqa: N802 (QGIS' name)
    from .plugin import GeoRayPlugin

    return GeoRayPlugin(iface)
