"""SatGauge scoring (georay.evaluation.score, georay.evaluation.reference, georay.evaluation.report, `georay score`) on hand-built cases.

Every raster is made in the test: a smooth hilly surface with box buildings on a 1 m UTM grid
(EPSG:32740, Réunion, where the EGM96 undulation is about 2.6 m).
"""

from __future__ import annotations

import io
import json
import os
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import from_origin

from georay.errors import BadInput
from georay.evaluation.alignment import align
from georay.evaluation.reference import read_tiles
from georay.evaluation.score import discontinuity_mask, score_arrays, score_files
from georay.evaluation.summary import sign_flip_p, summarize_tiles
from georay.evaluation.uncertainty import ause
from georay.io import NODATA

EPSG = 32740
X0, Y0 = 340_000.0, 7_660_000.0
SIZE = 64


def surface(cols, rows, buildings=True):
    """Heights (m above the ellipsoid) at fractional pixel coordinates: hills, a slope, boxes."""
    z = 40.0 + 8.0 * np.sin(cols / 9.0) * np.cos(rows / 11.0) + 0.2 * cols
    if buildings:
        inside = ((cols % 30) > 10) & ((cols % 30) < 22) & ((rows % 28) > 8) & ((rows % 28) < 20)
        z = z + np.where(inside, 12.0, 0.0)
    return z


def grid_coords(n=SIZE):
    rows, cols = np.mgrid[0:n, 0:n].astype(float)
    return cols, rows


def write_raster(path, data, crs=f"EPSG:{EPSG}", transform=None, tags=None, nodata=NODATA):
    """A float32 GeoTIFF of ``data`` (NaN → nodata)."""
    data = np.where(np.isfinite(data), data, nodata).astype(np.float32)
    transform = transform or from_origin(X0, Y0, 1.0, 1.0)
    with rasterio.open(path, "w", driver="GTiff", width=data.shape[1], height=data.shape[0], count=1,
                       dtype="float32", crs=crs, transform=transform, nodata=nodata) as dst:
        dst.write(data, 1)
        if tags:
            dst.update_tags(**tags)
    return str(path)


@pytest.fixture(scope="module")
def truth():
    cols, rows = grid_coords()
    return surface(cols, rows)


def test_constant_offset_abs_mae_3_and_alignment_removes_it(truth):
    m = score_arrays(truth + 3.0, truth, (1.0, 1.0)).metrics
    assert m["abs"]["mae_m"] == pytest.approx(3.0, abs=1e-9)
    assert m["aln"]["mae_m"] == pytest.approx(0.0, abs=1e-6)
    assert m["alignment"]["accepted"] and m["reg"] == 1.0
    assert m["alignment"]["shift_m"]["up"] == pytest.approx(3.0, abs=1e-9)
    assert m["pag_c_abs_pct"]["2.5"] == 0.0 and m["pag_c_abs_pct"]["7.5"] == 100.0
    assert m["pag_c_pct"]["2.5"] == 100.0
    assert m["k"] == 0


@pytest.mark.parametrize("east_px, north_px", [(2.0, 0.0), (1.5, -0.75)])
def test_alignment_finds_a_horizontal_shift_within_a_quarter_pixel(east_px, north_px):
    cols, rows = grid_coords()
    ref = surface(cols, rows)
    dsm = surface(cols - east_px, rows + north_px)  # the DSM moved east_px east and north_px north
    m = score_arrays(dsm, ref, (1.0, 1.0), max_shift_m=6.0).metrics
    al = m["alignment"]
    assert al["accepted"], al["reason"]
    assert abs(al["shift_m"]["east"] - east_px) <= 0.25
    assert abs(al["shift_m"]["north"] - north_px) <= 0.25
    assert m["aln"]["mae_m"] < 0.5 * m["abs"]["mae_m"]


