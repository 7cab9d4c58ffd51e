"""Does a view carry an RPC camera? Read with GDAL (the RPC metadata domain), no backend needed.

GDAL fills the RPC domain from GeoTIFF RPC tags and from ``.RPB`` / ``_RPC.TXT`` side-cars; a
vendor XML next to the image (DIMAP ``RPC_<stem>.XML``, DigitalGlobe ``<stem>.XML``) is read by
the backend, so its presence also counts. Which names count is the backend's own rule,
:mod:`georay_qgis.rpc_sidecars` (the same file as ``georay.camera.sidecars``). The backend
validates the coefficients themselves.
"""

from pathlib import Path

from osgeo import gdal

from .rpc_sidecars import rpc_sidecar, sidecar_names_text

REQUIRED_RPC_KEYS = (
    "LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF",
    "LINE_SCALE", "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE", "HEIGHT_SCALE",
    "LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF",
)  # fmt: skip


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
            ".RPB or _RPC.TXT file next to it, and there is no RPC XML beside it "
            f"({sidecar_names_text(path)}). Reconstruct needs the images as the "
            "vendor delivered them (not orthorectified or re-saved without their RPCs)."
        )
    missing = [key for key in REQUIRED_RPC_KEYS if not str(metadata.get(key, "")).strip()]
    if missing:
        return f"View '{label}' ({path}) has incomplete RPC metadata: {', '.join(missing)} missing."
    return ""
