"""CRSs and vertical datums of the evaluation's inputs: options, tags and files; heights between datums.

The vertical datum of a file comes, in order, from the caller's option, a ``VERTICAL_DATUM`` tag,
the vertical part of a compound CRS, and otherwise the WGS84 ellipsoid (DESIGN.md §3). Heights
are converted between the vertical datums of :mod:`georay.camera.geodesy` (``ellipsoid``,
``egm96``) at each pixel centre.
"""

from __future__ import annotations

import numpy as np

from georay.camera.geodesy import VERTICAL_DATUMS, convert_heights, transform_xy
from georay.errors import BadInput
from georay.grid import Grid, crs_label

DATUM_TAG = "VERTICAL_DATUM"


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


def no_overlap(path, ref_bounds, grid: Grid) -> BadInput:
    """The error for a reference whose (left, bottom, right, top) in the grid's CRS misses the DSM."""
    dsm = ", ".join(f"{v:.1f}" for v in grid.bounds)
    ref = ", ".join(f"{v:.1f}" for v in ref_bounds)
    return BadInput(
        f"reference {path} does not overlap the DSM: reference bounds ({ref}) vs DSM bounds ({dsm}) "
        f"in {crs_label(grid.crs)}; check the reference's CRS (--reference-crs) or choose the reference for this area"
    )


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
