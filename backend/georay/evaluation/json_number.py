"""A metric as a JSON number: a float, or None where it is undefined (NaN, inf)."""

from __future__ import annotations

import math


def json_number(value) -> float | None:
    """A float for JSON, None for None, NaN or inf (an undefined metric)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None
