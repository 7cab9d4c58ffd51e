"""Finding the backend and explaining its absence (canExecute)."""

import sys
from pathlib import Path

import pytest


def _venv(root):
    python = root / ".venv" / "bin" / "python"
    python.parent.mkdir(parents=True)
    python.write_text("")
    return python


def test_precedence_setting_env_venv_path(tmp_path):
    from georay_qgis.backend import locate_backend

    plugin_dir = tmp_path / "georay_qgis"
    plugin_dir.mkdir()
    venv_python = _venv(tmp_path)
    env = {"GEORAY_BACKEND_PYTHON": "/opt/env/bin/python"}
    which = lambda name: "/usr/local/bin/georay"  # noqa: E731

    assert locate_backend("/my/python", env, plugin_dir, which).prefix == ("/my/python", "-m", "georay")
    assert locate_backend("", env, plugin_dir, which).prefix == ("/opt/env/bin/python", "-m", "georay")
    found = locate_backend("", {}, plugin_dir, which)
    assert found.prefix == (str(venv_python), "-m", "georay") and ".venv" in found.origin
    venv_python.unlink()
    assert locate_backend("", {}, plugin_dir, which).prefix == ("/usr/local/bin/georay",)
    assert locate_backend("", {}, plugin_dir, lambda name: None) is None


def test_configured_georay_script_and_venv_folder(tmp_path):
    from georay_qgis.backend import locate_backend

    assert locate_backend("/usr/bin/georay", {}).prefix == ("/usr/bin/georay",)
    python = _venv(tmp_path)
    assert locate_backend(str(tmp_path / ".venv"), {}).prefix == (str(python), "-m", "georay")


def test_probe_real_backend(qgis_app):
    from georay_qgis.backend import Backend, probe

    from .conftest import BACKEND_PYTHON

    ok, version = probe(Backend((BACKEND_PYTHON, "-m", "georay"), "test"))
    assert ok and version.startswith("georay ")
    ok, message = probe(Backend((BACKEND_PYTHON, "-m", "georay"), "test"), "no-such-command")
    assert not ok and "has no 'no-such-command' command" in message


def test_probe_explains_missing_and_broken_backends(tmp_path):
    from georay_qgis.backend import Backend, probe

    ok, message = probe(Backend((tmp_path / "missing-python", "-m", "georay"), "test"))
    assert not ok and "does not exist" in message and "make setup" in message
    ok, message = probe(Backend((sys.executable, "-m", "georay_package_that_is_not_installed"), "test"))
    assert not ok and "does not start" in message and "No module named" in message


def test_can_execute_explains_what_to_install(georay_provider, tmp_path):
    from processing.core.ProcessingConfig import ProcessingConfig

    from georay_qgis import settings

    missing = tmp_path / "nowhere" / "python"
    ProcessingConfig.settings[settings.BACKEND_PYTHON].value = str(missing)
    try:
        for alg in georay_provider.algorithms():
            ok, message = alg.canExecute()
            assert not ok, alg.id()
            assert str(missing) in message and "make setup" in message and "Backend Python" in message
    finally:
        ProcessingConfig.settings[settings.BACKEND_PYTHON].value = ""
    ok, message = georay_provider.algorithm("gaugediagnostics").canExecute()
    assert ok, message


def test_missing_backend_through_processing_run_is_a_clear_exception(georay_provider, run_alg, tmp_path):
    from processing.core.ProcessingConfig import ProcessingConfig
    from qgis.core import QgsProcessingException

    from georay_qgis import settings

    from .conftest import PLEIADES

    ProcessingConfig.settings[settings.BACKEND_PYTHON].value = str(tmp_path / "nowhere" / "python")
    try:
        with pytest.raises(QgsProcessingException, match="GeoRay runs its network in a separate Python"):
            run_alg("georay:gaugediagnostics", {"VIEWS": [str(PLEIADES / "img_01.tif")], "OUTPUT_JSON": str(tmp_path / "g.json")})
    finally:
        ProcessingConfig.settings[settings.BACKEND_PYTHON].value = ""
    assert not (tmp_path / "g.json").exists()


def test_settings_registered_in_processing_options(georay_provider):
    from processing.core.ProcessingConfig import ProcessingConfig

    from georay_qgis import settings

    group = ProcessingConfig.getSettings()["GeoRay"]
    assert {s.name for s in group} == {settings.BACKEND_PYTHON, settings.DEFAULT_DEVICE, settings.MODELS_FOLDER}
    assert settings.default_device() in settings.DEVICES
    assert Path(__file__).exists()


def test_no_backend_message_fits_a_zip_install(qgis_app, tmp_path, monkeypatch):
    """A plugin unpacked into a QGIS profile has no .venv beside it: the message says where to look and what to set."""
    from georay_qgis import backend

    plugin_dir = tmp_path / "profiles" / "default" / "python" / "plugins" / "georay_qgis"
    monkeypatch.setattr(backend, "PLUGIN_DIR", plugin_dir)
    monkeypatch.delenv(backend.BACKEND_PYTHON_ENV, raising=False)
    monkeypatch.setattr(backend, "locate_backend", lambda configured=None: None)
    ok, message = backend.check_backend("")
    assert not ok and message.startswith("No GeoRay backend found. Looked in:")
    assert str(tmp_path / "profiles" / "default" / "python" / "plugins" / ".venv") in message
    assert "a plugin installed from a ZIP has no backend beside it" in message
    assert "make setup" in message and "pip install torch==2.13.0" in message
    assert "Backend Python = <source folder>/.venv/bin/python" in message and "GEORAY_BACKEND_PYTHON" in message
