"""SatGauge-synth: contract of the tiles, rigorous geometry, rendering, tiers, determinism.

Scenes are tiny (64-128 px) and made once per module.
"""

import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import RPCTransformer

from georay.camera.geodesy import lonlat_to_utm, utm_to_lonlat
from georay.camera.rpc import ImageBias, RPCModel, disparity_rate
from georay.camera.rpc_readers import load_rpc
from georay.cli import main
from georay.errors import BadInput
from georay.grid import Grid
from georay.synth import load_scene, make_scene, scene_cameras, scene_unbiased_rpcs
from georay.synth.raycast import RayField, bilinear, grid_index
from georay.synth.rpcfit import apply_bias, fit_rpc
from georay.synth.sensor import convergence_deg, ecef_to_geodetic
from georay.synth.tiers import TIERS
from georay.synth.viewing import plan_views

MARKERS = [(0.0, 0.0), (4.0, -3.0)]


@pytest.fixture(scope="module")
def l1(tmp_path_factory):
    out = tmp_path_factory.mktemp("l1")
    scene = make_scene("L1", 3, 96, 3, out, markers=MARKERS)
    return out, scene


@pytest.fixture(scope="module")
def l3(tmp_path_factory):
    out = tmp_path_factory.mktemp("l3")
    scene = make_scene("L3", 5, 128, 2, out)
    return out, scene


def _dsm(out):
    with rasterio.open(out / "truth_dsm.tif") as ds:
        return ds.read(1).astype(float), ds.transform, ds


def _truth_points(out, scene, n, rng):
    """Random truth surface points (lon, lat, h_truth) from the truth DSM's cells."""
    z, transform, _ = _dsm(out)
    i = rng.integers(0, z.shape[0], n)
    j = rng.integers(0, z.shape[1], n)
    x, y = transform * (j + 0.5, i + 0.5)
    lon, lat = utm_to_lonlat(x, y, scene["utm_epsg"])
    return lon, lat, z[i, j]


# ------------------------------------------------------------------------------------- contract
def test_outputs_follow_the_contract(l1):
    out, scene = l1
    assert scene == load_scene(out)
    assert json.loads((out / "scene.json").read_text())["seed"] == 3
    for k, view in enumerate(scene["views"]):
        with rasterio.open(out / f"view_{k}.tif") as ds:
            assert ds.rpcs is not None and ds.dtypes == ("uint16",) and ds.crs is None
            assert ds.transform.is_identity and (ds.width, ds.height) == (96, 96)
            image = ds.read(1)
            tags = ds.tags(ns="RPC")
        assert 0 < image.min() and image.max() <= 4095 and image.std() > 5
        assert not (out / f"view_{k}.tif.aux.xml").exists()  # the RPC lives in the TIFF itself
        model = load_rpc(out / f"view_{k}.tif")
        np.testing.assert_allclose(model.row_num, RPCModel.from_gdal_dict(tags).row_num)
        lon, lat, h = _truth_points(out, scene, 20, np.random.default_rng(k))
        with rasterio.open(out / f"view_{k}.tif") as ds, RPCTransformer(ds.rpcs) as gdal:
            rows, cols = gdal.rowcol(lon, lat, zs=h, op=lambda x: x)  # GDAL's own RPC transformer
        c, r = model.project(lon, lat, h)
        np.testing.assert_allclose(np.array(cols), c, atol=1e-6)
        np.testing.assert_allclose(np.array(rows), r, atol=1e-6)
        with rasterio.open(out / f"truth_view_{k}.tif") as ds:
            assert ds.dtypes == ("float32",) and ds.crs is None and ds.nodata == -9999
            assert (ds.width, ds.height) == (96, 96)
        for key in ("off_nadir_deg", "azimuth_deg", "acquisition_time_utc", "orbit_altitude_m", "incidence",
                    "bias", "rpc_unbiased", "rpc_fit", "radiometry"):
            assert key in view
        assert 500e3 < view["orbit_altitude_m"] < 705e3
        for fit in view["rpc_fit"].values():
            assert fit["max_px"] <= 0.01 and fit["rms_px"] <= fit["max_px"]
        assert set(view["bias"]) == {"common", "relative", "total"}
    for key in ("seed", "tier", "region", "centre", "utm_epsg", "gsd_m", "sun", "size_px", "height_range_m",
                "datum_offset_m", "pairs"):
        assert key in scene
    d = scene["datum_offset_m"]
    assert d["total"] == pytest.approx(d["systematic"] + d["random"]) and 0.3 < abs(d["total"]) < 2.5
    assert scene["split"] == "train"


