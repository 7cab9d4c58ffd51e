"""GeoRay backend: RPC geometry, synthetic scenes, the GeoRay network, scoring and control.

Heavy dependencies (torch) are imported by the modules that need them, never here, so that
``georay --help`` and the geometry tools start instantly.
"""

import os

# numpy's BLAS runs the backend's small solves (RPC inverse fits: 729 x 20 least squares) and gains
# nothing from threads there; on a busy machine its threads wait on each other: one fit took 78 ms
# with the default threads and 1.6 ms with one, with another process on the second of 2 cores.
# Set before numpy loads (`python -m georay` imports this first); a user's own setting is kept.
# Torch has its own thread pool (MKL/OpenMP: --threads, torch.set_num_threads); this does not touch it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
