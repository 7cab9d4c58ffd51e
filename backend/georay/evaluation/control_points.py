"""Control points from GeoPackage, GeoJSON or CSV files, in any CRS.

GeoPackage is read with sqlite3 and the GeoPackage binary geometry header (OGC 12-128r18
§2.1.3); GeoJSON as RFC 7946 (WGS84 lon/lat unless a ``crs`` member says otherwise); CSV with
``x,y``, ``lon,lat``, ``longitude,latitude`` or ``easting,northing`` columns. Heights are metres
in the attribute the caller names. :func:`points_on_grid` brings them into a DSM's CRS
(pyproj) and vertical datum, :func:`sample_dsm` reads the DSM under them;
:mod:`georay.evaluation.control` fits the correction.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sqlite3
import struct
from pathlib import Path

import numpy as np

from georay.camera.geodesy import convert_heights, transform_xy
from georay.errors import BadInput
from georay.evaluation.crs import parse_crs
from georay.evaluation.resample import bilinear
from georay.grid import Grid


@dataclasses.dataclass
class ControlPoints:
    """Control points as read from a file.

    Attributes:
        ids: [N] point names (the file's id/fid/name, else the row number).
        x, y: [N] coordinates in ``crs``.
        h: [N] heights in metres (the height field).
        crs: the points' CRS (anything pyproj accepts).
        path: the file.
    """

    ids: list
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    crs: str
    path: Path



def read_points(path, height_field: str, crs=None, layer: str | None = None) -> ControlPoints:
    """Read control points from a GeoPackage, GeoJSON or CSV file.

    Args:
        path: ``.gpkg``, ``.geojson``/``.json`` or ``.csv``.
        height_field: the attribute holding the height (metres).
        crs: CRS of the points; overrides the file's. Defaults: the GeoPackage layer's SRS, the
            GeoJSON ``crs`` member or WGS84 lon/lat (RFC 7946), EPSG:4326 for CSV.
        layer: GeoPackage feature table when the file has several.

    Raises:
        BadInput: missing file, unknown format, missing height field, non-numeric heights, no point.
    """
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"GCP file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".gpkg":
        ids, x, y, h, file_crs = _read_gpkg(path, height_field, layer)
    elif suffix in (".geojson", ".json"):
        ids, x, y, h, file_crs = _read_geojson(path, height_field)
    elif suffix == ".csv":
        ids, x, y, h, file_crs = _read_csv(path, height_field, crs)
    else:
        raise BadInput(f"GCP file {path}: format {suffix or '(none)'} not read; use a GeoPackage, GeoJSON or CSV")
    if not ids:
        raise BadInput(f"GCP file {path} has no point")
    use = parse_crs(crs, "--gcps-crs") if crs else parse_crs(file_crs, f"CRS of GCP file {path}")
    return ControlPoints(ids, np.asarray(x, float), np.asarray(y, float), np.asarray(h, float), use.to_wkt(), path)


def points_on_grid(points: ControlPoints, grid: Grid, gcps_datum: str | None,
                   dsm_datum: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Control points in a DSM's CRS and vertical datum.

    Returns:
        ([N] x, [N] y in the DSM's CRS, [N] heights in metres in ``dsm_datum``, the points' own
        datum: ``gcps_datum``, else the DSM's).
    """
    px, py = transform_xy(points.x, points.y, points.crs, grid.crs.to_wkt())
    px, py = np.atleast_1d(px), np.atleast_1d(py)
    h = points.h
    src_datum = gcps_datum or dsm_datum
    if src_datum != dsm_datum:
        lon, lat = transform_xy(points.x, points.y, points.crs, "EPSG:4326")
        h = convert_heights(lon, lat, h, src_datum, dsm_datum)
    return px, py, h, src_datum


def _height(value, path, height_field, ident) -> float:
    try:
        h = float(value)
    except (TypeError, ValueError):
        raise BadInput(f"GCP file {path}: point {ident} has height field {height_field!r} = {value!r}, not a number") from None
    if not math.isfinite(h):
        raise BadInput(f"GCP file {path}: point {ident} has a non-finite height {value!r}")
    return h


def _missing_field(path, height_field, fields) -> BadInput:
    return BadInput(
        f"GCP file {path} has no height field {height_field!r} (--height-field); its fields are: "
        f"{', '.join(map(str, fields)) or '(none)'}"
    )


def _read_csv(path, height_field, crs):
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        fields = [f.strip() for f in reader.fieldnames or []]
        lower = {f.lower(): f for f in fields}
        if height_field not in fields:
            raise _missing_field(path, height_field, fields)
        pairs = (("x", "y", False), ("lon", "lat", True), ("longitude", "latitude", True), ("easting", "northing", False))
        found = next((p for p in pairs if p[0] in lower and p[1] in lower), None)
        if found is None:
            raise BadInput(f"GCP file {path} needs x,y or lon,lat columns; its columns are: {', '.join(fields)}")
        xname, yname, geographic = found
        ids, xs, ys, hs = [], [], [], []
        id_col = next((lower[c] for c in ("id", "name", "fid") if c in lower), None)
        for i, raw in enumerate(reader, start=1):
            row = {k.strip(): v for k, v in raw.items() if k}
            ident = row.get(id_col) if id_col else str(i)
            try:
                xs.append(float(row[lower[xname]]))
                ys.append(float(row[lower[yname]]))
            except (TypeError, ValueError):
                raise BadInput(f"GCP file {path}: point {ident} has non-numeric coordinates") from None
            hs.append(_height(row[height_field], path, height_field, ident))
            ids.append(ident)
    if crs is None and not geographic and xs and (np.max(np.abs(xs)) > 180 or np.max(np.abs(ys)) > 90):
        raise BadInput(
            f"GCP file {path}: x,y values look projected but no CRS was given; pass --gcps-crs (CSV defaults to EPSG:4326)"
        )
    return ids, xs, ys, hs, "EPSG:4326"


def _read_geojson(path, height_field):
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(f"GCP file {path} is not valid JSON: {exc}") from None
    features = doc.get("features") if doc.get("type") == "FeatureCollection" else [doc] if doc.get("type") == "Feature" else None
    if features is None:
        raise BadInput(f"GCP file {path} is not a GeoJSON Feature or FeatureCollection")
    crs = "OGC:CRS84"
    name = ((doc.get("crs") or {}).get("properties") or {}).get("name")
    if name:
        crs = name
    ids, xs, ys, hs, fields = [], [], [], [], set()
    for i, f in enumerate(features, start=1):
        props = f.get("properties") or {}
        fields.update(props)
        geom = f.get("geometry") or {}
        coords = geom.get("coordinates")
        if geom.get("type") == "MultiPoint" and coords and len(coords) == 1:
            coords = coords[0]
        elif geom.get("type") != "Point":
            raise BadInput(f"GCP file {path}: feature {i} is a {geom.get('type')}, not a Point")
        ident = f.get("id", props.get("id", props.get("name", str(i))))
        if height_field not in props:
            raise _missing_field(path, height_field, sorted(fields | set(props)))
        xs.append(float(coords[0]))
        ys.append(float(coords[1]))
        hs.append(_height(props[height_field], path, height_field, ident))
        ids.append(str(ident))
    return ids, xs, ys, hs, crs


def _read_gpkg(path, height_field, layer):
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            tables = con.execute(
                "SELECT c.table_name, g.column_name, g.srs_id FROM gpkg_contents c "
                "JOIN gpkg_geometry_columns g ON g.table_name = c.table_name WHERE c.data_type = 'features'"
            ).fetchall()
            if not tables:
                raise BadInput(f"GCP file {path} has no feature table")
            if layer is not None:
                tables = [t for t in tables if t[0] == layer]
                if not tables:
                    raise BadInput(f"GCP file {path} has no layer {layer!r}")
            elif len(tables) > 1:
                raise BadInput(f"GCP file {path} has several layers ({', '.join(t[0] for t in tables)}): choose one with --gcps-layer")
            table, geom_col, srs_id = tables[0]
            srs = con.execute(
                "SELECT organization, organization_coordsys_id, definition FROM gpkg_spatial_ref_sys WHERE srs_id = ?",
                (srs_id,),
            ).fetchone()
            columns = [r[1] for r in con.execute(f'PRAGMA table_info("{table}")')]
            if height_field not in columns:
                raise _missing_field(path, height_field, [c for c in columns if c != geom_col])
            pk = next((r[1] for r in con.execute(f'PRAGMA table_info("{table}")') if r[5]), None)
            id_expr = f'"{pk}"' if pk else "rowid"
            rows = con.execute(f'SELECT {id_expr}, "{geom_col}", "{height_field}" FROM "{table}"').fetchall()
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise BadInput(f"GCP file {path} is not a GeoPackage: {exc}") from None
    if srs is None:
        raise BadInput(f"GCP file {path}: layer {table} refers to srs_id {srs_id}, which it does not define")
    org, code, definition = srs
    if org and str(org).upper() == "EPSG" and code and code > 0:
        crs = f"EPSG:{code}"
    elif definition and definition.strip().lower() != "undefined":
        crs = definition
    else:
        raise BadInput(f"GCP file {path}: layer {table} has an undefined CRS; give --gcps-crs")
    ids, xs, ys, hs = [], [], [], []
    for ident, blob, value in rows:
        if blob is None:
            continue
        x, y = gpkg_point(bytes(blob), f"GCP file {path}, feature {ident}")
        ids.append(str(ident))
        xs.append(x)
        ys.append(y)
        hs.append(_height(value, path, height_field, ident))
    return ids, xs, ys, hs, crs


_ENVELOPE_DOUBLES = {0: 0, 1: 4, 2: 6, 3: 6, 4: 8}


def gpkg_point(blob: bytes, what: str) -> tuple[float, float]:
    """(x, y) of a point in GeoPackage binary geometry (header ``GP``, then ISO WKB).

    Header: magic ``GP``, version, flags (bit 0: byte order of the header; bits 1–3: envelope
    kind, 0/1/2/3/4 → 0/4/6/6/8 doubles; bit 4: empty geometry), int32 srs_id, envelope.
    The WKB type may be Point (1), Point Z/M/ZM (1001/2001/3001) or its EWKB flag form.
    """
    if len(blob) < 8 or blob[:2] != b"GP":
        raise BadInput(f"{what}: geometry is not GeoPackage binary (no 'GP' magic)")
    flags = blob[3]
    env = (flags >> 1) & 0b111
    if env not in _ENVELOPE_DOUBLES:
        raise BadInput(f"{what}: geometry header has an invalid envelope code {env}")
    if (flags >> 4) & 1:
        raise BadInput(f"{what}: empty geometry")
    off = 8 + 8 * _ENVELOPE_DOUBLES[env]
    wkb = blob[off:]
    if len(wkb) < 21:
        raise BadInput(f"{what}: truncated WKB point")
    order = "<" if wkb[0] == 1 else ">"
    (gtype,) = struct.unpack(order + "I", wkb[1:5])
    base = (gtype & 0x0FFFFFFF) % 1000
    if base != 1:
        raise BadInput(f"{what}: geometry type {gtype} is not a Point")
    x, y = struct.unpack(order + "dd", wkb[5:21])
    return x, y


def sample_dsm(dsm: np.ndarray, grid: Grid, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, list]:
    """DSM heights at CRS points: bilinear where the 2×2 neighbours are valid, else the containing cell.

    Returns:
        ([N] metres, NaN where unusable; [N] status ``"ok"``, ``"off the DSM"`` or ``"on nodata"``).
    """
    row, col = grid.rowcol(x, y)
    values = bilinear(dsm, row, col)
    r = np.floor(row + 0.5).astype(int)
    c = np.floor(col + 0.5).astype(int)
    status = []
    for i in range(len(x)):
        if not (0 <= r[i] < grid.height and 0 <= c[i] < grid.width):
            values[i] = np.nan
            status.append("off the DSM")
        elif not np.isfinite(values[i]):
            values[i] = dsm[r[i], c[i]]
            status.append("ok" if np.isfinite(values[i]) else "on nodata")
        else:
            status.append("ok")
    return values, status


def left_out_points(ids: list, px: np.ndarray, py: np.ndarray, status: list, log) -> list[dict]:
    """The points :func:`sample_dsm` could not use, each logged as a warning."""
    left_out = [{"id": ids[i], "x": float(px[i]), "y": float(py[i]), "reason": status[i]}
                for i in range(len(status)) if status[i] != "ok"]
    for p in left_out:
        log(f"control point {p['id']} left out: {p['reason']} ({p['x']:.2f}, {p['y']:.2f})", "warning")
    return left_out


#: σ at a control point above this many times the DSM's median σ (and above UNCERTAIN_MIN_M) marks a
#: point where the DSM itself may be wrong: its height difference is then the DSM's error, not the datum's.
UNCERTAIN_FACTOR = 3.0
UNCERTAIN_MIN_M = 1.0


def companion_sigma(dsm_path, tags: dict):
    """The σ raster Reconstruct wrote beside a DSM (named by its
    :data:`georay.reconstruct.writer.SIGMA_FILE_TAG`), or None if absent."""
    from georay.reconstruct.writer import SIGMA_FILE_TAG

    name = (tags or {}).get(SIGMA_FILE_TAG)
    path = Path(dsm_path).parent / Path(name).name if name else None
    return path if path is not None and path.is_file() else None


def uncertain_points(sigma_path, grid: Grid, ids: list, x: np.ndarray, y: np.ndarray, d: np.ndarray, log) -> dict:
    """The DSM's σ at the used control points, and the points where it is large (each logged as a warning).

    Returns:
        JSON-ready: ``sigma`` (the file), ``checked`` (False when it is not on the DSM's grid),
        ``median_sigma_m``, ``limit_m`` (:data:`UNCERTAIN_FACTOR` × the median, at least
        :data:`UNCERTAIN_MIN_M`), ``sigma_m`` per point and ``uncertain`` (the ids above the limit).
    """
    from georay.evaluation.reference import read_raster

    sigma = read_raster(sigma_path, "σ raster")
    out = {"sigma": str(sigma_path), "checked": False}
    if not sigma.grid.same_as(grid):
        log(f"σ raster {sigma_path} is not on the DSM's grid: the control points' σ was not checked", "warning")
        return out
    values, _ = sample_dsm(sigma.data, grid, x, y)
    median = float(np.nanmedian(sigma.data)) if np.isfinite(sigma.data).any() else float("nan")
    limit = max(UNCERTAIN_FACTOR * median, UNCERTAIN_MIN_M)
    uncertain = [i for i in range(len(ids)) if np.isfinite(values[i]) and values[i] > limit]
    for i in uncertain:
        times = f"{values[i] / median:.0f}× " if median > 0 else ""
        log(f"control point {ids[i]} lies where the DSM's σ is {values[i]:.1f} m ({times}its "
            f"median {median:.2f} m): the DSM may be wrong there, and its height difference {d[i]:+.2f} m would "
            "move the DSM with it; check the point, or add points elsewhere", "warning")
    return {**out, "checked": True, "median_sigma_m": median, "limit_m": limit,
            "sigma_m": [float(v) if np.isfinite(v) else None for v in values], "uncertain": [ids[i] for i in uncertain]}