def test_alignment_guard_rejects_flat_tiles_and_shifts_beyond_the_window():
    cols, rows = grid_coords()
    flat = np.full(cols.shape, 50.0)
    rng = np.random.default_rng(3)
    noisy = flat + rng.normal(0, 0.5, flat.shape)
    al = align(noisy, flat, (1.0, 1.0), 6.0)
    assert not al.accepted and al.checks["distinct"] is False
    ref = surface(cols, rows)
    far = surface(cols - 9.0, rows)  # 9 px east, window ±4 m
    al = align(far, ref, (1.0, 1.0), 4.0)
    assert not al.accepted and al.checks["interior"] is False
    m = score_arrays(far, ref, (1.0, 1.0), max_shift_m=4.0).metrics
    assert m["reg"] == 0.0 and m["aln"]["mae_m"] == m["abs"]["mae_m"]  # a rejected registration earns nothing


def test_half_nodata_gives_coverage_50_and_pag_at_most_50(truth):
    dsm = truth.copy()
    dsm[:, : SIZE // 2] = np.nan
    m = score_arrays(dsm, truth, (1.0, 1.0)).metrics
    assert m["coverage_pct"] == pytest.approx(50.0)
    assert m["counts"]["omega_val"] == SIZE * SIZE and m["counts"]["omega_eval"] == SIZE * SIZE // 2
    for key in ("2.5", "7.5"):
        assert m["pag_c_pct"][key] <= 50.0
        assert m["pag_c_pct"][key] == pytest.approx(50.0)


def test_relief_fidelity_and_discontinuity_error(truth):
    mean = truth.mean()
    m = score_arrays(mean + 0.5 * (truth - mean), truth, (1.0, 1.0), max_shift_m=0).metrics
    assert m["rf_pct"] == pytest.approx(50.0, rel=1e-9)
    edges = discontinuity_mask(truth)
    assert 0 < edges.sum() < 0.5 * edges.size
    from scipy.ndimage import uniform_filter

    blurred = uniform_filter(truth, 5, mode="nearest")  # a DSM with soft walls
    e = score_arrays(blurred, truth, (1.0, 1.0), max_shift_m=0).metrics["edges"]
    assert e["edge_mae_m"] > 5 * e["smooth_mae_m"]


def test_oracle_sigma_gives_ause_zero_and_a_random_sigma_does_not(truth):
    rng = np.random.default_rng(0)
    err = rng.normal(0.0, 1.0, truth.shape) * rng.uniform(0.2, 3.0, truth.shape)
    area, curve, oracle = ause(np.abs(err).ravel(), np.abs(err).ravel())
    assert area == pytest.approx(0.0, abs=1e-12) and np.allclose(curve, oracle)
    m = score_arrays(truth + err, truth, (1.0, 1.0), sigma=np.abs(err), max_shift_m=0).metrics
    assert m["uncertainty"]["abs"]["ause_m"] == pytest.approx(0.0, abs=1e-12)
    m = score_arrays(truth + err, truth, (1.0, 1.0), sigma=rng.uniform(0.5, 1.5, truth.shape), max_shift_m=0).metrics
    assert m["uncertainty"]["abs"]["ause_m"] > 0.1


def test_gaussian_errors_with_true_sigma_are_calibrated():
    rng = np.random.default_rng(1)
    n = 200
    ref = np.full((n, n), 10.0) + np.linspace(0, 30, n)[None, :]
    sigma = rng.uniform(0.3, 2.0, (n, n))
    dsm = ref + rng.normal(0.0, 1.0, (n, n)) * sigma
    unc = score_arrays(dsm, ref, (1.0, 1.0), sigma=sigma, max_shift_m=0).metrics["uncertainty"]
    for frame in ("abs", "relief"):
        assert abs(unc[frame]["interval_coverage_pct"]["0.683"] - 68.3) <= 1.0
        assert abs(unc[frame]["interval_coverage_pct"]["0.95"] - 95.0) <= 1.0
    expected_nll = np.mean(0.5 * np.log(2 * np.pi * sigma**2)) + 0.5
    assert unc["abs"]["nll"] == pytest.approx(expected_nll, abs=0.03)
    overconfident = score_arrays(dsm, ref, (1.0, 1.0), sigma=0.5 * sigma, max_shift_m=0).metrics["uncertainty"]
    assert overconfident["abs"]["interval_coverage_pct"]["0.683"] < 45.0


def test_tile_summary_means_bootstrap_and_paired_comparison():
    rows = []
    for t, base in enumerate([1.0, 2.0, 3.0, 4.0, 5.0]):
        rows.append({"method": "a", "tile": f"t{t}", "abs_mae_m": base, "reg": 1.0})
        rows.append({"method": "b", "tile": f"t{t}", "abs_mae_m": base + 2.0 + 0.1 * t, "reg": float(t % 2)})
    s = summarize_tiles(rows)
    a = s["methods"]["a"]["means"]["abs_mae_m"]
    assert a["mean"] == pytest.approx(3.0) and a["ci95"][0] < 3.0 < a["ci95"][1]
    assert s["methods"]["b"]["means"]["reg"]["mean"] == pytest.approx(0.4)
    pair = s["paired"][0]["metrics"]["abs_mae_m"]
    assert pair["mean_diff"] == pytest.approx(-2.2) and pair["a_better"] == 5
    assert -2.4 <= pair["ci95"][0] <= pair["ci95"][1] <= -2.0
    assert pair["p_value"] == pytest.approx(2 / 32)  # all 5 signs agree: 2 of 2^5 sign patterns as extreme
    assert sign_flip_p(np.array([1.0, -1.0, 1.0, -1.0])) == 1.0


# --- files: references in other CRSs, point clouds, datums, bad input ----------------------------

def _write_laz(path, heights, crs):
    """A LAZ of ``heights`` on the test grid: the surface as top return, a ground return 4 m
    lower in every cell, and one high-noise point (class 18) 300 m up."""
    import laspy
    from pyproj import CRS as ProjCRS

    cols, rows = grid_coords()
    x = X0 + cols + 0.5
    y = Y0 - rows - 0.5
    xs = np.concatenate([x.ravel(), x.ravel() + 0.2, [x[5, 5]]])
    ys = np.concatenate([y.ravel(), y.ravel() - 0.2, [y[5, 5]]])
    zs = np.concatenate([heights.ravel(), heights.ravel() - 4.0, [heights[5, 5] + 300.0]])
    cls = np.concatenate([np.full(heights.size, 6), np.full(heights.size, 2), [18]]).astype(np.uint8)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = [0.001, 0.001, 0.001]
    header.offsets = [X0, Y0 - SIZE, 0.0]
    if crs:
        header.add_crs(ProjCRS.from_user_input(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z, las.classification = xs, ys, zs, cls
    las.write(str(path))
    return str(path)


def test_laz_reference_scores_like_the_same_surface_as_a_raster(tmp_path, truth):
    laz = _write_laz(tmp_path / "ref.laz", truth, f"EPSG:{EPSG}")

    dsm_values = truth + np.random.default_rng(2).normal(0, 0.7, truth.shape)
    dsm = write_raster(tmp_path / "dsm.tif", dsm_values)
    ref_tif = write_raster(tmp_path / "ref.tif", truth)
    from_laz, info, _ = score_files(dsm, laz, max_shift_m=0)
    from_tif, _, _ = score_files(dsm, ref_tif, max_shift_m=0)
    assert info["reference"]["kind"] == "point cloud" and info["reference"]["crs"] == f"EPSG:{EPSG}"
    for key in ("mae_m", "rmse_m", "median_m"):
        assert from_laz.metrics["abs"][key] == pytest.approx(from_tif.metrics["abs"][key], abs=2e-3)
    assert from_laz.metrics["coverage_pct"] == 100.0


def test_raster_reference_in_another_crs_is_warped_onto_the_dsm_grid(tmp_path):
    from rasterio.warp import transform as warp_transform

    cols, rows = grid_coords()
    smooth = surface(cols, rows, buildings=False)
    dsm = write_raster(tmp_path / "dsm.tif", smooth)
    # the same surface sampled on a lon/lat grid 0.5x the DSM's pixel, covering it with margin
    lon, lat = warp_transform(CRS.from_epsg(EPSG), CRS.from_epsg(4326), [X0 - 10, X0 + SIZE + 10], [Y0 + 10, Y0 - SIZE - 10])
    n = 200
    dlon, dlat = (lon[1] - lon[0]) / n, (lat[0] - lat[1]) / n
    glon, glat = np.meshgrid(lon[0] + dlon * (np.arange(n) + 0.5), lat[0] - dlat * (np.arange(n) + 0.5))
    gx, gy = warp_transform(CRS.from_epsg(4326), CRS.from_epsg(EPSG), glon.ravel(), glat.ravel())
    ref = surface(np.asarray(gx).reshape(n, n) - X0 - 0.5, Y0 - np.asarray(gy).reshape(n, n) - 0.5, buildings=False)
    ref_path = write_raster(tmp_path / "ref_ll.tif", ref, crs="EPSG:4326", transform=from_origin(lon[0], lat[0], dlon, dlat))
    result, inputs, _ = score_files(dsm, ref_path, max_shift_m=0)
    assert inputs["reference"]["crs"] == "EPSG:4326" and inputs["reference"]["resampling"] != "none (same grid)"
    assert result.metrics["coverage_pct"] == 100.0
    assert result.metrics["abs"]["mae_m"] < 0.05


def test_egm96_reference_against_ellipsoidal_dsm_scores_like_one_datum(tmp_path, truth):
    from georay.camera.geodesy import geoid_undulation, utm_to_lonlat

    cols, rows = grid_coords()
    lon, lat = utm_to_lonlat(X0 + cols + 0.5, Y0 - rows - 0.5, EPSG)
    undulation = geoid_undulation(lon, lat)
    assert 1.0 < float(undulation.mean()) < 40.0  # EGM96 N near Réunion is about 2.6 m
    dsm_values = truth + 0.4 * np.sin(cols)
    dsm = write_raster(tmp_path / "dsm.tif", dsm_values, tags={"VERTICAL_DATUM": "ellipsoid"})
    ref_ell = write_raster(tmp_path / "ref_ell.tif", truth)
    ref_egm = write_raster(tmp_path / "ref_egm.tif", truth - undulation, tags={"VERTICAL_DATUM": "egm96"})
    ref_egm_untagged = write_raster(tmp_path / "ref_egm_plain.tif", truth - undulation)
    one_datum, _, _ = score_files(dsm, ref_ell, max_shift_m=0)
    converted, inputs, _ = score_files(dsm, ref_egm, max_shift_m=0)
    by_option, _, _ = score_files(dsm, ref_egm_untagged, reference_datum="egm96", max_shift_m=0)
    unconverted, _, _ = score_files(dsm, ref_egm_untagged, max_shift_m=0)
    assert inputs["reference"]["vertical_datum"] == "egm96" and inputs["reference"]["vertical_datum_source"] == "tag"
    assert inputs["dsm"]["vertical_datum"] == "ellipsoid"
    for r in (converted, by_option):
        assert r.metrics["abs"]["mae_m"] == pytest.approx(one_datum.metrics["abs"]["mae_m"], abs=1e-3)
    assert unconverted.metrics["abs"]["mae_m"] == pytest.approx(float(undulation.mean()), abs=0.3)
    # a LAZ whose header CRS is compound (UTM 40S + EGM96 height) is converted from its header
    laz = _write_laz(tmp_path / "ref_egm.laz", truth - undulation, "EPSG:32740+5773")
    from_laz, laz_inputs, _ = score_files(dsm, laz, max_shift_m=0)
    assert laz_inputs["reference"]["vertical_datum_source"] == "crs"
    assert laz_inputs["reference"]["crs"] == "EPSG:32740+5773"
    assert from_laz.metrics["abs"]["mae_m"] == pytest.approx(one_datum.metrics["abs"]["mae_m"], abs=2e-3)
    # and both in EGM96: the DSM declared orthometric against the EGM96 reference
    dsm_egm = write_raster(tmp_path / "dsm_egm.tif", dsm_values - undulation, tags={"VERTICAL_DATUM": "egm96"})
    both_egm, _, _ = score_files(dsm_egm, ref_egm, max_shift_m=0)
    assert both_egm.metrics["abs"]["mae_m"] == pytest.approx(one_datum.metrics["abs"]["mae_m"], abs=1e-3)


def test_tiles_from_a_folder_pair_methods_by_subfolder(tmp_path, truth):
    for method, offset in (("good", 0.5), ("bad", 2.0)):
        (tmp_path / method).mkdir()
        for t in range(2):
            write_raster(tmp_path / method / f"t{t}_dsm.tif", truth + offset + 0.1 * t)
    for t in range(2):
        write_raster(tmp_path / f"t{t}_reference.tif", truth)
    rows = read_tiles(tmp_path)
    assert sorted((r["method"], r["tile"]) for r in rows) == [("bad", "t0"), ("bad", "t1"), ("good", "t0"), ("good", "t1")]
    assert all(r["reference"].endswith(f"{r['tile']}_reference.tif") for r in rows)


def _run_cli(argv):
    from georay.cli import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        code = main(argv)
    events = [json.loads(line) for line in buf.getvalue().splitlines() if line.strip()]
    return code, events


def test_cli_single_dsm_writes_json_html_and_error_raster(tmp_path, truth):
    rng = np.random.default_rng(4)
    sigma = rng.uniform(0.5, 1.5, truth.shape)
    dsm_values = truth + 2.0 + rng.normal(0, 1, truth.shape) * sigma
    dsm_values[:4, :4] = np.nan
    dsm = write_raster(tmp_path / "dsm.tif", dsm_values)
    sig = write_raster(tmp_path / "sigma.tif", sigma)
    ref = write_raster(tmp_path / "ref.tif", truth)
    out = {k: str(tmp_path / f"out.{k}") for k in ("json", "html")}
    err_path = str(tmp_path / "error.tif")
    code, events = _run_cli(["score", "--progress", "json", "--dsm", dsm, "--sigma", sig, "--reference", ref, "--k", "1",
                             "--max-shift-m", "4", "--out-json", out["json"], "--out-html", out["html"], "--out-error", err_path])
    assert code == 0, events[-1]
    result = events[-1]
    assert result["event"] == "result"
    doc = json.load(open(out["json"]))
    assert result["outputs"]["abs_mae_m"] == pytest.approx(doc["metrics"]["abs"]["mae_m"])
    assert doc["k"] == 1 and doc["metrics"]["k"] == 1 and doc["inputs"]["reference"]["vertical_datum"] == "ellipsoid"
    assert 60 < doc["metrics"]["uncertainty"]["relief"]["interval_coverage_pct"]["0.683"] < 77
    page = open(out["html"], encoding="utf-8").read()
    assert page.count("data:image/png;base64,") == 4 and 'src="http' not in page and "<link" not in page
    assert "Abs. MAE" in page and "Inputs and datums" in page
    with rasterio.open(err_path) as src:
        err = src.read(1)
        assert src.nodata == NODATA and src.dtypes[0] == "float32"
        assert np.all(err[:4, :4] == NODATA)
        expected = (dsm_values - truth).astype(np.float32)
        assert np.allclose(err[4:, 4:], expected[4:, 4:], atol=1e-4)


def test_cli_tiles_csv_gives_rows_means_and_comparison(tmp_path, truth):
    ref = write_raster(tmp_path / "ref.tif", truth)
    lines = ["dsm,sigma,reference,method,tile"]
    for t in range(3):
        for method, offset in (("a", 1.0), ("b", 3.0)):
            path = write_raster(tmp_path / f"{method}{t}.tif", truth + offset + 0.2 * t)
            lines.append(f"{os.path.basename(path)},,{os.path.basename(ref)},{method},t{t}")
    (tmp_path / "tiles.csv").write_text("\n".join(lines) + "\n")
    out_json = str(tmp_path / "tiles.json")
    (tmp_path / "errors").mkdir()
    code, events = _run_cli(["score", "--tiles", str(tmp_path / "tiles.csv"), "--max-shift-m", "0", "--out-json", out_json,
                             "--out-html", str(tmp_path / "tiles.html"), "--out-error", str(tmp_path / "errors")])
    assert code == 0, events[-1]
    assert sorted(os.listdir(tmp_path / "errors")) == sorted(f"{m}_t{t}_error.tif" for m in "ab" for t in range(3))
    page = (tmp_path / "tiles.html").read_text(encoding="utf-8")
    assert "Paired comparison" in page and "Tile means" in page and page.count("data:image/png;base64,") == 1
    doc = json.load(open(out_json))
    assert len(doc["rows"]) == 6
    assert doc["summary"]["methods"]["a"]["means"]["abs_mae_m"]["mean"] == pytest.approx(1.2, abs=1e-5)
    pair = doc["summary"]["paired"][0]
    assert (pair["a"], pair["b"]) == ("a", "b")
    assert pair["metrics"]["abs_mae_m"]["mean_diff"] == pytest.approx(-2.0, abs=1e-5)
    assert events[-1]["outputs"]["methods"]["b"]["abs_mae_m"] == pytest.approx(3.2, abs=1e-5)


def _bad(tmp_path, argv, *needles):
    """Run the CLI expecting a BadInput naming ``needles``; no output file may appear."""
    before = set(os.listdir(tmp_path))
    out = [str(tmp_path / "o.json"), str(tmp_path / "o.html"), str(tmp_path / "o_err.tif")]
    code, events = _run_cli(["score", *argv, "--out-json", out[0], "--out-html", out[1], "--out-error", out[2]])
    assert code == 2 and events[-1]["event"] == "error" and events[-1]["kind"] == "BadInput", events[-1]
    for needle in needles:
        assert needle in events[-1]["message"], events[-1]["message"]
    assert set(os.listdir(tmp_path)) == before
    return events[-1]["message"]


def test_bad_inputs_are_named_and_leave_no_output(tmp_path, truth):
    dsm = write_raster(tmp_path / "dsm.tif", truth)
    far = write_raster(tmp_path / "far.tif", truth, transform=from_origin(X0 + 5000, Y0, 1.0, 1.0))
    empty = write_raster(tmp_path / "empty.tif", np.full(truth.shape, np.nan))
    no_crs = tmp_path / "nocrs.tif"
    with rasterio.open(no_crs, "w", driver="GTiff", width=SIZE, height=SIZE, count=1, dtype="float32") as dst:
        dst.write(truth.astype(np.float32), 1)
    small_sigma = write_raster(tmp_path / "sigma_small.tif", np.ones((32, 32)))
    _bad(tmp_path, ["--dsm", dsm, "--reference", far], "far.tif", "does not overlap")
    _bad(tmp_path, ["--dsm", dsm, "--reference", empty], "empty.tif", "no valid height")
    _bad(tmp_path, ["--dsm", dsm, "--reference", str(no_crs)], "nocrs.tif", "no CRS")
    _bad(tmp_path, ["--dsm", str(no_crs), "--reference", dsm], "nocrs.tif", "no CRS")
    _bad(tmp_path, ["--dsm", dsm, "--reference", dsm, "--sigma", small_sigma], "sigma_small.tif", "another grid")
    _bad(tmp_path, ["--dsm", dsm, "--reference", dsm, "--reference-crs", "EPSG:999999"], "--reference-crs")
    _bad(tmp_path, ["--dsm", dsm, "--reference", str(tmp_path / "missing.laz")], "missing.laz", "does not exist")
    las_no_crs = _write_laz(tmp_path / "nocrs.laz", truth, None)
    _bad(tmp_path, ["--dsm", dsm, "--reference", las_no_crs], "nocrs.laz", "no CRS", "--reference-crs")
    _bad(tmp_path, ["--dsm", dsm, "--reference", las_no_crs, "--reference-crs", "EPSG:32739"], "nocrs.laz", "does not overlap")
    with pytest.raises(BadInput, match="max-shift"):
        score_files(dsm, dsm, max_shift_m=-1)


def _classes(path, shape, transform=None):
    """A DFC2019 class raster on the test grid: ground, a building block, a pond in the top-left corner."""
    codes = np.full(shape, 2, np.uint8)
    codes[20:40, 30:50] = 6
    codes[:10, :10] = 9
    with rasterio.open(path, "w", driver="GTiff", width=shape[1], height=shape[0], count=1, dtype="uint8",
                       crs=f"EPSG:{EPSG}", transform=transform or from_origin(X0, Y0, 1.0, 1.0)) as dst:
        dst.write(codes, 1)
    return str(path)


def test_cli_classes_and_mask_water_write_the_field_metrics(tmp_path, truth):
    dsm_values = truth + 1.5
    dsm_values[:10, :10] += 30.0  # the pond: far off, and masked out
    dsm = write_raster(tmp_path / "dsm.tif", dsm_values)
    ref = write_raster(tmp_path / "ref.tif", truth)
    classes = _classes(tmp_path / "cls.tif", truth.shape)
    out_json, out_html = str(tmp_path / "s.json"), str(tmp_path / "s.html")
    code, events = _run_cli(["score", "--progress", "json", "--dsm", dsm, "--reference", ref, "--classes", classes,
                             "--mask-water", "--max-shift-m", "0", "--out-json", out_json, "--out-html", out_html])
    assert code == 0, events[-1]
    doc = json.load(open(out_json))
    m = doc["metrics"]
    for frame in ("abs", "aln"):
        assert {"bias_mean_m", "bias_median_m", "rmse_m", "nmad_m", "le90_m", "z68_m", "z90_m",
                "completeness_pct", "correctness_pct"} <= set(m[frame])
        assert set(m[frame]["completeness_pct"]) == set(m[frame]["correctness_pct"]) == {"0.5", "1", "3"}
    assert m["abs"]["bias_mean_m"] == pytest.approx(1.5, abs=1e-4) and m["abs"]["le90_m"] == pytest.approx(1.5, abs=1e-4)
    assert m["abs"]["completeness_pct"] == {"0.5": 0.0, "1": 0.0, "3": 100.0}
    assert m["water_mask"]["applied"] and m["water_mask"]["excluded_cells"] == 100
    assert m["counts"]["omega_val"] == SIZE * SIZE - 100 and doc["inputs"]["mask_water"] is True
    assert list(m["strata"]["slope"]["abs"]) == ["0-5", "5-10", "10-25", "25-45", "45+"]
    cover = m["strata"]["cover"]["abs"]
    assert (cover["building"]["n_val"], cover["water"]["n_val"], cover["ground"]["n_val"]) == (400, 0, SIZE * SIZE - 500)
    assert doc["inputs"]["classes"]["convention"] == "dfc2019" and doc["inputs"]["classes"]["code_counts"]["9"] == 100
    outputs = events[-1]["outputs"]
    assert outputs["abs_bias_m"] == pytest.approx(1.5, abs=1e-4) and "completeness_1_pct" in outputs
    assert doc["headline"]["abs_le90_m"] == pytest.approx(1.5, abs=1e-4)
    page = open(out_html, encoding="utf-8").read()
    assert "By land cover (--classes), aligned frame" in page and "Water masked (Sat-NeRF protocol): 100" in page
    assert "What the field reports" in page and "Water was left out of every figure" in page


def test_class_raster_problems_are_named(tmp_path, truth):
    dsm = write_raster(tmp_path / "dsm.tif", truth)
    far = _classes(tmp_path / "far_cls.tif", truth.shape, from_origin(X0 + 5000, Y0, 1.0, 1.0))
    _bad(tmp_path, ["--dsm", dsm, "--reference", dsm, "--mask-water"], "--mask-water needs --classes")
    _bad(tmp_path, ["--dsm", dsm, "--reference", dsm, "--classes", far], "--classes", "far_cls.tif", "does not overlap")
    _bad(tmp_path, ["--tiles", str(tmp_path), "--classes", far], "'classes' column")


def test_real_s2p_dsm_against_itself_moved_by_a_warped_sub_pixel_shift(tmp_path):
    """Real steep terrain with holes (the S2P DSM of the Pleiades pair): the reference is the same
    DSM georeferenced 1.25 m east, 0.75 m south and 4 m up, warped by GDAL onto the DSM grid."""
    from rasterio.transform import Affine
    from rasterio.windows import Window

    from .conftest import PAIR

    source = PAIR / "s2p_dsm.tif"
    if not source.is_file():
        pytest.skip(f"{source} is not available")
    with rasterio.open(source) as src:
        window = Window(200, 200, 256, 256)
        heights = src.read(1, window=window)
        transform = src.window_transform(window)
        crs = src.crs
    assert 0.01 < np.isnan(heights).mean() < 0.5
    dsm = write_raster(tmp_path / "dsm.tif", heights, crs=crs, transform=transform)
    ref = write_raster(tmp_path / "ref.tif", heights + 4.0, crs=crs, transform=Affine.translation(1.25, -0.75) * transform)
    result, inputs, _ = score_files(dsm, ref, max_shift_m=5.0)
    al = result.metrics["alignment"]
    assert inputs["reference"]["resampling"] == "bilinear"
    assert al["accepted"], al["reason"]
    # the DSM sits 1.25 m west, 0.75 m north and 4 m below the reference: t = (−1.25, +0.75, −4)
    assert abs(al["shift_m"]["east"] + 1.25) <= 0.125 and abs(al["shift_m"]["north"] - 0.75) <= 0.125
    assert al["shift_m"]["up"] == pytest.approx(-4.0, abs=0.05)
    assert result.metrics["aln"]["mae_m"] < 0.1 < 4.0 < result.metrics["abs"]["mae_m"]


def test_garbage_with_a_las_signature_is_refused_at_once_by_its_header(tmp_path, truth):
    """``LASF`` + 4000 random bytes used to hang laspy (a billion VLRs read past the end of the file,
    memory growing by gigabytes); the header is now checked against the file first."""
    import struct
    import time

    dsm = write_raster(tmp_path / "dsm.tif", truth)
    garbage = tmp_path / "garbage.las"
    garbage.write_bytes(b"LASF" + np.random.default_rng(0).bytes(4000))
    t0 = time.monotonic()
    _bad(tmp_path, ["--dsm", dsm, "--reference", str(garbage), "--reference-crs", f"EPSG:{EPSG}"],
         "garbage.las", "not a valid LAS/LAZ file", "version")
    assert time.monotonic() - t0 < 10.0
    # a real header that promises more points than the file holds
    good = Path(_write_laz(tmp_path / "ref.las", truth, f"EPSG:{EPSG}")).read_bytes()
    inflated = bytearray(good)
    struct.pack_into("<Q", inflated, 247, 10**12)
    (tmp_path / "inflated.las").write_bytes(bytes(inflated))
    _bad(tmp_path, ["--dsm", dsm, "--reference", str(tmp_path / "inflated.las")], "inflated.las", "1000000000000 points",
         "do not fit")


@pytest.mark.parametrize("tags, given, expected", [
    ({"GEORAY_CONTROL_K": "3", "GEORAY_CONTROL_POINTS": "3"}, None, 3),  # a DSM corrected by georay control
    ({"GEORAY_CONTROL_K": "0"}, None, 0),  # straight from georay reconstruct
    ({"GEORAY_CONTROL_K": "0", "GEORAY_CONTROL_POINTS": "4"}, None, 4),  # written before the control writer's fix
    ({"GEORAY_CONTROL_K": "3"}, "5", 5),  # --k overrides the tag
])
def test_cli_reads_the_control_budget_from_the_dsm_tags(tmp_path, truth, tags, given, expected):
    dsm = write_raster(tmp_path / "dsm.tif", truth + 1.0, tags=tags)
    ref = write_raster(tmp_path / "ref.tif", truth)
    out = str(tmp_path / "score.json")
    code, events = _run_cli(["score", "--progress", "json", "--dsm", dsm, "--reference", ref, "--out-json", out]
                            + (["--k", given] if given else []))
    assert code == 0, events[-1]
    doc = json.load(open(out))
    assert doc["k"] == doc["metrics"]["k"] == events[-1]["outputs"]["k"] == expected
    assert doc["inputs"]["k_source"] == ("given" if given else "the DSM's tags")
