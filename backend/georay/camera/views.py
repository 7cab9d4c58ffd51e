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
    """

    path: str
    rpc: RPCModel
    width: int
    height: int

    @classmethod
    def open(cls, path: str) -> View:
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
        try:
            rpc = load_rpc(p)
        except NoRPCError as exc:
            raise NoRPCError(f"{exc}. GeoRay needs each view's RPC camera") from None
        return cls(str(p), rpc, width, height)

    def read(self, col0: int, row0: int, width: int, height: int) -> np.ndarray:
        """[height, width] float32 pixels of band 1; zero outside the image."""
        import rasterio
        from rasterio.windows import Window

        with rasterio.open(self.path) as ds:
            data = ds.read(1, window=Window(col0, row0, width, height), boundless=True, fill_value=0,
                           out_dtype="float32")
        return data

    def read_decimated(self, factor: int) -> np.ndarray:
        """The whole image reduced by an integer factor (GDAL average resampling / overviews)."""
        import rasterio
        from rasterio.enums import Resampling

        h, w = self.height // factor, self.width // factor
        with rasterio.open(self.path) as ds:
            data = ds.read(1, out_shape=(h, w), resampling=Resampling.average, out_dtype="float32",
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
            names = ", ".join(Path(v.path).name for v in views)
            raise BadInput(f"the views do not overlap on the ground ({names}): choose images of the same area")
    return area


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
