"""The views of a reconstruction: images read by window, their RPCs, overlap and areas of interest.

Images are never read whole: a :class:`View` reads a pixel window (boundless, zero outside the
image) or a decimated overview, so a 20 000 × 20 000 px product costs only the windows a job
touches. Cloud-optimised GeoTIFFs and VRTs work the same way (GDAL reads them by block).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.errors import BadInput, NoRPCError


@dataclass
class View:
    """One satellite image with its RPC camera.

    Attributes:
        path: the image file.
        rpc: its camera (full-image GDAL pixel coordinates).
        width, height: image size in pixels.
        band: the band read, 1-based.
        count: the image's number of bands.
    """

    path: str
    rpc: RPCModel
    width: int
    height: int
    band: int = 1
    count: int = 1

    @classmethod
    def open(cls, path: str, band: int = 1) -> View:
        """Open an image with its RPC camera, to read ``band`` (1-based).

        Raises:
            BadInput: no such file, not an image, or no such band (naming the file and ``--band``).
            NoRPCError: the image carries no RPC camera.
        """
        import rasterio
        from rasterio.errors import RasterioIOError

        from georay.camera.rpc_readers import load_rpc

        p = Path(path)
        if not p.is_file():
            raise BadInput(f"{path}: no such image")
        try:
            with rasterio.open(p) as ds:
                width, height, count = ds.width, ds.height, ds.count
        except RasterioIOError:
            raise BadInput(f"{path}: GDAL cannot open this file as an image") from None
        if count < 1:
            raise BadInput(f"{path}: the image has no band")
        if not 1 <= band <= count:
            has = f"{count} bands (1..{count})" if count > 1 else "only 1 band"
            raise BadInput(f"--band {band}: {path} has {has}: choose a band every view has")
        try:
            rpc = load_rpc(p)
        except NoRPCError as exc:
            raise NoRPCError(f"{exc}. GeoRay needs each view's RPC camera") from None
        return cls(str(p), rpc, width, height, band, count)

    def read(self, col0: int, row0: int, width: int, height: int) -> np.ndarray:
        """[height, width] float32 pixels of the view's band; zero outside the image."""
        import rasterio
        from rasterio.windows import Window

        with rasterio.open(self.path) as ds:
            data = ds.read(self.band, window=Window(col0, row0, width, height), boundless=True, fill_value=0,
                           out_dtype="float32")
        return data

    def read_decimated(self, factor: int) -> np.ndarray:
        """The view's band, whole, reduced by an integer factor (GDAL average resampling / overviews)."""
        import rasterio
        from rasterio.enums import Resampling

        h, w = self.height // factor, self.width // factor
        with rasterio.open(self.path) as ds:
            data = ds.read(self.band, out_shape=(h, w), resampling=Resampling.average, out_dtype="float32",
                           window=rasterio.windows.Window(0, 0, w * factor, h * factor))
        return data


def footprint_polygon(view: View, h: float):
    """The view's ground footprint at height h as a shapely Polygon in (lon, lat) degrees."""
    from shapely.geometry import Polygon

    return Polygon(view.rpc.footprint(view.width, view.height, h))


def common_footprint(views: list[View], h: float):
    """Ground area (shapely Polygon, lon/lat) seen by every view at height h.

    Raises:
        BadInput: the views do not overlap.
    """
    area = footprint_polygon(views[0], h)
    for v in views[1:]:
        area = area.intersection(footprint_polygon(v, h))
    if area.is_empty or area.area < 1e-12 or area.geom_type != "Polygon":
        if not area.is_empty and area.geom_type == "MultiPolygon":
            area = max(area.geoms, key=lambda g: g.area)
        else:
            raise no_overlap(views)
    return area


def reachable_footprint(view: View, h_lo: float, h_hi: float):
    """The ground (shapely Polygon, lon/lat) a view sees at some height in [h_lo, h_hi] metres.

    A pixel's ground point moves (nearly) linearly along its ray with the height, so the convex
    hull of the footprints at both ends and the middle holds every footprint between them.
    """
    from shapely.geometry import MultiPoint

    rings = [view.rpc.footprint(view.width, view.height, h) for h in (h_lo, 0.5 * (h_lo + h_hi), h_hi)]
    return MultiPoint(np.vstack(rings)).convex_hull


