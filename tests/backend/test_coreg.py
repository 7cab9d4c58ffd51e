"""``georay score --coreg nuth-kaab``: xDEM's Nuth & Kääb beside the bounded 3-DoF search (georay.evaluation.coreg_xdem).

The known case: a reference on a 1 m UTM grid (200 × 200) whose surface is analytic — sinusoids
and Gaussian hills, slopes facing every way — and a DSM that is the same surface displaced by a
known t = (t_x, t_y, t_z), evaluated exactly at the displaced coordinates (no resampling).
Both coregistrations must recover t within 0.1 m and agree within 0.1 m.
"""

from __future__ import annotations

import io
import json
import sys
from contextlib import redirect_stdout

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import from_origin

from georay.errors import BadInput
from georay.evaluation.coreg_xdem import check_crs, nuth_kaab, require_xdem
from georay.evaluation.score import score_files
from georay.io import NODATA

EPSG = 32740
X0, Y0 = 340_000.0, 7_660_000.0
SIZE = 200
SHIFT = (1.3, -0.8, 2.0)  # the DSM's displacement from the reference: east, north, up (metres)
HILLS = ((60, -70, 25.0, 20.0), (140, -130, 18.0, 15.0), (100, -40, -12.0, 25.0), (40, -160, 15.0, 12.0),
         (165, -45, 10.0, 10.0))


def terrain(x, y):
    """Heights (metres) at local east/north coordinates (metres): rolling sinusoids plus Gaussian hills and a hollow."""
    z = 50.0 + 8 * np.sin(x / 23.0 + 0.3) * np.cos(y / 31.0) + 5 * np.sin((x + 2 * y) / 17.0) + 3 * np.cos((x - y) / 11.0)
    for cx, cy, height, width in HILLS:
        z = z + height * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * width**2))
    return z


def known_case():
    """(reference, DSM) [SIZE, SIZE]: DSM(x) = reference(x − t_xy) + t_z exactly, with a hole in each."""
    rows, cols = np.mgrid[0:SIZE, 0:SIZE].astype(float)
    east, north = cols + 0.5, -(rows + 0.5)  # pixel centres, metres from the grid's top-left corner
    reference = terrain(east, north)
    dsm = terrain(east - SHIFT[0], north - SHIFT[1]) + SHIFT[2]
    reference[150:170, 20:45] = np.nan
    dsm[30:50, 120:140] = np.nan
    return reference, dsm


def write_raster(path, data, crs=f"EPSG:{EPSG}"):
    data = np.where(np.isfinite(data), data, NODATA).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", width=data.shape[1], height=data.shape[0], count=1, dtype="float32",
                       crs=crs, transform=from_origin(X0, Y0, 1.0, 1.0), nodata=NODATA) as dst:
        dst.write(data, 1)
    return str(path)


@pytest.fixture(scope="module")
def known_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("coreg")
    reference, dsm = known_case()
    return write_raster(folder / "dsm.tif", dsm), write_raster(folder / "reference.tif", reference)


def _vector(shift_m: dict) -> np.ndarray:
    return np.array([shift_m["east"], shift_m["north"], shift_m["up"]])


def test_both_coregistrations_recover_a_known_3d_shift_and_agree(known_files):
    result, inputs, _ = score_files(*known_files, coreg="nuth-kaab")
    al = result.metrics["alignment"]
    bounded, nk = _vector(al["shift_m"]), _vector(al["nuth_kaab"]["shift_m"])
    print(f"bounded search {bounded.round(4)}, Nuth & Kääb {nk.round(4)}, true {SHIFT}")
    assert al["accepted"] and not al["nuth_kaab"]["reason"]
    assert np.all(np.abs(bounded - SHIFT) <= 0.1)
    assert np.all(np.abs(nk - SHIFT) <= 0.1)
    assert np.all(np.abs(nk - bounded) <= 0.1)
    assert _vector(al["nuth_kaab"]["minus_bounded_m"]) == pytest.approx(nk - bounded, abs=1e-9)
    assert 1 <= al["nuth_kaab"]["iterations"] <= al["nuth_kaab"]["max_iterations"]
    assert al["nuth_kaab"]["aligned_mae_m"] < 0.05 and al["nuth_kaab"]["aligned_nmad_m"] < 0.05
    assert inputs["coreg"] == "nuth-kaab"


