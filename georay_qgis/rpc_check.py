"""Does a view carry an RPC camera? Read with GDAL (the RPC metadata domain), no backend needed.

GDAL fills the RPC domain from GeoTIFF RPC tags and from ``.RPB`` / ``_RPC.TXT`` side-cars; a
vendor XML next to the image (DIMAP ``RPC_*.XML``, DigitalGlobe ``<stem>.XML``) is read by the
backend, so its presence also counts. The backend validates the coefficients themselves.
"""

from pathlib import Path

from osgeo import gdal

REQUIRED_RPC_KEYS = (
    "LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF",
    "LINE_SCALE", "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE", "HEIGHT_SCALE",
    "LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF",
)  # fmt: skip


def rpc_sidecar(path):
    """A vendor RPC XML next to ``path`` (DIMAP ``RPC_<stem>.XML`` or ``<stem>.XML``), or None."""
    path = Path(path)
    for name in (f"RPC_{path.stem}.XML", f"RPC_{path.stem}.xml", f"{path.stem}.XML", f"{path.stem}.xml"):
        candidate = path.with_name(name)
        if candidate.is_file():
            return candidate
    return None


def rpc_problem(path, label=None):
    """Why the image at ``path`` cannot be used as a view, or "" when it carries an RPC camera."""
    label = label or Path(path).name
    ds = gdal.Open(str(path))
    if ds is None:
        return f"View '{label}' ({path}) cannot be read by GDAL: {gdal.GetLastErrorMsg() or 'unknown format'}"
    metadata = ds.GetMetadata("RPC") or {}
    if not metadata:
        if rpc_sidecar(path) is not None:
            return ""
        return (
            f"View '{label}' ({path}) has no RPC camera: GDAL finds no RPC tags in it and no "
            ".RPB, _RPC.TXT or RPC XML file next to it. Reconstruct needs the images as the "
            "vendor delivered them (not orthorectified or re-saved without their RPCs)."
        )
    missing = [key for key in REQUIRED_RPC_KEYS if not str(metadata.get(key, "")).strip()]
    if missing:
        return f"View '{label}' ({path}) has incomplete RPC metadata: {', '.join(missing)} missing."
    return ""
