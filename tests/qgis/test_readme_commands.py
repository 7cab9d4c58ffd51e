"""The README's command examples, run as written: the "Headless (qgis_process)" block and the
backend command line, on a 64 px synthetic scene, a GCP GeoPackage and a LAZ made here.

Only the file names are replaced by the files made here (and ``$PWD`` by the source folder);
QGIS runs with a temporary HOME and profile (``QGIS_CUSTOM_CONFIG_PATH``), so enabling the
plugin never touches the user's profile.
"""

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from .conftest import BACKEND_PYTHON, ROOT, require_backend

QGIS_PROCESS = "/usr/bin/qgis_process.bin"
README = ROOT / "README.md"
SKIPPED_CLI = ("georay train",)  # minutes of training: not an example to run in a test


def code_block(heading):
    """The first ``sh`` code block after ``heading`` in the README."""
    text = README.read_text(encoding="utf-8")
    start = text.index("```sh\n", text.index(heading)) + len("```sh\n")
    return text[start:text.index("```", start)]


def commands(block):
    """One string per command: continuation lines joined, trailing comments dropped."""
    found = []
    for line in block.replace("\\\n", " ").splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line:
            found.append(" ".join(line.split()))
    return found


def test_readme_blocks_parse(qgis_app):
    headless = commands(code_block("### Headless (qgis_process)"))
    assert headless[1] == "/usr/bin/qgis_process.bin plugins enable georay_qgis"
    assert [c.split(" -- ")[0].split()[-1] for c in headless[3:]] == [
        "georay:reconstruct", "georay:applycontrol", "georay:scoreagainstreference"]
    cli = commands(code_block("## Backend command line"))
    assert all(c.startswith(".venv/bin/georay") for c in cli)


def _gcps_gpkg(path, truth):
    """One control point at the truth DSM's centre, its height in ``height_m``."""
    from osgeo import gdal, ogr, osr

    ds = gdal.Open(str(truth))
    x0, dx, _, y0, _, dy = ds.GetGeoTransform()
    col, row = ds.RasterXSize // 2, ds.RasterYSize // 2
    height = float(ds.GetRasterBand(1).ReadAsArray()[row, col])
    srs = osr.SpatialReference(wkt=ds.GetProjection())
    out = ogr.GetDriverByName("GPKG").CreateDataSource(str(path))
    layer = out.CreateLayer("gcps", srs, ogr.wkbPoint)
    layer.CreateField(ogr.FieldDefn("id", ogr.OFTString))
    layer.CreateField(ogr.FieldDefn("height_m", ogr.OFTReal))
    feature = ogr.Feature(layer.GetLayerDefn())
    feature.SetField("id", "GCP1")
    feature.SetField("height_m", height)
    feature.SetGeometry(ogr.CreateGeometryFromWkt(f"POINT ({x0 + (col + 0.5) * dx} {y0 + (row + 0.5) * dy})"))
    layer.CreateFeature(feature)
    out = None


LAZ_SCRIPT = """
import sys, laspy, numpy as np, rasterio
with rasterio.open(sys.argv[1]) as src:
    z = src.read(1).astype(float); t = src.transform; crs = src.crs
rows, cols = np.mgrid[0:z.shape[0], 0:z.shape[1]]
x, y = t * (cols + 0.5, rows + 0.5)
header = laspy.LasHeader(point_format=6, version="1.4")
header.scales = [0.001] * 3
header.offsets = [float(x.min()), float(y.min()), 0.0]
header.add_crs(crs)
las = laspy.LasData(header)
las.x, las.y, las.z = x.ravel(), y.ravel(), z.ravel()
las.write(sys.argv[2])
"""


@pytest.fixture(scope="module")
def workspace(synth_scene, tmp_path_factory):
    """A folder with ``scene/`` (the synthetic views), ``gcps.gpkg`` and ``lidar.laz``, and an
    environment with a temporary HOME and QGIS profile."""
    require_backend("reconstruct")
    if not Path(QGIS_PROCESS).exists():
        pytest.skip(f"{QGIS_PROCESS} is not installed")
    work = tmp_path_factory.mktemp("readme")
    shutil.copytree(synth_scene, work / "scene")
    truth = work / "scene" / "truth_dsm.tif"
    _gcps_gpkg(work / "gcps.gpkg", truth)
    done = subprocess.run([BACKEND_PYTHON, "-c", LAZ_SCRIPT, str(truth), str(work / "lidar.laz")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    env = {key: value for key, value in os.environ.items() if not key.startswith(("QGIS", "GEORAY"))}
    env.update(HOME=str(work / "home"), QGIS_CUSTOM_CONFIG_PATH=str(work / "qgis-profile"))
    (work / "home").mkdir()
    return work, env


def run_script(lines, cwd, env, timeout=600):
    script = "set -euo pipefail\n" + "\n".join(lines) + "\n"
    return subprocess.run(["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_headless_block_runs_as_written(workspace):
    work, env = workspace
    lines = [c.replace("$PWD", str(ROOT)) for c in commands(code_block("### Headless (qgis_process)"))]
    folder = work / "headless"
    folder.mkdir()
    (folder / "scene").symlink_to(work / "scene")
    for name in ("gcps.gpkg", "lidar.laz"):
        (folder / name).symlink_to(work / name)
    done = run_script(lines, folder, env)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    assert "georay:applycontrol" in done.stdout
    for name in ("dsm.tif", "sigma.tif", "dsm_k1.tif", "report.html", "score.json", "error.tif"):
        assert (folder / name).is_file(), name
    settings = next((work / "qgis-profile").rglob("QGIS3.ini")).read_text()
    assert "georay_qgis=true" in settings  # enabled in the temporary profile, not the user's


def cli_command(command):
    """A backend command line of the README made runnable: optional ``[...]`` parts dropped,
    the example file names replaced by the scene's views, the venv path made absolute."""
    command = re.sub(r"\s*\[[^\[\]]*\]", "", command)
    command = command.replace(" A.tif", " scene/view_0.tif").replace(" B.tif", " scene/view_1.tif")
    command = command.replace("--out scene/", "--out synth/")  # a new scene, not over the views
    return command.replace(".venv/bin/georay", str(ROOT / ".venv" / "bin" / "georay"), 1)


def test_backend_command_lines_run_as_written(workspace):
    work, env = workspace
    listed = commands(code_block("## Backend command line"))
    runnable = [cli_command(c) for c in listed if not c.startswith(tuple(f".venv/bin/{s}" for s in SKIPPED_CLI))]
    assert len(runnable) == len(listed) - 1
    folder = work / "cli"
    folder.mkdir()
    (folder / "scene").symlink_to(work / "scene")
    for name in ("gcps.gpkg", "lidar.laz"):
        (folder / name).symlink_to(work / name)
    done = run_script([f"{c} --progress quiet" if "--help" not in c else c for c in runnable], folder, env)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    for name in ("dsm.tif", "sigma.tif", "dsm_k1.tif", "s.json", "r.html", "synth/scene.json"):
        assert (folder / name).is_file(), name
