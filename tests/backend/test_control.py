"""Ground control (georay.evaluation.control, `georay control`) on hand-built DSMs and point files."""

from __future__ import annotations

import csv
import json
import os
import shutil
import sqlite3
import struct
import subprocess

import numpy as np
import pytest
import rasterio

from georay.camera.geodesy import utm_to_lonlat
from georay.errors import BadInput
from georay.evaluation.control import choose_mode, control_dsm
from georay.evaluation.control_points import gpkg_point, read_points
from georay.io import NODATA

from .test_score import EPSG, SIZE, X0, Y0, _run_cli, grid_coords, surface, write_raster

PLANE = (4.0, 2e-3, -3e-3)  # a + b·x + c·y injected, x, y in EPSG:32740 metres


def plane(x, y):
    a, b, c = PLANE
    return a + b * (x - X0) + c * (y - Y0)


@pytest.fixture
def scene(tmp_path):
    cols, rows = grid_coords()
    truth = surface(cols, rows)
    x, y = X0 + cols + 0.5, Y0 - rows - 0.5
    return tmp_path, truth, x, y


def write_geojson(path, lon, lat, heights, field="h", crs=None):
    features = [{"type": "Feature", "id": f"p{i}", "geometry": {"type": "Point", "coordinates": [float(a), float(b)]},
                 "properties": {field: float(h)}} for i, (a, b, h) in enumerate(zip(lon, lat, heights))]
    doc = {"type": "FeatureCollection", "features": features}
    if crs:
        doc["crs"] = {"type": "name", "properties": {"name": crs}}
    path.write_text(json.dumps(doc))
    return str(path)


def write_gpkg(path, x, y, heights, srs_id, field="height"):
    """A minimal GeoPackage point layer written by hand (OGC 12-128r18): the tables GDAL requires."""
    con = sqlite3.connect(path)
    con.execute("PRAGMA application_id = 1196444487")
    con.execute("PRAGMA user_version = 10200")
    con.execute("CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT NOT NULL, srs_id INTEGER PRIMARY KEY, organization TEXT NOT NULL, "
                "organization_coordsys_id INTEGER NOT NULL, definition TEXT NOT NULL, description TEXT)")
    from pyproj import CRS

    con.executemany("INSERT INTO gpkg_spatial_ref_sys VALUES (?,?,?,?,?,?)", [
        ("Undefined cartesian SRS", -1, "NONE", -1, "undefined", None),
        ("Undefined geographic SRS", 0, "NONE", 0, "undefined", None),
        ("WGS 84 geodetic", 4326, "EPSG", 4326, CRS.from_epsg(4326).to_wkt("WKT1_GDAL"), None),
        ("UTM", srs_id, "EPSG", srs_id, CRS.from_epsg(srs_id).to_wkt("WKT1_GDAL"), None),
    ])
    con.execute("CREATE TABLE gpkg_contents (table_name TEXT NOT NULL PRIMARY KEY, data_type TEXT NOT NULL, identifier TEXT UNIQUE, "
                "description TEXT DEFAULT '', last_change DATETIME NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')), "
                "min_x DOUBLE, min_y DOUBLE, max_x DOUBLE, max_y DOUBLE, srs_id INTEGER)")
    con.execute("CREATE TABLE gpkg_geometry_columns (table_name TEXT NOT NULL, column_name TEXT NOT NULL, "
                "geometry_type_name TEXT NOT NULL, srs_id INTEGER NOT NULL, z TINYINT NOT NULL, m TINYINT NOT NULL, "
                "CONSTRAINT pk_geom_cols PRIMARY KEY (table_name, column_name))")
    con.execute(f'CREATE TABLE gcps (fid INTEGER PRIMARY KEY AUTOINCREMENT, geom POINT, "{field}" REAL, name TEXT)')
    con.execute("INSERT INTO gpkg_contents (table_name, data_type, identifier, srs_id) VALUES ('gcps','features','gcps',?)", (srs_id,))
    con.execute("INSERT INTO gpkg_geometry_columns VALUES ('gcps','geom','POINT',?,0,0)", (srs_id,))
    for i, (a, b, h) in enumerate(zip(x, y, heights)):
        # header: GP, version 0, flags 0b00000011 (little endian, envelope [minx,maxx,miny,maxy])
        blob = b"GP" + bytes([0, 0b011]) + struct.pack("<i", srs_id) + struct.pack("<4d", a, a, b, b)
        blob += struct.pack("<BIdd", 1, 1, a, b)
        con.execute(f'INSERT INTO gcps (geom, "{field}", name) VALUES (?,?,?)', (blob, float(h), f"g{i}"))
    con.commit()
    con.close()
    return str(path)


