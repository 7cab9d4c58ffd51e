"""Each algorithm through processing.run on a real QGIS, running the real backend."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from osgeo import gdal

from .conftest import PLEIADES, make_raster, require_backend, surface

HEADLINE = ["abs_mae_m", "aln_mae_m", "reg", "pag_c_2.5_pct", "pag_c_7.5_pct", "coverage_pct", "rf_pct", "edge_mae_m"]
HEADLINE_SIGMA = ["nll", "cov68_pct", "cov95_pct", "cov68_relief_pct", "cov95_relief_pct", "ause_m"]


def read(path):
    ds = gdal.Open(str(path))
    assert ds is not None, path
    band = ds.GetRasterBand(1)
    return band.ReadAsArray().astype("float64"), band.GetNoDataValue(), ds


# --------------------------------------------------------------------------------- score
@pytest.fixture()
def dsm_pair(tmp_path):
    truth = surface(48)
    reference = make_raster(tmp_path / "reference.tif", truth)
    dsm = make_raster(tmp_path / "dsm.tif", truth + 3.0)
    sigma = make_raster(tmp_path / "sigma.tif", np.full(truth.shape, 3.0))
    return truth, reference, dsm, sigma


def test_score_against_reference_raster(georay_provider, run_alg, dsm_pair, tmp_path):
    require_backend("score")
    truth, reference, dsm, sigma = dsm_pair
    out = {"OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")}
    results = run_alg("georay:scoreagainstreference", {"DSM": dsm, "SIGMA": sigma, "REFERENCE": reference, "CONTROL_K": 1, **out})
    metrics = json.loads(Path(results["OUTPUT_JSON"]).read_text())
    assert set(HEADLINE + HEADLINE_SIGMA) <= set(metrics["headline"])
    assert metrics["k"] == 1
    assert metrics["headline"]["abs_mae_m"] == pytest.approx(3.0, abs=0.01)
    assert results["ABS_MAE_M"] == pytest.approx(3.0, abs=0.01)
    assert results["COVERAGE_PCT"] == pytest.approx(100.0)
    assert "COV68_PCT" in results and "AUSE_M" in results
    html = Path(results["OUTPUT_HTML"]).read_text()
    assert "<html" in html.lower() and "data:image/png;base64" in html
    error, nodata, ds = read(results["OUTPUT_ERROR"])
    assert error.shape == truth.shape
    assert np.nanmedian(np.where(error == nodata, np.nan, error)) == pytest.approx(3.0, abs=0.01)


def test_score_without_sigma_has_no_uncertainty_outputs(georay_provider, run_alg, dsm_pair, tmp_path):
    require_backend("score")
    _, reference, dsm, _ = dsm_pair
    results = run_alg("georay:scoreagainstreference", {
        "DSM": dsm, "REFERENCE": reference, "OUTPUT_JSON": str(tmp_path / "m.json"),
        "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")})
    metrics = json.loads(Path(results["OUTPUT_JSON"]).read_text())
    assert set(HEADLINE) <= set(metrics["headline"])
    assert "NLL" not in results and "ABS_MAE_M" in results


def test_score_with_classes_and_water_mask_logs_the_field_figures(georay_provider, run_alg, dsm_pair, tmp_path):
    require_backend("score")
    from qgis.core import QgsProcessingFeedback

    truth, reference, dsm, _ = dsm_pair
    codes = np.full(truth.shape, 2.0)  # DFC2019: ground, a water strip (9) and a building block (6)
    codes[:, :6] = 9.0
    codes[24:32, 24:34] = 6.0
    classes = make_raster(tmp_path / "cls_float.tif", codes, nodata=None)
    gdal.Translate(str(tmp_path / "cls.tif"), classes, outputType=gdal.GDT_Byte)  # a class raster holds integers
    classes = str(tmp_path / "cls.tif")
    feedback = QgsProcessingFeedback()
    logged = []
    feedback.pushInfo = logged.append
    results = run_alg("georay:scoreagainstreference", {
        "DSM": dsm, "REFERENCE": reference, "CLASSES": classes, "CLASSES_CONVENTION": 1, "MASK_WATER": True,
        "OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html"),
        "OUTPUT_ERROR": str(tmp_path / "e.tif")}, feedback)
    document = json.loads(Path(results["OUTPUT_JSON"]).read_text())
    assert document["inputs"]["classes"]["convention"] == "dfc2019"
    assert document["metrics"]["water_mask"]["applied"] and document["metrics"]["water_mask"]["excluded_cells"] == 6 * 48
    assert results["ABS_BIAS_M"] == pytest.approx(3.0, abs=0.01) and "ALN_NMAD_M" in results
    field = next(text for text in logged if text.startswith("Field figures:")).splitlines()
    assert field[1].startswith("Absolute: bias +3.00 m (median +3.00 m), RMSE 3.00 m, NMAD ")
    assert field[2].startswith("Aligned: ")
    assert any(line.startswith("Worst slope bin by NMAD") for line in field)
    assert "Worst land-cover class by NMAD (aligned frame): " in "\n".join(field)  # ground and building are scored
    assert field[-2] == "Water left out of every metric (Sat-NeRF protocol): 288 cells"
    assert field[-1] == "Regional blunders (error > 10 m, ≥ 100 cells): none"  # a constant 3 m error


def test_score_against_laz_file(georay_provider, run_alg, dsm_pair, tmp_path):
    require_backend("score")
    import subprocess

    from .conftest import BACKEND_PYTHON

    truth, reference, dsm, _ = dsm_pair
    laz = tmp_path / "reference.laz"
    script = (
        "import sys, numpy as np, laspy\n"
        "z = np.load(sys.argv[1]); rows, cols = np.mgrid[0:z.shape[0], 0:z.shape[1]]\n"
        "h = laspy.LasHeader(point_format=0, version='1.4'); h.scales = [0.01, 0.01, 0.01]; h.offsets = [500000, 3999900, 0]\n"
        "import pyproj; h.add_crs(pyproj.CRS.from_epsg(32631))\n"
        "las = laspy.LasData(h); las.x = 500000.5 + cols.ravel(); las.y = 4000000 - 0.5 - rows.ravel(); las.z = z.ravel()\n"
        "las.write(sys.argv[2])\n"
    )
    np.save(tmp_path / "z.npy", truth)
    done = subprocess.run([BACKEND_PYTHON, "-c", script, str(tmp_path / "z.npy"), str(laz)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot write a LAZ file with the backend's laspy: {done.stderr.strip().splitlines()[-1]}")
    results = run_alg("georay:scoreagainstreference", {
        "DSM": dsm, "REFERENCE_FILE": str(laz), "OUTPUT_JSON": str(tmp_path / "m.json"),
        "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")})
    assert results["ABS_MAE_M"] == pytest.approx(3.0, abs=0.05)


def test_score_needs_exactly_one_reference(georay_provider, run_alg, dsm_pair, tmp_path):
    from qgis.core import QgsProcessingException

    _, reference, dsm, _ = dsm_pair
    outs = {name: "TEMPORARY_OUTPUT" for name in ("OUTPUT_JSON", "OUTPUT_HTML", "OUTPUT_ERROR")}
    with pytest.raises(QgsProcessingException, match="Give exactly one reference"):
        run_alg("georay:scoreagainstreference", {"DSM": dsm, **outs})
    laz = tmp_path / "other.laz"
    laz.write_bytes(b"")
    with pytest.raises(QgsProcessingException, match="Give exactly one reference"):
        run_alg("georay:scoreagainstreference", {"DSM": dsm, "REFERENCE": reference, "REFERENCE_FILE": str(laz), **outs})


def test_score_bad_input_carries_backend_message(georay_provider, run_alg, dsm_pair, tmp_path):
    require_backend("score")
    from qgis.core import QgsProcessingException

    truth, reference, _, _ = dsm_pair
    far = make_raster(tmp_path / "far.tif", truth, origin=(700000.0, 4500000.0))
    out = tmp_path / "m.json"
    with pytest.raises(QgsProcessingException, match="overlap") as info:
        run_alg("georay:scoreagainstreference", {"DSM": far, "REFERENCE": reference, "OUTPUT_JSON": str(out),
                                                 "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")})
    assert "Traceback" not in str(info.value)
    assert not out.exists() and not (tmp_path / "e.tif").exists()


# --------------------------------------------------------------------------------- control
def points_layer(xy_heights, fields=("id", "height_m", "sigma_m", "source")):
    """A memory point layer (EPSG:32631) with the given ``(x, y, height)`` rows."""
    from qgis.core import QgsFeature, QgsField, QgsGeometry, QgsPointXY, QgsVectorLayer
    from qgis.PyQt.QtCore import QVariant

    layer = QgsVectorLayer("Point?crs=EPSG:32631", "gcps", "memory")
    kinds = {"id": QVariant.String, "source": QVariant.String}
    layer.dataProvider().addAttributes([QgsField(f, kinds.get(f, QVariant.Double)) for f in fields])
    layer.updateFields()
    features = []
    for i, (x, y, h) in enumerate(xy_heights):
        feature = QgsFeature(layer.fields())
        feature.setGeometry(QgsGeometry.fromPointXY(QgsPointXY(x, y)))
        values = {"id": f"P{i}", "height_m": float(h), "elev": float(h), "sigma_m": 0.1, "source": "typed"}
        feature.setAttributes([values[f] for f in fields])
        features.append(feature)
    ok, _ = layer.dataProvider().addFeatures(features)
    assert ok and layer.featureCount() == len(xy_heights)
    return layer


def plane(x, y):
    return 2.0 + 0.01 * (x - 500000.0) - 0.02 * (y - 4000000.0)


def test_apply_control_affine_recovers_plane(georay_provider, run_alg, tmp_path):
    require_backend("control")
    base = surface(48)
    dsm = make_raster(tmp_path / "dsm.tif", base)
    rows_cols = [(5, 5), (5, 40), (40, 5), (40, 40), (22, 22)]
    pts = []
    for r, c in rows_cols:
        x, y = 500000.0 + c + 0.5, 4000000.0 - r - 0.5
        pts.append((x, y, base[r, c] + plane(x, y)))
    from qgis.core import QgsProcessingFeedback

    feedback = QgsProcessingFeedback()
    logged = []
    feedback.pushInfo = logged.append
    results = run_alg("georay:applycontrol", {
        "DSM": dsm, "CONTROL_POINTS": points_layer(pts), "HEIGHT_FIELD": "height_m", "MODE": 2,
        "OUTPUT": str(tmp_path / "out.tif"), "OUTPUT_RESIDUALS": str(tmp_path / "res.csv"),
        "OUTPUT_REPORT": str(tmp_path / "rep.json")}, feedback)
    corrected, nodata, ds = read(results["OUTPUT"])
    rows, cols = np.mgrid[0:48, 0:48]
    expected = base + plane(500000.0 + cols + 0.5, 4000000.0 - rows - 0.5)
    assert np.max(np.abs(corrected - expected)) < 1e-3
    assert results["MODE_USED"] == "affine" and results["K"] == 5
    assert results["RMS_RESIDUAL_M"] < 1e-3 < results["RMS_BEFORE_M"]
    with open(results["OUTPUT_RESIDUALS"]) as handle:
        table = list(csv.DictReader(handle))
    assert [row["id"] for row in table] == [f"P{i}" for i in range(5)]
    assert all(abs(float(row["residual_m"])) < 1e-3 for row in table)
    assert any("Residuals per control point" in line and "P4" in line for line in logged)


def test_apply_control_single_point_removes_constant(georay_provider, run_alg, tmp_path):
    require_backend("control")
    base = surface(32)
    dsm = make_raster(tmp_path / "dsm.tif", base)
    layer = points_layer([(500010.5, 3999989.5, base[10, 10] + 4.25)])
    results = run_alg("georay:applycontrol", {"DSM": dsm, "CONTROL_POINTS": layer, "OUTPUT": str(tmp_path / "o.tif"),
                                              "OUTPUT_RESIDUALS": "TEMPORARY_OUTPUT", "OUTPUT_REPORT": "TEMPORARY_OUTPUT"})
    corrected, _, _ = read(results["OUTPUT"])
    assert np.allclose(corrected - base, 4.25, atol=1e-3)
    assert results["MODE_USED"] == "scalar"


def test_apply_control_missing_height_field_carries_backend_message(georay_provider, run_alg, tmp_path):
    require_backend("control")
    from qgis.core import QgsProcessingException

    dsm = make_raster(tmp_path / "dsm.tif", surface(32))
    layer = points_layer([(500010.5, 3999989.5, 101.0)], fields=("id", "elev"))
    with pytest.raises(QgsProcessingException) as info:
        run_alg("georay:applycontrol", {"DSM": dsm, "CONTROL_POINTS": layer, "HEIGHT_FIELD": "height_m",
                                        "OUTPUT": str(tmp_path / "o.tif"), "OUTPUT_RESIDUALS": "TEMPORARY_OUTPUT",
                                        "OUTPUT_REPORT": "TEMPORARY_OUTPUT"})
    message = str(info.value)
    assert "no height field 'height_m'" in message and "elev" in message
    assert "georay_gcps" not in message and "'gcps'" in message  # the layer's name, not the temporary export
    assert not (tmp_path / "o.tif").exists()


def test_apply_control_collinear_affine_is_refused(georay_provider, run_alg, tmp_path):
    require_backend("control")
    from qgis.core import QgsProcessingException

    base = surface(48)
    dsm = make_raster(tmp_path / "dsm.tif", base)
    pts = [(500000.5 + c, 3999999.5 - c, base[c, c] + 1.0) for c in (5, 15, 25, 35)]
    with pytest.raises(QgsProcessingException, match="collinear") as info:
        run_alg("georay:applycontrol", {"DSM": dsm, "CONTROL_POINTS": points_layer(pts), "MODE": 2,
                                        "OUTPUT": str(tmp_path / "o.tif"), "OUTPUT_RESIDUALS": "TEMPORARY_OUTPUT",
                                        "OUTPUT_REPORT": "TEMPORARY_OUTPUT"})
    assert "--mode scalar" in str(info.value) or "scalar" in str(info.value)
    assert not (tmp_path / "o.tif").exists()


# --------------------------------------------------------------------------------- gauge
def test_gauge_diagnostics_on_pleiades_pair(georay_provider, run_alg, tmp_path):
    require_backend("gauge")
    views = [str(PLEIADES / "img_01.tif"), str(PLEIADES / "img_02.tif")]
    from qgis.core import QgsProcessingFeedback

    feedback, said = QgsProcessingFeedback(), []
    feedback.pushInfo = said.append
    results = run_alg("georay:gaugediagnostics", {"VIEWS": views, "OUTPUT_JSON": str(tmp_path / "g.json")}, feedback)
    report = json.loads(Path(results["OUTPUT_JSON"]).read_text())
    assert len(report["views"]) == 2
    assert results["CONSTANT_RESIDUAL_MAX_PX"] * 1e3 < results["BUMP_RESIDUAL_MIN_PX"]
    answer = "1 control point fixes the datum of these views; 3 well-spread points if you also want the tilt."
    assert results["ANSWER"].startswith(answer) and results["SUMMARY"].startswith(answer)
    mine = [line for line in said if line.startswith("Answer:") or line == "The numbers behind it:" or "(px)" in line]
    assert mine[0].startswith(f"Answer: {answer}") and mine[1] == "The numbers behind it:"


# --------------------------------------------------------------------------------- reconstruct: bad input
def test_reconstruct_refuses_a_view_without_rpc(georay_provider, run_alg, tmp_path):
    from qgis.core import QgsProcessingException

    plain = make_raster(tmp_path / "ortho.tif", surface(16))
    with pytest.raises(QgsProcessingException, match="has no RPC camera") as info:
        run_alg("georay:reconstruct", {"VIEWS": [str(PLEIADES / "img_01.tif"), plain],
                                       "OUTPUT_DSM": str(tmp_path / "d.tif"), "OUTPUT_SIGMA": str(tmp_path / "s.tif")})
    assert "ortho" in str(info.value)
    assert not (tmp_path / "d.tif").exists()


def test_reconstruct_refuses_a_single_view(georay_provider, run_alg, tmp_path):
    from qgis.core import QgsProcessingException

    with pytest.raises(QgsProcessingException, match="at least two views"):
        run_alg("georay:reconstruct", {"VIEWS": [str(PLEIADES / "img_01.tif")],
                                       "OUTPUT_DSM": str(tmp_path / "d.tif"), "OUTPUT_SIGMA": str(tmp_path / "s.tif")})


def test_reconstruct_refuses_bad_reference_view_and_scheduler(georay_provider, run_alg, tmp_path):
    from qgis.core import QgsProcessingException

    views = [str(PLEIADES / "img_01.tif"), str(PLEIADES / "img_02.tif")]
    outs = {"OUTPUT_DSM": str(tmp_path / "d.tif"), "OUTPUT_SIGMA": str(tmp_path / "s.tif")}
    other = make_raster(tmp_path / "other.tif", surface(16))
    with pytest.raises(QgsProcessingException, match="The reference view must be one of the views .*'img_01'"):
        run_alg("georay:reconstruct", {"VIEWS": views, "REFERENCE_VIEW": other, **outs})
    with pytest.raises(QgsProcessingException, match="Scheduler 'dask' is not understood"):
        run_alg("georay:reconstruct", {"VIEWS": views, "SCHEDULER": "dask", **outs})
    with pytest.raises(QgsProcessingException, match="Model file .* does not exist"):
        run_alg("georay:reconstruct", {"VIEWS": views, "MODEL": str(tmp_path / "none.safetensors"), **outs})


def test_rpc_check_reads_gdal_rpc_domain(qgis_app, tmp_path):
    from georay_qgis.rpc_check import rpc_problem

    assert rpc_problem(PLEIADES / "img_01.tif") == ""
    rpc = gdal.Open(str(PLEIADES / "img_01.tif")).GetMetadata("RPC")
    assert rpc_problem(make_raster(tmp_path / "copy.tif", surface(8), rpc=rpc)) == ""
    partial = {k: v for k, v in rpc.items() if k != "LINE_NUM_COEFF"}  # GDAL drops an incomplete RPC
    assert "has no RPC camera" in rpc_problem(make_raster(tmp_path / "partial.tif", surface(8), rpc=partial))
    sidecar = make_raster(tmp_path / "scene.tif", surface(8))
    (tmp_path / "RPC_scene.XML").write_text("<Dimap_Document/>")
    assert rpc_problem(sidecar) == ""
    assert "cannot be read by GDAL" in rpc_problem(tmp_path / "missing.tif")


def test_reconstruct_backend_message_for_view_without_rpc(qgis_app, tmp_path):
    """Past the plugin's own check, the backend's message reaches the user unchanged."""
    require_backend("reconstruct")
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    from georay_qgis.backend import Backend
    from georay_qgis.runner import run_backend

    from .conftest import BACKEND_PYTHON

    plain = make_raster(tmp_path / "ortho.tif", surface(16))
    out = tmp_path / "d.tif"
    with pytest.raises(QgsProcessingException, match="RPC") as info:
        run_backend(Backend((BACKEND_PYTHON, "-m", "georay"), "test"), "reconstruct",
                    ["--images", str(PLEIADES / "img_01.tif"), plain, "--out-dsm", out, "--out-sigma", tmp_path / "s.tif"],
                    QgsProcessingFeedback(), outputs=[out])
    assert "ortho.tif" in str(info.value) and "Traceback" not in str(info.value)
    assert not out.exists()


def test_apply_control_without_any_control_points_layer(georay_provider, run_alg, tmp_path):
    from qgis.core import QgsProcessingException, QgsProject

    QgsProject.instance().clear()
    dsm = make_raster(tmp_path / "dsm.tif", surface(16))
    with pytest.raises(QgsProcessingException, match="GeoRay control-point tool"):
        run_alg("georay:applycontrol", {"DSM": dsm, "OUTPUT": str(tmp_path / "o.tif"),
                                        "OUTPUT_RESIDUALS": "TEMPORARY_OUTPUT", "OUTPUT_REPORT": "TEMPORARY_OUTPUT"})
