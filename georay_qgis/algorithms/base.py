"""What every GeoRay algorithm shares: the backend check, the run, the help text."""

import traceback
from pathlib import Path

from qgis.core import QgsProcessingAlgorithm, QgsProcessingException
from qgis.PyQt.QtCore import QCoreApplication
from qgis.PyQt.QtGui import QIcon

from .. import settings
from ..backend import check_backend, locate_backend
from ..file_safety import output_conflict
from ..runner import run_backend

ICON = Path(__file__).resolve().parent.parent / "icons" / "georay.svg"


class GeoRayAlgorithm(QgsProcessingAlgorithm):
    """Base class: subclasses set ``COMMAND`` (the backend sub-command) and the texts."""

    COMMAND = ""
    DISPLAY = ""
    GROUP = ""
    GROUP_ID = ""
    HELP = ""

    def tr(self, text):
        return QCoreApplication.translate(type(self).__name__, text)

    def createInstance(self):  # noqa: N802 (QGIS' name)
        return type(self)()

    def displayName(self):  # noqa: N802 (QGIS' name)
        return self.tr(self.DISPLAY)

    def group(self):
        return self.tr(self.GROUP)

    def groupId(self):  # noqa: N802 (QGIS' name)
        return self.GROUP_ID

    def shortHelpString(self):  # noqa: N802 (QGIS' name)
        return self.tr(self.HELP)

    def icon(self):
        return QIcon(str(ICON))

    def svgIconPath(self):  # noqa: N802 (QGIS' name)
        return str(ICON)

    def canExecute(self):  # noqa: N802 (QGIS' name)
        return check_backend(settings.backend_python(), self.COMMAND)

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802 (QGIS' name)
        """Runs :meth:`process`; a bug surfaces as a clear message, its trace in the debug log only."""
        try:
            return self.process(parameters, context, feedback)
        except QgsProcessingException:
            raise
        except Exception as exc:
            feedback.pushDebugInfo(traceback.format_exc())
            raise QgsProcessingException(
                f"Internal error in the GeoRay plugin ({type(exc).__name__}: {exc}) while running {self.displayName()}; "
                "please report it with the log."
            ) from None

    def process(self, parameters, context, feedback):
        """The algorithm's work (subclasses): build the arguments, run the backend, load results."""
        raise NotImplementedError

    def run_backend(self, args, feedback, outputs=()):
        """Run this algorithm's backend command (see :func:`georay_qgis.runner.run_backend`)."""
        ok, message = self.canExecute()
        if not ok:
            raise QgsProcessingException(message)
        backend = locate_backend(settings.backend_python())
        return run_backend(backend, self.COMMAND, args, feedback, outputs)


def refuse_overwrite(outputs, inputs, with_companions=()):
    """Raise a QgsProcessingException, before the backend starts, when an output would overwrite
    an input (its RPC sidecars included, for the names in ``with_companions``) or another output.

    ``outputs`` and ``inputs`` map a parameter's name, as the dialog shows it, to a path or paths
    (see :func:`georay_qgis.file_safety.output_conflict`, the backend's own rule).
    """
    problem = output_conflict(outputs, inputs, with_companions)
    if problem:
        raise QgsProcessingException(problem)


def option_value(options, index):
    """The backend value of an enum parameter's selected ``index`` (``options``: (value, label))."""
    return options[index][0]


def require_file(path, what):
    """Raise a clear QgsProcessingException unless the backend wrote ``path``."""
    if not path or not Path(path).is_file():
        raise QgsProcessingException(f"The GeoRay backend reported success but did not write the {what} ({path}).")


def layer_path(layer):
    """The file behind a map layer (its source without provider options)."""
    from qgis.core import QgsProviderRegistry

    decoded = QgsProviderRegistry.instance().decodeUri(layer.providerType(), layer.source())
    return decoded.get("path") or layer.source()


def number_outputs(values, keys, name=str.upper):
    """Algorithm outputs ``{name(key): value}`` for the ``keys`` of ``values`` that are numbers
    (a backend reports None where a metric is undefined: that output is then left unset)."""
    found = {}
    for key in keys:
        value = (values or {}).get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            found[name(key)] = value
    return found
