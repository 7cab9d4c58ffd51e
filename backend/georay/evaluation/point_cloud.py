"""A LAS/LAZ point cloud gridded onto a DSM's grid: the highest return per cell (a surface model).

Points of the noise classes 7 (low noise) and 18 (high noise) are left out; the file is read in
chunks of at most :data:`LIDAR_CHUNK_POINTS` points and :data:`LIDAR_CHUNK_BYTES` bytes, its x/y
reprojected onto the grid's CRS with pyproj.

Before laspy reads anything, :func:`check_las_header` checks the public header block, the VLRs
and (LAZ) the laszip VLR and chunk table against the file's size (LAS 1.0–1.4, ASPRS R15): a
damaged or foreign file that only starts like a LAS file is refused by name, instead of being
read for minutes into gigabytes of memory.
"""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np

from georay.camera.geodesy import transform_xy
from georay.errors import BadInput
from georay.evaluation.crs import no_overlap, parse_crs
from georay.grid import Grid, crs_label

POINT_CLOUD_SUFFIXES = (".las", ".laz")
LIDAR_NOISE_CLASSES = (7, 18)
LIDAR_CHUNK_POINTS = 2_000_000
LIDAR_CHUNK_BYTES = 128 * 2**20  # raw point records held at once
#: LAS minor version → size of the public header block (bytes)
LAS_HEADER_BYTES = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375}
#: point data format → its record length without extra bytes
LAS_POINT_BYTES = (20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67)
VLR_HEADER_BYTES, EVLR_HEADER_BYTES = 54, 60
#: LAZ takes about 1 byte a point or more; identical points take 0.01 (100 a byte); more is absurd
LAZ_MAX_POINTS_PER_BYTE = 1000


@dataclasses.dataclass(frozen=True)
class LasLayout:
    """What a LAS/LAZ header says about its points, checked against the file (see :func:`check_las_header`)."""

    points: int
    record_bytes: int
    compressed: bool


def check_las_header(path) -> LasLayout:
    """Check the header of a LAS/LAZ file against the file itself before anything reads its points.

    Checks: signature, version 1.0–1.4, header size for the version, offset to the points within
    header and file, the VLRs fitting between header and points, point format 0–10 (LAZ: bit 7
    set, bit 6 clear, as laspy and lazrs read it), record length at least the format's,
    uncompressed points fitting in the file (LAS 1.4: the 64-bit count), LAZ: the laszip VLR,
    a chunk table inside the file and a plausible point count; LAS 1.4: the EVLRs inside the file.

    Raises:
        BadInput: naming the file and the inconsistency.
    """
    path = Path(path)
    size = path.stat().st_size

    def bad(what):
        return BadInput(f"reference {path} is not a valid LAS/LAZ file: {what}. It is damaged, truncated or "
                        "not a point cloud: export it again or give another reference")

    with open(path, "rb") as f:
        head = f.read(LAS_HEADER_BYTES[4])
        if len(head) < LAS_HEADER_BYTES[0] or head[:4] != b"LASF":
            raise bad("no LAS header (too short, or no 'LASF' signature)")
        major, minor = head[24], head[25]
        if major != 1 or minor not in LAS_HEADER_BYTES:
            raise bad(f"version {major}.{minor} (GeoRay reads LAS 1.0 to 1.4)")
        header_size, offset, n_vlrs, fmt_raw, record = struct.unpack_from("<HIIBH", head, 94)
        if header_size < LAS_HEADER_BYTES[minor] or len(head) < min(header_size, LAS_HEADER_BYTES[4]):
            raise bad(f"header size {header_size} bytes, LAS 1.{minor} needs {LAS_HEADER_BYTES[minor]}")
        if not header_size <= offset <= size:
            raise bad(f"offset to the points {offset} outside header ({header_size} bytes) and file ({size} bytes)")
        fmt, compressed = fmt_raw & 0x3F, bool(fmt_raw & 0x80) and not fmt_raw & 0x40
        if fmt >= len(LAS_POINT_BYTES):
            raise bad(f"point data format {fmt} (LAS has formats 0 to 10)")
        if record < LAS_POINT_BYTES[fmt]:
            raise bad(f"point record length {record} bytes, format {fmt} needs at least {LAS_POINT_BYTES[fmt]}")
        scales = struct.unpack_from("<3d", head, 131)
        if not all(np.isfinite(scales)) or 0.0 in scales:
            raise bad(f"coordinate scale factors {scales} (they must be finite and non-zero)")
        points = struct.unpack_from("<Q", head, 247)[0] if minor == 4 else struct.unpack_from("<I", head, 107)[0]
        vlrs = _walk_records(f, header_size, offset, n_vlrs, VLR_HEADER_BYTES, 20, "<H", bad, "VLR")
        if compressed:
            _check_laz(f, vlrs, offset, size, points, record, bad)
        elif points * record > size - offset:
            raise bad(f"{points} points of {record} bytes do not fit in the {size - offset} bytes after the header")
        if minor == 4:
            first_evlr, n_evlrs = struct.unpack_from("<QI", head, 235)
            if n_evlrs:
                end = offset if compressed else offset + points * record
                if not end <= first_evlr <= size:
                    raise bad(f"extended VLRs start at byte {first_evlr}, outside the file after the points")
                _walk_records(f, first_evlr, size, n_evlrs, EVLR_HEADER_BYTES, 20, "<Q", bad, "extended VLR")
    return LasLayout(int(points), int(record), compressed)


