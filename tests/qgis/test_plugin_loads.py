"""The plugin package imports in QGIS' Python and registers its provider."""

import configparser

from .conftest import ROOT


def test_class_factory_returns_plugin(qgis_app):
    import georay_qgis
    from georay_qgis.plugin import GeoRayPlugin

    plugin = georay_qgis.classFactory(None)
    assert isinstance(plugin, GeoRayPlugin)


def test_provider_registers(georay_provider):
    from qgis.core import QgsApplication

    assert georay_provider is not None
    assert georay_provider.id() == "georay"
    assert georay_provider.name() == "GeoRay"
    assert QgsApplication.processingRegistry().providerById("georay") is georay_provider


def test_metadata_declares_processing_provider():
    meta = configparser.ConfigParser()
    meta.read(ROOT / "georay_qgis" / "metadata.txt")
    general = meta["general"]
    assert general["hasProcessingProvider"] == "yes"
    assert general["qgisMinimumVersion"] == "3.22"
    for key in ("name", "about", "version", "repository", "tracker", "description"):
        assert general[key].strip()


def test_plugin_never_imports_torch():
    for path in (ROOT / "georay_qgis").rglob("*.py"):
        for line in path.read_text().splitlines():
            assert not line.strip().startswith(("import torch", "from torch")), path
