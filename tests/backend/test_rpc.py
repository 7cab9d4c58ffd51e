"""The RPC camera model against GDAL on real RPCs, its readers, and its failure modes."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import rasterio
from hypothesis import given, settings
from hypothesis import strategies as st
from rasterio.transform import RPCTransformer, TransformDirection, from_origin

from georay.camera.rpc import ImageBias, RPCModel, disparity_rate
from georay.camera.rpc_readers import FORMATS_UNDERSTOOD, load_rpc, parse_key_value_text, write_rpb
from georay.errors import BadInput, InvalidRPCError, NoRPCError, UnsupportedRPCFormat

from .conftest import PAIR, RPC_FILES

CROPS = [PAIR / "img_01.tif", PAIR / "img_02.tif"]


def _grid_3d(model: RPCModel, width: int, height: int, n: int = 9):
    """A 3-D grid of image points spanning the image and the RPC height range."""
    c = np.linspace(0, width, n)
    r = np.linspace(0, height, n)
    h = np.linspace(model.h_off - model.h_scale, model.h_off + model.h_scale, n)
    return (v.reshape(-1) for v in np.meshgrid(c, r, h, indexing="ij"))


@pytest.mark.parametrize("image", CROPS, ids=lambda p: p.name)
def test_project_matches_gdal_on_pleiades(image):
    model = load_rpc(image)
    with rasterio.open(image) as ds:
        gdal = RPCTransformer(ds.rpcs)
        width, height = ds.width, ds.height
    col, row, h = _grid_3d(model, width, height)
    # ground points from GDAL's own localisation, so this test does not lean on ours
    lon, lat = gdal._transform(col, row, h, TransformDirection.forward)
    gc, gr = gdal._transform(lon, lat, h, TransformDirection.reverse)
    pc, pr = model.project(lon, lat, h)
    assert np.max(np.abs(pc - gc)) < 1e-3
    assert np.max(np.abs(pr - gr)) < 1e-3


@pytest.mark.parametrize("image", CROPS, ids=lambda p: p.name)
def test_localize_inverts_project(image):
    model = load_rpc(image)
    with rasterio.open(image) as ds:
        width, height = ds.width, ds.height
    col, row, h = _grid_3d(model, width, height)
    lon0, lat0 = model.localize(col, row, h)
    # ground grid: jitter the localised points so the test does not start at a fixed point
    rng = np.random.default_rng(1)
    lon = lon0 + rng.uniform(-1e-4, 1e-4, lon0.shape)
    lat = lat0 + rng.uniform(-1e-4, 1e-4, lat0.shape)
    c, r = model.project(lon, lat, h)
    lon2, lat2, ok = model.localize(c, r, h, return_status=True)
    assert ok.all()
    assert np.max(np.abs(lon2 - lon)) < 1e-9
    assert np.max(np.abs(lat2 - lat)) < 1e-9


@pytest.mark.parametrize("image", CROPS, ids=lambda p: p.name)
def test_height_jacobian_matches_finite_differences(image):
    model = load_rpc(image)
    col, row, h = _grid_3d(model, 1024, 1024, n=5)
    lon, lat = model.localize(col, row, h)
    dcol, drow = model.height_jacobian(lon, lat, h)
    step = 1e-3
    c1, r1 = model.project(lon, lat, h + step)
    c0, r0 = model.project(lon, lat, h - step)
    fd_c, fd_r = (c1 - c0) / (2 * step), (r1 - r0) / (2 * step)
    scale = np.hypot(fd_c, fd_r)
    assert np.max(np.abs(dcol - fd_c) / scale) < 1e-6
    assert np.max(np.abs(drow - fd_r) / scale) < 1e-6
    J = model.ground_jacobian(lon, lat, h)
    eps = 1e-7
    c1, r1 = model.project(lon + eps, lat, h)
    c0, r0 = model.project(lon - eps, lat, h)
    np.testing.assert_allclose(J[:, 0, 0], (c1 - c0) / (2 * eps), rtol=1e-5)
    np.testing.assert_allclose(J[:, 1, 0], (r1 - r0) / (2 * eps), rtol=1e-5, atol=1e-3)


def test_disparity_rate_matches_finite_differences():
    ref, src = (load_rpc(p) for p in CROPS)
    col, row, h = np.array([100.0, 512.0, 900.0]), np.array([80.0, 512.0, 1000.0]), np.full(3, 2320.0)
    rho, dq = disparity_rate(ref, src, col, row, h)
    step = 0.01
    q = []
    for hh in (h - step, h + step):
        lon, lat = ref.localize(col, row, hh)
        q.append(np.stack(src.project(lon, lat, hh), -1))
    fd = (q[1] - q[0]) / (2 * step)
    np.testing.assert_allclose(dq, fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(rho, np.linalg.norm(fd, axis=-1), rtol=1e-6)
    assert np.all(rho > 0.1)  # a real stereo pair: tens of centimetres of parallax per metre


def test_incidence_angles_and_footprint_are_consistent():
    model = load_rpc(CROPS[0])
    zen, az = model.incidence_angles(512.0, 512.0, 2300.0)
    assert 0.0 < zen < 45.0 and 0.0 <= az < 360.0
    # the line of sight rises by 1 m while moving tan(zenith) metres horizontally
    lon0, lat0 = model.localize(512.0, 512.0, 2300.0)
    lon1, lat1 = model.localize(512.0, 512.0, 2400.0)
    from georay.camera.geodesy import lonlat_to_utm, utm_epsg

    epsg = utm_epsg(lon0, lat0)
    x0, y0 = lonlat_to_utm(lon0, lat0, epsg)
    x1, y1 = lonlat_to_utm(lon1, lat1, epsg)
    horiz = np.hypot(x1 - x0, y1 - y0) / 100.0
    assert abs(np.degrees(np.arctan(horiz)) - zen) < 0.05
    assert abs((np.degrees(np.arctan2(x1 - x0, y1 - y0)) % 360) - az) < 0.5
    ring = model.footprint(1024, 1024, 2300.0)
    assert np.allclose(ring[0], ring[-1])
    c, r = model.project(ring[:, 0], ring[:, 1], np.full(len(ring), 2300.0))
    on_border = np.minimum.reduce([np.abs(c), np.abs(c - 1024), np.abs(r), np.abs(r - 1024)])
    assert np.max(on_border) < 1e-6


def test_crop_and_bias_models():
    model = load_rpc(CROPS[0])
    lon, lat = model.localize(np.array([300.0, 700.0]), np.array([200.0, 900.0]), np.array([2300.0, 2350.0]))
    h = np.array([2300.0, 2350.0])
    c, r = model.project(lon, lat, h)
    cc, cr = model.crop(100, 50).project(lon, lat, h)
    np.testing.assert_allclose(cc, c - 100, atol=1e-9)
    np.testing.assert_allclose(cr, r - 50, atol=1e-9)
    bias = ImageBias(1.5, -0.75, ((1e-4, 0.0), (0.0, -2e-4)), centre=(512.0, 512.0))
    biased = model.with_bias(bias)
    bc, br = biased.project(lon, lat, h)
    np.testing.assert_allclose(bc, c + 1.5 + 1e-4 * (c - 512), atol=1e-9)
    np.testing.assert_allclose(br, r - 0.75 - 2e-4 * (r - 512), atol=1e-9)
    lon2, lat2 = biased.localize(bc, br, h)
    np.testing.assert_allclose(lon2, lon, atol=1e-11)
    np.testing.assert_allclose(lat2, lat, atol=1e-11)
    # the crop of a biased model is the biased model of the crop
    bc2, br2 = biased.crop(100, 50).project(lon, lat, h)
    np.testing.assert_allclose(bc2, bc - 100, atol=1e-9)
    np.testing.assert_allclose(br2, br - 50, atol=1e-9)
    # composing biases equals applying them one after the other
    b2 = ImageBias(-0.3, 0.2, ((0.0, 5e-5), (-5e-5, 0.0)), centre=(0.0, 0.0))
    twice = biased.with_bias(b2)
    tc, tr = twice.project(lon, lat, h)
    ec = bc - 0.3 + 5e-5 * br
    er = br + 0.2 - 5e-5 * bc
    np.testing.assert_allclose(tc, ec, atol=1e-9)
    np.testing.assert_allclose(tr, er, atol=1e-9)


def test_shifted_height_moves_the_vertical_origin():
    model = load_rpc(CROPS[0])
    lon, lat = model.localize(512.0, 512.0, 2300.0)
    shifted = model.shifted_height(7.0)
    np.testing.assert_allclose(shifted.project(lon, lat, 2307.0), model.project(lon, lat, 2300.0), atol=1e-9)


def test_scaled_model_matches_resampled_pixels():
    model = load_rpc(CROPS[0])
    lon, lat = model.localize(np.array([10.0, 1000.0]), np.array([20.0, 900.0]), np.full(2, 2300.0))
    c, r = model.project(lon, lat, 2300.0)
    hc, hr = model.scaled(0.5).project(lon, lat, 2300.0)
    np.testing.assert_allclose(hc, c * 0.5, atol=1e-9)
    np.testing.assert_allclose(hr, r * 0.5, atol=1e-9)


def test_localize_flags_points_that_do_not_converge():
    model = load_rpc(CROPS[0])
    lon, lat, ok = model.localize(np.array([512.0, 512.0]), np.array([512.0, 512.0]),
                                  np.array([2300.0, 2300.0]), max_iter=0, tol_px=1e-30, return_status=True)
    assert not ok.any()
    assert np.isnan(lon).all() and np.isnan(lat).all()
    lon, lat, ok = model.localize(np.array([512.0, np.nan]), np.array([512.0, 3.0]), np.array([2300.0, 2300.0]),
                                  return_status=True)
    assert ok.tolist() == [True, False]
    assert np.isfinite(lon[0]) and np.isnan(lon[1])


def test_torch_matches_numpy_and_is_differentiable():
    torch = pytest.importorskip("torch")
    model = load_rpc(CROPS[0])
    col, row, h = _grid_3d(model, 1024, 1024, n=4)
    lon, lat = model.localize(col, row, h)
    tl = torch.tensor(lon, requires_grad=True)
    tc, tr = model.project(tl, torch.tensor(lat), torch.tensor(h))
    np.testing.assert_allclose(tc.detach().numpy(), model.project(lon, lat, h)[0], atol=1e-9)
    tc.sum().backward()
    np.testing.assert_allclose(tl.grad.numpy(), model.ground_jacobian(lon, lat, h)[:, 0, 0], rtol=1e-9)
    # localisation gradient: implicit-function derivative d(lon)/dh along the ray
    th = torch.tensor(h, requires_grad=True)
    llon, llat = model.localize(torch.tensor(col), torch.tensor(row), th)
    np.testing.assert_allclose(llon.detach().numpy(), lon, atol=1e-12)
    llon.sum().backward()
    dlon, _ = model.ray_height_derivative(col, row, h)
    np.testing.assert_allclose(th.grad.numpy(), dlon, rtol=1e-6)
    # any shape, batched
    b = torch.tensor(lon.reshape(4, 4, 4))
    c3, _ = model.project(b, torch.tensor(lat.reshape(4, 4, 4)), torch.tensor(h.reshape(4, 4, 4)))
    assert c3.shape == (4, 4, 4)
    hc, hr = model.height_jacobian(torch.tensor(lon), torch.tensor(lat), torch.tensor(h))
    nc, nr = model.height_jacobian(lon, lat, h)
    np.testing.assert_allclose(hc.numpy(), nc, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    col=st.floats(-200.0, 1224.0),
    row=st.floats(-200.0, 1224.0),
    h=st.floats(-20.0, 2610.0),
    which=st.integers(0, 1),
)
def test_round_trip_property(col, row, h, which):
    model = _cached_models()[which]
    lon, lat, ok = model.localize(np.array([col]), np.array([row]), np.array([h]), return_status=True)
    assert ok[0]
    c, r = model.project(lon, lat, np.array([h]))
    assert abs(c[0] - col) < 1e-7 and abs(r[0] - row) < 1e-7


_MODELS: list = []


def _cached_models():
    if not _MODELS:
        _MODELS.extend(load_rpc(p) for p in CROPS)
    return _MODELS


# ---------------------------------------------------------------------------------- readers

FIXTURES = sorted(p for p in RPC_FILES.iterdir() if p.name != "rpc_unsupported.xml")


@pytest.mark.parametrize("path", FIXTURES, ids=lambda p: p.name)
def test_every_fixture_parses(path):
    model = load_rpc(path)
    # a usable camera: its ground domain projects to finite pixels, and localises back
    g = np.linspace(-0.8, 0.8, 3)
    L, P, H = (v.reshape(-1) for v in np.meshgrid(g, g, g))
    lon = model.lon_off + L * model.lon_scale
    lat = model.lat_off + P * model.lat_scale
    h = model.h_off + H * model.h_scale
    c, r = model.project(lon, lat, h)
    assert np.isfinite(c).all() and np.isfinite(r).all()
    lon2, lat2, ok = model.localize(c, r, h, return_status=True)
    assert ok.all()
    assert np.max(np.abs(lon2 - lon)) < 1e-9 and np.max(np.abs(lat2 - lat)) < 1e-9


def test_unsupported_xml_is_refused_clearly():
    path = RPC_FILES / "rpc_unsupported.xml"
    with pytest.raises(UnsupportedRPCFormat) as err:
        load_rpc(path)
    assert str(path) in str(err.value)
    assert FORMATS_UNDERSTOOD in str(err.value)


def _same_projection(a: RPCModel, b: RPCModel, tol=1e-7):
    g = np.linspace(-0.9, 0.9, 5)
    L, P, H = (v.reshape(-1) for v in np.meshgrid(g, g, g))
    lon = a.lon_off + L * a.lon_scale
    lat = a.lat_off + P * a.lat_scale
    h = a.h_off + H * a.h_scale
    ca, ra = a.project(lon, lat, h)
    cb, rb = b.project(lon, lat, h)
    assert np.max(np.abs(ca - cb)) < tol and np.max(np.abs(ra - rb)) < tol


def _tiny_image(path: Path, rpc_tags: dict | None = None):
    with rasterio.open(path, "w", driver="GTiff", width=4, height=4, count=1, dtype="uint16",
                       transform=from_origin(0, 4, 1, 1)) as ds:
        ds.write(np.ones((1, 4, 4), np.uint16))
        if rpc_tags:
            ds.update_tags(ns="RPC", **rpc_tags)


def test_text_file_read_by_gdal_and_by_georay_agree(tmp_path):
    """IKONOS-style text and _RPC.TXT: our parser and GDAL's sidecar reader give one camera."""
    for name in ("rpc_IKONOS.txt", "rpc_PLANET_L1A.txt", "20191015_073816_ssc1d3_0011_basic_l1a_panchromatic_dn_RPC.TXT"):
        src = RPC_FILES / name
        ours = RPCModel.from_gdal_dict(parse_key_value_text(src.read_text()), source=name)
        image = tmp_path / f"{src.stem}.tif"
        _tiny_image(image)
        shutil.copyfile(src, tmp_path / f"{src.stem}_RPC.TXT")
        _same_projection(ours, load_rpc(image))  # GDAL finds the sidecar next to the image
        _same_projection(ours, load_rpc(src))