def test_truth_classes_share_the_dsm_grid_and_match_the_recorded_cover(l1):
    out, scene = l1
    with rasterio.open(out / "truth_dsm.tif") as dsm, rasterio.open(out / "truth_classes.tif") as cls:
        assert (cls.width, cls.height, cls.transform, cls.crs) == (dsm.width, dsm.height, dsm.transform, dsm.crs)
        assert cls.tags()["GEORAY_CLASS_CONVENTION"] == "georay-synth" and cls.dtypes[0] == "uint8"
        labels = cls.read(1)
    codes = {int(k): v for k, v in scene["classes"]["codes"].items()}
    counts = np.bincount(labels.ravel(), minlength=max(codes) + 1)
    for code, name in codes.items():
        assert counts[code] / labels.size == pytest.approx(scene["cover"][name], abs=1e-12)
    assert scene["cover"]["roof"] > 0  # a peri-urban tile has houses


def test_tiers_have_zero_mean_datum_conventions_and_span_what_users_bring():
    assert all(t.datum_systematic_m == 0.0 for t in TIERS.values())
    gsd = [t.gsd_m for t in TIERS.values()]
    conv = [c for t in TIERS.values() for c in t.convergence_deg]
    assert min(gsd) <= 0.3 and max(gsd) >= 2.0 and min(conv) <= 10.0 and max(conv) >= 45.0
    three_line = TIERS["L4"]
    assert three_line.same_pass and three_line.ref_off_nadir_deg[1] <= 5.0 and 20 <= three_line.convergence_deg[0]


def test_truth_dsm_is_utm_north_up_and_covers_every_view(l1):
    out, scene = l1
    z, transform, ds = _dsm(out)
    assert ds.crs.to_epsg() == scene["utm_epsg"] and ds.nodata == -9999 and ds.dtypes == ("float32",)
    assert transform.b == 0 and transform.d == 0 and transform.e < 0 and transform.a == scene["gsd_m"]
    left, top = transform * (0, 0)
    right, bottom = transform * (z.shape[1], z.shape[0])
    for cam in scene_cameras(scene):
        c = np.array([0, 96, 96, 0.0])
        r = np.array([0, 0, 96, 96.0])
        for h in (z.min(), z.max()):
            lon, lat = cam.localize(c, r, np.full(4, h))
            x, y = lonlat_to_utm(lon, lat, scene["utm_epsg"])
            assert np.all((x > left) & (x < right) & (y > bottom) & (y < top))


# ------------------------------------------------------------------------------------- RPCs
def test_unbiased_rpc_matches_the_rigorous_model(l1):
    out, scene = l1
    lon, lat, h = _truth_points(out, scene, 400, np.random.default_rng(0))
    datum = scene["datum_offset_m"]["total"]
    for cam, rpc in zip(scene_cameras(scene), scene_unbiased_rpcs(scene)):
        c0, r0 = cam.project(lon, lat, h)
        c1, r1 = rpc.project(lon, lat, h + datum)
        assert np.hypot(c1 - c0, r1 - r0).max() < 0.01
        # the RPC frame really is shifted by the recorded offset: the height shift that best
        # brings the RPC onto the rigorous camera is that offset (least squares along dq/dh)
        c2, r2 = rpc.project(lon, lat, h)
        c3, r3 = rpc.project(lon, lat, h + 1.0)
        dq = np.stack([c3 - c2, r3 - r2], axis=1)
        miss = np.stack([c0 - c2, r0 - r2], axis=1)
        shift = float(np.sum(miss * dq) / np.sum(dq * dq))
        assert abs(shift - datum) < 0.01


def test_delivered_rpc_carries_the_recorded_bias(l1):
    out, scene = l1
    lon, lat, h = _truth_points(out, scene, 300, np.random.default_rng(1))
    datum = scene["datum_offset_m"]["total"]
    for k, cam in enumerate(scene_cameras(scene)):
        delivered = load_rpc(out / f"view_{k}.tif")
        total = ImageBias.from_dict(scene["views"][k]["bias"]["total"])
        c0, r0 = apply_bias(total, *cam.project(lon, lat, h))
        c1, r1 = delivered.project(lon, lat, h + datum)
        assert np.hypot(c1 - c0, r1 - r0).max() < 0.01
        assert 0.2 < np.hypot(total.a_col_px, total.a_row_px) < 3.0
    common = [v["bias"]["common"] for v in scene["views"]]
    assert all(c == common[0] for c in common)
    relative = [v["bias"]["relative"] for v in scene["views"]]
    assert relative[0] != relative[1]


