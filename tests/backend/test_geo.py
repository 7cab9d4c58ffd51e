"""UTM zones, projections and vertical datums (PROJ)."""

import numpy as np
import pytest

from georay.camera import geodesy as geo
from georay.errors import BadInput, GridMissingError


@pytest.mark.parametrize(
    "lon, lat, epsg",
    [(55.71, -21.23, 32740), (-81.66, 30.35, 32617), (2.35, 48.85, 32631), (5.5, 60.5, 32632),
     (15.0, 78.0, 32633), (179.9, 0.1, 32660), (-180.0, -10.0, 32701)],
)
def test_utm_epsg(lon, lat, epsg):
    assert geo.utm_epsg(lon, lat) == epsg


def test_utm_outside_domain():
    with pytest.raises(BadInput, match="outside the UTM domain"):
        geo.utm_epsg(10.0, 85.0)


def test_utm_round_trip():
    lon = np.array([55.70, 55.72])
    lat = np.array([-21.24, -21.22])
    x, y = geo.lonlat_to_utm(lon, lat, 32740)
    assert 300_000 < x.min() < x.max() < 400_000 and 7_600_000 < y.min() < 7_700_000
    lon2, lat2 = geo.utm_to_lonlat(x, y, 32740)
    np.testing.assert_allclose(lon2, lon, atol=1e-10)
    np.testing.assert_allclose(lat2, lat, atol=1e-10)


def test_egm96_undulation_known_values():
    # EGM96 undulation at (0, 0) is +17.16 m; the geoid is ~ -106 m south of India (geoid low)
    assert geo.geoid_undulation(0.0, 0.0) == pytest.approx(17.16, abs=0.05)
    assert geo.geoid_undulation(78.0, 5.0) < -90.0


def test_ellipsoid_egm96_round_trip():
    lon, lat, h = np.array([55.71, 2.35]), np.array([-21.23, 48.85]), np.array([2300.0, 80.0])
    H = geo.ellipsoid_to_egm96(lon, lat, h)
    np.testing.assert_allclose(h - H, geo.geoid_undulation(lon, lat), atol=1e-9)
    np.testing.assert_allclose(geo.egm96_to_ellipsoid(lon, lat, H), h, atol=1e-6)
    np.testing.assert_allclose(geo.convert_heights(lon, lat, h, "ellipsoid", "egm96"), H)
    np.testing.assert_allclose(geo.convert_heights(lon, lat, h, "ellipsoid", "ellipsoid"), h)
    with pytest.raises(BadInput, match="vertical datum 'navd88'"):
        geo.convert_heights(lon, lat, h, "navd88", "egm96")


def test_missing_geoid_grid_is_explained(monkeypatch, tmp_path):
    monkeypatch.setattr(geo, "_geoid_search_paths", lambda: [tmp_path / geo.EGM96_GRID])
    with pytest.raises(GridMissingError, match="apt-get install proj-data"):
        geo.ellipsoid_to_egm96(0.0, 0.0, 0.0)
