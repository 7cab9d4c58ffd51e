"""The plugin's pre-check and the backend find an image's RPC XML by one rule (georay.camera.sidecars).

An image whose camera is only in a vendor XML beside it: the plugin accepts it exactly when the
backend reads it, name by name, and the plugin zip ships the rule's one source file.
"""

import importlib.util
import json
import shutil
import subprocess
import zipfile

import pytest

from .conftest import BACKEND_PYTHON, ROOT, make_raster, surface

RPC_FILES = ROOT.parent / "shared" / "data" / "rpc-files"
ACCEPTED = ["RPC_scene.XML", "RPC_scene.xml", "scene.XML", "scene.xml"]
REFUSED = ["scene_RPC.XML", "RPC-scene.XML", "RPC_other.XML", "scene.tif.xml"]


def _image_with_sidecar(folder, name):
    folder.mkdir()
    image = make_raster(folder / "scene.tif", surface(8))
    shutil.copy(RPC_FILES / "rpc_PLEIADES.xml", folder / name)  # a real DIMAP RPC file
    return image


def _backend_reads(images):
    """For each image, whether the backend's reader finds its RPC camera (run in the backend's Python)."""
    script = (
        "import json, sys\n"
        "from georay.camera.rpc_readers import load_rpc\n"
        "from georay.errors import NoRPCError\n"
        "def reads(p):\n"
        "    try:\n"
        "        load_rpc(p)\n"
        "    except NoRPCError:\n"
        "        return False\n"
        "    return True\n"
        "print(json.dumps([reads(p) for p in sys.argv[1:]]))\n"
    )
    done = subprocess.run([BACKEND_PYTHON, "-W", "ignore", "-c", script, *map(str, images)],
                          capture_output=True, text=True, timeout=120)
    if done.returncode != 0 and "No module named" in done.stderr:
        pytest.skip(f"no backend at {BACKEND_PYTHON}")
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_dimap_sidecar_is_accepted(qgis_app, tmp_path):
    from georay_qgis.rpc_check import rpc_problem

    image = _image_with_sidecar(tmp_path / "dimap", "RPC_scene.XML")
    assert rpc_problem(image) == ""


def test_plugin_and_backend_accept_the_same_names(qgis_app, tmp_path):
    from georay_qgis.rpc_check import rpc_problem

    images = [_image_with_sidecar(tmp_path / f"case{i}", name) for i, name in enumerate(ACCEPTED + REFUSED)]
    plugin = [rpc_problem(image) == "" for image in images]
    assert plugin == [True] * len(ACCEPTED) + [False] * len(REFUSED)
    assert _backend_reads(images) == plugin
    message = rpc_problem(images[-1])
    assert "has no RPC camera" in message and "RPC_scene.XML" in message  # says which names it looked for


def test_plugin_zip_ships_the_rule_as_a_plain_file(tmp_path):
    spec = importlib.util.spec_from_file_location("build_plugin_zip", ROOT / "scripts" / "build_plugin_zip.py")
    builder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(builder)
    with zipfile.ZipFile(builder.build(tmp_path / "georay.zip")) as archive:
        info = archive.getinfo("georay_qgis/rpc_sidecars.py")
        assert (info.external_attr >> 28) != 0xA  # a regular file, not a symlink
        shipped = archive.read(info)
    assert shipped == (ROOT / "backend" / "georay" / "camera" / "sidecars.py").read_bytes()