def test_bias_and_datum_options(tmp_path):
    scene = make_scene("L1", 2, 48, 2, tmp_path, bias_px=0.0, datum_offset_m=5.0)
    d = scene["datum_offset_m"]
    assert d["systematic"] == 5.0 and abs(d["total"] - 5.0) <= 2 * TIERS["L1"].datum_random_m
    lon, lat, h = _truth_points(tmp_path, scene, 50, np.random.default_rng(3))
    for k, rpc in enumerate(scene_unbiased_rpcs(scene)):
        assert ImageBias.from_dict(scene["views"][k]["bias"]["total"]).is_zero()
        c0, r0 = rpc.project(lon, lat, h + d["total"])
        c1, r1 = load_rpc(tmp_path / f"view_{k}.tif").project(lon, lat, h + d["total"])
        assert np.hypot(c1 - c0, r1 - r0).max() < 0.01


def test_rpc_fit_fails_a_wrong_camera():
    """The fit check is not vacuous: an RPC of one view does not fit another."""
    tier = TIERS["L1"]
    plans = plan_views(tier, np.random.default_rng(4), 3.9, 43.6, 100.0, 128, 2)
    model, report = fit_rpc(plans[0].camera, (50.0, 150.0))
    assert report.max_px < 1e-3
    from georay.synth.rpcfit import check_rpc

    assert check_rpc(model, plans[1].camera, (50.0, 150.0)).max_px > 1.0


# ------------------------------------------------------------------------------------- rendering
def test_ray_field_follows_the_rigorous_lines_of_sight(l1):
    out, scene = l1
    z, transform, _ = _dsm(out)
    grid = Grid.north_up(scene["utm_epsg"], transform.c, transform.f, transform.a, z.shape[1], z.shape[0])
    cam = scene_cameras(scene)[1]
    rays = RayField(cam, grid, z.min() - 1, z.max() + 1)
    rng = np.random.default_rng(2)
    col, row, h = rng.uniform(0, 96, 200), rng.uniform(0, 96, 200), rng.uniform(z.min(), z.max(), 200)
    u, v = rays.at(rays.coefficients(col, row), h)
    lon, lat = cam.localize(col, row, h)
    x, y = lonlat_to_utm(lon, lat, scene["utm_epsg"])
    u0, v0 = grid_index(grid, x, y)
    assert max(np.abs(u - u0).max(), np.abs(v - v0).max()) < 1e-3  # cells


def test_truth_views_hold_the_first_surface_hit(l1):
    out, scene = l1
    z, transform, _ = _dsm(out)
    grid = Grid.north_up(scene["utm_epsg"], transform.c, transform.f, transform.a, z.shape[1], z.shape[0])
    for k, cam in enumerate(scene_cameras(scene)):
        with rasterio.open(out / f"truth_view_{k}.tif") as ds:
            truth = ds.read(1).astype(float)
        assert np.all(truth > -9999)  # the DSM covers every line of sight
        i, j = np.meshgrid(np.arange(0, 96, 7), np.arange(0, 96, 7), indexing="ij")
        h = truth[i, j]
        lon, lat = cam.localize(j + 0.5, i + 0.5, h)
        u, v = grid_index(grid, *lonlat_to_utm(lon, lat, scene["utm_epsg"]))
        np.testing.assert_allclose(bilinear(z, u, v), h, atol=0.02)


def test_marker_appears_where_the_rpc_puts_it(l1):
    out, scene = l1
    datum = scene["datum_offset_m"]["total"]
    assert len(scene["markers"]) == len(MARKERS)
    for k, rpc in enumerate(scene_unbiased_rpcs(scene)):
        with rasterio.open(out / f"view_{k}.tif") as ds:
            image = ds.read(1).astype(float)
        for m in scene["markers"]:
            c, r = rpc.project(m["lon"], m["lat"], m["h_truth_m"] + datum)
            j0, i0 = int(c), int(r)
            win = image[i0 - 4:i0 + 5, j0 - 4:j0 + 5]
            dark = np.percentile(win, 20)
            w = np.maximum(win - (dark + 0.5 * (win.max() - dark)), 0.0)
            ii, jj = np.mgrid[i0 - 4:i0 + 5, j0 - 4:j0 + 5]
            cc = (w * (jj + 0.5)).sum() / w.sum()
            rr = (w * (ii + 0.5)).sum() / w.sum()
            assert win.max() > dark + 300  # a bright target on a dark square
            assert np.hypot(cc - c, rr - r) < 0.5, (k, cc - c, rr - r)