def check_common_ground(views: list[View], aoi, h_lo: float, h_hi: float):
    """Refuse, from the RPCs alone, views with no common ground and an area of interest outside it.

    Conservative: refuses only what no height in [h_lo, h_hi] (the RPC height range) could
    make work; the precise check at the terrain height comes after the sweep
    (:func:`common_footprint`).

    Args:
        views: the views.
        aoi: ``(minlon, minlat, maxlon, maxlat)`` degrees, or None.
        h_lo, h_hi: the height range, metres above the ellipsoid.

    Returns:
        The (lon, lat) polygon some height of the range shows to every view.
    """
    from shapely.geometry import box

    area = reachable_footprint(views[0], h_lo, h_hi)
    for v in views[1:]:
        area = area.intersection(reachable_footprint(v, h_lo, h_hi))
    if area.is_empty or area.area < 1e-12:
        raise no_overlap(views, f" at any height of the RPC range ({h_lo:.0f} .. {h_hi:.0f} m)")
    if aoi is not None and not box(*aoi).intersects(area):
        raise aoi_outside(aoi)
    return area


def no_overlap(views: list[View], where: str = "") -> BadInput:
    """The error for views that see no common ground."""
    names = ", ".join(Path(v.path).name for v in views)
    return BadInput(f"the views do not overlap on the ground{where} ({names}): choose images of the same area "
                    "(see 'georay geometry')")


def aoi_outside(aoi) -> BadInput:
    """The error for an area of interest outside the views' common footprint."""
    box_text = ",".join(f"{v:g}" for v in aoi)
    return BadInput(f"the area of interest {box_text} (--aoi / --aoi-file, lon/lat degrees) lies outside the area "
                    "all views see: choose an area inside their common footprint (see 'georay geometry --out-geojson')")


def parse_aoi(aoi: str | None, aoi_file: str | None) -> tuple[float, float, float, float] | None:
    """``--aoi minlon,minlat,maxlon,maxlat`` or the bounding box of a GeoJSON polygon file."""
    if aoi and aoi_file:
        raise BadInput("give --aoi or --aoi-file, not both")
    if aoi:
        try:
            vals = [float(v) for v in aoi.split(",")]
        except ValueError:
            vals = []
        if len(vals) != 4 or not (vals[0] < vals[2] and vals[1] < vals[3]):
            raise BadInput(f"--aoi {aoi!r}: expected minlon,minlat,maxlon,maxlat with min < max (degrees)")
        return tuple(vals)
    if aoi_file:
        return _aoi_from_file(aoi_file)
    return None


def _aoi_from_file(path: str) -> tuple[float, float, float, float]:
    p = Path(path)
    if not p.is_file():
        raise BadInput(f"--aoi-file {path}: no such file")
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise BadInput(f"--aoi-file {path}: not a GeoJSON file (polygon in EPSG:4326)") from None
    coords = []

    def walk(obj):
        if isinstance(obj, dict):
            if "coordinates" in obj:
                coords.extend(_flatten(obj["coordinates"]))
            for key in ("features", "geometry", "geometries"):
                if key in obj:
                    walk(obj[key])
        elif isinstance(obj, list):
            for item in obj:
                walk(item)

    walk(data)
    if not coords:
        raise BadInput(f"--aoi-file {path}: no polygon coordinates found")
    arr = np.array(coords, dtype=float)[:, :2]
    crs = (data.get("crs") or {}).get("properties", {}).get("name", "EPSG:4326") if isinstance(data, dict) else ""
    if "4326" not in crs and "CRS84" not in crs:
        from georay.camera.geodesy import transform_xy

        lon, lat = transform_xy(arr[:, 0], arr[:, 1], crs, "EPSG:4326")
        arr = np.stack([lon, lat], axis=1)
    return float(arr[:, 0].min()), float(arr[:, 1].min()), float(arr[:, 0].max()), float(arr[:, 1].max())


def _flatten(c):
    if isinstance(c, (list, tuple)) and c and isinstance(c[0], (int, float)):
        return [c]
    out = []
    for item in c:
        out.extend(_flatten(item))
    return out


def reference_window_for(ref: View, area, h_lo: float, h_hi: float, margin_px: int = 0):
    """Reference pixel window (col0, row0, width, height) covering a ground area between two heights.

    Clipped to the image; raises if the area lies outside it.
    """
    lonlat_ring = np.asarray(area.exterior.coords)
    n = len(lonlat_ring)
    lon = np.concatenate([lonlat_ring[:, 0]] * 2)
    lat = np.concatenate([lonlat_ring[:, 1]] * 2)
    h = np.concatenate([np.full(n, h_lo), np.full(n, h_hi)])
    c, r = ref.rpc.project(lon, lat, h)
    c0 = max(0, int(np.floor(c.min())) - margin_px)
    r0 = max(0, int(np.floor(r.min())) - margin_px)
    c1 = min(ref.width, int(np.ceil(c.max())) + margin_px)
    r1 = min(ref.height, int(np.ceil(r.max())) + margin_px)
    if c1 - c0 < 16 or r1 - r0 < 16:
        raise BadInput(
            f"the area of interest lies outside the reference image {Path(ref.path).name} "
            "(or covers less than 16 x 16 of its pixels): choose an area inside the views' common footprint"
        )
    return c0, r0, c1 - c0, r1 - r0