def test_rpb_and_geotiff_tags_agree_with_vendor_xml(tmp_path):
    for name in ("rpc_WV2.xml", "rpc_PLEIADES.xml", "JAX_068_001_RGB.json"):
        model = load_rpc(RPC_FILES / name)
        rpb = write_rpb(model, tmp_path / f"{Path(name).stem}.RPB")
        _same_projection(model, load_rpc(rpb))  # GDAL's .RPB reader
        image = tmp_path / f"{Path(name).stem}_tags.tif"
        _tiny_image(image, model.to_gdal_dict())
        _same_projection(model, load_rpc(image))  # GDAL's GeoTIFF RPC tags


def test_dimap_file_and_geotiff_tags_of_the_pair_agree():
    """rpc_01.xml (DIMAP, 1-based pixels) and img_01.tif's tags (GDAL) describe one camera."""
    full = load_rpc(PAIR / "rpc_01.xml")
    crop = load_rpc(PAIR / "img_01.tif")
    assert full.inverse is not None
    col, row, h = _grid_3d(crop, 1024, 1024, n=5)
    lon, lat = crop.localize(col, row, h)
    fc, fr = full.project(lon, lat, h)
    np.testing.assert_allclose(fc, col, atol=1e-6)
    np.testing.assert_allclose(fr, row, atol=1e-6)
    # the DIMAP inverse model seeds Newton; the result is the projection's exact inverse
    lon2, lat2 = full.localize(col, row, h)
    np.testing.assert_allclose(lon2, lon, atol=1e-10)


