"""Time of one RPC inverse fit (``fit_inverse``: a 729 × 20 least squares) under numpy's BLAS threads.

Run it twice, the second time with ``OPENBLAS_NUM_THREADS=1``, on a busy and on a free machine; the
backend sets one BLAS thread itself (``georay/__init__.py``), so this script imports numpy first::

    .venv/bin/python benchmarks/blas_threads.py
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/blas_threads.py
"""

from __future__ import annotations

import os
import time

import numpy as np  # before georay: the BLAS threads stay what the environment says

THREADS = os.environ.get("OPENBLAS_NUM_THREADS", "(default)")  # read before georay sets its own

from georay.camera.rpc_polynomial import fit_inverse  # noqa: E402 (after THREADS: georay sets the variable)


def main(n: int = 20) -> None:
    C = np.random.default_rng(0).normal(size=(4, 20)) * 0.01
    C[1, 0] = C[3, 0] = C[0, 2] = C[2, 1] = 1.0  # denominators ~1, ncol ~ P, nrow ~ L
    fit_inverse(C)
    t0 = time.perf_counter()
    for _ in range(n):
        fit_inverse(C)
    ms = (time.perf_counter() - t0) / n * 1000
    print(f"OPENBLAS_NUM_THREADS={THREADS}: {ms:.2f} ms per fit "
          f"({n} fits, load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
