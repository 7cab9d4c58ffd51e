"""Shared paths for backend tests: the real data in ../shared/data."""

import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "data"
PAIR = SHARED / "pleiades-reunion-pair"
RPC_FILES = SHARED / "rpc-files"

try:
    from rasterio.errors import NotGeoreferencedWarning

    warnings.filterwarnings("ignore", category=NotGeoreferencedWarning)
except ImportError:  # pragma: no cover
    pass
