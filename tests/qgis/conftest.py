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


# ---------------------------------------------------------------------------------------------
# Backend and data helpers
# ---------------------------------------------------------------------------------------------
import subprocess  # noqa: E402

BACKEND_PYTHON = os.environ.get("GEORAY_BACKEND_PYTHON") or str(ROOT / ".venv" / "bin" / "python")
PLEIADES = ROOT.parent / "shared" / "data" / "pleiades-reunion-pair"
_HAS = {}


def backend_has(command):
    """Whether the backend knows ``georay <command>`` (probed once)."""
    if command not in _HAS:
        try:
            done = subprocess.run([BACKEND_PYTHON, "-m", "georay", command, "--help"],
                                  capture_output=True, timeout=120)
            _HAS[command] = done.returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            _HAS[command] = False
    return _HAS[command]


def require_backend(command):
    """Skip (with the reason) while the backend has no ``georay <command>`` yet."""
    if not backend_has(command):
        pytest.skip(f"the backend at {BACKEND_PYTHON} has no 'georay {command}' command yet (another issue builds it)")


def make_raster(path, array, epsg=32631, origin=(500000.0, 4000000.0), pixel_m=1.0, nodata=-9999.0, rpc=None, tags=None):
    """Write a float32 GeoTIFF (north-up UTM grid, or no geotransform when ``rpc`` is given)."""
    import numpy as np
    from osgeo import gdal, osr

    array = np.asarray(array, dtype="float32")
    ds = gdal.GetDriverByName("GTiff").Create(str(path), array.shape[1], array.shape[0], 1, gdal.GDT_Float32)
    if rpc is None:
        ds.SetGeoTransform((origin[0], pixel_m, 0.0, origin[1], 0.0, -pixel_m))
        srs = osr.SpatialReference()
        srs.ImportFromEPSG(epsg)
        ds.SetProjection(srs.ExportToWkt())
    else:
        ds.SetMetadata(rpc, "RPC")
    if tags:
        ds.SetMetadata(tags)
    band = ds.GetRasterBand(1)
    if nodata is not None:
        band.SetNoDataValue(nodata)
    band.WriteArray(array)
    ds = None
    return str(path)


def surface(size=48, seed=0):
    """A small DSM-like surface in metres: a slope, a hill and a flat-roofed block."""
    import numpy as np

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype("float64")
    z = 100.0 + 0.2 * xx + 0.1 * yy + 8.0 * np.exp(-((xx - size / 3) ** 2 + (yy - size / 2) ** 2) / (size / 4) ** 2)
    z[size // 2:size // 2 + 8, size // 2:size // 2 + 10] += 12.0
    return z + rng.normal(0.0, 0.05, z.shape)


@pytest.fixture()
def run_alg(georay_provider):
    """``run_alg(id, params)`` → results via processing.run, with a fresh feedback."""
    import processing
    from qgis.core import QgsProcessingFeedback

    def run(alg_id, params, feedback=None):
        return processing.run(alg_id, params, feedback=feedback or QgsProcessingFeedback())

    return run


@pytest.fixture(scope="session")
def synth_scene(tmp_path_factory, qgis_app):
    """A 64 px L1 scene from ``georay synth`` (skips while the command is absent)."""
    require_backend("synth")
    out = tmp_path_factory.mktemp("scene")
    done = subprocess.run([BACKEND_PYTHON, "-m", "georay", "synth", "--tier", "L1", "--seed", "9001", "--size", "64",
                           "--views", "3", "--out", str(out), "--progress", "quiet"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    return out