def _walk_records(f, start: int, end: int, count: int, head_bytes: int, length_at: int, length_format: str,
                  bad, what: str) -> dict:
    """Follow ``count`` (E)VLRs from byte ``start``; each must end by ``end``. Returns {(user id, record id): data offset, length}."""
    found, pos = {}, start
    for i in range(count):  # every record takes head_bytes or more: at most (end - start) / head_bytes steps
        if pos + head_bytes > end:
            raise bad(f"{count} {what}s announced, but {what} {i + 1} does not fit before byte {end}")
        f.seek(pos)
        rec = f.read(head_bytes)
        (length,) = struct.unpack_from(length_format, rec, length_at)
        user = rec[2:18].split(b"\0")[0]
        (record_id,) = struct.unpack_from("<H", rec, 18)
        found[(user, record_id)] = (pos + head_bytes, length)
        pos += head_bytes + length
        if pos > end:
            raise bad(f"{what} {i + 1} of {count} ({length} bytes) runs past byte {end}")
    return found


def _check_laz(f, vlrs: dict, offset: int, size: int, points: int, record: int, bad) -> None:
    """The laszip VLR (its items make up the point record), the chunk table inside the file, a plausible count."""
    laszip = vlrs.get((b"laszip encoded", 22204))
    if laszip is None:
        raise bad("compressed points (LAZ) without the laszip VLR that describes them")
    f.seek(laszip[0])
    data = f.read(laszip[1])
    n_items = struct.unpack_from("<H", data, 32)[0] if len(data) >= 34 else -1
    if n_items < 0 or len(data) < 34 + 6 * n_items:
        raise bad(f"a laszip VLR of {len(data)} bytes (truncated)")
    compressor, chunk_size = struct.unpack_from("<H", data, 0)[0], struct.unpack_from("<I", data, 12)[0]
    items = sum(struct.unpack_from("<H", data, 34 + 6 * i + 2)[0] for i in range(n_items))
    if items != record:
        raise bad(f"the laszip items make {items}-byte points, the header says {record}")
    if points > LAZ_MAX_POINTS_PER_BYTE * (size - offset):
        raise bad(f"{points} points in {size - offset} compressed bytes (more than {LAZ_MAX_POINTS_PER_BYTE} a byte)")
    if compressor not in (2, 3) or not points:  # only the chunked compressors (laszip 2+, LAS 1.4) have a table
        return
    f.seek(offset)
    raw = f.read(8)
    table = struct.unpack("<q", raw)[0] if len(raw) == 8 else -2
    if table == -1 and size >= offset + 16:  # written by a stream that could not seek back: at the very end
        f.seek(size - 8)
        table = struct.unpack("<q", f.read(8))[0]
    if not offset + 8 <= table <= size - 8:
        raise bad(f"the LAZ chunk table offset {table} is outside the file ({size} bytes)")
    f.seek(table)
    version, chunks = struct.unpack("<II", f.read(8))
    # fixed-size chunks: exactly ceil(points / chunk size) of them, so a wrong count shows here
    need = (1, points) if chunk_size == 0xFFFFFFFF else (-(-points // max(chunk_size, 1)),) * 2
    if version != 0 or not need[0] <= chunks <= need[1] + 1:
        raise bad(f"a LAZ chunk table of version {version} with {chunks} chunks for {points} points "
                  f"in chunks of {chunk_size}")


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
    layout = check_las_header(path)
    chunk = max(1, min(LIDAR_CHUNK_POINTS, LIDAR_CHUNK_BYTES // layout.record_bytes))
    top = np.full(grid.height * grid.width, -np.inf)
    n_total = n_kept = n_inside = 0
    lo = np.array([np.inf, np.inf])
    hi = -lo
    try:
        with laspy.open(path) as reader:
            crs, crs_source = _point_cloud_crs(reader.header, path, crs_option)
            horizontal = _horizontal_part(crs).to_wkt()
            for points in reader.chunk_iterator(chunk):
                n_total += len(points)
                keep = ~np.isin(np.asarray(points.classification), LIDAR_NOISE_CLASSES)
                z = np.asarray(points.z, float)[keep]
                n_kept += z.size
                if not z.size:
                    continue
                gx, gy = transform_xy(np.asarray(points.x, float)[keep], np.asarray(points.y, float)[keep], horizontal,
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
    except BaseException as exc:  # lazrs' Rust panic on corrupt LAZ (pyo3's PanicException is no Exception)
        if type(exc).__name__ != "PanicException":
            raise
        raise BadInput(f"reference {path} could not be read as LAZ (corrupt compressed points): {exc}") from None
    if n_kept == 0:
        raise BadInput(f"reference {path} has no points (after leaving out noise classes 7 and 18)")
    if n_inside == 0:
        raise no_overlap(path, (lo[0], lo[1], hi[0], hi[1]), grid)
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
