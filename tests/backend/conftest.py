"""Shared paths for backend tests: the real data in ../shared/data; benchmark scripts loaded as modules."""

import importlib.util
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "data"
PAIR = SHARED / "pleiades-reunion-pair"
RPC_FILES = SHARED / "rpc-files"

try:
    from rasterio.errors import NotGeoreferencedWarning

    warnings.filterwarnings("ignore", category=NotGeoreferencedWarning)
except ImportError:  # pragma: no cover
    pass


def benchmark_script(name: str):
    """``benchmarks/<name>.py`` loaded as a module (the scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def tiles(tmp_path_factory):
    """Two tiny synthetic tiles (80 px, seeds 1 and 2) of the training tests."""
    from .model_scenes import make_tile

    root = tmp_path_factory.mktemp("tiles")
    for seed in (1, 2):
        make_tile(root / f"tile_{seed:04d}", seed=seed, size=80)
    return root
