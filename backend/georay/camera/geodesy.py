"""Map projections and vertical datums, through PROJ (pyproj).

- UTM zone and EPSG code of a (lon, lat) (PROJ's database, so Norway/Svalbard exceptions hold).
- (lon, lat) degrees ↔ UTM easting/northing metres.
- Heights above the WGS84 ellipsoid ↔ EGM96 orthometric heights with PROJ's ``egm96_15.gtx``
  grid (Debian package ``proj-data``); a clear :class:`GridMissingError` when it is absent.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from georay.errors import BadInput, GridMissingError

EGM96_GRID = "egm96_15.gtx"
VERTICAL_DATUMS = ("ellipsoid", "egm96")


def utm_epsg(lon: float, lat: float) -> int:
    """EPSG code of the WGS84 / UTM zone containing (lon, lat) degrees (326xx north, 327xx south).

    The zone follows the UTM grid rules, including the Norway (32V) and Svalbard (31X-37X)
    exceptions.
    """
    lon = float(lon)
    lat = float(lat)
    if not (-180.0 <= lon <= 180.0 and -80.0 <= lat <= 84.0):
        raise BadInput(f"({lon}, {lat}) is outside the UTM domain (lon -180..180, lat -80..84)")
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    elif 72.0 <= lat <= 84.0 and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return (32700 if lat < 0 else 32600) + zone


def utm_zone(lon: float, lat: float) -> str:
    """UTM zone label such as ``"40S"`` (number and hemisphere)."""
    code = utm_epsg(lon, lat)
    return f"{code % 100}{'S' if code // 100 == 327 else 'N'}"


@functools.lru_cache(maxsize=64)
def _transformer(src: str, dst: str):
    from pyproj import Transformer

    return Transformer.from_crs(src, dst, always_xy=True)


def lonlat_to_utm(lon, lat, epsg: int):
    """(lon, lat) degrees → (easting, northing) metres in EPSG ``epsg``."""
    x, y = _transformer("EPSG:4326", f"EPSG:{int(epsg)}").transform(np.asarray(lon, float), np.asarray(lat, float))
    return np.asarray(x), np.asarray(y)


def utm_to_lonlat(x, y, epsg: int):
    """(easting, northing) metres in EPSG ``epsg`` → (lon, lat) degrees."""
    lon, lat = _transformer(f"EPSG:{int(epsg)}", "EPSG:4326").transform(np.asarray(x, float), np.asarray(y, float))
    return np.asarray(lon), np.asarray(lat)


def transform_xy(x, y, src_crs, dst_crs):
    """Horizontal coordinates from one CRS to another (anything pyproj accepts)."""
    from pyproj import CRS

    t = _transformer(CRS.from_user_input(src_crs).to_wkt(), CRS.from_user_input(dst_crs).to_wkt())
    xx, yy = t.transform(np.asarray(x, float), np.asarray(y, float))
    return np.asarray(xx), np.asarray(yy)


def _geoid_search_paths() -> list[Path]:
    """Where to look for the EGM96 grid, in order."""
    candidates = []
    env = os.environ.get("GEORAY_EGM96_GRID")
    if env:
        candidates.append(Path(env))
    for var in ("PROJ_DATA", "PROJ_LIB"):
        for folder in filter(None, os.environ.get(var, "").split(os.pathsep)):
            candidates.append(Path(folder) / EGM96_GRID)
    try:
        import pyproj.datadir

        for folder in filter(None, pyproj.datadir.get_data_dir().split(os.pathsep)):
            candidates.append(Path(folder) / EGM96_GRID)
    except Exception:  # pyproj without a data dir: fall through to the system folders
        pass
    candidates += [Path("/usr/share/proj") / EGM96_GRID, Path("/usr/local/share/proj") / EGM96_GRID]
    return list(dict.fromkeys(candidates))


def egm96_grid_path() -> Path:
    """Path of PROJ's EGM96 grid, searched where PROJ and Debian put it.

    Order: ``$GEORAY_EGM96_GRID``, ``$PROJ_DATA`` / ``$PROJ_LIB``, pyproj's data folders,
    ``/usr/share/proj``, ``/usr/local/share/proj``.

    Raises:
        GridMissingError: with the folders searched and how to install the grid.
    """
    candidates = _geoid_search_paths()
    for path in candidates:
        if path.is_file():
            return path
    looked = ", ".join(str(p) for p in candidates)
    raise GridMissingError(
        f"the EGM96 geoid grid {EGM96_GRID} is not installed (looked in: {looked}). "
        "Install it with 'apt-get install proj-data' (Debian/Ubuntu), or set GEORAY_EGM96_GRID to the file"
    )


@functools.lru_cache(maxsize=4)
def _geoid_transformer(grid: str):
    from pyproj import Transformer

    # +multiplier=-1: orthometric H = ellipsoidal h − N (geoid undulation from the grid)
    pipeline = f"+proj=vgridshift +grids={grid} +multiplier=-1"
    return Transformer.from_pipeline(pipeline)


def geoid_undulation(lon, lat):
    """EGM96 geoid undulation N (metres, geoid above the ellipsoid) at (lon, lat) degrees."""
    lon = np.asarray(lon, float)
    lat = np.asarray(lat, float)
    h = ellipsoid_to_egm96(lon, lat, np.zeros(np.broadcast(lon, lat).shape))
    return -h


def ellipsoid_to_egm96(lon, lat, h):
    """Heights above the WGS84 ellipsoid → EGM96 orthometric heights (metres): H = h − N."""
    t = _geoid_transformer(str(egm96_grid_path()))
    lon, lat, h = np.broadcast_arrays(*(np.asarray(v, float) for v in (lon, lat, h)))
    _, _, out = t.transform(lon, lat, h)
    out = np.asarray(out, float)
    if np.any(np.isinf(out)):
        raise GridMissingError(f"{EGM96_GRID} does not cover some points (PROJ returned inf)")
    return out


def egm96_to_ellipsoid(lon, lat, H):
    """EGM96 orthometric heights → heights above the WGS84 ellipsoid (metres): h = H + N."""
    t = _geoid_transformer(str(egm96_grid_path()))
    lon, lat, H = np.broadcast_arrays(*(np.asarray(v, float) for v in (lon, lat, H)))
    from pyproj.enums import TransformDirection

    _, _, out = t.transform(lon, lat, H, direction=TransformDirection.INVERSE)
    return np.asarray(out, float)


def convert_heights(lon, lat, h, src: str, dst: str):
    """Heights between the vertical datums ``"ellipsoid"`` and ``"egm96"``."""
    for name, value in (("source", src), ("target", dst)):
        if value not in VERTICAL_DATUMS:
            raise BadInput(f"{name} vertical datum {value!r} is not one of {', '.join(VERTICAL_DATUMS)}")
    if src == dst:
        return np.asarray(h, float)
    if src == "ellipsoid":
        return ellipsoid_to_egm96(lon, lat, h)
    return egm96_to_ellipsoid(lon, lat, h)
