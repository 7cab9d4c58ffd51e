#!/usr/bin/env python3
"""Build the QGIS plugin zip that Plugins → Manage and Install Plugins → Install from ZIP accepts.

Layout: one top folder ``georay_qgis/`` holding the package, ``metadata.txt`` (the symlink in the
source tree is dereferenced), the icons and the QML styles (copied from ``resources/styles`` to
``georay_qgis/styles``, where the packaged plugin looks for them). Byte-code caches are left out.

Usage: python3 scripts/build_plugin_zip.py [--out dist/georay_qgis-<version>.zip]
"""

import argparse
import configparser
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "georay_qgis"
STYLES = ROOT / "resources" / "styles"
REQUIRED_METADATA = ("name", "qgisMinimumVersion", "description", "about", "version", "author", "email",
                     "repository", "tracker", "hasProcessingProvider")
SKIP_PARTS = {"__pycache__", ".pytest_cache"}
SKIP_SUFFIXES = {".pyc", ".pyo"}


def read_metadata(path=PLUGIN / "metadata.txt"):
    """The ``[general]`` section of metadata.txt; raises ValueError when a required key is missing."""
    parser = configparser.ConfigParser()
    if not parser.read(path, encoding="utf-8"):
        raise ValueError(f"{path} cannot be read")
    general = parser["general"]
    missing = [key for key in REQUIRED_METADATA if not general.get(key, "").strip()]
    if missing:
        raise ValueError(f"{path} lacks {', '.join(missing)}")
    if general["hasProcessingProvider"].strip().lower() != "yes":
        raise ValueError(f"{path}: hasProcessingProvider must be yes")
    return general


def plugin_files():
    """``(path on disk, name in the zip)`` of every file the plugin ships."""
    for path in sorted(PLUGIN.rglob("*")):
        relative = path.relative_to(PLUGIN)
        if path.is_dir() or SKIP_PARTS & set(relative.parts) or path.suffix in SKIP_SUFFIXES:
            continue
        yield path.resolve(), f"georay_qgis/{relative.as_posix()}"  # resolve(): dereference metadata.txt
    for path in sorted(STYLES.glob("*.qml")):
        yield path, f"georay_qgis/styles/{path.name}"


def build(out=None):
    """Write the zip; returns its path."""
    version = read_metadata()["version"].strip()
    out = Path(out) if out else ROOT / "dist" / f"georay_qgis-{version}.zip"
    out.parent.mkdir(parents=True, exist_ok=True)
    names = set()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for path, name in plugin_files():
            if name in names:
                raise ValueError(f"{name} would be in the zip twice")
            names.add(name)
            archive.write(path, name)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="zip to write (default dist/georay_qgis-<version>.zip)")
    args = parser.parse_args(argv)
    try:
        out = build(args.out)
    except ValueError as exc:
        print(f"build_plugin_zip: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
