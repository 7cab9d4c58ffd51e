"""DSM inputs default to the newest GeoRay DSM; σ / error rasters given as a DSM are refused;
Apply Control says which fit it used; Score reads k from the DSM."""

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

from .conftest import make_raster, require_backend, surface
from .test_algorithms import points_layer


@pytest.fixture()
def project_layers(qgis_app, tmp_path):
    """σ (first), truth, an older DSM, a newer corrected DSM and its hidden hillshade twin, in the project."""
    from qgis.core import QgsMapLayer, QgsProject, QgsRasterLayer

    from georay_qgis.styles import ROLE_PROPERTY, TWIN_PROPERTY

    base = surface(32)
    files = {
        "sigma": make_raster(tmp_path / "sigma.tif", np.full(base.shape, 2.0), tags={"GEORAY_PRODUCT": "SIGMA"}),
        "truth": make_raster(tmp_path / "truth.tif", base),
        "dsm": make_raster(tmp_path / "dsm.tif", base + 3.0, tags={"GEORAY_PRODUCT": "DSM", "GEORAY_CONTROL_K": "0"}),
        "corrected": make_raster(tmp_path / "dsm_k3.tif", base, tags={
            "GEORAY_PRODUCT": "DSM", "GEORAY_CONTROL_K": "3", "GEORAY_CONTROL_POINTS": "3"}),
        "error": make_raster(tmp_path / "error.tif", np.zeros(base.shape), tags={"GEORAY_ERROR": "DSM - reference"}),
    }
    os.utime(files["dsm"], (1_000_000, 1_000_000))  # written before the corrected DSM
    project = QgsProject.instance()
    project.clear()
    layers = {name: QgsRasterLayer(path, name, "gdal") for name, path in files.items()}
    shade = QgsRasterLayer(files["corrected"], "corrected hillshade", "gdal")
    shade.setCustomProperty(ROLE_PROPERTY, "hillshade")
    shade.setCustomProperty(TWIN_PROPERTY, layers["corrected"].id())
    shade.setFlags(shade.flags() | QgsMapLayer.Private)
    layers["hillshade"] = shade
    project.addMapLayers(list(layers.values()))
    yield layers
    project.clear()


def test_dsm_defaults_pick_the_newest_georay_dsm(georay_provider, project_layers):
    from qgis.core import QgsApplication

    registry = QgsApplication.processingRegistry()
    score = registry.createAlgorithmById("georay:scoreagainstreference")
    control = registry.createAlgorithmById("georay:applycontrol")
    assert score.parameterDefinition("DSM").defaultValue() == project_layers["corrected"].id()
    assert control.parameterDefinition("DSM").defaultValue() == project_layers["dsm"].id()  # not yet corrected


def test_dsm_default_is_what_the_dialog_shows(georay_provider, project_layers):
    from processing.gui.AlgorithmDialog import AlgorithmDialog
    from qgis.core import QgsApplication

    dialog = AlgorithmDialog(QgsApplication.processingRegistry().createAlgorithmById("georay:applycontrol"))
    try:
        wrapper = dialog.mainWidget().wrappers["DSM"]
        assert wrapper.parameterValue() in (project_layers["dsm"].id(), project_layers["dsm"].source())
    finally:
        dialog.close()


@pytest.mark.parametrize("alg, what", [("georay:applycontrol", "σ raster"), ("georay:scoreagainstreference", "σ raster")])
def test_sigma_as_dsm_is_refused(georay_provider, run_alg, project_layers, tmp_path, alg, what):
    from qgis.core import QgsProcessingException

    params = {"DSM": project_layers["sigma"].id(), "OUTPUT": str(tmp_path / "o.tif"),
              "CONTROL_POINTS": points_layer([(500010.5, 3999989.5, 100.0)]),
              "REFERENCE": project_layers["truth"].id(), "OUTPUT_JSON": str(tmp_path / "m.json"),
              "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")}
    with pytest.raises(QgsProcessingException, match=f"'sigma' is a GeoRay {what}") as info:
        run_alg(alg, params)
    assert "Pick a DSM, e.g. 'corrected'" in str(info.value)
    assert not (tmp_path / "o.tif").exists() and not (tmp_path / "m.json").exists()


def test_error_raster_and_hillshade_twin_as_inputs(georay_provider, project_layers):
    from qgis.core import QgsProcessingException, QgsProject

    from georay_qgis.dsm_inputs import dsm_input, sigma_input

    project = QgsProject.instance()
    with pytest.raises(QgsProcessingException, match="'error' is a GeoRay error raster"):
        dsm_input(project_layers["error"], project)
    assert dsm_input(project_layers["hillshade"], project) is project_layers["corrected"]  # the twin stands for its DSM
    assert dsm_input(project_layers["truth"], project) is project_layers["truth"]  # any other raster as given
    with pytest.raises(QgsProcessingException, match="'dsm' is a GeoRay DSM, not a σ"):
        sigma_input(project_layers["dsm"], project)


