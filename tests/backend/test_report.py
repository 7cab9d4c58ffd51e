"""The score report's plain words (summary, glossary, guard checks) on constructed metric dicts."""

import re

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from georay.evaluation import report
from georay.evaluation.report_words import sigma_sentence, summary_sentences, tile_summary_sentences
from georay.evaluation.uncertainty import uncertainty_metrics


def metrics(cov68=68.0, rf=98.0, accepted=True):
    checks = {"overlap": True, "interior": True, "distinct": None if accepted else False, "no_worse": True}
    return {
        "k": 0, "counts": {"omega_val": 10000, "omega_eval": 9400, "pixels": 10000}, "coverage_pct": 94.0,
        "abs": {"mae_m": 2.345, "rmse_m": 3.1, "median_m": -1.9, "nmad_m": 1.2, "n": 9400},
        "aln": {"mae_m": 0.61, "rmse_m": 0.9, "median_m": 0.0, "nmad_m": 0.5, "n": 9300},
        "alignment": {"accepted": accepted, "reason": "" if accepted else "the fit hardly depends on the horizontal shift",
                      "checks": checks, "shift_m": {"east": 0.5, "north": -0.25, "up": -1.9}, "max_shift_m": 4.0},
        "reg": 1.0 if accepted else 0.0, "pag_c_pct": {"2.5": 91.0, "7.5": 99.0}, "pag_c_abs_pct": {"2.5": 60.0, "7.5": 97.0},
        "rf_pct": rf, "edges": {"edge_mae_m": 1.5, "edge_mae_abs_m": 2.5, "smooth_mae_m": 0.5},
        "uncertainty": None if cov68 is None else {
            "abs": {"nll": 1.4, "interval_coverage_pct": {"0.683": cov68, "0.95": 97.0}, "ause_m": 0.2},
            "relief": {"nll": 1.2, "interval_coverage_pct": {"0.683": 70.0, "0.95": 96.0}, "ause_m": 0.1}},
    }


@pytest.mark.parametrize("cov68, words", [
    (92.0, "σ is about twice too cautious here: 92 % of the errors fall inside ±1σ"),
    (80.0, "σ is about 1.3 times too cautious here: 80 % of the errors fall inside ±1σ"),
    (69.0, "σ can be trusted here: 69 % of the errors fall inside ±1σ (68 % if σ were right)."),
    (60.0, "σ can be trusted here: 60 %"),
    (30.0, "σ is too confident here: only 30 % of the errors fall inside ±1σ (68 % if σ were right); "
           "the errors are about 3 times as large as σ says."),
    (100.0, "too cautious"),
    (None, "No σ raster was scored"),
])
def test_sigma_sentence(cov68, words):
    assert words in sigma_sentence(cov68)


def test_summary_says_height_offset_relief_coverage_and_sigma():
    lines = summary_sentences(metrics(cov68=92.0))
    assert lines[0] == "Absolute heights are off by 2.35 m on average; overall the DSM lies 1.90 m below the reference (median error)."
    assert lines[1].startswith("Shifted by +0.50 m east, -0.25 m north and -1.90 m up (alignment accepted), it is off by 0.61 m")
    assert lines[2].startswith("91 % of the reference's pixels have a DSM height within 2.5 m of it after the alignment")
    assert lines[3] == "The relief matches: the DSM's height spread is 98 % of the reference's on the same pixels."
    assert lines[4] == "The DSM has a height for 94 % of the 10,000 pixels where the reference has one."
    assert lines[5].startswith("σ is about twice too cautious here")


def test_summary_of_a_rejected_alignment_and_flattened_relief_without_sigma():
    lines = summary_sentences(metrics(cov68=None, rf=71.0, accepted=False))
    assert any("No alignment was accepted (the fit hardly depends on the horizontal shift)" in line for line in lines)
    assert any(line.startswith("The relief is flattened: the DSM's height spread is 71 %") for line in lines)
    assert lines[-1].startswith("No σ raster was scored")
    assert "exaggerated" in " ".join(summary_sentences(metrics(rf=130.0)))
    assert "undefined" in " ".join(summary_sentences(metrics(rf=None)))


