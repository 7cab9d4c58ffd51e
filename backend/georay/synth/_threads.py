"""Single-threaded BLAS while a tile is made: faster for the small matrices here, and the same
bytes whatever the machine's core count (threaded reductions may round differently).

OpenBLAS (bundled with numpy and scipy wheels) is switched through its C API on the libraries
already loaded in the process, the way threadpoolctl does it; without OpenBLAS this does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")
_GETTERS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
            "openblas_get_num_threads64_", "openblas_get_num_threads")


@functools.lru_cache(maxsize=1)
def _openblas_handles():
    try:
        with open("/proc/self/maps", encoding="utf-8") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            out.append((setter, getter))
    return out


@contextlib.contextmanager
def single_threaded_blas():
    """Run the block with every loaded OpenBLAS limited to one thread, then restore it."""
    handles = _openblas_handles()
    saved = [int(get()) for _, get in handles]
    for setter, _ in handles:
        setter(1)
    try:
        yield
    finally:
        for (setter, _), n in zip(handles, saved):
            setter(n)
