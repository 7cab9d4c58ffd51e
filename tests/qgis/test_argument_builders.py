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


def test_reconstruct_args_pass_the_next_view_output_only_when_set(qgis_app):
    from georay_qgis.algorithms.reconstruct import reconstruct_args

    args = reconstruct_args(["a.tif", "b.tif"], "d.tif", "s.tif", out_next_view="g.tif")
    assert args == ["--images", "a.tif", "b.tif", "--out-dsm", "d.tif", "--out-sigma", "s.tif", "--out-next-view", "g.tif"]
    assert "--out-next-view" not in reconstruct_args(["a.tif", "b.tif"], "d.tif", "s.tif", out_next_view="")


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


def test_score_args_land_cover_and_water_mask(qgis_app):
    from georay_qgis.algorithms.scoreagainstreference import score_args

    tail = ["--out-json", "m.json", "--out-html", "r.html", "--out-error", "e.tif"]
    assert score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif", k=0, classes="cls.tif",
                      classes_convention="dfc2019", mask_water=True) == [
        "--dsm", "d.tif", "--reference", "ref.tif", "--k", "0",
        "--classes", "cls.tif", "--classes-convention", "dfc2019", "--mask-water", *tail]
    # the convention only when chosen (else the backend reads the raster's tag), the mask only when asked
    assert score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif", classes="cls.tif") == [
        "--dsm", "d.tif", "--reference", "ref.tif", "--classes", "cls.tif", *tail]
    assert score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif", classes="c.tif",
                      classes_convention="georay-synth")[4:8] == ["--classes", "c.tif", "--classes-convention", "georay-synth"]
    for no_classes in (None, ""):
        assert score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif", classes=no_classes, mask_water=False) == [
            "--dsm", "d.tif", "--reference", "ref.tif", *tail]


def test_score_args_refuse_the_water_mask_without_classes(qgis_app):
    from qgis.core import QgsProcessingException

    from georay_qgis.algorithms.scoreagainstreference import classes_problem, score_args

    with pytest.raises(QgsProcessingException, match=r"Leave water out \(Sat-NeRF protocol\) needs a land-cover class raster"):
        score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif", mask_water=True)
    with pytest.raises(QgsProcessingException, match="class raster, and none is given"):
        score_args("d.tif", "ref.tif", "m.json", "r.html", "e.tif", classes_convention="dfc2019")
    assert classes_problem("cls.tif", "dfc2019", True) is None and classes_problem(None) is None


def test_score_class_parameters(georay_provider):
    from qgis.core import QgsApplication, QgsProcessingParameterDefinition

    from georay_qgis.algorithms.scoreagainstreference import CLASS_CONVENTIONS

    alg = QgsApplication.processingRegistry().createAlgorithmById("georay:scoreagainstreference")
    classes, convention, water = (alg.parameterDefinition(n) for n in ("CLASSES", "CLASSES_CONVENTION", "MASK_WATER"))
    assert classes.type() == "raster" and classes.description() == "Land-cover classes (raster layer)"
    assert classes.flags() & QgsProcessingParameterDefinition.FlagOptional
    assert convention.type() == "enum" and convention.defaultValue() == 0
    assert [value for value, _ in CLASS_CONVENTIONS] == ["", "dfc2019", "georay-synth"]  # the backend's CONVENTIONS
    assert convention.options()[0].startswith("as recorded in the raster")
    assert water.type() == "boolean" and water.defaultValue() is False and "Sat-NeRF" in water.description()
    for parameter in (classes, convention, water):
        assert parameter.flags() & QgsProcessingParameterDefinition.FlagAdvanced


@pytest.fixture()
def score_inputs(tmp_path):
    from .conftest import make_raster, surface

    truth = surface(32)
    return {"DSM": make_raster(tmp_path / "dsm.tif", truth + 1.0), "REFERENCE": make_raster(tmp_path / "ref.tif", truth),
            "OUTPUT_JSON": str(tmp_path / "m.json"), "OUTPUT_HTML": str(tmp_path / "r.html"),
            "OUTPUT_ERROR": str(tmp_path / "e.tif")}


@pytest.fixture()
def backend_args(monkeypatch):
    """The argument lists the algorithm would give the backend; the backend itself never starts."""
    from georay_qgis.algorithms.scoreagainstreference import ScoreAgainstReferenceAlgorithm

    seen = []

    def run_backend(self, args, feedback, outputs=()):
        from qgis.core import QgsProcessingException

        seen.append(list(args))
        raise QgsProcessingException("backend not started in this test")

    monkeypatch.setattr(ScoreAgainstReferenceAlgorithm, "run_backend", run_backend)
    return seen