def test_ground_behind_a_tall_building_is_hidden_where_the_rigorous_model_says(l3):
    """Occlusion decided independently: march the straight ECEF segment from a ground point to
    the satellite and look for DSM above it; the renderer's truth view must agree."""
    out, scene = l3
    z, transform, _ = _dsm(out)
    views = scene["views"]
    k = int(np.argmax([v["off_nadir_deg"] for v in views]))
    assert views[k]["off_nadir_deg"] > 20
    cam = scene_cameras(scene)[k]
    with rasterio.open(out / f"truth_view_{k}.tif") as ds:
        truth = ds.read(1).astype(float)
    grid = Grid.north_up(scene["utm_epsg"], transform.c, transform.f, transform.a, z.shape[1], z.shape[0])
    from scipy import ndimage

    ground = z <= ndimage.minimum_filter(z, size=41) + 0.3  # open ground (streets, yards)
    rng = np.random.default_rng(5)
    ii, jj = np.nonzero(ground)
    pick = rng.choice(ii.size, min(ii.size, 6000), replace=False)
    x, y = transform * (jj[pick] + 0.5, ii[pick] + 0.5)
    lon, lat = utm_to_lonlat(x, y, scene["utm_epsg"])
    h = z[ii[pick], jj[pick]]
    col, row = cam.project(lon, lat, h)
    inside = (col > 1) & (col < 127) & (row > 1) & (row < 127)
    lon, lat, h, col, row = (a[inside] for a in (lon, lat, h, col, row))
    from georay.synth.sensor import geodetic_to_ecef

    g = geodetic_to_ecef(lon, lat, h)
    sat, _ = cam.line_of_sight(col, row)
    d = sat - g
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    s = np.linspace(0.4, (z.max() - h.min() + 2) / np.cos(np.radians(views[k]["zenith_deg"] + 3)), 600)
    p = g[:, None, :] + s[None, :, None] * d[:, None, :]
    plon, plat, ph = ecef_to_geodetic(p)
    u, v = grid_index(grid, *lonlat_to_utm(plon, plat, scene["utm_epsg"]))
    hidden = np.any(bilinear(z, u, v) > ph + 0.05, axis=1)
    seen_h = bilinear(truth, col - 0.5, row - 0.5)
    render_hidden = seen_h > h + 1.0
    assert hidden.sum() >= 30 and (~hidden).sum() >= 30
    agree = np.mean(hidden == render_hidden)
    assert agree > 0.95, agree
    both = hidden & render_hidden
    assert np.median(seen_h[both] - h[both]) > 5.0  # a roof or a wall stands in front


# ------------------------------------------------------------------------------------- tiers
def _tier_geometry(name, seeds, size=256):
    conv, rho, off = [], [], []
    for seed in seeds:
        plans = plan_views(TIERS[name], np.random.default_rng(seed), 10.0, 35.0, 200.0, size, 3)
        rpcs = [fit_rpc(p.camera, (150.0, 300.0), n_xy=9, n_h=5)[0] for p in plans]
        for k in (1, 2):
            conv.append(convergence_deg(plans[0].camera.orbit.position(plans[0].camera.t_centre_s),
                                        plans[k].camera.orbit.position(plans[k].camera.t_centre_s),
                                        _target(10.0, 35.0, 200.0)))
            rho.append(float(disparity_rate(rpcs[0], rpcs[k], size / 2, size / 2, 200.0)[0]))
        off += [p.angles["off_nadir_deg"] for p in plans]
    return np.array(conv), np.array(rho), np.array(off)


def _target(lon, lat, h):
    from georay.synth.sensor import geodetic_to_ecef

    return geodetic_to_ecef(lon, lat, h)


