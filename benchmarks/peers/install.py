"""Install the classical peers, S2P and CARS, each into its own virtual environment under .peers/.

Neither is a dependency of GeoRay: they live in /work/main/.peers/<name>-venv (ignored by git) and
are only ever run as separate processes by this benchmark. Every step is idempotent: a peer whose
venv already answers its import check is left as it is.

S2P 1.0b25 is built from its PyPI source package. Its setup.py pins ``pyproj<3.0.0`` (whose source
does not build on Python 3.11), so its dependencies are installed first at current versions and S2P
itself with ``--no-deps``. Three defects are patched in the unpacked source before the build (the first
two were met by the first install on this machine; the third breaks any NumPy >= 1.24):

- ``c/rpc.c``: the iterative image-to-ground inversion (``eval_nrpc_iterative``) loops until the
  residual is below 1e-18 with no cap; on one tile it never finished. Capped at 100 iterations.
- ``s2p/triangulation.py``: the float32 heights read from the height map go to rpcm's
  ``localization``, which then raised ``MaxLocalizationIterationsError``; cast to float64.
- ``s2p/masking.py``: ``np.bool`` (removed in NumPy 1.24) -> ``bool``.

The C build needs Debian's libfftw3-dev, libgdal-dev, libgeotiff-dev and libtiff-dev (installed
with apt-get when missing). CARS 1.3.0 installs from wheels.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PEERS_DIR = ROOT / ".peers"

S2P_VERSION = "1.0b25"
CARS_VERSION = "1.3.0"
# S2P's install_requires at versions that work together on Python 3.11 (validated 2026-12-16).
S2P_DEPENDENCIES = [
    "numpy==1.26.4", "scipy==1.17.1", "rasterio==1.4.4", "utm==0.9.0", "pyproj==3.7.2",
    "beautifulsoup4==4.15.0", "lxml==6.2.1", "plyfile==1.1.3", "plyflatten==0.2.0", "ransac==1.0.4",
    "rpcm==1.4.10", "srtm4==1.2.5", "requests", "setuptools", "wheel",
]
APT_PACKAGES = ["libfftw3-dev", "libgdal-dev", "libgeotiff-dev", "libtiff-dev"]

# (file in the sdist, text to find, replacement): each must match exactly once.
S2P_PATCHES = [
    ("c/rpc.c",
     "\twhile (l2_squared_dist(x0, xf) > 1e-18) {",
     "\t// georay-peers patch: cap the iterations (the loop never ended on some inputs)\n"
     "\tfor (int it = 0; it < 100 && l2_squared_dist(x0, xf) > 1e-18; it++) {"),
    ("s2p/triangulation.py",
     "    alts = heights[non_nan_ind]\n",
     "    alts = heights[non_nan_ind].astype(np.float64)  # georay-peers patch: rpcm needs float64\n"),
    ("s2p/masking.py",
     "mask = np.ones((h, w), dtype=np.bool)",
     "mask = np.ones((h, w), dtype=bool)"),
    ("s2p/masking.py",
     "m = np.ones(img_shape, dtype=np.bool)",
     "m = np.ones(img_shape, dtype=bool)"),
]


def venv_python(name: str) -> Path:
    """Python of a peer's venv: .peers/<name>-venv/bin/python."""
    return PEERS_DIR / f"{name}-venv" / "bin" / "python"


def _run(cmd, log, **kw):
    print("+", " ".join(str(c) for c in cmd), flush=True)
    with open(log, "a") as f:
        subprocess.run([str(c) for c in cmd], stdout=f, stderr=subprocess.STDOUT, check=True, **kw)


def _answers(name: str, code: str) -> bool:
    py = venv_python(name)
    return py.is_file() and subprocess.run([str(py), "-c", code], capture_output=True).returncode == 0


def _make_venv(name: str, log: Path) -> Path:
    if not venv_python(name).is_file():
        _run([_base_python(), "-m", "venv", PEERS_DIR / f"{name}-venv"], log)
    return venv_python(name)


