"""Readers of RPC metadata: every format returns an :class:`georay.camera.rpc.RPCModel`.

GDAL reads what it knows (GeoTIFF RPC tags, ``.RPB`` and ``_RPC.TXT`` sidecars); GeoRay parses
the vendor XML files (Pleiades/SPOT DIMAP, DigitalGlobe/WorldView), given directly or found beside
an image by the names of :mod:`georay.camera.sidecars`, IKONOS-style text and the JSON files of
the DFC2019 / Sat-NeRF datasets. Each parser turns text into the plain dict of
GDAL RPC metadata strings; :meth:`RPCModel.from_gdal_dict` validates it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from georay.camera.rpc import RPCModel
from georay.camera.sidecars import rpc_sidecar, sidecar_names_text
from georay.errors import BadInput, InvalidRPCError, NoRPCError, UnsupportedRPCFormat
from georay.io import atomic_output

FORMATS_UNDERSTOOD = (
    "GeoTIFF or other GDAL raster with RPC metadata, .RPB, _RPC.TXT, Pleiades/SPOT DIMAP XML, "
    "DigitalGlobe/WorldView XML, IKONOS-style text, JSON with an 'rpc' key (DFC2019 / Sat-NeRF)"
)

_RASTER_SUFFIXES = {".tif", ".tiff", ".ntf", ".nitf", ".jp2", ".vrt", ".img", ".j2k"}
#: endings of the files :func:`load_rpc` reads as RPC files, not as images
RPC_FILE_SUFFIXES = (".xml", ".json", ".rpb", ".txt")


def load_rpc(path: str | os.PathLike) -> RPCModel:
    """Read the RPC camera of an image or an RPC file.

    Args:
        path: a raster (GeoTIFF RPC tags, a ``.RPB`` / ``_RPC.TXT`` sidecar next to it, or else a
            vendor XML beside it named as :data:`georay.camera.sidecars.RPC_SIDECAR_NAMES` says), or an
            RPC file: ``.RPB``, ``_RPC.TXT``, DIMAP or DigitalGlobe ``.XML``, IKONOS-style
            ``.txt``, ``.json`` with an ``rpc`` key.

    Raises:
        BadInput: the file does not exist.
        NoRPCError: a raster without RPC metadata.
        UnsupportedRPCFormat: a file in none of the formats above.
        InvalidRPCError: truncated, non-finite or degenerate content.
    """
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: no such file; give an image with RPC metadata or an RPC file")
    name = path.name.lower()
    suffix = path.suffix.lower()
    if suffix == ".xml":
        return _from_xml(path)
    if suffix == ".json":
        return _from_json(path)
    if suffix == ".rpb" or name.endswith("_rpc.txt"):
        return _from_gdal_sidecar(path)
    if suffix == ".txt":
        return RPCModel.from_gdal_dict(parse_key_value_text(_read_text(path)), source=str(path))
    return _from_raster(path)


def cameras_and_sizes(paths, log=None) -> tuple[list[RPCModel], list[tuple[int, int]]]:
    """The camera and (width, height) px of each view, images or RPC files (:func:`view_extent`).

    ``log(message)`` is told where a size came from when it is not an image's.
    """
    models, sizes = [], []
    for path in paths:
        model, width, height, note = view_extent(path, load_rpc(path))
        if note and log is not None:
            log(f"{Path(path).name}: {note}")
        models.append(model)
        sizes.append((width, height))
    return models, sizes


def view_extent(path: str | os.PathLike, model: RPCModel) -> tuple[RPCModel, int, int, str | None]:
    """The camera and size of a view given as an image, or as an RPC file without its image.

    An image gives its raster size. An RPC file alone gives its normalisation domain, the
    image window it was fitted on: SAMP_OFF ± SAMP_SCALE by LINE_OFF ± LINE_SCALE (the whole
    image, 2·SAMP_OFF by 2·LINE_OFF, for a vendor's full-scene RPC). The camera returned then
    counts pixels from the domain's first column and row, a translation that changes no
    difference of image positions.

    Returns:
        (camera, width px, height px, a note saying where the size came from, or None for an image).

    Raises:
        BadInput: an image GDAL cannot open.
    """
    import dataclasses

    path = Path(path)
    if path.suffix.lower() not in RPC_FILE_SUFFIXES:
        import rasterio
        from rasterio.errors import RasterioIOError

        try:
            with rasterio.open(path) as ds:
                return model, ds.width, ds.height, None
        except RasterioIOError as exc:
            raise BadInput(f"{path}: cannot read the image size ({exc})") from None
    width, height = max(1, round(2 * abs(model.col_scale))), max(1, round(2 * abs(model.row_scale)))
    first_col, first_row = model.col_off - abs(model.col_scale), model.row_off - abs(model.row_scale)
    if abs(first_col) >= 1 or abs(first_row) >= 1:
        model = dataclasses.replace(model, col_off=model.col_off - first_col, row_off=model.row_off - first_row,
                                    inverse=None, _cache={})
    note = (f"no image given: size {width} x {height} px taken from the RPC's normalisation domain "
            "(SAMP_OFF ± SAMP_SCALE, LINE_OFF ± LINE_SCALE)")
    return model, width, height, note


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise UnsupportedRPCFormat(
            f"{path}: not a text RPC file (binary content). Formats understood: {FORMATS_UNDERSTOOD}"
        ) from None


def _from_raster(path: Path) -> RPCModel:
    import rasterio
    from rasterio.errors import RasterioIOError

    try:
        with rasterio.open(path) as ds:
            md = ds.tags(ns="RPC")
    except RasterioIOError:
        raise UnsupportedRPCFormat(
            f"{path}: neither a raster GDAL can open nor an RPC file. Formats understood: {FORMATS_UNDERSTOOD}"
        ) from None
    if not md:
        sidecar = rpc_sidecar(path)
        if sidecar is not None:
            return _from_xml(sidecar)
        raise NoRPCError(
            f"{path}: this image has no RPC metadata (no RPC tags, no .RPB or _RPC.TXT next to it, and no "
            f"RPC XML beside it: {sidecar_names_text(path)}). "
            "Use the vendor's original image, or put its RPC file beside it with the same base name"
        )
    return RPCModel.from_gdal_dict(md, source=str(path))


def _from_gdal_sidecar(path: Path) -> RPCModel:
    """Let GDAL read a ``.RPB`` or ``_RPC.TXT`` file, as the sidecar of a 1×1 dummy raster."""
    import rasterio
    from rasterio.transform import from_origin

    with tempfile.TemporaryDirectory(prefix="georay-rpc-") as tmp:
        image = Path(tmp) / "image.tif"
        with rasterio.open(image, "w", driver="GTiff", width=1, height=1, count=1, dtype="uint8",
                           transform=from_origin(0, 1, 1, 1)) as ds:
            ds.write(np.zeros((1, 1, 1), np.uint8))
        side = image.with_suffix(".RPB") if path.suffix.lower() == ".rpb" else Path(tmp) / "image_RPC.TXT"
        shutil.copyfile(path, side)
        with rasterio.open(image) as ds:
            md = ds.tags(ns="RPC")
    if not md:
        # GDAL refuses incomplete sidecars silently; our parser says what is missing
        if path.suffix.lower() == ".txt":
            return RPCModel.from_gdal_dict(parse_key_value_text(_read_text(path)), source=str(path))
        raise InvalidRPCError(f"{path}: GDAL could not read this .RPB file (truncated or malformed)")
    return RPCModel.from_gdal_dict(md, source=str(path))


def parse_key_value_text(text: str) -> dict[str, str]:
    """IKONOS-style ``KEY: value [unit]`` lines to GDAL RPC metadata strings.

    Accepts both per-coefficient keys (``LINE_NUM_COEFF_1`` .. ``_20``) and whole lists.
    """
    d: dict[str, str] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) > 1:
            d[re.sub(r"[^A-Za-z0-9_]", "", parts[0]).upper()] = " ".join(parts[1:])
    for key in ("LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF"):
        if key in d:
            continue
        values = []
        for i in range(1, 21):
            item = d.get(f"{key}_{i}")
            if item is None:
                break
            values.append(item.split()[0])
        if values:
            d[key] = " ".join(values)
    for key in list(d):
        if key.endswith("_OFF") or key.endswith("_SCALE") or key.startswith("ERR_"):
            d[key] = d[key].split()[0]
    return d


def _from_xml(path: Path) -> RPCModel:
    text = _read_text(path)
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise InvalidRPCError(f"{path}: truncated or malformed XML ({exc})") from None
    if root.find(".//Rational_Function_Model") is not None:
        return _from_dimap(root, path)
    if root.find("RPB/IMAGE") is not None:
        return _from_digitalglobe(root, path)
    raise UnsupportedRPCFormat(
        f"{path}: XML of an unsupported kind (root <{root.tag}>, no DIMAP Rational_Function_Model and no "
        f"DigitalGlobe RPB section). Formats understood: {FORMATS_UNDERSTOOD}"
    )


def _text(elem, tag: str, path: Path) -> str:
    node = elem.find(tag)
    if node is None or node.text is None:
        raise InvalidRPCError(f"{path}: <{tag}> is missing (truncated or incomplete RPC)")
    return node.text.strip()


def _from_dimap(root, path: Path) -> RPCModel:
    """Pleiades / SPOT 6-7 DIMAP v2 RPC (``RPC_*.XML``).

    DIMAP counts pixels from 1 (the centre of the first pixel is (1, 1)), RPC00B from 0: the
    image offsets lose 1. The Direct_Model (image → ground) coefficients are kept as the
    starting point of localisation.
    """
    rfm = root.find(".//Rational_Function_Model/Global_RFM")
    if rfm is None:
        raise InvalidRPCError(f"{path}: DIMAP file without Global_RFM (truncated or incomplete RPC)")
    inv = rfm.find("Inverse_Model")
    direct = rfm.find("Direct_Model")
    valid = rfm.find("RFM_Validity")
    if inv is None or valid is None:
        raise InvalidRPCError(f"{path}: DIMAP file without Inverse_Model or RFM_Validity (truncated RPC)")

    def coeffs(elem, prefix):
        return " ".join(_text(elem, f"{prefix}_{i}", path) for i in range(1, 21))

    md = {
        "LINE_NUM_COEFF": coeffs(inv, "LINE_NUM_COEFF"), "LINE_DEN_COEFF": coeffs(inv, "LINE_DEN_COEFF"),
        "SAMP_NUM_COEFF": coeffs(inv, "SAMP_NUM_COEFF"), "SAMP_DEN_COEFF": coeffs(inv, "SAMP_DEN_COEFF"),
    }
    for key in ("LAT_OFF", "LAT_SCALE", "LONG_OFF", "LONG_SCALE", "HEIGHT_OFF", "HEIGHT_SCALE",
                "LINE_SCALE", "SAMP_SCALE"):
        md[key] = _text(valid, key, path)
    for key in ("LINE_OFF", "SAMP_OFF"):
        try:
            md[key] = repr(float(_text(valid, key, path)) - 1.0)
        except ValueError:
            raise InvalidRPCError(f"{path}: <{key}> = {_text(valid, key, path)!r} is not a number") from None
    err = inv.find("ERR_BIAS_ROW")
    if err is not None and err.text:
        md["ERR_BIAS"] = err.text.strip()
    model = RPCModel.from_gdal_dict(md, source=str(path))
    if direct is None:
        return model
    try:
        inverse = {
            "lon_num": np.array(coeffs(direct, "SAMP_NUM_COEFF").split(), float),
            "lon_den": np.array(coeffs(direct, "SAMP_DEN_COEFF").split(), float),
            "lat_num": np.array(coeffs(direct, "LINE_NUM_COEFF").split(), float),
            "lat_den": np.array(coeffs(direct, "LINE_DEN_COEFF").split(), float),
        }
    except (InvalidRPCError, ValueError):
        return model
    # the Direct_Model is normalised in DIMAP's 1-based image coordinates; shift it onto ours
    return _with_dimap_inverse(model, inverse)


def _with_dimap_inverse(model: RPCModel, inverse: dict) -> RPCModel:
    """Attach a DIMAP direct model, whose image normalisation is offset by the 1-based count."""
    import dataclasses

    # Our _initial_guess normalises (col - 0.5 - col_off) / col_scale with col_off already
    # lowered by 1, i.e. exactly DIMAP's (col_dimap - SAMP_OFF) / SAMP_SCALE: nothing to shift.
    return dataclasses.replace(model, inverse=inverse, _cache={})


def _from_digitalglobe(root, path: Path) -> RPCModel:
    """DigitalGlobe / Maxar (WorldView, QuickBird, GeoEye) XML: the ``RPB/IMAGE`` section."""
    im = root.find("RPB/IMAGE")
    md = {
        "LINE_NUM_COEFF": _text(im, "LINENUMCOEFList/LINENUMCOEF", path),
        "LINE_DEN_COEFF": _text(im, "LINEDENCOEFList/LINEDENCOEF", path),
        "SAMP_NUM_COEFF": _text(im, "SAMPNUMCOEFList/SAMPNUMCOEF", path),
        "SAMP_DEN_COEFF": _text(im, "SAMPDENCOEFList/SAMPDENCOEF", path),
    }
    for key, tag in (("LINE_OFF", "LINEOFFSET"), ("SAMP_OFF", "SAMPOFFSET"), ("LAT_OFF", "LATOFFSET"),
                     ("LONG_OFF", "LONGOFFSET"), ("HEIGHT_OFF", "HEIGHTOFFSET"), ("LINE_SCALE", "LINESCALE"),
                     ("SAMP_SCALE", "SAMPSCALE"), ("LAT_SCALE", "LATSCALE"), ("LONG_SCALE", "LONGSCALE"),
                     ("HEIGHT_SCALE", "HEIGHTSCALE")):
        md[key] = _text(im, tag, path)
    for key, tag in (("ERR_BIAS", "ERRBIAS"), ("ERR_RAND", "ERRRAND")):
        node = im.find(tag)
        if node is not None and node.text:
            md[key] = node.text.strip()
    return RPCModel.from_gdal_dict(md, source=str(path))


def _from_json(path: Path) -> RPCModel:
    """JSON with an ``rpc`` object (DFC2019 / Sat-NeRF / rpcm's ``row_offset`` ... keys)."""
    try:
        data = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise InvalidRPCError(f"{path}: truncated or malformed JSON ({exc})") from None
    rpc = data.get("rpc") if isinstance(data, dict) else None
    if not isinstance(rpc, dict):
        raise UnsupportedRPCFormat(f"{path}: JSON without an 'rpc' object. Formats understood: {FORMATS_UNDERSTOOD}")
    keys = {
        "LINE_OFF": "row_offset", "SAMP_OFF": "col_offset", "LAT_OFF": "lat_offset",
        "LONG_OFF": "lon_offset", "HEIGHT_OFF": "alt_offset", "LINE_SCALE": "row_scale",
        "SAMP_SCALE": "col_scale", "LAT_SCALE": "lat_scale", "LONG_SCALE": "lon_scale",
        "HEIGHT_SCALE": "alt_scale", "LINE_NUM_COEFF": "row_num", "LINE_DEN_COEFF": "row_den",
        "SAMP_NUM_COEFF": "col_num", "SAMP_DEN_COEFF": "col_den",
    }
    md = {}
    for gdal_key, key in keys.items():
        if key not in rpc:
            raise InvalidRPCError(f"{path}: rpc.{key} is missing (truncated or incomplete RPC)")
        value = rpc[key]  # numbers are checked (and refused by name) by from_gdal_dict
        md[gdal_key] = value if isinstance(value, list) else str(value)
    return RPCModel.from_gdal_dict(md, source=str(path))


def write_rpb(model: RPCModel, path: str | os.PathLike) -> Path:
    """Write a model as a ``.RPB`` file (the DigitalGlobe / GDAL text form), atomically."""
    md = model.to_gdal_dict()

    def block(key):
        vals = md[key].split()
        return "(\n" + ",\n".join(f"\t\t\t{v}" for v in vals) + ");"

    lines = [
        'satId = "GEORAY";', 'bandId = "P";', 'SpecId = "RPC00B";', "BEGIN_GROUP = IMAGE",
        f"\terrBias = {md['ERR_BIAS']};", f"\terrRand = {md['ERR_RAND']};",
        f"\tlineOffset = {md['LINE_OFF']};", f"\tsampOffset = {md['SAMP_OFF']};",
        f"\tlatOffset = {md['LAT_OFF']};", f"\tlongOffset = {md['LONG_OFF']};",
        f"\theightOffset = {md['HEIGHT_OFF']};", f"\tlineScale = {md['LINE_SCALE']};",
        f"\tsampScale = {md['SAMP_SCALE']};", f"\tlatScale = {md['LAT_SCALE']};",
        f"\tlongScale = {md['LONG_SCALE']};", f"\theightScale = {md['HEIGHT_SCALE']};",
        f"\tlineNumCoef = {block('LINE_NUM_COEFF')}", f"\tlineDenCoef = {block('LINE_DEN_COEFF')}",
        f"\tsampNumCoef = {block('SAMP_NUM_COEFF')}", f"\tsampDenCoef = {block('SAMP_DEN_COEFF')}",
        "END_GROUP = IMAGE", "END;",
    ]
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path