def test_tiers_differ_in_convergence_and_disparity_rate():
    geo = {name: _tier_geometry(name, range(4)) for name in ("L1", "L2", "L3")}
    for name, (lo, hi) in (("L1", (27, 33)), ("L2", (15, 20)), ("L3", (37, 43))):
        conv = geo[name][0]
        assert np.all((conv > lo - 0.01) & (conv < hi + 0.01)), (name, conv)
    c = {n: np.median(g[0]) for n, g in geo.items()}
    r = {n: np.median(g[1]) for n, g in geo.items()}
    assert c["L2"] < c["L1"] < c["L3"]
    assert r["L2"] < r["L1"] < r["L3"]
    # ρ ≈ base-to-height / GSD: the 0.3 m GSD of L3 raises it beyond its wider angle alone
    assert 0.8 < r["L1"] < 1.4 and 0.4 < r["L2"] < 0.9 and r["L3"] > 2.0
    assert np.max(geo["L3"][2]) > np.max(geo["L2"][2])


def test_scene_records_pair_geometry(l1):
    out, scene = l1
    rpcs = scene_unbiased_rpcs(scene)
    h = scene["centre"]["h_m"] + scene["datum_offset_m"]["total"]
    for p in scene["pairs"]:
        rho, _ = disparity_rate(rpcs[p["ref"]], rpcs[p["src"]], 48, 48, h)
        assert p["disparity_rate_px_per_m"] == pytest.approx(float(rho), rel=1e-9)
    assert 27 <= scene["pairs"][0]["convergence_deg"] <= 33


# ------------------------------------------------------------------------------------- determinism
def test_same_seed_same_bytes(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    make_scene("L2", 7, 64, 2, a)
    make_scene("L2", 7, 64, 2, b)
    make_scene("L2", 8, 64, 2, c)
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    assert {"view_0.tif", "view_1.tif", "truth_view_0.tif", "truth_dsm.tif", "scene.json"} <= set(names)
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n
    assert (a / "view_0.tif").read_bytes() != (c / "view_0.tif").read_bytes()


# ------------------------------------------------------------------------------------- bad input, CLI
@pytest.mark.parametrize("kwargs, word", [
    (dict(tier="L9"), "--tier"), (dict(seed=-1), "--seed"), (dict(seed=1.5), "--seed"),
    (dict(size_px=8), "--size"), (dict(n_views=1), "--views"), (dict(bias_px=-1.0), "--bias-px"),
    (dict(datum_offset_m=float("nan")), "--datum-offset-m"),
])
def test_bad_input_names_the_parameter(tmp_path, kwargs, word):
    args = dict(tier="L1", seed=1, size_px=64, n_views=2, out_dir=tmp_path)
    args.update(kwargs)
    with pytest.raises(BadInput, match=word):
        make_scene(**args)


def test_unwritable_output_folder_is_bad_input(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(BadInput, match="--out"):
        make_scene("L1", 1, 64, 2, blocker / "tile")
    assert main(["synth", "--tier", "L1", "--seed", "1", "--size", "64", "--out", str(blocker / "t"),
                 "--progress", "quiet"]) == 2


def test_load_scene_refuses_a_folder_without_scene(tmp_path):
    with pytest.raises(BadInput, match="scene.json"):
        load_scene(tmp_path)


def test_cli_synth_and_dataset(tmp_path, capsys):
    assert main(["synth", "--tier", "L1", "--seed", "x", "--out", str(tmp_path), "--progress", "json"]) == 2
    assert "--seed" in capsys.readouterr().out
    assert main(["synth-dataset", "--tier", "L2", "--seeds", "5-2", "--out", str(tmp_path), "--progress",
                 "json"]) == 2
    assert "--seeds" in capsys.readouterr().out
    code = main(["synth-dataset", "--tier", "L2", "--seeds", "9000-9001", "--size", "48", "--views", "2",
                 "--workers", "2", "--out", str(tmp_path / "ds"), "--progress", "json"])
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert code == 0 and events[-1]["event"] == "result"
    fractions = [e["fraction"] for e in events if e["event"] == "progress"]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    for seed in (9000, 9001):
        scene = load_scene(tmp_path / "ds" / f"L2_{seed}")
        assert scene["seed"] == seed and scene["split"] == "held_out"
    # a tile made in a worker is the tile made here
    single = tmp_path / "single"
    make_scene("L2", 9001, 48, 2, single)
    assert (single / "view_1.tif").read_bytes() == (tmp_path / "ds" / "L2_9001" / "view_1.tif").read_bytes()
