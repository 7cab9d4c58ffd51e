"""GDAL's RPC metadata domain (``LINE_OFF``, ``SAMP_NUM_COEFF``, ...) to and from plain data.

The plain data are the fields of :class:`georay.camera.rpc.RPCModel`: four [20] coefficient
arrays (RPC00B order), offsets and scales as RPC00B stores them (px, degrees, metres above the
WGS84 ellipsoid) and the stated errors (m, −1 when unknown). Writing what was read is the identity.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from georay.errors import InvalidRPCError

#: RPCModel field → GDAL key of the four coefficient lists (in the order they are read).
COEFFICIENT_KEYS = {"row_num": "LINE_NUM_COEFF", "row_den": "LINE_DEN_COEFF",
                    "col_num": "SAMP_NUM_COEFF", "col_den": "SAMP_DEN_COEFF"}
#: RPCModel field → GDAL key of the normalisation numbers (in the order they are read).
NUMBER_KEYS = {"row_off": "LINE_OFF", "row_scale": "LINE_SCALE", "col_off": "SAMP_OFF", "col_scale": "SAMP_SCALE",
               "lat_off": "LAT_OFF", "lat_scale": "LAT_SCALE", "lon_off": "LONG_OFF", "lon_scale": "LONG_SCALE",
               "h_off": "HEIGHT_OFF", "h_scale": "HEIGHT_SCALE"}


def parse_gdal_rpc(md: Mapping, source: str = "RPC metadata") -> dict[str, Any]:
    """RPCModel fields from GDAL RPC metadata strings (keys in any case).

    Args:
        md: the RPC metadata domain: numbers as strings (the first word counts), coefficient
            lists as space-separated strings or sequences of 20 numbers.
        source: what the metadata came from, named in error messages.

    Returns:
        dict of ``row_num``, ``row_den``, ``col_num``, ``col_den`` ([20] float64), the ten
        offsets and scales (float) and ``err_bias``, ``err_rand`` (float, −1 when absent).

    Raises:
        InvalidRPCError: a key is missing, a value is not a number, or a list is not 20 long.
    """
    md = {k.upper(): v for k, v in md.items()}

    def missing(key):
        return InvalidRPCError(f"{source}: {key} is missing (truncated or incomplete RPC)")

    def num(key):
        if key not in md:
            raise missing(key)
        try:
            return float(str(md[key]).split()[0])
        except (ValueError, IndexError):
            raise InvalidRPCError(f"{source}: {key} = {md[key]!r} is not a number") from None

    def coeffs(key):
        if key not in md:
            raise missing(key)
        value = md[key]
        try:
            arr = np.array([float(v) for v in (value.split() if isinstance(value, str) else value)])
        except (ValueError, TypeError):
            raise InvalidRPCError(f"{source}: {key} holds a value that is not a number") from None
        if arr.size != 20:
            raise InvalidRPCError(f"{source}: {key} has {arr.size} coefficients, RPC00B needs 20")
        return arr

    fields = {name: coeffs(key) for name, key in COEFFICIENT_KEYS.items()}
    fields.update({name: num(key) for name, key in NUMBER_KEYS.items()})
    fields["err_bias"] = num("ERR_BIAS") if "ERR_BIAS" in md else -1.0
    fields["err_rand"] = num("ERR_RAND") if "ERR_RAND" in md else -1.0
    return fields


def format_gdal_rpc(f: Mapping[str, Any]) -> dict[str, str]:
    """GDAL RPC metadata strings (full precision, GDAL's order) of RPCModel fields ``f``.

    The inverse of :func:`parse_gdal_rpc`.
    """
    def coeffs(a):
        return " ".join(repr(float(v)) for v in a)

    return {
        "LINE_OFF": repr(f["row_off"]), "SAMP_OFF": repr(f["col_off"]), "LAT_OFF": repr(f["lat_off"]),
        "LONG_OFF": repr(f["lon_off"]), "HEIGHT_OFF": repr(f["h_off"]), "LINE_SCALE": repr(f["row_scale"]),
        "SAMP_SCALE": repr(f["col_scale"]), "LAT_SCALE": repr(f["lat_scale"]), "LONG_SCALE": repr(f["lon_scale"]),
        "HEIGHT_SCALE": repr(f["h_scale"]), "LINE_NUM_COEFF": coeffs(f["row_num"]),
        "LINE_DEN_COEFF": coeffs(f["row_den"]), "SAMP_NUM_COEFF": coeffs(f["col_num"]),
        "SAMP_DEN_COEFF": coeffs(f["col_den"]), "ERR_BIAS": repr(f["err_bias"]), "ERR_RAND": repr(f["err_rand"]),
    }
