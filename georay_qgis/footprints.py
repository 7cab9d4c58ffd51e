"""Do the views see the same ground? A check in a second, before the backend starts.

Each view's footprint is its image outline projected with GDAL's RPC transformer at the RPC
height offset, as (lon, lat) degrees WGS84. A view whose footprint does not meet the reference
view's is refused (the backend refuses it too, but only after starting). Views whose RPCs GDAL
cannot read (a vendor XML only the backend reads) are left to the backend.
"""

import math
from pathlib import Path

from osgeo import gdal
from qgis.core import QgsGeometry, QgsPointXY

EDGE_SAMPLES = 8  # points per image side: RPC footprints are not exactly quadrilaterals
KM_PER_DEGREE = 111.32


def footprint(path):
    """The view's ground outline as a QgsGeometry polygon in (lon, lat) degrees, or None when
    GDAL cannot project it (no RPC domain, or the transformer fails)."""
    ds = gdal.Open(str(path))
    rpc = (ds.GetMetadata("RPC") or {}) if ds is not None else {}
    if not rpc.get("HEIGHT_OFF"):
        return None
    width, height = ds.RasterXSize, ds.RasterYSize
    steps = [i / EDGE_SAMPLES for i in range(EDGE_SAMPLES)]
    outline = ([(s * width, 0.0) for s in steps] + [(width, s * height) for s in steps]
               + [((1 - s) * width, height) for s in steps] + [(0.0, (1 - s) * height) for s in steps])
    try:
        transformer = gdal.Transformer(ds, None, ["METHOD=RPC", f"RPC_HEIGHT={float(rpc['HEIGHT_OFF'])}"])
        points, ok = transformer.TransformPoints(0, [(x, y, 0.0) for x, y in outline])
    except (RuntimeError, ValueError, TypeError):
        return None
    ring = [QgsPointXY(p[0], p[1]) for p, good in zip(points, ok) if good and all(map(math.isfinite, p[:2]))]
    if len(ring) < 3:
        return None
    polygon = QgsGeometry.fromPolygonXY([ring + ring[:1]])
    return polygon if polygon.isGeosValid() else polygon.makeValid()


def footprint_problem(views, reference=0):
    """Why the views cannot be reconstructed together, or "" (also "" where GDAL cannot tell).

    Args:
        views: ``[(path, label), ...]``.
        reference: index of the reference view in ``views``.
    """
    shapes = [footprint(path) for path, _ in views]
    base = shapes[reference]
    if base is None:
        return ""
    ref_label = views[reference][1] or Path(views[reference][0]).name
    for (path, label), shape in zip(views, shapes):
        if shape is None or shape is base or shape.intersection(base).area() > 0.0:
            continue
        a, b = shape.centroid().asPoint(), base.centroid().asPoint()
        km = KM_PER_DEGREE * math.hypot((a.x() - b.x()) * math.cos(math.radians(b.y())), a.y() - b.y())
        return (f"View '{label or Path(path).name}' does not overlap the reference view '{ref_label}': their "
                f"ground footprints (from the RPCs, at their height offsets) are {km:.1f} km apart, centre to "
                "centre. Reconstruct needs views of the same area: remove this view or add its scene's other views.")
    return ""