def test_nuth_kaab_sign_follows_the_bounded_search_convention():
    reference, dsm = known_case()
    transform = from_origin(X0, Y0, 1.0, 1.0)
    there = nuth_kaab(dsm, reference, transform, CRS.from_epsg(EPSG))
    back = nuth_kaab(reference, dsm, transform, CRS.from_epsg(EPSG))  # swapping the rasters reverses t
    assert there.shift_m[0] == pytest.approx(SHIFT[0], abs=0.1) and there.tz_m == pytest.approx(SHIFT[2], abs=0.1)
    assert back.shift_m[0] == pytest.approx(-SHIFT[0], abs=0.1) and back.shift_m[1] == pytest.approx(-SHIFT[1], abs=0.1)
    assert back.tz_m == pytest.approx(-SHIFT[2], abs=0.1)


def test_cli_writes_both_shifts_to_the_json_and_the_report(tmp_path, known_files):
    from georay.cli import main

    out_json, out_html = tmp_path / "s.json", tmp_path / "r.html"
    with redirect_stdout(io.StringIO()):
        code = main(["score", "--progress", "json", "--dsm", known_files[0], "--reference", known_files[1],
                     "--coreg", "nuth-kaab", "--out-json", str(out_json), "--out-html", str(out_html)])
    assert code == 0
    al = json.loads(out_json.read_text())["metrics"]["alignment"]
    assert set(al["nuth_kaab"]) >= {"shift_m", "iterations", "aligned_mae_m", "aligned_nmad_m", "convention"}
    page = out_html.read_text(encoding="utf-8")
    assert "bounded 3-DoF search" in page and "Nuth &amp; Kääb 2011 (xDEM" in page


def test_without_xdem_the_option_is_refused_and_default_scoring_is_unchanged(tmp_path, known_files, monkeypatch):
    from georay.cli import main

    with_xdem = score_files(*known_files)[0].metrics
    monkeypatch.setitem(sys.modules, "xdem", None)  # `import xdem` now raises ImportError
    with pytest.raises(BadInput, match=r"--coreg nuth-kaab needs xDEM.*pip install 'georay\[coreg\]'"):
        require_xdem("nuth-kaab")
    with pytest.raises(BadInput, match="--coreg nuth-kaab"):
        score_files(*known_files, coreg="nuth-kaab")
    out_json = tmp_path / "s.json"
    buf = io.StringIO()
    with redirect_stdout(buf):
        code = main(["score", "--progress", "json", "--dsm", known_files[0], "--reference", known_files[1],
                     "--coreg", "nuth-kaab", "--out-json", str(out_json)])
    error = json.loads(buf.getvalue().splitlines()[-1])
    assert code != 0 and error["kind"] == "BadInput" and "pip install 'georay[coreg]'" in error["message"]
    assert not out_json.exists()
    without_xdem = score_files(*known_files)[0].metrics
    assert "nuth_kaab" not in without_xdem["alignment"]
    assert without_xdem == with_xdem


def test_a_flat_tile_gives_a_reason_not_a_crash():
    flat = np.full((80, 80), 10.0)
    shift = nuth_kaab(flat + 1.0, flat, from_origin(X0, Y0, 1.0, 1.0), CRS.from_epsg(EPSG))
    assert shift.reason.startswith("xDEM could not fit")
    assert shift.to_dict()["shift_m"] == {"east": None, "north": None, "up": None}


def test_a_geographic_crs_is_refused_by_name():
    check_crs(CRS.from_epsg(EPSG))
    with pytest.raises(BadInput, match="projected CRS"):
        check_crs(CRS.from_epsg(4326))
