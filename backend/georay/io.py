"""File I/O shared by every command: atomic outputs, the overwrite guard and GeoTIFF writing.

Outputs are written under a temporary name in the destination folder and renamed when
complete, so a cancelled or failed run never leaves a file that looks finished (DESIGN.md §2);
they get the permissions of any new file under the user's umask. No output may overwrite an
input (:func:`refuse_overwrite`, the rule of :mod:`georay.file_safety`).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from georay.errors import BadInput
from georay.file_safety import output_conflict

NODATA = -9999.0


def refuse_overwrite(outputs: dict, inputs: dict, with_companions=()) -> None:
    """Raise :class:`BadInput` when an output would overwrite an input or another output.

    Arguments as :func:`georay.file_safety.output_conflict` (option name → path or paths).
    """
    problem = output_conflict(outputs, inputs, with_companions)
    if problem:
        raise BadInput(problem)


def _umask() -> int:
    """The process umask, read without changing it where the system tells it (Linux)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: the only portable way, set and put back at once
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it to ``path`` only on success.

    Sidecar files GDAL writes next to the temporary file (``.aux.xml``, ``.ovr``) are moved
    or removed with it. The file gets the mode a new file would (0666 minus the umask), not
    ``mkstemp``'s private 0600.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise BadInput(f"output folder {parent} does not exist: create it or choose another path")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".partial{path.suffix}", dir=parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        for ext in (".aux.xml", ".ovr"):
            side = Path(str(tmp) + ext)
            if side.exists():
                os.replace(side, Path(str(path) + ext))
    finally:
        for leftover in (tmp, Path(str(tmp) + ".aux.xml"), Path(str(tmp) + ".ovr")):
            if leftover.exists():
                leftover.unlink()


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write a text file (HTML, JSON, CSV, Markdown) atomically, UTF-8."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def geotiff_profile(width: int, height: int, crs, transform, dtype="float32", nodata=NODATA, count=1) -> dict:
    """A rasterio profile for a tiled, compressed single- or multi-band GeoTIFF."""
    tiled = width >= 256 and height >= 256
    profile = dict(
        driver="GTiff",
        width=int(width),
        height=int(height),
        count=count,
        dtype=dtype,
        crs=crs,
        transform=transform,
        nodata=nodata,
        compress="deflate",
        predictor=3 if np.dtype(dtype).kind == "f" else 2,
        tiled=tiled,
        BIGTIFF="IF_SAFER",
    )
    if tiled:
        profile.update(blockxsize=256, blockysize=256)
    return profile


def write_geotiff(
    path: str | os.PathLike,
    array: np.ndarray,
    crs,
    transform,
    nodata: float | None = NODATA,
    tags: dict | None = None,
    band_descriptions: list[str] | None = None,
    overviews: bool = True,
    units: str | list[str] | None = None,
    band_tags: list[dict] | None = None,
    profile: dict | None = None,
) -> Path:
    """Write a 2-D (or [bands, H, W]) array as a tiled, compressed GeoTIFF, atomically.

    Args:
        path: destination; written under a temporary name, then renamed.
        array: float or integer raster; NaN is written as ``nodata`` for float rasters.
        crs, transform: rasterio CRS and affine transform of the grid.
        nodata: nodata value (:data:`NODATA` by default, DESIGN.md §3).
        tags: dataset metadata tags (e.g. model, views, datum, control budget).
        band_descriptions: one per band; an empty entry leaves that band without one.
        overviews: build internal overviews (:func:`build_overviews`).
        units: band unit string for every band, e.g. ``"metre"``, or one per band (empty: none).
        band_tags: per-band metadata tags, one dict per band.
        profile: a rasterio profile to write with instead of :func:`geotiff_profile`'s (e.g. the
            input's, to write a file like it: tiling, compression, interleave); the size, band
            count, dtype, CRS, transform and nodata are this call's.
    """
    import rasterio

    data = np.asarray(array)
    if data.ndim == 2:
        data = data[None]
    if nodata is not None and data.dtype.kind == "f":
        data = np.where(np.isfinite(data), data, nodata).astype(data.dtype, copy=False)
    count, height, width = data.shape
    if profile is None:
        profile = geotiff_profile(width, height, crs, transform, dtype=data.dtype.name, nodata=nodata, count=count)
    else:
        profile = {**profile, "width": width, "height": height, "count": count, "dtype": data.dtype.name,
                   "crs": crs, "transform": transform, "nodata": nodata}
    with atomic_output(path) as tmp:
        with rasterio.open(tmp, "w", **profile) as dst:
            dst.write(data)
            if tags:
                dst.update_tags(**{k: str(v) for k, v in tags.items()})
            _describe_bands(dst, band_descriptions, units, band_tags)
            if overviews:
                build_overviews(dst)
    return Path(path)


def _describe_bands(dst, descriptions, units, band_tags) -> None:
    """Set each band's description, unit and tags where given (see :func:`write_geotiff`)."""
    if isinstance(units, str):
        units = [units] * dst.count
    for i in range(dst.count):
        if descriptions and descriptions[i]:
            dst.set_band_description(i + 1, descriptions[i])
        if units and units[i]:
            dst.set_band_unit(i + 1, units[i])
        if band_tags and band_tags[i]:
            dst.update_tags(i + 1, **band_tags[i])


def build_overviews(dataset) -> None:
    """Internal overviews (factors 2, 4, 8, ... while the overview is ≥ 128 px), averaged.

    Args:
        dataset: a rasterio dataset open for writing ("w" or "r+").
    """
    from rasterio.enums import Resampling

    factors = []
    f = 2
    while min(dataset.width, dataset.height) // f >= 128:
        factors.append(f)
        f *= 2
    if factors:
        dataset.build_overviews(factors, Resampling.average)
        dataset.update_tags(ns="rio_overview", resampling="average")
