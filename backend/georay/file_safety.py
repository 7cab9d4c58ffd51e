"""Outputs never overwrite inputs: the one rule of every backend command and of the QGIS plugin.

An output path is refused when it names the same file as an input, a file beside an input
that the input depends on (its RPC sidecars, GDAL's ``.aux.xml`` / ``.ovr``), or another
output: the same path after resolving symbolic links and ``..``, or the same file by device
and inode (a hard link). An analyst's images are often the only copy on a laptop.

Standard library only, no georay import: the plugin runs in QGIS's own Python, without the
backend, and imports this very file as ``georay_qgis.file_safety`` (a symbolic link in the
source tree, which ``scripts/build_plugin_zip.py`` turns into a plain file in the plugin zip).
Callers turn the message into their own error (``BadInput``, ``QgsProcessingException``).
"""

from __future__ import annotations

import os
from pathlib import Path

#: files beside an image ``<stem>.<ext>`` that belong to it (GDAL sidecars, vendor RPC files)
COMPANION_NAMES = ("{name}.aux.xml", "{name}.ovr", "{stem}.RPB", "{stem}.rpb", "{stem}_RPC.TXT", "{stem}_rpc.txt",
                   "RPC_{stem}.XML", "RPC_{stem}.xml", "{stem}.XML", "{stem}.xml", "{stem}.IMD", "{stem}.imd")


def companions(path) -> list[Path]:
    """The files beside ``path`` that belong to it and exist (sidecars, GDAL's aux and overviews)."""
    path = Path(path)
    names = {n.format(name=path.name, stem=path.stem) for n in COMPANION_NAMES}
    return [path.with_name(n) for n in sorted(names) if n != path.name and path.with_name(n).is_file()]


def _identity(path: Path) -> tuple:
    """A key naming the file ``path`` points to: (device, inode) when it exists, else its resolved path."""
    real = Path(os.path.realpath(path))
    try:
        st = os.stat(real)
    except OSError:
        return ("path", str(real))
    return ("inode", st.st_dev, st.st_ino)


def output_conflict(outputs: dict, inputs: dict, with_companions=()) -> str | None:
    """Why some output would overwrite an input or another output, or None when all are safe.

    Args:
        outputs: option name (e.g. ``"--out-dsm"``) → path; None or empty values are skipped.
        inputs: option name → a path or a list of paths (None skipped).
        with_companions: names in ``inputs`` whose files' companions (:func:`companions`) count too
            (images with RPC sidecars).

    Returns:
        A message naming both options and the file, or None.
    """
    taken: dict[tuple, str] = {}
    for name, value in inputs.items():
        paths = value if isinstance(value, (list, tuple)) else [value]
        for p in paths:
            if not p:
                continue
            taken.setdefault(_identity(Path(p)), f"{name} {p}")
            if name in with_companions:
                for side in companions(p):
                    taken.setdefault(_identity(side), f"{side} (which belongs to {name} {p})")
    for name, value in outputs.items():
        if not value:
            continue
        key = _identity(Path(value))
        if key in taken:
            return (f"{name} {value} is the same file as {taken[key]}: it would be overwritten. "
                    "Choose another output path")
        taken[key] = f"{name} {value}"
    return None
