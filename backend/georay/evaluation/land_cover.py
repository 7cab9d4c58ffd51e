"""Land-cover classes on the DSM's grid: the class raster given with ``georay score --classes``.

The scorer stratifies its metrics by five cover groups, :data:`COVER_GROUPS`, and can leave water
out (``--mask-water``, the Sat-NeRF protocol). A class raster is read in one of two conventions:

- ``dfc2019`` (default): the DFC2019 ``*_CLS.tif`` codes, which are ASPRS LAS classes:
  2 ground, 5 high vegetation (trees), 6 building, 9 water, 17 bridge deck / elevated road,
  65 unlabelled. Low vegetation is part of ground there. Any other code counts as unlabelled
  (with a warning).
- ``georay-synth``: the ``label`` raster of a GeoRay synthetic scene (the codes of
  :data:`georay.synth.terrain.CLASS_NAMES`): tree → vegetation; roof and solar panel →
  building; water → water; soil, grass, crop, road, paved, rock, car and marker → ground (as
  in DFC2019, low vegetation and low objects are ground).

The convention comes from ``--classes-convention``, else the raster's
``GEORAY_CLASS_CONVENTION`` tag, else ``dfc2019``. A raster on another grid or CRS is
resampled nearest-neighbour onto the DSM's grid by GDAL (``rasterio.warp.reproject``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from georay.errors import BadInput

COVER_GROUPS = ("ground", "vegetation", "building", "water", "bridge")
WATER = COVER_GROUPS.index("water")
NO_CLASS = -1
CONVENTIONS = ("dfc2019", "georay-synth")
CONVENTION_TAG = "GEORAY_CLASS_CONVENTION"
DFC2019_CODES = {2: "ground", 5: "vegetation", 6: "building", 9: "water", 17: "bridge"}
DFC2019_UNLABELLED = 65
SYNTH_GROUPS = {"tree": "vegetation", "roof": "building", "panel": "building", "water": "water"}  # others: ground


def convention_codes(convention: str) -> dict[int, str]:
    """Class code → cover group of a convention (codes not listed are unlabelled)."""
    if convention == "dfc2019":
        return dict(DFC2019_CODES)
    from georay.synth.terrain import CLASS_NAMES  # the synthetic scene owns its codes

    return {code: SYNTH_GROUPS.get(name, "ground") for code, name in CLASS_NAMES.items()}


def group_map(codes: np.ndarray, convention: str) -> tuple[np.ndarray, list[int]]:
    """[H, W] int8 index into :data:`COVER_GROUPS` (:data:`NO_CLASS` elsewhere) of a raster of class codes.

    Args:
        codes: [H, W] integer class codes, :data:`NO_CLASS` where the raster has no value.
        convention: one of :data:`CONVENTIONS`.

    Returns:
        (group indices, the codes present that the convention does not know).
    """
    table = convention_codes(convention)
    present, inverse = np.unique(codes, return_inverse=True)
    lookup = np.array([COVER_GROUPS.index(table[c]) if c in table else NO_CLASS for c in present.tolist()], np.int8)
    known = set(table) | {NO_CLASS} | ({DFC2019_UNLABELLED} if convention == "dfc2019" else set())
    return lookup[inverse.reshape(codes.shape)], [c for c in present.tolist() if c not in known]


def read_cover(path, grid, convention: str | None = None, log=None) -> tuple[np.ndarray, dict]:
    """Read a class raster onto ``grid`` (nearest neighbour) and map it to cover groups.

    Args:
        path: a single-band integer class raster GDAL reads, with a CRS.
        grid: the DSM's :class:`georay.grid.Grid`.
        convention: ``dfc2019`` or ``georay-synth``; None: the file's tag, else ``dfc2019``.
        log: optional callable(message) for warnings.

    Returns:
        ([H, W] int8 group indices, :data:`NO_CLASS` where unlabelled or outside the raster;
        JSON-ready info: path, convention and its source, CRS, resampling, code counts).

    Raises:
        BadInput: missing or unreadable file, no CRS, unknown convention, no overlap with the grid.
    """
    codes, info = _read_codes(Path(path), grid)
    tagged = info.pop("_tags").get(CONVENTION_TAG)
    convention, source = (convention, "option") if convention else (tagged, "tag") if tagged else ("dfc2019", "default")
    if convention not in CONVENTIONS:
        raise BadInput(f"--classes {path}: class convention {convention!r} ({source}) is not one of {', '.join(CONVENTIONS)}")
    groups, unknown = group_map(codes, convention)
    present, counts = np.unique(codes[codes != NO_CLASS], return_counts=True)
    outside = int(np.count_nonzero(codes == NO_CLASS))
    if unknown and log:
        log(f"--classes {path}: codes {unknown} are not {convention} classes; those cells are unlabelled")
    if outside and log:
        log(f"--classes {path}: {outside} of the DSM grid's {codes.size} cells have no class (outside the raster "
            "or nodata); they are in no land-cover stratum")
    info.update(convention=convention, convention_source=source, outside_cells=outside, unknown_codes=unknown,
                code_counts={str(c): int(n) for c, n in zip(present.tolist(), counts.tolist())})
    return groups, info


def _read_codes(path: Path, grid) -> tuple[np.ndarray, dict]:
    """[H, W] int32 class codes on ``grid`` (:data:`NO_CLASS` where none) and an info dict with ``_tags``."""
    import rasterio
    from rasterio.coords import disjoint_bounds
    from rasterio.enums import Resampling
    from rasterio.errors import RasterioIOError
    from rasterio.warp import reproject, transform_bounds

    from georay.grid import Grid, crs_label

    if not path.is_file():
        raise BadInput(f"--classes {path} does not exist")
    try:
        src = rasterio.open(path)
    except RasterioIOError as exc:
        raise BadInput(f"--classes {path} could not be read as a raster: {exc}") from None
    with src:
        if src.crs is None:
            raise BadInput(f"--classes {path} has no CRS: assign the one of its grid (gdal_edit.py -a_srs EPSG:...) "
                           "so it can be placed on the DSM's grid")
        if np.dtype(src.dtypes[0]).kind not in "iu":
            raise BadInput(f"--classes {path} holds {src.dtypes[0]} values: it must be an integer class raster "
                           "(e.g. the DFC2019 *_CLS.tif)")
        if disjoint_bounds(transform_bounds(src.crs, grid.crs, *src.bounds, densify_pts=21), grid.bounds):
            raise BadInput(f"--classes {path} does not overlap the DSM's grid ({grid.describe()['crs']}, bounds "
                           f"{[round(b, 1) for b in grid.bounds]}): give the class raster of this area")
        codes = np.full(grid.shape, NO_CLASS, np.int32)
        same = Grid(src.crs, src.transform, src.width, src.height).same_as(grid)
        if same:
            band = src.read(1, masked=True)
            codes[:] = band.filled(NO_CLASS) if np.ma.is_masked(band) else band.data
        else:
            reproject(rasterio.band(src, 1), codes, dst_transform=grid.transform, dst_crs=grid.crs,
                      src_nodata=src.nodata, dst_nodata=NO_CLASS, resampling=Resampling.nearest)
        info = {"path": str(path), "crs": crs_label(src.crs), "resampling": "none (same grid)" if same else "nearest",
                "_tags": dict(src.tags())}
    if not np.any(codes != NO_CLASS):
        raise BadInput(f"--classes {path} has no class value on the DSM's grid (all nodata where it overlaps)")
    return codes, info