@pytest.mark.parametrize("params, message", [
    ({"MASK_WATER": True}, r"Leave water out \(Sat-NeRF protocol\) needs a land-cover class raster"),
    ({"CLASSES_CONVENTION": 1}, "class raster, and none is given"),
])
def test_score_refuses_the_water_mask_without_classes_before_the_backend(georay_provider, run_alg, score_inputs,
                                                                         backend_args, params, message):
    from qgis.core import QgsProcessingException

    with pytest.raises(QgsProcessingException, match=message):
        run_alg("georay:scoreagainstreference", {**score_inputs, **params})
    assert backend_args == []  # refused before the backend starts


def test_score_passes_the_class_raster_to_the_backend(georay_provider, run_alg, score_inputs, backend_args, tmp_path):
    from qgis.core import QgsProcessingException

    from .conftest import make_raster

    classes = make_raster(tmp_path / "cls.tif", [[2.0, 9.0], [6.0, 5.0]], pixel_m=16.0, nodata=None)
    for params, expected in (
        ({"CLASSES": classes, "CLASSES_CONVENTION": 2, "MASK_WATER": True},
         ["--classes", classes, "--classes-convention", "georay-synth", "--mask-water"]),
        ({"CLASSES": classes}, ["--classes", classes]),
        ({}, []),
    ):
        backend_args.clear()
        with pytest.raises(QgsProcessingException, match="backend not started"):
            run_alg("georay:scoreagainstreference", {**score_inputs, **params})
        (args,) = backend_args
        given = args[args.index("--reference") + 2:args.index("--out-json")]
        assert given == expected, params


def test_score_refuses_the_class_raster_as_an_output(georay_provider, run_alg, score_inputs, backend_args, tmp_path):
    from qgis.core import QgsProcessingException

    from .conftest import make_raster

    classes = make_raster(tmp_path / "cls.tif", [[2.0, 9.0], [6.0, 5.0]], pixel_m=16.0, nodata=None)
    with pytest.raises(QgsProcessingException, match="land-cover classes"):
        run_alg("georay:scoreagainstreference", {**score_inputs, "CLASSES": classes, "OUTPUT_ERROR": classes})
    assert backend_args == []


def _stratum(nmad, le90, n):
    return {"n_val": n, "n_eval": n, "nmad_m": nmad, "le90_m": le90, "rmse_m": None if nmad is None else 2 * nmad}


FIELD_JSON = {  # a hand-made georay score JSON with the field's keys (metrics.abs / aln / strata / water_mask)
    "k": 0,
    "headline": {"abs_mae_m": 1.5, "abs_bias_m": -0.1234, "abs_rmse_m": 1.3089, "abs_nmad_m": 0.5449,
                 "abs_le90_m": 1.8049, "aln_nmad_m": 0.4251, "aln_le90_m": 1.2049,
                 "completeness_1_pct": 81.6, "correctness_1_pct": 90.4},
    "metrics": {
        "abs": {"bias_mean_m": -0.1234, "bias_median_m": -0.0951, "rmse_m": 1.3089, "nmad_m": 0.5449, "le90_m": 1.8049,
                "z68_m": 0.9, "z90_m": 1.8049, "completeness_pct": {"0.5": 50.0, "1": 78.4, "3": 95.0},
                "correctness_pct": {"0.5": 55.0, "1": 83.2, "3": 97.0}},
        "aln": {"bias_mean_m": 0.0312, "bias_median_m": -0.001, "rmse_m": 1.0011, "nmad_m": 0.4251, "le90_m": 1.2049,
                "completeness_pct": {"0.5": 60.0, "1": 81.6, "3": 96.0}, "correctness_pct": {"0.5": 65.0, "1": 90.4, "3": 98.0}},
        "alignment": {"accepted": True, "reason": ""},
        "strata": {
            "slope": {"bins_deg": [0, 5, 10, 25, 45], "undefined_cells": 0,
                      "abs": {"0-5": _stratum(0.3, 0.9, 900), "25-45": _stratum(2.0, 5.0, 50), "45+": _stratum(1.1, 3.1, 12)},
                      "aln": {"0-5": _stratum(0.25, 0.8, 900), "5-10": _stratum(0.4, 1.0, 300),
                              "10-25": _stratum(1.8749, 4.4449, 120), "45+": _stratum(None, None, 0)}},
            "cover": {"groups": ["ground", "vegetation", "building", "water", "bridge"], "unlabelled_cells": 3,
                      "abs": {"ground": _stratum(0.3, 0.9, 700), "building": _stratum(9.0, 9.0, 100)},
                      "aln": {"ground": _stratum(0.28, 0.85, 700), "vegetation": _stratum(1.2, 2.5, 200),
                              "building": _stratum(0.9, 2.0, 100), "water": _stratum(None, None, 0),
                              "bridge": _stratum(None, None, 0)}},
        },
        "water_mask": {"applied": True, "excluded_cells": 412, "protocol": "Sat-NeRF: water cells left out of every metric"},
    },
}


