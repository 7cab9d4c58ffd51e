"""Rasters and references on a DSM's grid: reading, warping, lidar gridding, vertical datums.

Everything :mod:`georay.evaluation.score` and :mod:`georay.evaluation.control` compare lives on one grid, the DSM's.
This module turns files into float64 arrays on that grid, NaN where there is no height:

- a raster (DSM, σ) is read as it is, nodata → NaN;
- a raster reference in any CRS is warped onto the DSM grid with ``rasterio.warp.reproject``
  (bilinear; ``average`` when the reference is more than 1.5× finer than the DSM);
- a LAS/LAZ point cloud is gridded onto the DSM grid, keeping the highest return per cell
  (a surface model), noise classes 7 and 18 left out;
- heights are converted between the vertical datums of :mod:`georay.camera.geodesy` (``ellipsoid``,
  ``egm96``) at each pixel centre.

The vertical datum of a file comes, in order, from the caller's option, a ``VERTICAL_DATUM`` tag,
the vertical part of a compound CRS, and otherwise the WGS84 ellipsoid (DESIGN.md §3).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from georay.camera.geodesy import VERTICAL_DATUMS, convert_heights, transform_xy
from georay.errors import BadInput

POINT_CLOUD_SUFFIXES = (".las", ".laz")
LIDAR_NOISE_CLASSES = (7, 18)
LIDAR_CHUNK_POINTS = 2_000_000
DATUM_TAG = "VERTICAL_DATUM"


@dataclasses.dataclass(frozen=True)
class Grid:
    """A north-up raster grid: CRS, affine transform and size.

    Attributes:
        crs: rasterio CRS of the grid (projected, metres, for a DSM).
        transform: affine pixel → CRS transform (GDAL convention, corner of pixel (0, 0)).
        width, height: size in pixels.
    """

    crs: object
    transform: object
    width: int
    height: int

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (self.height, self.width)

    @property
    def pixel_size_m(self) -> tuple[float, float]:
        """(x, y) pixel size in CRS units (metres for a UTM grid), both positive."""
        return (float(np.hypot(self.transform.a, self.transform.d)), float(np.hypot(self.transform.b, self.transform.e)))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(left, bottom, right, top) in CRS units."""
        from rasterio.transform import array_bounds

        return tuple(float(v) for v in array_bounds(self.height, self.width, self.transform))

    def xy(self, rows, cols) -> tuple[np.ndarray, np.ndarray]:
        """CRS coordinates of pixel centres at integer ``rows``, ``cols`` (arrays of any shape)."""
        t = self.transform
        c = np.asarray(cols, float) + 0.5
        r = np.asarray(rows, float) + 0.5
        return t.a * c + t.b * r + t.c, t.d * c + t.e * r + t.f

    def rowcol(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (row, col) pixel coordinates of CRS points; pixel centres are at integers."""
        inv = ~self.transform
        xx = np.asarray(x, float)
        yy = np.asarray(y, float)
        col = inv.a * xx + inv.b * yy + inv.c - 0.5
        row = inv.d * xx + inv.e * yy + inv.f - 0.5
        return row, col

    def same_as(self, other: Grid) -> bool:
        """True when ``other`` is the same grid (CRS, size, transform to 1e-6 pixel)."""
        if (self.width, self.height) != (other.width, other.height) or self.crs != other.crs:
            return False
        tol = 1e-6 * max(self.pixel_size_m)
        return all(abs(a - b) <= tol for a, b in zip(tuple(self.transform)[:6], tuple(other.transform)[:6]))

    def describe(self) -> dict:
        """JSON-ready description of the grid."""
        return {
            "crs": crs_label(self.crs),
            "transform": [float(v) for v in tuple(self.transform)[:6]],
            "width": self.width,
            "height": self.height,
            "pixel_size_m": list(self.pixel_size_m),
        }


@dataclasses.dataclass
class Raster:
    """A single-band raster read into memory.

    Attributes:
        path: the file.
        data: [H, W] float64 heights (or σ), NaN where the file has nodata or non-finite values.
        grid: its grid.
        tags: dataset metadata tags.
        profile: the rasterio profile (driver, dtype, nodata, tiling, ...), to write it back alike.
    """

    path: Path
    data: np.ndarray
    grid: Grid
    tags: dict
    profile: dict


def crs_label(crs) -> str | None:
    """``"EPSG:32640"`` when the CRS has an EPSG code, else its WKT (None for no CRS)."""
    if crs is None:
        return None
    epsg = crs.to_epsg() if hasattr(crs, "to_epsg") else None
    if epsg:
        return f"EPSG:{epsg}"
    try:  # a compound CRS such as EPSG:32740+5773 (UTM 40S + EGM96 height)
        from pyproj import CRS as ProjCRS

        codes = [sub.to_epsg() for sub in ProjCRS.from_user_input(crs.to_wkt()).sub_crs_list]
        if codes and all(codes):
            return "EPSG:" + "+".join(str(c) for c in codes)
    except Exception:  # not parseable by pyproj: fall back to the WKT
        pass
    return crs.to_wkt()


def parse_crs(value, what: str):
    """A rasterio CRS from a user string (``EPSG:32640``, ``32640``, WKT, PROJ string).

    Raises:
        BadInput: naming ``what`` (the option or file) when PROJ does not know the CRS.
    """
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    text = str(value).strip()
    if text.isdigit():
        text = f"EPSG:{text}"
    try:
        return CRS.from_user_input(text)
    except (CRSError, ValueError) as exc:
        raise BadInput(f"{what}: {value!r} is not a CRS PROJ knows (give e.g. EPSG:32640): {exc}") from None


def parse_datum(value) -> str | None:
    """Map a datum tag or option (``ellipsoid``, ``WGS84``, ``EPSG:4979``, ``EGM96``, ``5773``) to a name.

    Returns:
        ``"ellipsoid"``, ``"egm96"``, or None when ``value`` is empty or not recognised.
    """
    if value is None:
        return None
    text = str(value).strip().lower()
    if not text:
        return None
    if "egm96" in text or "5773" in text:
        return "egm96"
    if text in ("ellipsoid", "ellipsoidal", "wgs84", "wgs 84", "epsg:4979", "4979") or "ellipsoid" in text:
        return "ellipsoid"
    return None


def datum_of_crs(crs) -> str | None:
    """The vertical datum carried by a compound CRS (EGM96 or an ellipsoidal 3-D CRS), else None."""
    if crs is None:
        return None
    try:
        from pyproj import CRS as ProjCRS

        pcrs = ProjCRS.from_user_input(crs.to_wkt() if hasattr(crs, "to_wkt") else crs)
    except Exception:  # a CRS pyproj cannot parse carries no datum we can use
        return None
    for sub in pcrs.sub_crs_list or []:
        if sub.is_vertical:
            return parse_datum(sub.name) or parse_datum(str(sub.to_epsg() or ""))
    return None


def resolve_datum(option, tags: dict | None, crs, what: str) -> tuple[str, str]:
    """The vertical datum of a file and where it came from.

    Args:
        option: the user's ``--...-datum`` value or None.
        tags: the file's metadata tags (``VERTICAL_DATUM`` is read) or None.
        crs: the file's CRS (a compound CRS may carry the vertical datum) or None.
        what: name of the file or option for messages.

    Returns:
        (datum, source) with datum in :data:`georay.camera.geodesy.VERTICAL_DATUMS` and source one of
        ``"option"``, ``"tag"``, ``"crs"``, ``"default"``.
    """
    if option is not None:
        datum = parse_datum(option)
        if datum not in VERTICAL_DATUMS:
            raise BadInput(f"{what}: vertical datum {option!r} is not one of {', '.join(VERTICAL_DATUMS)}")
        return datum, "option"
    tag = (tags or {}).get(DATUM_TAG)
    if tag is not None:
        datum = parse_datum(tag)
        if datum is None:
            raise BadInput(
                f"{what}: its {DATUM_TAG} tag {tag!r} is not a datum GeoRay knows "
                f"({', '.join(VERTICAL_DATUMS)}); give the datum as an option"
            )
        return datum, "tag"
    datum = datum_of_crs(crs)
    if datum is not None:
        return datum, "crs"
    return "ellipsoid", "default"


def read_raster(path, what: str, crs_option=None) -> Raster:
    """Read band 1 of a raster as float64 with NaN for nodata.

    Args:
        path: the file.
        what: its role for messages (``"DSM"``, ``"σ raster"``, ``"reference"``).
        crs_option: a CRS that replaces (or supplies) the file's CRS.

    Raises:
        BadInput: the file is missing or not a raster, or has no CRS and none was given.
    """
    import rasterio
    from rasterio.errors import RasterioIOError

    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{what} {path} does not exist")
    try:
        with rasterio.open(path) as src:
            data = src.read(1, masked=True).astype(np.float64).filled(np.nan)
            crs = parse_crs(crs_option, f"CRS option for {what} {path}") if crs_option else src.crs
            if crs is None:
                raise BadInput(
                    f"{what} {path} has no CRS (unknown coordinate reference system): "
                    "assign one in QGIS/GDAL or give it as an option"
                )
            grid = Grid(crs, src.transform, src.width, src.height)
            tags = dict(src.tags())
            profile = dict(src.profile)
    except RasterioIOError as exc:
        raise BadInput(f"{what} {path} could not be read as a raster: {exc}") from None
    data[~np.isfinite(data)] = np.nan
    return Raster(path, data, grid, tags, profile)


def check_same_grid(raster: Raster, grid: Grid, what: str, other: str) -> None:
    """Raise :class:`BadInput` unless ``raster`` lies on ``grid`` exactly (σ must share the DSM's grid)."""
    if not raster.grid.same_as(grid):
        mine, theirs = raster.grid.describe(), grid.describe()
        raise BadInput(
            f"{what} {raster.path} is on another grid than the {other} "
            f"({mine['width']}x{mine['height']} px, {mine['crs']}, transform {mine['transform']} vs "
            f"{theirs['width']}x{theirs['height']} px, {theirs['crs']}, transform {theirs['transform']}): "
            "it must be the σ raster written with that DSM, on the same grid"
        )


def _boxes_overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _no_overlap(path, ref_bounds, grid: Grid) -> BadInput:
    dsm = ", ".join(f"{v:.1f}" for v in grid.bounds)
    ref = ", ".join(f"{v:.1f}" for v in ref_bounds)
    return BadInput(
        f"reference {path} does not overlap the DSM: reference bounds ({ref}) vs DSM bounds ({dsm}) "
        f"in {crs_label(grid.crs)}; check the reference's CRS (--reference-crs) or choose the reference for this area"
    )


def warp_raster(path, grid: Grid, crs_option=None) -> tuple[np.ndarray, dict]:
    """Warp a raster reference in any CRS onto ``grid``.

    Only the window of the reference that covers the grid is read. Resampling is bilinear, or
    ``average`` when the reference pixels are more than 1.5× smaller than the grid's.

    Returns:
        ([H, W] float64 heights, NaN where the reference has none; info dict for the report).

    Raises:
        BadInput: unreadable file, unknown CRS, or no overlap with the grid.
    """
    import rasterio
    from rasterio.enums import Resampling
    from rasterio.errors import RasterioIOError
    from rasterio.warp import reproject, transform_bounds
    from rasterio.windows import from_bounds

    path = Path(path)
    if not path.is_file():
        raise BadInput(f"reference {path} does not exist")
    try:
        src = rasterio.open(path)
    except RasterioIOError as exc:
        raise BadInput(f"reference {path} is neither a raster GDAL reads nor a .las/.laz point cloud: {exc}") from None
    with src:
        crs = parse_crs(crs_option, "--reference-crs") if crs_option else src.crs
        if crs is None:
            raise BadInput(f"reference {path} has no CRS (unknown coordinate reference system): give --reference-crs")
        ref_bounds = transform_bounds(crs, grid.crs, *src.bounds, densify_pts=21)
        if not _boxes_overlap(ref_bounds, grid.bounds):
            raise _no_overlap(path, ref_bounds, grid)
        ref_px = min(abs(src.transform.a), abs(src.transform.e))
        # pixel sizes compared in the grid's units: transform a reference pixel's footprint
        in_grid = transform_bounds(crs, grid.crs, src.bounds.left, src.bounds.bottom,
                                   src.bounds.left + ref_px * 100, src.bounds.bottom + ref_px * 100)
        ref_px_grid = min(in_grid[2] - in_grid[0], in_grid[3] - in_grid[1]) / 100.0
        resampling = Resampling.average if ref_px_grid * 1.5 < min(grid.pixel_size_m) else Resampling.bilinear
        src_grid = Grid(crs, src.transform, src.width, src.height)
        if src_grid.same_as(grid):
            out = src.read(1, masked=True).astype(np.float64).filled(np.nan)
            method = "none (same grid)"
        else:
            left, bottom, right, top = transform_bounds(grid.crs, crs, *grid.bounds, densify_pts=21)
            margin = 3 * ref_px
            window = from_bounds(left - margin, bottom - margin, right + margin, top + margin, src.transform)
            try:
                window = window.round_offsets().round_lengths().intersection(
                    rasterio.windows.Window(0, 0, src.width, src.height)
                )
            except rasterio.errors.WindowError:
                raise _no_overlap(path, ref_bounds, grid) from None
            block = src.read(1, window=window, masked=True).astype(np.float64).filled(np.nan)
            out = np.full(grid.shape, np.nan)
            reproject(
                source=block,
                destination=out,
                src_transform=src.window_transform(window),
                src_crs=crs,
                src_nodata=np.nan,
                dst_transform=grid.transform,
                dst_crs=grid.crs,
                dst_nodata=np.nan,
                resampling=resampling,
            )
            method = resampling.name
        tags = dict(src.tags())
    out[~np.isfinite(out)] = np.nan
    info = {
        "path": str(path),
        "kind": "raster",
        "crs": crs_label(crs),
        "crs_source": "option" if crs_option else "file",
        "resampling": method,
        "_tags": tags,
        "_crs": crs,
    }
    return out, info


def grid_point_cloud(path, grid: Grid, crs_option=None) -> tuple[np.ndarray, dict]:
    """Grid a LAS/LAZ point cloud onto ``grid``: the highest return per cell.

    Points of the noise classes 7 (low noise) and 18 (high noise) are left out. Cells that no
    point falls in are NaN.

    Returns:
        ([H, W] float64 heights, info dict with point counts and the CRS used).

    Raises:
        BadInput: unreadable file, no CRS in the header and none given, no point on the grid.
    """
    import laspy

    path = Path(path)
    if not path.is_file():
        raise BadInput(f"reference {path} does not exist")
    top = np.full(grid.height * grid.width, -np.inf)
    n_total = n_kept = n_inside = 0
    lo = np.array([np.inf, np.inf])
    hi = -lo
    try:
        with laspy.open(path) as reader:
            crs, crs_source = _point_cloud_crs(reader.header, path, crs_option)
            horizontal = _horizontal_part(crs).to_wkt()
            for chunk in reader.chunk_iterator(LIDAR_CHUNK_POINTS):
                n_total += len(chunk)
                keep = ~np.isin(np.asarray(chunk.classification), LIDAR_NOISE_CLASSES)
                z = np.asarray(chunk.z, float)[keep]
                n_kept += z.size
                if not z.size:
                    continue
                gx, gy = transform_xy(np.asarray(chunk.x, float)[keep], np.asarray(chunk.y, float)[keep], horizontal,
                                      grid.crs.to_wkt())
                lo = np.minimum(lo, [np.min(gx), np.min(gy)])
                hi = np.maximum(hi, [np.max(gx), np.max(gy)])
                row, col = grid.rowcol(gx, gy)
                r = np.floor(row + 0.5).astype(np.int64)
                c = np.floor(col + 0.5).astype(np.int64)
                inside = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width) & np.isfinite(z)
                n_inside += int(inside.sum())
                np.maximum.at(top, r[inside] * grid.width + c[inside], z[inside])
    except (BadInput, MemoryError):
        raise
    except Exception as exc:  # laspy raises several types for a corrupt or foreign file
        raise BadInput(f"reference {path} could not be read as LAS/LAZ: {exc}") from None
    if n_kept == 0:
        raise BadInput(f"reference {path} has no points (after leaving out noise classes 7 and 18)")
    if n_inside == 0:
        raise _no_overlap(path, (lo[0], lo[1], hi[0], hi[1]), grid)
    top[np.isneginf(top)] = np.nan
    info = {
        "path": str(path),
        "kind": "point cloud",
        "crs": crs_label(crs),
        "crs_source": crs_source,
        "gridding": "highest return per cell, noise classes 7 and 18 left out",
        "points_total": int(n_total),
        "points_on_grid": int(n_inside),
        "_tags": {},
        "_crs": crs,
    }
    return top.reshape(grid.shape), info


def _point_cloud_crs(header, path, crs_option):
    """(CRS, source) of a LAS/LAZ file: the option, else the header's GeoTIFF keys or WKT VLR."""
    if crs_option:
        return parse_crs(crs_option, "--reference-crs"), "option"
    try:
        header_crs = header.parse_crs()
    except Exception:  # a malformed GeoTIFF key / WKT VLR is an unknown CRS
        header_crs = None
    if header_crs is None:
        raise BadInput(
            f"reference {path} has no CRS in its LAS header (unknown coordinate reference system): give --reference-crs"
        )
    return parse_crs(header_crs.to_wkt(), f"CRS in the header of {path}"), "file"


def _horizontal_part(crs):
    """The horizontal CRS of a compound CRS (the CRS itself otherwise)."""
    from pyproj import CRS as ProjCRS
    from rasterio.crs import CRS

    pcrs = ProjCRS.from_user_input(crs.to_wkt())
    if pcrs.is_compound:
        for sub in pcrs.sub_crs_list:
            if not sub.is_vertical:
                return CRS.from_wkt(sub.to_wkt())
    return crs


def convert_on_grid(heights: np.ndarray, grid: Grid, src: str, dst: str) -> np.ndarray:
    """Convert [H, W] heights between vertical datums at each valid pixel centre (NaN kept).

    Args:
        heights: [H, W] metres in datum ``src``; NaN where there is no height.
        grid: the grid the heights are on.
        src, dst: ``"ellipsoid"`` or ``"egm96"``.

    Returns:
        [H, W] float64 metres in datum ``dst``.
    """
    if src == dst:
        return heights
    out = heights.copy()
    rows, cols = np.nonzero(np.isfinite(heights))
    x, y = grid.xy(rows, cols)
    lon, lat = transform_xy(x, y, grid.crs.to_wkt(), "EPSG:4326")
    out[rows, cols] = convert_heights(lon, lat, heights[rows, cols], src, dst)
    return out


def load_reference(path, grid: Grid, target_datum: str, crs_option=None, datum_option=None) -> tuple[np.ndarray, dict]:
    """Load a reference (raster or LAS/LAZ) onto ``grid`` in the vertical datum ``target_datum``.

    Args:
        path: a raster GDAL reads or a ``.las``/``.laz`` file.
        grid: the DSM grid.
        target_datum: the DSM's vertical datum; the reference is converted to it.
        crs_option: the reference CRS when the file has none (or to override it).
        datum_option: the reference's vertical datum when the file does not say.

    Returns:
        ([H, W] float64 reference heights in ``target_datum``, NaN where it has none; info dict).

    Raises:
        BadInput: unreadable file, unknown CRS, no overlap, or no valid height on the grid.
    """
    path = Path(path)
    if path.suffix.lower() in POINT_CLOUD_SUFFIXES:
        heights, info = grid_point_cloud(path, grid, crs_option)
    else:
        heights, info = warp_raster(path, grid, crs_option)
    tags = info.pop("_tags")
    crs = info.pop("_crs")
    if not np.isfinite(heights).any():
        raise BadInput(
            f"reference {path} has no valid height on the DSM's grid (all nodata where it overlaps the DSM): "
            "check its nodata value or choose a reference that covers this area"
        )
    datum, source = resolve_datum(datum_option, tags, crs, f"reference {path}")
    info.update(vertical_datum=datum, vertical_datum_source=source, converted_to=target_datum)
    return convert_on_grid(heights, grid, datum, target_datum), info
