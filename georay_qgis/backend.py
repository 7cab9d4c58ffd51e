"""Where the GeoRay backend lives and whether it can run.

The backend is a separate Python (its own virtual environment, with torch) started as
``<python> -m georay <command> ... --progress json``; QGIS' Python never imports it. This module
finds it (the Processing setting, then the ``GEORAY_BACKEND_PYTHON`` environment variable, then
the project's ``.venv`` next to the plugin folder, then a ``georay`` on ``PATH``), probes it once,
and explains what to install when it is missing.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

BACKEND_PYTHON_ENV = "GEORAY_BACKEND_PYTHON"
PLUGIN_DIR = Path(__file__).resolve().parent
PROBE_TIMEOUT_S = 60

INSTALL_HINT = (
    "GeoRay runs its network in a separate Python environment (the 'backend', with torch), "
    "not in QGIS' own Python; a plugin installed from a ZIP has no backend beside it. Set it up "
    "once in the GeoRay source folder (git clone, or the source archive): `make setup`, or by hand "
    "`python3 -m venv .venv && .venv/bin/pip install torch==2.13.0 && .venv/bin/pip install -e .`. "
    "Then point the plugin at that Python: Settings → Options → Processing → Providers → GeoRay → "
    "Backend Python = <source folder>/.venv/bin/python (or the .venv folder), or start QGIS with the "
    f"environment variable {BACKEND_PYTHON_ENV} set to it. A source checkout used as the plugin "
    "folder (QGIS_PLUGINPATH) finds its own .venv by itself."
)


def searched_places(plugin_dir=PLUGIN_DIR, environ=None):
    """Where :func:`locate_backend` looked, for the "no backend found" message."""
    environ = os.environ if environ is None else environ
    return (f"Looked in: the Processing setting 'Backend Python' (empty), {BACKEND_PYTHON_ENV} "
            f"({environ.get(BACKEND_PYTHON_ENV) or 'not set'}), {_venv_python(Path(plugin_dir).parent / '.venv')} "
            "(absent) and a georay command on PATH (none).")


class Backend:
    """A way to start the backend: the argument prefix before the command name.

    Args:
        prefix: e.g. ``("/path/.venv/bin/python", "-m", "georay")`` or ``("/usr/bin/georay",)``.
        origin: where it was found, for messages (``"the Processing setting"``, ...).
    """

    def __init__(self, prefix, origin):
        self.prefix = tuple(str(p) for p in prefix)
        self.origin = origin

    def argv(self, command, args):
        """The full command line for ``georay <command> <args> --progress json``."""
        return [*self.prefix, command, *[str(a) for a in args], "--progress", "json"]

    def describe(self):
        return f"{' '.join(self.prefix)} (from {self.origin})"

    def __eq__(self, other):
        return isinstance(other, Backend) and self.prefix == other.prefix

    def __hash__(self):
        return hash(self.prefix)

    def __repr__(self):
        return f"Backend({self.prefix!r}, {self.origin!r})"


def _venv_python(venv):
    if sys.platform == "win32":
        return Path(venv) / "Scripts" / "python.exe"
    return Path(venv) / "bin" / "python"


def backend_from_path(path, origin):
    """A Backend for a configured path: a Python interpreter, a ``georay`` script or a venv."""
    path = Path(path).expanduser()
    if path.is_dir():
        path = _venv_python(path)
    if path.name.lower().startswith("georay"):
        return Backend((path,), origin)
    return Backend((path, "-m", "georay"), origin)


def locate_backend(configured=None, environ=None, plugin_dir=PLUGIN_DIR, which=shutil.which):
    """Find the backend, in order of precedence; None when there is none.

    Args:
        configured: the Processing setting (a Python, a ``georay`` script or a venv folder);
            empty means "find automatically".
        environ: the environment to read ``GEORAY_BACKEND_PYTHON`` from (default ``os.environ``).
        plugin_dir: the plugin folder; its parent's ``.venv`` is the source checkout's backend.
        which: ``shutil.which``-like lookup of ``georay`` on PATH.
    """
    environ = os.environ if environ is None else environ
    if configured:
        return backend_from_path(configured, "the Processing setting 'Backend Python'")
    if environ.get(BACKEND_PYTHON_ENV):
        return backend_from_path(environ[BACKEND_PYTHON_ENV], f"the environment variable {BACKEND_PYTHON_ENV}")
    venv_python = _venv_python(Path(plugin_dir).parent / ".venv")
    if venv_python.exists():
        return Backend((venv_python, "-m", "georay"), f"the .venv next to the plugin ({venv_python.parent.parent})")
    script = which("georay")
    if script:
        return Backend((script,), "the georay command on PATH")
    return None


_PROBED = {}


def process_options(own_group=False):
    """``subprocess`` keyword arguments for a backend process: no stdin, stdout and stderr merged
    as text, no console window on Windows; ``own_group`` puts it in its own process group (so
    that cancelling reaches the workers it starts)."""
    options = dict(stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                   text=True, encoding="utf-8", errors="replace")
    if sys.platform == "win32":
        options["creationflags"] = subprocess.CREATE_NO_WINDOW | (subprocess.CREATE_NEW_PROCESS_GROUP if own_group else 0)
    elif own_group:
        options["start_new_session"] = True
    return options


def _run_quietly(argv):
    return subprocess.run(argv, timeout=PROBE_TIMEOUT_S, **process_options())


def probe(backend, command=None):
    """Whether ``backend`` starts (and knows ``command``): ``(ok, message)``.

    Successes are cached per backend and command; failures are probed again next time, so that
    installing the backend while QGIS is open is picked up.
    """
    key = (backend, command)
    if key in _PROBED:
        return True, _PROBED[key]
    argv = [*backend.prefix, command, "--help"] if command else [*backend.prefix, "--version"]
    try:
        done = _run_quietly(argv)
    except FileNotFoundError:
        return False, f"The GeoRay backend {backend.describe()} does not exist. {INSTALL_HINT}"
    except PermissionError:
        return False, f"The GeoRay backend {backend.describe()} cannot be executed. {INSTALL_HINT}"
    except subprocess.TimeoutExpired:
        return False, f"The GeoRay backend {backend.describe()} did not answer within {PROBE_TIMEOUT_S} s."
    except OSError as exc:
        return False, f"The GeoRay backend {backend.describe()} cannot start ({exc}). {INSTALL_HINT}"
    output = done.stdout.strip()
    if done.returncode != 0:
        last = output.splitlines()[-1] if output else f"exit code {done.returncode}"
        if command:
            return False, (
                f"The GeoRay backend {backend.describe()} has no '{command}' command ({last}). "
                "Update the backend (git pull, then `make setup` in the GeoRay source folder)."
            )
        return False, f"The GeoRay backend {backend.describe()} does not start: {last}. {INSTALL_HINT}"
    _PROBED[key] = output.splitlines()[0] if output else ""
    return True, _PROBED[key]


def check_backend(configured=None, command=None):
    """``(ok, message)`` for ``canExecute``: is there a backend that can run ``command``?"""
    backend = locate_backend(configured)
    if backend is None:
        return False, f"No GeoRay backend found. {searched_places(PLUGIN_DIR)} {INSTALL_HINT}"
    ok, message = probe(backend)
    if ok and command:
        ok, message = probe(backend, command)
    return ok, ("" if ok else message)