def test_field_lines_give_every_figure(qgis_app):
    from georay_qgis.algorithms.scoreagainstreference import field_lines

    assert field_lines(FIELD_JSON) == [
        "Absolute: bias −0.12 m (median −0.10 m), RMSE 1.31 m, NMAD 0.54 m, LE90 1.80 m; "
        "completeness at 1 m 78 %, correctness at 1 m 83 %",
        "Aligned: bias +0.03 m (median 0.00 m), RMSE 1.00 m, NMAD 0.43 m, LE90 1.20 m; "
        "completeness at 1 m 82 %, correctness at 1 m 90 %",
        # the aligned frame's strata; a bin or class with no scored cell (NMAD None) is never the worst
        "Worst slope bin by NMAD (aligned frame): 10–25° — NMAD 1.87 m, LE90 4.44 m, 120 cells",
        "Worst land-cover class by NMAD (aligned frame): vegetation — NMAD 1.20 m, LE90 2.50 m, 200 cells",
        "Water left out of every metric (Sat-NeRF protocol): 412 cells",
    ]


def test_field_lines_with_one_class_no_classes_rejected_alignment_or_no_field_metrics(qgis_app):
    import copy

    from georay_qgis.algorithms.scoreagainstreference import field_lines

    document = copy.deepcopy(FIELD_JSON)
    metrics = document["metrics"]
    metrics["strata"]["cover"]["aln"] = {"ground": _stratum(0.31, 0.9, 700), "water": _stratum(None, None, 0)}
    metrics["water_mask"] = {"applied": False, "excluded_cells": 0}
    metrics["alignment"] = {"accepted": False, "reason": "no better than the absolute frame"}
    metrics["strata"]["slope"]["aln"] = {"0-5": _stratum(0.2, 0.5, 10), "45+": _stratum(3.456, 7.0, 5)}
    lines = field_lines(document)
    assert len(lines) == 4
    assert lines[1].endswith("(alignment not accepted: no better than the absolute frame; the aligned frame is the absolute one)")
    assert lines[2] == "Worst slope bin by NMAD (aligned frame): ≥ 45° — NMAD 3.46 m, LE90 7.00 m, 5 cells"
    assert lines[3] == "Only land-cover class scored (aligned frame): ground — NMAD 0.31 m, LE90 0.90 m, 700 cells"
    del metrics["strata"]["cover"]  # no class raster given
    assert field_lines(document)[2:] == [lines[2]]
    # only the headline (no metrics.abs / aln): its keys stand in; an undefined figure reads n/a
    headline_only = {"headline": {**FIELD_JSON["headline"], "abs_le90_m": None}}
    assert field_lines(headline_only) == [
        "Absolute: bias −0.12 m, RMSE 1.31 m, NMAD 0.54 m, LE90 n/a; completeness at 1 m n/a, correctness at 1 m n/a",
        "Aligned: bias n/a, RMSE n/a, NMAD 0.43 m, LE90 1.20 m; completeness at 1 m 82 %, correctness at 1 m 90 %",
    ]
    # a JSON from before the field's metrics: nothing (the Metrics lines still list the headline)
    assert field_lines({"headline": {"abs_mae_m": 1.0}, "metrics": {"abs": {"mae_m": 1.0}}}) == []
    assert field_lines(None) == []


def test_headline_labels_cover_the_field_keys(qgis_app):
    from georay_qgis.algorithms.scoreagainstreference import HEADLINE, headline_lines

    lines = headline_lines(FIELD_JSON["headline"])
    assert "Abs. NMAD (m): 0.5449" in lines and "Aln. LE90 (m): 1.205" in lines
    assert "Completeness at 1 m, aligned (%): 81.6" in lines
    assert {"abs_bias_m", "abs_rmse_m", "abs_nmad_m", "abs_le90_m", "aln_nmad_m", "aln_le90_m",
            "completeness_1_pct", "correctness_1_pct"} <= set(HEADLINE)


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


def test_field_lines_say_the_regional_blunders_and_whether_sigma_flags_them(qgis_app):
    import copy

    from georay_qgis.algorithms.scoreagainstreference import field_lines

    document = copy.deepcopy(FIELD_JSON)
    blunders = {"threshold_m": 10.0, "min_cells": 100, "sigma": True, "regions": 2, "region_cells": 1234,
                "unflagged_regions": 1, "unflagged_cells": 300}
    document["metrics"]["blunders"] = blunders
    assert field_lines(document)[-1] == (
        "Regional blunders (error > 10 m, ≥ 100 cells): 2 (1234 cells); σ leaves 1 area(s) of 300 cells unflagged "
        "(σ under a third of the error): look at the error layer there")
    document["metrics"]["blunders"] = {**blunders, "unflagged_regions": 0}
    assert field_lines(document)[-1].endswith("σ flags all of them (σ ≥ a third of the error)")
    document["metrics"]["blunders"] = {**blunders, "regions": 0}
    assert field_lines(document)[-1] == "Regional blunders (error > 10 m, ≥ 100 cells): none"
    document["metrics"]["blunders"] = {**blunders, "sigma": False}
    assert field_lines(document)[-1].endswith("no σ given to say whether it warns of them")
