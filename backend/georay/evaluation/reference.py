"""Rasters and references on a DSM's grid: reading rasters, warping references, the scorer's inputs.

Everything :mod:`georay.evaluation.score` and :mod:`georay.evaluation.control` compare lives on one
grid, the DSM's. This module turns files into float64 arrays on that grid, NaN where there is no
height:

- a raster (DSM, σ) is read as it is, nodata → NaN;
- a raster reference in any CRS is warped onto the DSM grid with ``rasterio.warp.reproject``
  (bilinear; ``average`` when the reference is more than 1.5× finer than the DSM);
- a LAS/LAZ point cloud is gridded by :mod:`georay.evaluation.point_cloud`;
- heights are brought into the DSM's vertical datum (:mod:`georay.evaluation.crs`).

It also reads the list of tiles that ``georay score --tiles`` scores.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from georay.errors import BadInput
from georay.evaluation.crs import DATUM_TAG, convert_on_grid, no_overlap, parse_crs, parse_datum, resolve_datum
from georay.evaluation.point_cloud import POINT_CLOUD_SUFFIXES, grid_point_cloud
from georay.grid import Grid, crs_label

TILE_COLUMNS = ("dsm", "sigma", "reference", "method", "tile", "classes")
REFERENCE_NAMES = ("reference", "ref", "truth", "gt")
REFERENCE_SUFFIXES = (".tif", ".tiff", ".las", ".laz", ".vrt")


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
    from rasterio.errors import RasterioIOError
    from rasterio.warp import transform_bounds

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
            raise no_overlap(path, ref_bounds, grid)
        if Grid(crs, src.transform, src.width, src.height).same_as(grid):
            out = src.read(1, masked=True).astype(np.float64).filled(np.nan)
            method = "none (same grid)"
        else:
            out, method = _reproject_window(src, crs, grid, ref_bounds, path)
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


def _reproject_window(src, crs, grid: Grid, ref_bounds, path) -> tuple[np.ndarray, str]:
    """The window of the open raster ``src`` (in ``crs``) over ``grid``, reprojected onto it.

    Returns:
        ([H, W] float64 heights, NaN where none; the resampling's name).
    """
    import rasterio
    from rasterio.enums import Resampling
    from rasterio.warp import reproject, transform_bounds
    from rasterio.windows import from_bounds

    ref_px = min(abs(src.transform.a), abs(src.transform.e))
    # pixel sizes compared in the grid's units: transform a reference pixel's footprint
    in_grid = transform_bounds(crs, grid.crs, src.bounds.left, src.bounds.bottom,
                               src.bounds.left + ref_px * 100, src.bounds.bottom + ref_px * 100)
    ref_px_grid = min(in_grid[2] - in_grid[0], in_grid[3] - in_grid[1]) / 100.0
    resampling = Resampling.average if ref_px_grid * 1.5 < min(grid.pixel_size_m) else Resampling.bilinear
    left, bottom, right, top = transform_bounds(grid.crs, crs, *grid.bounds, densify_pts=21)
    margin = 3 * ref_px
    window = from_bounds(left - margin, bottom - margin, right + margin, top + margin, src.transform)
    try:
        window = window.round_offsets().round_lengths().intersection(rasterio.windows.Window(0, 0, src.width, src.height))
    except rasterio.errors.WindowError:
        raise no_overlap(path, ref_bounds, grid) from None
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
    return out, resampling.name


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


@dataclasses.dataclass
class ScoringInputs:
    """A DSM, its σ and its reference on the DSM's grid and vertical datum, ready to score.

    Attributes:
        dsm: the DSM raster (``dsm.data`` [H, W] metres, NaN where not predicted).
        sigma: [H, W] 1-sigma height uncertainty (metres) on the DSM's grid, or None.
        reference: [H, W] reference heights (metres, the DSM's vertical datum), NaN where absent.
        info: JSON-ready files, CRSs, datums and the grid used.
    """

    dsm: Raster
    sigma: np.ndarray | None
    reference: np.ndarray
    info: dict


def read_scoring_inputs(dsm_path, reference_path, sigma_path=None, reference_crs=None, reference_datum=None,
                        dsm_datum=None, log=None) -> ScoringInputs:
    """Read a DSM (and σ) and a reference, and bring the reference onto the DSM's grid and datum.

    Args:
        dsm_path: DSM GeoTIFF (heights in metres; vertical datum from ``dsm_datum``, else its
            ``VERTICAL_DATUM`` tag, else the WGS84 ellipsoid).
        reference_path: raster in any CRS, or ``.las``/``.laz``.
        sigma_path: optional σ raster on the DSM's grid.
        reference_crs: CRS of the reference when its file has none (or to override it).
        reference_datum: vertical datum of the reference when its file does not say.
        dsm_datum: vertical datum of the DSM (overrides its tag).
        log: optional callable(message) for warnings.

    Raises:
        BadInput: every unusable file, before anything is computed.
    """
    dsm = read_raster(dsm_path, "DSM")
    if not dsm.grid.crs.is_projected:
        raise BadInput(f"DSM {dsm_path} is not on a projected grid in metres ({dsm.grid.crs}): reproject it to UTM first")
    if not np.isfinite(dsm.data).any():
        raise BadInput(f"DSM {dsm_path} has no valid height (all nodata)")
    datum, datum_source = resolve_datum(dsm_datum, dsm.tags, dsm.grid.crs, f"DSM {dsm_path}")
    if dsm_datum is not None and DATUM_TAG in dsm.tags and parse_datum(dsm.tags[DATUM_TAG]) != datum and log:
        log(f"--dsm-datum {datum} used instead of the DSM's {DATUM_TAG} tag {dsm.tags[DATUM_TAG]!r}")
    sigma = None
    if sigma_path:
        sig = read_raster(sigma_path, "σ raster")
        check_same_grid(sig, dsm.grid, "σ raster", f"DSM {dsm_path}")
        sigma = sig.data
    reference, ref_info = load_reference(reference_path, dsm.grid, datum, reference_crs, reference_datum)
    info = {
        "dsm": {"path": str(dsm_path), "vertical_datum": datum, "vertical_datum_source": datum_source},
        "sigma": {"path": str(sigma_path)} if sigma_path else None,
        "reference": ref_info,
        "grid": dsm.grid.describe(),
    }
    return ScoringInputs(dsm, sigma, reference, info)


def read_tiles(path) -> list[dict]:
    """The tiles to score: rows ``{"dsm", "sigma", "reference", "method", "tile", "classes"}`` (paths as strings).

    Args:
        path: a CSV file with columns ``dsm, sigma, reference[, method, tile, classes]`` (relative
            paths are relative to the CSV's folder; ``sigma`` and ``classes`` may be empty), or a
            folder holding ``<tile>_dsm.tif`` files, optionally in one sub-folder per method, each
            with an optional ``<tile>_sigma.tif`` beside it and a ``<tile>_reference.{tif,las,laz}``
            (or ``_ref``) beside it or in a folder above it up to ``path``, with an optional
            land-cover raster ``<tile>_classes.tif`` beside that reference.

    Raises:
        BadInput: missing file or columns, a tile without reference, duplicate (method, tile).
    """
    root = Path(path)
    if root.is_file():
        rows = _tiles_of_csv(root)
    elif root.is_dir():
        rows = _tiles_of_folder(root)
    else:
        raise BadInput(f"--tiles {root} is neither a CSV file nor a folder")
    if not rows:
        raise BadInput(f"--tiles {root} lists no tile (a CSV needs rows; a folder needs <tile>_dsm.tif files)")
    seen = set()
    for r in rows:
        key = (r["method"], r["tile"])
        if key in seen:
            raise BadInput(f"--tiles {root}: tile {r['tile']!r} of method {r['method']!r} appears twice")
        seen.add(key)
    return rows


def _tiles_of_csv(root: Path) -> list[dict]:
    """The rows of a tile list CSV, paths relative to its folder made absolute."""
    import csv

    def resolve(p):
        return str(p if Path(p).is_absolute() else root.parent / p) if p else None

    rows = []
    with open(root, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        cols = [c.strip().lower() for c in reader.fieldnames or []]
        missing = [c for c in TILE_COLUMNS[:3] if c not in cols]
        if missing:
            raise BadInput(f"tile list {root} lacks the column(s) {', '.join(missing)} (needs dsm,sigma,reference[,method,tile])")
        for i, raw in enumerate(reader, start=2):
            rec = {k.strip().lower(): (v or "").strip() for k, v in raw.items() if k}
            if not rec.get("dsm") or not rec.get("reference"):
                raise BadInput(f"tile list {root} line {i}: dsm and reference are required")
            rows.append({
                "dsm": resolve(rec["dsm"]),
                "sigma": resolve(rec.get("sigma")),
                "reference": resolve(rec["reference"]),
                "method": rec.get("method") or "method",
                "tile": rec.get("tile") or Path(rec["dsm"]).stem,
                "classes": resolve(rec.get("classes")),
            })
    return rows


def _tiles_of_folder(root: Path) -> list[dict]:
    """The ``<tile>_dsm.tif`` files below ``root``, one sub-folder per method, with σ and reference."""
    rows = []
    for dsm in sorted(root.rglob("*_dsm.tif")):
        tile = dsm.name[: -len("_dsm.tif")]
        sigma = dsm.with_name(f"{tile}_sigma.tif")
        reference = _find_reference(dsm.parent, root, tile)
        if reference is None:
            raise BadInput(f"tile {tile} ({dsm}) has no reference: put {tile}_reference.tif/.las/.laz beside it or in {root}")
        rel = dsm.parent.relative_to(root)
        classes = reference.with_name(f"{tile}_classes.tif")
        rows.append({
            "dsm": str(dsm),
            "sigma": str(sigma) if sigma.is_file() else None,
            "reference": str(reference),
            "method": str(rel) if str(rel) != "." else "method",
            "tile": tile,
            "classes": str(classes) if classes.is_file() else None,
        })
    return rows


def _find_reference(folder: Path, root: Path, tile: str) -> Path | None:
    """``<tile>_<name><suffix>`` in ``folder`` or a folder above it up to ``root``, else None."""
    folder = folder.resolve()
    root = root.resolve()
    while True:
        for name in REFERENCE_NAMES:
            for suffix in REFERENCE_SUFFIXES:
                candidate = folder / f"{tile}_{name}{suffix}"
                if candidate.is_file():
                    return candidate
        if folder == root or root not in folder.parents:
            return None
        folder = folder.parent
