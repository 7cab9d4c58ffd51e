"""The window-ray lattice (georay.camera.lattice): as exact as Newton where it is used, exact maps elsewhere."""

from __future__ import annotations

import numpy as np
import pytest

from georay.camera.geodesy import lonlat_to_utm, utm_epsg
from georay.camera.lattice import RayLattice, lagrange_matrix, lobatto, localize_rays, on_lattice
from georay.camera.rpc_readers import load_rpc

from .conftest import RPC_FILES

VENDOR_FILES = ("rpc_PLEIADES.xml", "rpc_WV2.xml", "rpc_WV3.xml", "rpc_SPOT6.xml", "rpc_IKONOS.txt",
                "rpc_PLANET_L1B.txt")


def _window_rays(rpc, where: float, bracket_m: float, seed: int = 0):
    """A 160 px window's stride-2 rays (cols [80], rows [80]) and 32 heights a ray over ``bracket_m``."""
    c0 = rpc.col_off + where * rpc.col_scale - 80
    r0 = rpc.row_off - where * rpc.row_scale - 80
    cols, rows = c0 + 2 * (np.arange(80) + 0.5), r0 + 2 * (np.arange(80) + 0.5)
    h = rpc.h_off + np.random.default_rng(seed).uniform(-bracket_m / 2, bracket_m / 2, (32, 80, 80))
    return cols, rows, h


@pytest.mark.parametrize("name", VENDOR_FILES)
@pytest.mark.parametrize("where", (0.0, 0.8))
def test_lattice_localizes_vendor_rpcs_within_a_millionth_of_a_pixel(name, where):
    rpc = load_rpc(RPC_FILES / name)
    cols, rows, h = _window_rays(rpc, where, bracket_m=600.0)
    (lon, lat), interpolated = on_lattice(lambda c, r, hh: rpc.localize(c, r, hh), cols, rows, h)
    assert interpolated
    cc, rr = np.meshgrid(cols, rows)
    back_c, back_r = rpc.project(lon, lat, h)  # the lattice's ground points seen again
    assert np.abs(back_c - cc).max() < 1e-6 and np.abs(back_r - rr).max() < 1e-6
    exact_lon, exact_lat = rpc.localize(cc + 0 * h, rr + 0 * h, h)
    assert np.abs(lon - exact_lon).max() < 1e-10 and np.abs(lat - exact_lat).max() < 1e-10  # degrees: ~10 µm
    lon2, lat2 = localize_rays(rpc, cols, rows, h)
    assert np.abs(lon2 - exact_lon).max() < 1e-10 and np.abs(lat2 - exact_lat).max() < 1e-10


def test_lattice_grids_sub_rays_to_utm_within_a_micrometre():
    rpc = load_rpc(RPC_FILES / "rpc_PLEIADES.xml")
    epsg = utm_epsg(rpc.lon_off, rpc.lat_off)
    cols = rpc.col_off + 0.5 * (np.arange(320) + 0.5)
    rows = rpc.row_off + 0.5 * (np.arange(320) + 0.5)
    h = rpc.h_off + np.random.default_rng(1).uniform(-150, 150, (320, 320))

    _, _, x, y = localize_rays(rpc, cols, rows, h, epsg)
    cc, rr = np.meshgrid(cols, rows)
    ex, ey = lonlat_to_utm(*rpc.localize(cc, rr, h), epsg)
    assert np.abs(x - ex).max() < 1e-6 and np.abs(y - ey).max() < 1e-6


def test_a_ray_the_lattice_gets_wrong_is_localised_by_newton(monkeypatch):
    """Near a fold of an RPC (far outside its height scale) the interpolant can be off at a few rays
    that its check points miss: every ray is seen again, and those go to Newton."""
    rpc = load_rpc(RPC_FILES / "rpc_WV3.xml")
    cols, rows, h = _window_rays(rpc, 0.3, bracket_m=200.0)
    interpolate = RayLattice.__call__

    def off_at_some_rays(self, c, r, hh):
        out = interpolate(self, c, r, hh)
        if np.shape(hh) != h.shape:  # the lattice's own check: left alone
            return out
        out[0][3, 10:20, 40] += 1e-6  # ~0.1 m, hundreds of pixels' worth of 1e-6 px
        return out

    monkeypatch.setattr(RayLattice, "__call__", off_at_some_rays)
    lon, lat = localize_rays(rpc, cols, rows, h)
    cc, rr = np.meshgrid(cols, rows)
    exact_lon, _ = rpc.localize(cc + 0 * h, rr + 0 * h, h)
    assert np.abs(lon - exact_lon).max() < 1e-10


def test_lagrange_basis_is_one_at_its_node_and_reproduces_a_cubic():
    nodes = lobatto(10.0, 50.0, 4)
    assert np.allclose(lagrange_matrix(nodes, nodes), np.eye(4), atol=0)
    x = np.linspace(10.0, 50.0, 37)
    cubic = lambda v: 0.3 * v ** 3 - 2 * v ** 2 + v - 7  # noqa: E731
    assert np.allclose(lagrange_matrix(nodes, x) @ cubic(nodes), cubic(x), rtol=1e-12)


def test_a_polynomial_map_is_interpolated_exactly():
    def fn(c, r, h):
        return (1e-3 * c ** 3 - c * r + 2.0 * h, 0.5 * r ** 2 * h - h ** 3 * 1e-4 + c)

    cols, rows = np.linspace(0, 30, 16), np.linspace(-5, 20, 12)
    h = np.random.default_rng(2).uniform(100, 140, (3, 12, 16))
    (a, b), interpolated = on_lattice(fn, cols, rows, h)
    cc, rr = np.meshgrid(cols, rows)
    ea, eb = fn(cc, rr, h)
    assert interpolated and np.allclose(a, ea, rtol=1e-11) and np.allclose(b, eb, rtol=1e-11)


def test_a_map_with_a_kink_or_a_hole_gets_the_exact_values():
    cols, rows = np.linspace(0, 100, 21), np.linspace(0, 100, 11)
    h = np.full((11, 21), 5.0)
    kinked = lambda c, r, hh: (np.abs(c - 37.3) + r + hh,)  # noqa: E731
    assert RayLattice.fit(kinked, cols, rows, 5.0, 5.0) is None
    (v,), interpolated = on_lattice(kinked, cols, rows, h)
    cc, rr = np.meshgrid(cols, rows)
    assert not interpolated and np.array_equal(v, np.abs(cc - 37.3) + rr + 5.0)

    def holed(c, r, hh):  # no value at the window's corner (a ray that does not converge)
        return (np.where((c == 0) & (r == 0), np.nan, c + r),)

    (v,), interpolated = on_lattice(holed, cols, rows, h)
    assert not interpolated and np.isnan(v[0, 0]) and np.array_equal(v[1:], (cc + rr)[1:])