def test_tile_summary_from_tile_means():
    means = {key: {"mean": value, "ci95": [value, value]} for key, value in
             (("abs_mae_m", 1.2), ("rf_pct", 104.0), ("coverage_pct", 99.0), ("cov68_pct", 40.0))}
    lines = tile_summary_sentences("georay", 3, means)
    assert lines[0] == "georay (3 tiles): absolute heights are off by 1.20 m on average per tile."
    assert "too confident" in lines[-1] and "matches" in lines[1] and "99 %" in lines[2]


def _text(page):
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", page))


def test_single_report_opens_with_the_summary_and_keeps_every_number(tmp_path):
    dsm = tmp_path / "dsm.tif"
    with rasterio.open(dsm, "w", driver="GTiff", width=4, height=4, count=1, dtype="float32", crs="EPSG:32631",
                       transform=from_origin(500000, 4000000, 1, 1)) as ds:
        ds.write(np.zeros((1, 4, 4), "float32"))
        ds.update_tags(GEORAY_MODEL="georay:georay-small.safetensors", GEORAY_PRODUCT="DSM")
    inputs = {"dsm": {"path": str(dsm), "vertical_datum": "egm96", "vertical_datum_source": "tag"},
              "sigma": None, "reference": {"path": "lidar.laz", "kind": "point cloud", "crs": "EPSG:32631"},
              "grid": {"width": 4}, "k": 0, "max_shift_m": 4.0}
    error = np.linspace(-3, 3, 100).reshape(10, 10)
    scored = metrics(cov68=92.0)
    scored["uncertainty"] = uncertainty_metrics(error.ravel(), np.full(100, 3.0))  # σ too cautious: all inside ±1σ
    page = report.single_report(scored, inputs, error, error)
    text = _text(page)
    assert text.index("In short") < text.index("Inputs and datums") < text.index("Metrics") < text.index("Glossary")
    assert "σ is about 3 times too cautious here: 100 % of the errors fall inside ±1σ" in text
    assert "model: georay:georay-small.safetensors" in text and re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d · scored with GeoRay", text)
    assert "vertical datum: egm96; vertical datum source: tag" in text and "lidar.laz" in text
    for term in ("PAG^c", "RF", "AUSE", "NLL"):
        assert f"{term} " in text[text.index("Glossary"):]
    assert "Coverage (of the pixels where the reference has a height)" in text
    assert "the best shift lies inside the search window, not on its edge: passed" in text
    assert "x/y is observable): does not apply" in text and '"interior"' not in page.split("All inputs")[0]
    for label, _, path in report.METRIC_ROWS:  # every number of the table is still there
        value = report.metric(scored, path)
        assert value is None or report._fmt(value) in text, label


def test_error_scale_rule():
    assert report.error_range_m(np.linspace(-0.3, 0.3, 50)) == 1.0
    assert report.error_range_m(np.linspace(-2.2, 2.2, 100)) == pytest.approx(2.5)
    assert report.error_range_m(np.r_[np.zeros(99), 400.0, np.nan]) == 1.0
    assert report.error_range_m(np.full(10, np.nan)) == 1.0
    assert report.error_range_m(np.linspace(-40, 40, 100)) == pytest.approx(40.0)


def test_summary_names_the_regional_blunders_and_whether_sigma_flags_them():
    base = {"threshold_m": 10.0, "min_cells": 100, "sigma": True, "regions": 2, "region_cells": 1234,
            "unflagged_regions": 1, "unflagged_cells": 300}
    m = metrics()
    m["blunders"] = base
    line = next(x for x in summary_sentences(m) if "region" in x)
    assert line == ("2 regions of 100 pixels or more off by more than 10 m (1,234 pixels); in 1 area of 300 pixels σ "
                    "is under a third of the error, so σ does not warn of them: look at the error map there.")
    m["blunders"] = {**base, "unflagged_regions": 0, "unflagged_cells": 0}
    assert "σ flags them" in " ".join(summary_sentences(m))
    m["blunders"] = {**base, "regions": 0, "region_cells": 0, "unflagged_regions": 0}
    assert "No region of 100 pixels or more off by more than 10 m." in summary_sentences(m)
