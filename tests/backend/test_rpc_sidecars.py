"""An image whose RPC camera is only in a vendor XML beside it: the backend's half of the sidecar rule.

The plugin's half (its pre-check accepts exactly the same names) is tests/qgis/test_rpc_sidecars.py.
"""

import shutil

import numpy as np
import pytest
import rasterio

from georay.camera import sidecars
from georay.camera.rpc_readers import load_rpc
from georay.camera.views import View
from georay.errors import NoRPCError

from .conftest import ROOT, RPC_FILES


def _plain_image(path):
    """A 32 × 32 uint16 GeoTIFF with no RPC tags (and no .RPB / _RPC.TXT beside it)."""
    with rasterio.open(path, "w", driver="GTiff", width=32, height=32, count=1, dtype="uint16") as ds:
        ds.write(np.arange(32 * 32, dtype=np.uint16).reshape(1, 32, 32))
    return path


def test_dimap_sidecar_is_the_image_camera(tmp_path):
    image = _plain_image(tmp_path / "scene.tif")
    xml = shutil.copy(RPC_FILES / "rpc_PLEIADES.xml", tmp_path / "RPC_scene.XML")
    assert sidecars.rpc_sidecar(image) == xml
    expected = load_rpc(xml).to_gdal_dict()
    assert load_rpc(image).to_gdal_dict() == expected
    view = View.open(str(image))  # what reconstruct does with each view
    assert (view.width, view.height) == (32, 32) and view.rpc.to_gdal_dict() == expected


def test_candidates_are_tried_in_order(tmp_path):
    image = _plain_image(tmp_path / "scene.tif")
    assert [p.name for p in sidecars.sidecar_candidates(image)] == [
        "RPC_scene.XML", "RPC_scene.xml", "scene.XML", "scene.xml"]
    # (a DigitalGlobe <stem>.XML GDAL reads itself, into the image's RPC tags: a DIMAP one shows the order)
    shutil.copy(RPC_FILES / "rpc_SPOT6.xml", tmp_path / "scene.XML")
    assert load_rpc(image).to_gdal_dict() == load_rpc(RPC_FILES / "rpc_SPOT6.xml").to_gdal_dict()
    shutil.copy(RPC_FILES / "rpc_PLEIADES.xml", tmp_path / "RPC_scene.XML")  # RPC_<stem> comes first
    assert load_rpc(image).to_gdal_dict() == load_rpc(RPC_FILES / "rpc_PLEIADES.xml").to_gdal_dict()


@pytest.mark.parametrize("name", ["scene_RPC.XML", "RPC-scene.XML", "RPC_other.XML", "scene.tif.xml"])
def test_other_names_are_not_the_image_camera(tmp_path, name):
    image = _plain_image(tmp_path / "scene.tif")
    shutil.copy(RPC_FILES / "rpc_PLEIADES.xml", tmp_path / name)
    assert sidecars.rpc_sidecar(image) is None
    with pytest.raises(NoRPCError, match="RPC_scene.XML"):  # the message names what it looked for
        load_rpc(image)
    with pytest.raises(NoRPCError):
        View.open(str(image))


def test_the_plugin_imports_this_very_file():
    """One source: georay_qgis/rpc_sidecars.py is a link to georay/camera/sidecars.py, not a copy."""
    plugin_copy = ROOT / "georay_qgis" / "rpc_sidecars.py"
    assert plugin_copy.is_symlink()
    assert plugin_copy.resolve() == (ROOT / "backend" / "georay" / "camera" / "sidecars.py").resolve()
