"""The GeoRay Processing settings (Options → Processing → Providers → GeoRay).

The provider registers them in ``load()`` and removes them in ``unload()``; algorithms read
them through the functions here, so a missing registration (e.g. a bare ``qgis_process``) falls
back to the defaults instead of failing.
"""

from processing.core.ProcessingConfig import ProcessingConfig, Setting

BACKEND_PYTHON = "GEORAY_BACKEND_PYTHON"
DEFAULT_DEVICE = "GEORAY_DEFAULT_DEVICE"
MODELS_FOLDER = "GEORAY_MODELS_FOLDER"

DEVICES = ["auto", "cpu", "cuda"]


def settings_for(group):
    """The settings the provider named ``group`` registers."""
    from .backend import locate_backend

    found = locate_backend("")
    return [
        Setting(
            group,
            BACKEND_PYTHON,
            "Backend Python (empty: GEORAY_BACKEND_PYTHON, the .venv next to the plugin, or georay on PATH)",
            "",
            valuetype=Setting.FILE,
            placeholder=f"found automatically: {found.describe()}" if found else "not found: see the README to install it",
        ),
        Setting(group, DEFAULT_DEVICE, "Default device for Reconstruct", DEVICES[0], valuetype=Setting.SELECTION, options=DEVICES),
        Setting(
            group,
            MODELS_FOLDER,
            "Models folder (model files named without a folder are looked up here)",
            "",
            valuetype=Setting.FOLDER,
        ),
    ]


def register(group):
    for setting in settings_for(group):
        ProcessingConfig.addSetting(setting)
    ProcessingConfig.readSettings()


def unregister():
    for key in (BACKEND_PYTHON, DEFAULT_DEVICE, MODELS_FOLDER):
        if key in ProcessingConfig.settings:
            ProcessingConfig.removeSetting(key)


def backend_python():
    """The configured backend (empty string: find automatically)."""
    return (ProcessingConfig.getSetting(BACKEND_PYTHON) or "").strip()


def default_device():
    """``auto``, ``cpu`` or ``cuda``."""
    value = ProcessingConfig.getSetting(DEFAULT_DEVICE, readable=True)
    return value if value in DEVICES else DEVICES[0]


def models_folder():
    return (ProcessingConfig.getSetting(MODELS_FOLDER) or "").strip()
