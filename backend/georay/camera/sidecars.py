"""Where an image's vendor RPC file may lie beside it: the one rule of the backend and of the QGIS plugin.

Both sides first ask GDAL, which reads an image's RPC tags, its ``<stem>.RPB`` /
``<stem>_RPC.TXT`` sidecars and a DigitalGlobe ``<stem>.XML`` into the image's RPC metadata by
itself. When GDAL finds none, the vendor XML is looked for here, under the names of
:data:`RPC_SIDECAR_NAMES` in that order; the first that exists is the image's RPC file. ``georay.camera.rpc_readers.load_rpc`` (the backend) reads it, and the plugin's pre-check
(``georay_qgis.rpc_check``) accepts the image when it exists.

Standard library only, no georay import: the plugin runs in QGIS's own Python, without the
backend, and imports this very file as ``georay_qgis.rpc_sidecars`` (a symbolic link in the
source tree, which ``scripts/build_plugin_zip.py`` turns into a plain file in the plugin zip).
"""

from __future__ import annotations

from pathlib import Path

#: vendor RPC XML beside an image ``<stem>.<ext>``, in the order tried: Pleiades/SPOT DIMAP
#: (``RPC_<stem>.XML``), then DigitalGlobe/Maxar (``<stem>.XML``)
RPC_SIDECAR_NAMES = ("RPC_{stem}.XML", "RPC_{stem}.xml", "{stem}.XML", "{stem}.xml")


def sidecar_candidates(image) -> list[Path]:
    """The paths tried for the vendor RPC XML of ``image``, in order."""
    image = Path(image)
    return [image.with_name(name.format(stem=image.stem)) for name in RPC_SIDECAR_NAMES]


def rpc_sidecar(image) -> Path | None:
    """The vendor RPC XML beside ``image`` (the first of :func:`sidecar_candidates` that is a file), or None."""
    return next((path for path in sidecar_candidates(image) if path.is_file()), None)


def sidecar_names_text(image) -> str:
    """The names tried for ``image``, for messages (``RPC_scene.XML, RPC_scene.xml, …``)."""
    return ", ".join(path.name for path in sidecar_candidates(image))
