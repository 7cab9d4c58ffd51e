"""The whole flow on a synthetic scene: synth → reconstruct → score, in QGIS and with qgis_process."""

import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from osgeo import gdal

from .conftest import BACKEND_PYTHON, PLEIADES, ROOT, require_backend

QGIS_PROCESS = "/usr/bin/qgis_process.bin"  # Debian's qgis_process wrapper passes a flag 3.22 rejects


def qgis_process(*args, timeout=900):
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", QGIS_PLUGINPATH=str(ROOT), GEORAY_BACKEND_PYTHON=BACKEND_PYTHON)
    return subprocess.run([QGIS_PROCESS, *args], capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def qgis_process_ready():
    if not Path(QGIS_PROCESS).exists():
        pytest.skip(f"{QGIS_PROCESS} is not installed")
    done = qgis_process("plugins", "enable", "georay_qgis")
    assert done.returncode == 0 or "already enabled" in done.stdout + done.stderr, done.stdout + done.stderr


def run_json(*args):
    done = qgis_process("run", *args, "--json")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(done.stdout[done.stdout.index("{"):])["results"]


@pytest.fixture(scope="session")
def reconstruct_ready():
    require_backend("reconstruct")


@pytest.fixture(scope="session")
def model_ready(reconstruct_ready):
    """Reconstruct with the embedded default needs its weights in backend/georay/embedded/ (it ships)."""
    assert (ROOT / "backend" / "georay" / "embedded" / "georay_default.safetensors").is_file(), "the embedded model is missing"


def valid(path):
    ds = gdal.Open(str(path))
    assert ds is not None, path
    band = ds.GetRasterBand(1)
    values = band.ReadAsArray().astype("float64")
    nodata = band.GetNoDataValue()
    ok = np.isfinite(values) & (values != nodata if nodata is not None else True)
    return values[ok], ds


def test_qgis_process_lists_and_runs_gauge(qgis_process_ready, tmp_path):
    require_backend("gauge")
    listing = qgis_process("list")
    for alg in ("reconstruct", "applycontrol", "scoreagainstreference", "gaugediagnostics", "generatesyntheticscene"):
        assert f"georay:{alg}" in listing.stdout
    results = run_json("georay:gaugediagnostics", "--", f"VIEWS={PLEIADES / 'img_01.tif'}", f"VIEWS={PLEIADES / 'img_02.tif'}",
                       f"OUTPUT_JSON={tmp_path / 'g.json'}")
    assert results["CONSTANT_RESIDUAL_MAX_PX"] < 1e-3 and (tmp_path / "g.json").is_file()


def test_generate_synthetic_scene(georay_provider, run_alg, tmp_path):
    require_backend("synth")
    results = run_alg("georay:generatesyntheticscene", {"TIER": 0, "SEED": 9002, "SIZE": 64, "VIEW_COUNT": 2,
                                                        "OUTPUT_FOLDER": str(tmp_path / "scene")})
    assert len(results["OUTPUT_VIEWS"]) == 2
    for view in results["OUTPUT_VIEWS"]:
        assert gdal.Open(view).GetMetadata("RPC"), view
    truth, ds = valid(results["OUTPUT_TRUTH_DSM"])
    assert truth.size > 0 and ds.GetProjection()
    assert json.loads(Path(results["OUTPUT_SCENE"]).read_text())


def test_reconstruct_then_score_in_qgis(georay_provider, run_alg, model_ready, synth_scene, tmp_path):
    views = sorted(str(p) for p in Path(synth_scene).glob("view_*.tif"))
    results = run_alg("georay:reconstruct", {"VIEWS": views, "DEVICE": 1, "OUTPUT_DSM": str(tmp_path / "dsm.tif"),
                                             "OUTPUT_SIGMA": str(tmp_path / "sigma.tif")})
    dsm, dsm_ds = valid(results["OUTPUT_DSM"])
    sigma, sigma_ds = valid(results["OUTPUT_SIGMA"])
    assert dsm.size > 0 and sigma.size > 0 and (sigma > 0).all()
    assert dsm_ds.GetGeoTransform() == sigma_ds.GetGeoTransform()
    assert "UTM" in dsm_ds.GetProjection() or "Transverse_Mercator" in dsm_ds.GetProjection()
    scored = run_alg("georay:scoreagainstreference", {
        "DSM": results["OUTPUT_DSM"], "SIGMA": results["OUTPUT_SIGMA"], "REFERENCE": str(Path(synth_scene) / "truth_dsm.tif"),
        "OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")})
    headline = json.loads(Path(scored["OUTPUT_JSON"]).read_text())["headline"]
    for key in ("abs_mae_m", "aln_mae_m", "reg", "pag_c_2.5_pct", "pag_c_7.5_pct", "coverage_pct", "rf_pct",
                "edge_mae_m", "nll", "cov68_pct", "cov95_pct", "cov68_relief_pct", "cov95_relief_pct", "ause_m"):
        assert key in headline, key
    assert headline["coverage_pct"] > 50


def test_qgis_process_reconstruct_end_to_end(qgis_process_ready, model_ready, synth_scene, tmp_path):
    views = sorted(str(p) for p in Path(synth_scene).glob("view_*.tif"))
    results = run_json("georay:reconstruct", "--", *[f"VIEWS={v}" for v in views], "DEVICE=1",
                       f"OUTPUT_DSM={tmp_path / 'dsm.tif'}", f"OUTPUT_SIGMA={tmp_path / 'sigma.tif'}")
    assert Path(results["OUTPUT_DSM"]) == tmp_path / "dsm.tif"
    dsm, _ = valid(results["OUTPUT_DSM"])
    sigma, _ = valid(results["OUTPUT_SIGMA"])
    assert dsm.size > 0 and sigma.size > 0


def test_cancel_reconstruct_stops_the_backend_and_leaves_no_output(georay_provider, reconstruct_ready, synth_scene, tmp_path):
    import processing
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    views = sorted(str(p) for p in Path(synth_scene).glob("view_*.tif"))
    feedback = QgsProcessingFeedback()
    feedback.progressChanged.connect(lambda value: feedback.cancel())
    children_before = _backend_processes()
    with pytest.raises(QgsProcessingException, match="cancelled"):
        processing.run("georay:reconstruct", {"VIEWS": views, "DEVICE": 1, "OUTPUT_DSM": str(tmp_path / "dsm.tif"),
                                              "OUTPUT_SIGMA": str(tmp_path / "sigma.tif")}, feedback=feedback)
    time.sleep(0.5)
    assert _backend_processes() - children_before == set()
    assert not list(tmp_path.iterdir()), list(tmp_path.iterdir())


def _backend_processes():
    """PIDs of running ``georay reconstruct`` processes."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            cmdline = stat.read_bytes().split(b"\0")
        except OSError:
            continue
        if b"georay" in cmdline and b"reconstruct" in cmdline:
            found.add(int(stat.parent.name))
    return found


