"""The plugin zip: what "Install from ZIP" needs, and a plugin that loads from it."""

import configparser
import subprocess
import sys
import zipfile

from .conftest import ROOT


def test_zip_layout_and_metadata(tmp_path):
    out = tmp_path / "georay.zip"
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_plugin_zip.py"), "--out", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with zipfile.ZipFile(out) as archive:
        names = archive.namelist()
        assert {name.split("/")[0] for name in names} == {"georay_qgis"}
        for required in ("georay_qgis/__init__.py", "georay_qgis/metadata.txt", "georay_qgis/provider.py",
                         "georay_qgis/algorithms/reconstruct.py", "georay_qgis/icons/georay.svg",
                         "georay_qgis/styles/dsm.qml", "georay_qgis/styles/sigma.qml", "georay_qgis/styles/error.qml",
                         "georay_qgis/styles/dsm_hillshade.qml"):
            assert required in names, required
        assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
        info = archive.getinfo("georay_qgis/metadata.txt")
        assert (info.external_attr >> 28) != 0xA  # a regular file, not a symlink
        meta = configparser.ConfigParser()
        meta.read_string(archive.read("georay_qgis/metadata.txt").decode())
        assert meta["general"]["qgisMinimumVersion"] == "3.22" and meta["general"]["hasProcessingProvider"] == "yes"
        archive.extractall(tmp_path / "plugins")
    # the extracted plugin loads, registers its algorithms and finds its packaged styles
    script = (
        "import sys; sys.path.insert(0, sys.argv[1]); sys.path.append('/usr/share/qgis/python/plugins')\n"
        "from qgis.core import QgsApplication\n"
        "app = QgsApplication([], False); app.initQgis()\n"
        "from processing.core.Processing import Processing; Processing.initialize()\n"
        "import georay_qgis; plugin = georay_qgis.classFactory(None); plugin.initProcessing()\n"
        "from georay_qgis.styles import style_path\n"
        "print(georay_qgis.__file__); print(style_path('dsm'))\n"
        "print(sorted(a.id() for a in QgsApplication.processingRegistry().providerById('georay').algorithms()))\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "plugins")], capture_output=True, text=True,
                          env={"QT_QPA_PLATFORM": "offscreen", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert lines[0].startswith(str(tmp_path / "plugins" / "georay_qgis"))
    assert lines[1] == str(tmp_path / "plugins" / "georay_qgis" / "styles" / "dsm.qml")
    assert "georay:reconstruct" in lines[2] and "georay:scoreagainstreference" in lines[2]