def _base_python() -> str:
    # the project's venv is not the right parent for a peer's venv: use the interpreter it came from
    return str(Path(sys.base_prefix) / "bin" / f"python{sys.version_info.major}.{sys.version_info.minor}")


def _apt_install_missing(log: Path):
    missing = [p for p in APT_PACKAGES
               if subprocess.run(["dpkg", "-s", p], capture_output=True).returncode != 0]
    if not missing:
        return
    if os.geteuid() != 0:
        raise SystemExit(f"S2P's C build needs {' '.join(missing)}: apt-get install them as root")
    _run(["apt-get", "update", "-qq"], log)
    _run(["apt-get", "install", "-y", "-qq", *missing], log, env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})


def _patch(src: Path):
    for rel, old, new in S2P_PATCHES:
        path = src / rel
        text = path.read_text()
        if new in text:
            continue
        if text.count(old) != 1:
            raise SystemExit(f"S2P patch does not apply: {rel!r} has {text.count(old)} copies of {old!r}")
        path.write_text(text.replace(old, new))


def setup_s2p(log: Path):
    """Build and install S2P 1.0b25, patched, into .peers/s2p-venv."""
    if _answers("s2p", f"import s2p, importlib.metadata as m; assert m.version('s2p') == '{S2P_VERSION}'"):
        print(f"S2P {S2P_VERSION}: already installed in {venv_python('s2p').parents[1]}")
        _freeze("s2p", log, only_if_missing=True)
        return
    _apt_install_missing(log)
    py = _make_venv("s2p", log)
    _run([py, "-m", "pip", "install", "-q", *S2P_DEPENDENCIES], log)
    build = PEERS_DIR / "build"
    shutil.rmtree(build, ignore_errors=True)
    build.mkdir(parents=True)
    _run([py, "-m", "pip", "download", "-q", "--no-deps", "--no-binary", ":all:", f"s2p=={S2P_VERSION}",
          "-d", build], log)
    with tarfile.open(build / f"s2p-{S2P_VERSION}.tar.gz") as tar:
        tar.extractall(build, filter="data")
    src = build / f"s2p-{S2P_VERSION}"
    _patch(src)
    # the makefile runs `make -j` (no limit) in some sub-builds: cap it for a small shared machine
    env = {**os.environ, "MAKEFLAGS": f"-j{os.cpu_count() or 1}"}
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", src], log, env=env)
    if not _answers("s2p", "import s2p"):
        raise SystemExit(f"S2P installed but does not import: see {log}")
    _freeze("s2p", log)


def setup_cars(log: Path):
    """Install CARS 1.3.0 from wheels into .peers/cars-venv."""
    if _answers("cars", f"import cars, importlib.metadata as m; assert m.version('cars') == '{CARS_VERSION}'"):
        print(f"CARS {CARS_VERSION}: already installed in {venv_python('cars').parents[1]}")
        _freeze("cars", log, only_if_missing=True)
        return
    py = _make_venv("cars", log)
    _run([py, "-m", "pip", "install", "-q", f"cars=={CARS_VERSION}"], log)
    _freeze("cars", log)


def _freeze(name: str, log: Path, only_if_missing: bool = False):
    if only_if_missing and (PEERS_DIR / f"{name}-freeze.txt").is_file():
        return
    out = subprocess.run([str(venv_python(name)), "-m", "pip", "freeze"], capture_output=True, text=True)
    (PEERS_DIR / f"{name}-freeze.txt").write_text(out.stdout)
    print(f"{name}: installed; versions in {PEERS_DIR / f'{name}-freeze.txt'}")


def setup(peers=("s2p", "cars")):
    """Install the named peers (idempotent). Build output goes to .peers/setup.log."""
    PEERS_DIR.mkdir(exist_ok=True)
    log = PEERS_DIR / "setup.log"
    for name in peers:
        {"s2p": setup_s2p, "cars": setup_cars}[name](log)