# --------------------------------------------------------------------------------- item 3: the fit, plainly
THREE_POINT_REPORT = {
    "mode": "affine", "fit_requested": "robust", "fit": "least-squares",
    "fit_reason": "least-squares (the robust fit needs 5+ points for a plane; 3 given)",
    "loo_note": "leave-one-out impossible: 3 point(s) fit a plane exactly, so no point is left to check the "
                "correction with; add points to check it",
    "points": [{"id": f"P{i}", "residual_m": 0.0, "loo_m": None} for i in range(3)],
}


def test_fit_lines_say_which_fit_and_that_nothing_is_left_to_check(qgis_app):
    from georay_qgis.algorithms.applycontrol import LOO_NONE, fit_lines, mark_unchecked, residual_table

    info, warnings = fit_lines(THREE_POINT_REPORT)
    assert info == []
    assert warnings[0].startswith("Fit used: least-squares (the robust fit needs 5+ points for a plane; 3 given).")
    assert "You asked for the robust fit; it is not what was applied." in warnings[0]
    assert "Nothing is left to check the plane with" in warnings[1] and "needs 5+ points for a plane" in warnings[1]
    columns, cells = residual_table(mark_unchecked(THREE_POINT_REPORT["points"], THREE_POINT_REPORT))
    assert all(row[columns.index("loo_m")] == LOO_NONE for row in cells)
    info, warnings = fit_lines({**THREE_POINT_REPORT, "fit": "robust", "fit_reason": "robust (requested)", "loo_note": None})
    assert info == ["Fit used: robust (requested)."] and warnings == []


def test_three_points_affine_run_says_it_plainly(georay_provider, run_alg, tmp_path):
    require_backend("control")
    from qgis.core import QgsProcessingFeedback

    base = surface(32)
    dsm = make_raster(tmp_path / "dsm.tif", base)
    pts = [(500000.0 + c + 0.5, 4000000.0 - r - 0.5, base[r, c] + 2.0) for r, c in ((3, 3), (3, 28), (28, 15))]
    feedback, warned = QgsProcessingFeedback(), []
    feedback.pushWarning = warned.append
    results = run_alg("georay:applycontrol", {"DSM": dsm, "CONTROL_POINTS": points_layer(pts), "MODE": 2,
                                              "OUTPUT": str(tmp_path / "o.tif")}, feedback)  # residuals, report: temporary
    assert results["FIT_USED"] == "least-squares" and results["MODE_USED"] == "affine"
    assert any("Nothing is left to check the plane with" in line for line in warned)
    with open(results["OUTPUT_RESIDUALS"]) as handle:
        assert {row["loo_m"] for row in csv.DictReader(handle)} == {"none (nothing left to check with)"}
    assert json.loads(Path(results["OUTPUT_REPORT"]).read_text())["k"] == 3


# --------------------------------------------------------------------------------- item 10: k from the DSM
def test_score_reads_k_from_the_corrected_dsm(georay_provider, run_alg, tmp_path):
    require_backend("control")
    require_backend("score")
    base = surface(32)
    dsm = make_raster(tmp_path / "dsm.tif", base + 3.0, tags={"GEORAY_PRODUCT": "DSM", "GEORAY_CONTROL_K": "0"})
    reference = make_raster(tmp_path / "truth.tif", base)
    pts = [(500000.0 + c + 0.5, 4000000.0 - r - 0.5, base[r, c]) for r, c in ((4, 4), (20, 25))]
    corrected = run_alg("georay:applycontrol", {"DSM": dsm, "CONTROL_POINTS": points_layer(pts),
                                                "OUTPUT": str(tmp_path / "dsm_k2.tif")})["OUTPUT"]
    out = {"OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html"), "OUTPUT_ERROR": str(tmp_path / "e.tif")}
    results = run_alg("georay:scoreagainstreference", {"DSM": corrected, "REFERENCE": reference, **out})
    assert json.loads(Path(results["OUTPUT_JSON"]).read_text())["k"] == 2
    out = {key: value.replace(".", "_raw.") for key, value in out.items()}
    raw = run_alg("georay:scoreagainstreference", {"DSM": dsm, "REFERENCE": reference, **out})
    assert json.loads(Path(raw["OUTPUT_JSON"]).read_text())["k"] == 0
