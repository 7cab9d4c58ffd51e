"""The pure functions that turn parameters into backend argument lists (nothing is run)."""

import pytest


def test_reconstruct_args_full(qgis_app):
    from georay_qgis.algorithms.reconstruct import reconstruct_args

    args = reconstruct_args(["a.tif", "b.tif", "c.tif"], "dsm.tif", "sigma.tif", reference_view=1,
                            aoi_lonlat=(55.1, -21.2, 55.2, -21.1), resolution_m=0.5, device="cuda",
                            model="/m/x.safetensors", vertical_datum="egm96", scheduler="tcp://host:8786")
    assert args == ["--images", "a.tif", "b.tif", "c.tif", "--reference-view", "1",
                    "--aoi", "55.100000000,-21.200000000,55.200000000,-21.100000000", "--resolution", "0.5",
                    "--device", "cuda", "--model", "/m/x.safetensors", "--vertical-datum", "egm96",
                    "--scheduler", "tcp://host:8786", "--out-dsm", "dsm.tif", "--out-sigma", "sigma.tif"]


def test_reconstruct_args_defaults_and_aoi_file(qgis_app):
    from georay_qgis.algorithms.reconstruct import reconstruct_args

    args = reconstruct_args(["a.tif", "b.tif"], "d.tif", "s.tif", aoi_file="aoi.geojson")
    # what is not given is not passed: the backend owns the defaults
    assert args == ["--images", "a.tif", "b.tif", "--aoi-file", "aoi.geojson", "--out-dsm", "d.tif", "--out-sigma", "s.tif"]
    with pytest.raises(ValueError):
        reconstruct_args(["a.tif"], "d.tif", "s.tif")
    with pytest.raises(ValueError):
        reconstruct_args(["a.tif", "b.tif"], "d.tif", "s.tif", aoi_lonlat=(0, 0, 1, 1), aoi_file="x")


def test_reconstruct_args_pass_the_band_only_when_set(qgis_app):
    from georay_qgis.algorithms.reconstruct import reconstruct_args

    args = reconstruct_args(["a.tif", "b.tif"], "d.tif", "s.tif", band=2)
    assert args == ["--images", "a.tif", "b.tif", "--band", "2", "--out-dsm", "d.tif", "--out-sigma", "s.tif"]
    assert "--band" not in reconstruct_args(["a.tif", "b.tif"], "d.tif", "s.tif")


def test_resolve_model(tmp_path, qgis_app):
    from georay_qgis.algorithms.reconstruct import resolve_model

    assert resolve_model("", str(tmp_path)) is None
    assert resolve_model("big.safetensors", str(tmp_path)) == str(tmp_path / "big.safetensors")
    assert resolve_model("/abs/m.pt", str(tmp_path)) == "/abs/m.pt"
    assert resolve_model("big.safetensors", "") == "big.safetensors"


def test_control_args(qgis_app):
    from georay_qgis.algorithms.applycontrol import control_args

    assert control_args("d.tif", "p.geojson", "height_m", "affine", "o.tif", "r.json") == [
        "--dsm", "d.tif", "--gcps", "p.geojson", "--height-field", "height_m", "--mode", "affine", "--fit", "robust",
        "--out", "o.tif", "--report", "r.json"]
    assert control_args("d.tif", "p.geojson", "h", "auto", "o.tif", "r.json", "least-squares")[9] == "least-squares"


def test_score_args(qgis_app):
    from georay_qgis.algorithms.scoreagainstreference import score_args

    assert score_args("d.tif", "ref.laz", "m.json", "r.html", "e.tif", sigma="s.tif", reference_crs="EPSG:32640",
                      reference_datum="egm96", dsm_datum="ellipsoid", k=1) == [
        "--dsm", "d.tif", "--sigma", "s.tif", "--reference", "ref.laz", "--reference-crs", "EPSG:32640",
        "--reference-datum", "egm96", "--dsm-datum", "ellipsoid", "--k", "1",
        "--out-json", "m.json", "--out-html", "r.html", "--out-error", "e.tif"]
    assert score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif") == [
        "--dsm", "d.tif", "--reference", "ref.tif",  # no --k: the backend reads it from the DSM's tags
        "--out-json", "m.json", "--out-html", "r.html", "--out-error", "e.tif"]


def test_gauge_and_synth_args(qgis_app):
    from georay_qgis.algorithms.gaugediagnostics import gauge_args
    from georay_qgis.algorithms.generatesyntheticscene import synth_args

    assert gauge_args(["a.tif", "b.tif"], "g.json") == ["--images", "a.tif", "b.tif", "--out-json", "g.json"]
    assert gauge_args(["a.tif"], "g.json", 2300) == ["--images", "a.tif", "--height", "2300", "--out-json", "g.json"]
    assert synth_args("L2", 9001, "out", 64, 3) == ["--tier", "L2", "--seed", "9001", "--size", "64", "--views", "3", "--out", "out"]
    assert synth_args("L1", 1, "out") == ["--tier", "L1", "--seed", "1", "--views", "3", "--out", "out"]


def test_backend_argv_appends_json_progress(qgis_app):
    from georay_qgis.backend import Backend

    assert Backend(("/py", "-m", "georay"), "t").argv("score", ["--k", 0]) == [
        "/py", "-m", "georay", "score", "--k", "0", "--progress", "json"]


def test_residual_table(qgis_app):
    from georay_qgis.algorithms.applycontrol import format_table, residual_rows, residual_table

    report = {"points": [{"id": "GCP1", "residual_m": 0.12345, "loo_m": None}, {"id": "GCP2", "residual_m": -0.5, "loo_m": 0.7}]}
    columns, cells = residual_table(residual_rows(report))
    assert columns == ["id", "residual_m", "loo_m"]
    assert cells == [["GCP1", "0.123", ""], ["GCP2", "-0.500", "0.700"]]
    assert format_table(columns, cells).splitlines() == ["GCP1: residual_m 0.123", "GCP2: residual_m -0.500, loo_m 0.700"]
    assert residual_rows({"mode": "scalar"}) == []