# ------------------------------------------------------------------------------ bad input

def test_image_without_rpc(tmp_path):
    image = tmp_path / "plain.tif"
    _tiny_image(image)
    with pytest.raises(NoRPCError, match="plain.tif.*no RPC metadata"):
        load_rpc(image)


def test_missing_file():
    with pytest.raises(BadInput, match="no such file"):
        load_rpc("/nonexistent/image.tif")


def test_nan_coefficient(tmp_path):
    text = (RPC_FILES / "rpc_IKONOS.txt").read_text().replace("LINE_NUM_COEFF_3: -3.210131484158029E-01",
                                                               "LINE_NUM_COEFF_3: nan")
    path = tmp_path / "nan_rpc.txt"
    path.write_text(text)
    with pytest.raises(InvalidRPCError, match="non-finite"):
        load_rpc(path)


def test_truncated_files(tmp_path):
    text = (RPC_FILES / "rpc_IKONOS.txt").read_text()
    path = tmp_path / "cut.txt"
    path.write_text(text[: len(text) // 2])
    with pytest.raises(InvalidRPCError, match="cut.txt.*(missing|coefficients)"):
        load_rpc(path)
    xml = (RPC_FILES / "rpc_PLEIADES.xml").read_text()
    cut = tmp_path / "cut.xml"
    cut.write_text(xml[: len(xml) // 2])
    with pytest.raises(InvalidRPCError, match="cut.xml.*truncated or malformed XML"):
        load_rpc(cut)
    js = tmp_path / "cut.json"
    js.write_text((RPC_FILES / "JAX_068_001_RGB.json").read_text()[:5000])
    with pytest.raises(InvalidRPCError, match="cut.json"):
        load_rpc(js)


def test_zero_scale(tmp_path):
    text = (RPC_FILES / "rpc_IKONOS.txt").read_text().replace("HEIGHT_SCALE: +0082.000 meters",
                                                               "HEIGHT_SCALE: +0000.000 meters")
    path = tmp_path / "zero_rpc.txt"
    path.write_text(text)
    with pytest.raises(InvalidRPCError, match="h_scale is zero"):
        load_rpc(path)


def test_unsupported_binary_and_json(tmp_path):
    binary = tmp_path / "junk.txt"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(UnsupportedRPCFormat, match="junk.txt"):
        load_rpc(binary)
    js = tmp_path / "other.json"
    js.write_text('{"camera": {}}')
    with pytest.raises(UnsupportedRPCFormat, match="other.json.*'rpc'"):
        load_rpc(js)


def test_model_round_trips_through_dict():
    model = load_rpc(PAIR / "rpc_01.xml").with_bias(ImageBias(0.5, -0.25))
    again = RPCModel.from_dict(model.to_dict())
    _same_projection(model, again)
    assert again.bias == model.bias
