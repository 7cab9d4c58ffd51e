"""Write the reference of tests/backend/test_reconstruct_identity.py from the pipeline as it is now.

    .venv/bin/python scripts/identity_reference.py

Run it only for a change that is meant to change the reconstruction, and add a line saying why to
the test's history in the same commit. Prints how far the new output is from the old reference.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.backend.test_reconstruct_identity import REFERENCE, block_means, reconstruct_scene  # noqa: E402


def main() -> None:
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        bands = reconstruct_scene(Path(tmp))
    new = {}
    for kind, band in bands.items():
        new[f"{kind}_blocks"] = block_means(band)
        new[f"{kind}_valid"] = np.int64(np.isfinite(band).sum())
    if REFERENCE.is_file():
        old = np.load(REFERENCE)
        for kind in bands:
            d = np.abs(new[f"{kind}_blocks"] - old[f"{kind}_blocks"])
            print(f"{kind}: valid cells {int(old[f'{kind}_valid'])} -> {int(new[f'{kind}_valid'])}, "
                  f"block means moved by at most {np.nanmax(d):.4f} m (median {np.nanmedian(d):.5f} m)")
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    partial = REFERENCE.with_suffix(".partial.npz")
    np.savez_compressed(partial, **new)
    partial.replace(REFERENCE)
    print(f"wrote {REFERENCE}")


if __name__ == "__main__":
    main()