def _pick(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.choice(SIZE, n, replace=False), rng.choice(SIZE, n, replace=False)


def test_injected_plane_is_recovered_from_ten_points(scene):
    tmp, truth, x, y = scene
    dsm_values = truth + plane(x, y)
    dsm_values[:3, :3] = np.nan
    dsm = write_raster(tmp / "dsm.tif", dsm_values, tags={"VERTICAL_DATUM": "ellipsoid", "MODEL": "test"})
    r, c = _pick(10)
    lon, lat = utm_to_lonlat(x[r, c], y[r, c], EPSG)
    gcps = write_geojson(tmp / "gcps.geojson", lon, lat, truth[r, c])  # RFC 7946: lon/lat WGS84
    out = tmp / "out.tif"
    report = control_dsm(dsm, gcps, "h", out)
    assert report["mode"] == "affine" and report["k"] == 10
    alpha, beta, gamma = (report["correction"]["plane"][k] for k in ("alpha_m", "beta_m_per_unit", "gamma_m_per_unit"))
    a, b, c_ = PLANE
    assert beta == pytest.approx(-b, abs=1e-6) and gamma == pytest.approx(-c_, abs=1e-6)
    assert alpha + beta * X0 + gamma * Y0 == pytest.approx(-a, abs=1e-3)
    assert report["rms_residual_m"] < 1e-3 and report["loo_rms_m"] < 1e-3 and report["rms_before_m"] > 1.0
    with rasterio.open(dsm) as src, rasterio.open(out) as dst:
        assert (dst.crs, dst.transform, dst.shape, dst.dtypes, dst.nodata) == (src.crs, src.transform, src.shape, src.dtypes, src.nodata)
        got = dst.read(1)
        tags = dst.tags()
    assert np.all(got[:3, :3] == NODATA)
    ok = np.isfinite(dsm_values)
    assert np.allclose(got[ok], truth[ok].astype(np.float32), atol=1e-3)
    assert tags["MODEL"] == "test" and tags["GEORAY_CONTROL_MODE"] == "affine" and tags["CONTROL_BUDGET_K"] == "10"
    assert tags["GEORAY_CONTROL_K"] == tags["GEORAY_CONTROL_POINTS"] == "10"  # not the reconstruct writer's "0"
    assert tags["GEORAY_CONTROL_CRS"] == f"EPSG:{EPSG}"
    assert json.loads(tags["GEORAY_CONTROL_PLANE"])["beta"] == pytest.approx(-b, abs=1e-6)


def test_robust_fit_rejects_blunders_that_tilt_a_least_squares_plane(scene):
    tmp, truth, x, y = scene
    dsm_values = truth + plane(x, y)
    dsm = write_raster(tmp / "dsm_b.tif", dsm_values, tags={"VERTICAL_DATUM": "ellipsoid"})
    r, c = _pick(10, seed=4)
    h = truth[r, c] + np.random.default_rng(1).normal(0.0, 0.2, 10)  # 0.2 m point noise
    h[2] += 41.0  # two blunders (a DSM spike under a point, a mistyped height)
    h[7] -= 26.0
    lon, lat = utm_to_lonlat(x[r, c], y[r, c], EPSG)
    gcps = write_geojson(tmp / "gcps_b.geojson", lon, lat, h)
    robust = control_dsm(dsm, gcps, "h", tmp / "robust.tif")
    plain = control_dsm(dsm, gcps, "h", tmp / "ls.tif", fit="least-squares")
    assert robust["fit"] == "robust" and plain["fit"] == "least-squares"
    ids = [p["id"] for p in robust["points"]]
    assert sorted(robust["rejected"]) == sorted([ids[2], ids[7]]) and plain["rejected"] == []
    ok = np.isfinite(dsm_values)
    with rasterio.open(tmp / "robust.tif") as a, rasterio.open(tmp / "ls.tif") as b:
        err_robust = np.abs(a.read(1)[ok] - truth[ok]).mean()
        err_plain = np.abs(b.read(1)[ok] - truth[ok]).mean()
        assert a.tags()["GEORAY_CONTROL_FIT"] == "robust"
    assert err_robust < 0.25 and err_plain > 2.0
    assert robust["rms_residual_m"] < 0.4  # over the points kept
    # too few points to tell a blunder: the robust fit is least squares
    few = write_geojson(tmp / "gcps_f.geojson", lon[:4], lat[:4], h[:4])
    assert control_dsm(dsm, few, "h", tmp / "f.tif", fit="robust")["rejected"] == []


def test_one_point_removes_a_constant(scene):
    tmp, truth, x, y = scene
    dsm = write_raster(tmp / "dsm.tif", truth + 7.25)
    lon, lat = utm_to_lonlat(x[20, 30], y[20, 30], EPSG)
    path = tmp / "one.csv"
    path.write_text(f"id,lon,lat,elev\nA,{float(lon)!r},{float(lat)!r},{float(truth[20, 30])!r}\n")
    code, events = _run_cli(["control", "--dsm", dsm, "--gcps", str(path), "--height-field", "elev", "--out",
                             str(tmp / "out.tif"), "--report", str(tmp / "r.json")])
    assert code == 0, events[-1]
    out = events[-1]["outputs"]
    assert out["mode"] == "scalar" and out["k"] == 1
    assert out["coefficients"]["a_m"] == pytest.approx(-7.25, abs=1e-4)
    with rasterio.open(tmp / "out.tif") as src:
        assert np.allclose(src.read(1), truth.astype(np.float32), atol=1e-3)
    report = json.load(open(tmp / "r.json"))
    assert report["points"][0]["id"] == "A" and report["points"][0]["loo_m"] is None


def test_collinear_points_are_refused_in_affine_mode_and_auto_falls_back(scene):
    tmp, truth, x, y = scene
    dsm = write_raster(tmp / "dsm.tif", truth + plane(x, y))
    idx = np.array([5, 15, 30, 50])
    path = tmp / "line.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "h"])
        for i in idx:
            w.writerow([x[i, i], y[i, i], truth[i, i]])  # on the diagonal: collinear
    before = set(os.listdir(tmp))
    code, events = _run_cli(["control", "--dsm", dsm, "--gcps", str(path), "--gcps-crs", f"EPSG:{EPSG}", "--height-field", "h",
                             "--mode", "affine", "--out", str(tmp / "out.tif"), "--report", str(tmp / "r.json")])
    assert code == 2 and events[-1]["kind"] == "BadInput"
    msg = events[-1]["message"]
    assert "collinear" in msg and "--mode scalar" in msg and "away from the line" in msg
    assert set(os.listdir(tmp)) == before
    mode, why = choose_mode(x[idx, idx], y[idx, idx], "auto")
    assert mode == "scalar" and "not well spread" in why
    with pytest.raises(BadInput, match="one spot"):
        control_dsm(dsm, _csv(tmp / "same.csv", [x[9, 9]] * 3, [y[9, 9]] * 3, [1.0, 2.0, 3.0]), "h", tmp / "o.tif",
                    mode="affine", gcps_crs=f"EPSG:{EPSG}")
    assert not (tmp / "o.tif").exists()


def _csv(path, xs, ys, hs, field="h"):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", field])
        w.writerows(zip(xs, ys, hs))
    return str(path)


def test_points_off_the_dsm_or_on_nodata_are_reported_and_left_out(scene):
    tmp, truth, x, y = scene
    values = truth + 2.0
    values[10, 10] = np.nan
    dsm = write_raster(tmp / "dsm.tif", values)
    xs = [x[10, 10], X0 - 50.0, x[30, 40], x[50, 5]]
    ys = [y[10, 10], Y0 + 50.0, y[30, 40], y[50, 5]]
    hs = [truth[10, 10], 0.0, truth[30, 40], truth[50, 5]]
    report = control_dsm(dsm, _csv(tmp / "p.csv", xs, ys, hs), "h", tmp / "o.tif", gcps_crs=f"EPSG:{EPSG}")
    reasons = {p["id"]: p["reason"] for p in report["left_out"]}
    assert reasons == {"1": "on nodata", "2": "off the DSM"}
    assert report["k"] == 2 and report["mode"] == "scalar"
    assert report["correction"]["coefficients"]["a_m"] == pytest.approx(-2.0, abs=1e-6)


def test_geopackage_points_in_utm_are_read_like_gdal_reads_them(scene):
    tmp, truth, x, y = scene
    r, c = _pick(10, seed=1)
    path = write_gpkg(tmp / "gcps.gpkg", x[r, c], y[r, c], truth[r, c], EPSG)
    pts = read_points(path, "height")
    assert pts.ids[0] == "1" and np.allclose(pts.x, x[r, c]) and np.allclose(pts.h, truth[r, c])
    assert gpkg_point(b"GP\x00\x01" + struct.pack("<i", EPSG) + struct.pack("<BIddd", 1, 1001, 1.0, 2.0, 3.0), "t") == (1.0, 2.0)
    if shutil.which("ogrinfo"):
        info = subprocess.run(["ogrinfo", "-ro", "-al", "-q", path], capture_output=True, text=True, timeout=60)
        assert info.returncode == 0, info.stderr
        assert info.stdout.count("POINT (") == 10
    dsm = write_raster(tmp / "dsm.tif", truth + plane(x, y))
    report = control_dsm(dsm, path, "height", tmp / "o.tif")
    assert report["mode"] == "affine" and report["rms_residual_m"] < 1e-3
    if shutil.which("ogr2ogr"):  # a GeoPackage written by GDAL, reprojected to lon/lat, with envelopes
        gdal_gpkg = str(tmp / "gdal.gpkg")
        done = subprocess.run(["ogr2ogr", "-f", "GPKG", "-t_srs", "EPSG:4326", gdal_gpkg, path], capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        again = read_points(gdal_gpkg, "height")
        assert "4326" in again.crs or "WGS 84" in again.crs
        lon, lat = utm_to_lonlat(x[r, c], y[r, c], EPSG)
        assert np.allclose(again.x, lon, atol=1e-9) and np.allclose(again.y, lat, atol=1e-9)
        report = control_dsm(dsm, gdal_gpkg, "height", tmp / "o2.tif")
        assert report["rms_residual_m"] < 1e-3


def test_gcp_file_without_the_height_field_is_refused_and_writes_nothing(scene):
    tmp, truth, x, y = scene
    dsm = write_raster(tmp / "dsm.tif", truth)
    lon, lat = utm_to_lonlat(x[5, 5], y[5, 5], EPSG)
    gj = write_geojson(tmp / "g.geojson", [lon], [lat], [1.0], field="elevation")
    gp = write_gpkg(tmp / "g.gpkg", [x[5, 5]], [y[5, 5]], [1.0], EPSG, field="elevation")
    before = set(os.listdir(tmp))
    for path in (gj, gp):
        code, events = _run_cli(["control", "--dsm", dsm, "--gcps", path, "--height-field", "height", "--out",
                                 str(tmp / "out.tif"), "--report", str(tmp / "r.json")])
        assert code == 2 and events[-1]["kind"] == "BadInput"
        msg = events[-1]["message"]
        assert os.path.basename(path) in msg and "'height'" in msg and "elevation" in msg
    assert set(os.listdir(tmp)) == before


def test_gcp_heights_in_egm96_are_converted_to_the_dsm_datum(scene):
    from georay.camera.geodesy import geoid_undulation

    tmp, truth, x, y = scene
    dsm = write_raster(tmp / "dsm.tif", truth + 5.0, tags={"VERTICAL_DATUM": "ellipsoid"})
    r, c = _pick(4, seed=2)
    lon, lat = utm_to_lonlat(x[r, c], y[r, c], EPSG)
    orthometric = truth[r, c] - geoid_undulation(lon, lat)
    gcps = write_geojson(tmp / "g.geojson", lon, lat, orthometric)
    report = control_dsm(dsm, gcps, "h", tmp / "o.tif", mode="scalar", gcps_datum="egm96")
    assert report["vertical_datum"] == {"dsm": "ellipsoid", "dsm_source": "tag", "gcps": "egm96"}
    assert report["correction"]["coefficients"]["a_m"] == pytest.approx(-5.0, abs=1e-3)
    unconverted = control_dsm(dsm, gcps, "h", tmp / "o2.tif", mode="scalar")
    assert unconverted["correction"]["coefficients"]["a_m"] == pytest.approx(-5.0 - geoid_undulation(lon, lat).mean(), abs=1e-3)


def test_csv_with_projected_xy_and_no_crs_is_refused(scene):
    tmp, truth, x, y = scene
    dsm = write_raster(tmp / "dsm.tif", truth)
    path = _csv(tmp / "utm.csv", [x[5, 5]], [y[5, 5]], [1.0])
    with pytest.raises(BadInput, match="--gcps-crs"):
        control_dsm(dsm, path, "h", tmp / "o.tif")
    assert not (tmp / "o.tif").exists()


def test_three_points_fit_a_plane_by_least_squares_and_say_nothing_is_left_to_check_it(scene):
    """The robust fit needs 5+ points for a plane: with 3 the fit is least squares, and says so;
    3 points fit a plane exactly, so leave-one-out has no point to check it with, and says so."""
    tmp, truth, x, y = scene
    dsm = write_raster(tmp / "dsm.tif", truth + plane(x, y))
    r, c = np.array([8, 20, 55]), np.array([10, 50, 30])
    lon, lat = utm_to_lonlat(x[r, c], y[r, c], EPSG)
    gcps = write_geojson(tmp / "three.geojson", lon, lat, truth[r, c])
    code, events = _run_cli(["control", "--dsm", dsm, "--gcps", gcps, "--height-field", "h", "--mode", "affine",
                             "--out", str(tmp / "out.tif"), "--report", str(tmp / "r.json")])
    assert code == 0, events[-1]
    logs = [e["message"] for e in events if e["event"] == "log"]
    assert "fit: least-squares (the robust fit needs 5+ points for a plane; 3 given)" in logs
    assert any("leave-one-out impossible" in m and "no point is left to check" in m for m in logs)
    assert not any("robust fit" in m and "RMS" in m for m in logs)  # the summary names the fit used
    report = json.load(open(tmp / "r.json"))
    assert report["fit"] == "least-squares" and report["fit_requested"] == "robust"
    assert report["fit_reason"] == "least-squares (the robust fit needs 5+ points for a plane; 3 given)"
    assert "leave-one-out impossible" in report["loo_note"] and report["loo_rms_m"] is None
    assert events[-1]["outputs"]["fit"] == "least-squares"
    with rasterio.open(tmp / "out.tif") as src:
        assert src.tags()["GEORAY_CONTROL_FIT"] == "least-squares"
    # two points, a constant: the robust fit needs 3+
    two = write_geojson(tmp / "two.geojson", lon[:2], lat[:2], truth[r[:2], c[:2]])
    assert control_dsm(dsm, two, "h", tmp / "o2.tif", mode="scalar")["fit_reason"] == (
        "least-squares (the robust fit needs 3+ points for a constant; 2 given)")
    # five well-spread points: robust, as requested, and checked by leave-one-out
    r5, c5 = _pick(5, seed=3)
    lon5, lat5 = utm_to_lonlat(x[r5, c5], y[r5, c5], EPSG)
    five = control_dsm(dsm, write_geojson(tmp / "five.geojson", lon5, lat5, truth[r5, c5]), "h", tmp / "o5.tif",
                       mode="affine")
    assert five["fit"] == "robust" and five["loo_note"] is None and five["loo_rms_m"] < 1e-3


def test_a_point_where_the_dsms_sigma_is_large_is_warned_of(scene):
    """The σ raster Reconstruct writes beside a DSM (its GEORAY_SIGMA_FILE tag) is read at the points: a point
    where σ is 3× the median and above 1 m is named in a warning and the report; the fit is unchanged."""
    tmp, truth, x, y = scene
    sigma = np.full(truth.shape, 0.5)
    sigma[15:26, 25:36] = 12.0  # a blunder the network knew about
    write_raster(tmp / "sig.tif", sigma)
    dsm = write_raster(tmp / "dsm.tif", truth + 2.0, tags={"GEORAY_SIGMA_FILE": "sig.tif"})
    lon, lat = utm_to_lonlat(np.array([x[20, 30], x[50, 50]]), np.array([y[20, 30], y[50, 50]]), EPSG)
    path = tmp / "two.csv"
    path.write_text("id,lon,lat,elev\n" + "".join(f"{n},{float(a)!r},{float(b)!r},{float(h)!r}\n" for n, a, b, h in
                                                  zip("AB", lon, lat, [truth[20, 30], truth[50, 50]])))
    warnings = []
    report = control_dsm(dsm, str(path), "elev", str(tmp / "out.tif"),
                         log=lambda m, level="info": warnings.append(m) if level == "warning" else None)
    check = report["sigma_check"]
    assert check["checked"] and check["uncertain"] == ["A"] and check["median_sigma_m"] == pytest.approx(0.5)
    assert check["sigma_m"] == pytest.approx([12.0, 0.5])
    assert any(m.startswith("control point A lies where the DSM's σ is 12.0 m (24× its median 0.50 m)") for m in warnings)
    assert report["correction"]["coefficients"]["a_m"] == pytest.approx(-2.0, abs=1e-4)
    untagged = write_raster(tmp / "plain.tif", truth + 2.0)
    assert control_dsm(untagged, str(path), "elev", str(tmp / "out2.tif"))["sigma_check"] is None
