"""QGIS-side fixtures: a real QgsApplication (offscreen) with Processing and the GeoRay provider.

These tests run on the system Python (Debian's python3-qgis), never in the backend venv.
"""

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.append("/usr/share/qgis/python/plugins")


@pytest.fixture(scope="session")
def qgis_app():
    from qgis.core import QgsApplication

    app = QgsApplication([], False)
    app.initQgis()
    from processing.core.Processing import Processing

    Processing.initialize()
    yield app


@pytest.fixture(scope="session")
def georay_provider(qgis_app):
    from qgis.core import QgsApplication

    import georay_qgis

    plugin = georay_qgis.classFactory(None)
    plugin.initProcessing()
    yield QgsApplication.processingRegistry().providerById("georay")
    plugin.unload()
