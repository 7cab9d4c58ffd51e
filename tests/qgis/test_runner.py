"""The shared backend runner: protocol → feedback, errors, cancel (with a stand-in backend)."""

import os
import sys
import time
from pathlib import Path

import pytest

FAKE = Path(__file__).resolve().parent / "fixtures" / "fake_backend.py"


@pytest.fixture()
def fake_backend(qgis_app):
    from georay_qgis.backend import Backend

    return Backend((sys.executable, FAKE), "the test")


def recording_feedback():
    from qgis.core import QgsProcessingFeedback

    class Recorder(QgsProcessingFeedback):
        def __init__(self):
            super().__init__()
            self.events = []
            self.progressChanged.connect(lambda value: self.events.append(("progress", value)))

        def setProgressText(self, text):  # noqa: N802
            self.events.append(("stage", text))

        def pushInfo(self, text):  # noqa: N802
            self.events.append(("info", text))

        def pushWarning(self, text):  # noqa: N802
            self.events.append(("warning", text))

        def pushDebugInfo(self, text):  # noqa: N802
            self.events.append(("debug", text))

        def pushConsoleInfo(self, text):  # noqa: N802
            self.events.append(("console", text))

        def pushCommandInfo(self, text):  # noqa: N802
            self.events.append(("command", text))

    return Recorder()


def test_events_reach_the_feedback(fake_backend):
    from georay_qgis.runner import run_backend

    feedback = recording_feedback()
    outputs = run_backend(fake_backend, "ok", [], feedback)
    assert outputs == {"dsm": "x.tif", "abs_mae_m": 1.5}
    events = feedback.events
    assert events[0][0] == "command" and events[0][1].endswith("ok --progress json")
    assert ("stage", "reading") in events and ("stage", "writing") in events
    assert ("progress", 25.0) in events and ("progress", 100.0) in events
    assert ("info", "read 2 views") in events
    assert ("warning", "view 1 is cloudy") in events
    assert ("debug", "bracket 2250..2400 m") in events
    assert ("console", "a line that is not JSON") in events


def test_error_event_becomes_exception_with_backend_message(fake_backend, tmp_path):
    from qgis.core import QgsProcessingException

    from georay_qgis.runner import run_backend

    with pytest.raises(QgsProcessingException, match="view_1.tif has no RPC metadata: give the image as delivered"):
        run_backend(fake_backend, "error", [], recording_feedback())


@pytest.mark.parametrize("scenario, expected", [("noresult", "exit code 0"), ("crash", "ZeroDivisionError")])
def test_no_result_is_an_error(fake_backend, scenario, expected):
    from qgis.core import QgsProcessingException

    from georay_qgis.runner import run_backend

    with pytest.raises(QgsProcessingException, match=expected) as info:
        run_backend(fake_backend, scenario, [], recording_feedback())
    assert "Traceback" not in str(info.value)


def test_missing_backend_executable_is_a_clear_error(qgis_app, tmp_path):
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    from georay_qgis.backend import Backend
    from georay_qgis.runner import run_backend

    with pytest.raises(QgsProcessingException, match="Could not start the GeoRay backend"):
        run_backend(Backend((tmp_path / "nope",), "the test"), "ok", [], QgsProcessingFeedback())


def _gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


def test_cancel_after_first_progress_stops_backend_and_removes_output(fake_backend, tmp_path):
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    from georay_qgis.runner import run_backend

    out, pid_file = tmp_path / "dsm.tif", tmp_path / "pid"
    feedback = QgsProcessingFeedback()
    feedback.progressChanged.connect(lambda value: feedback.cancel())
    started = time.monotonic()
    with pytest.raises(QgsProcessingException, match="cancelled"):
        run_backend(fake_backend, "slow", [out, pid_file], feedback, outputs=[out])
    assert time.monotonic() - started < 15
    pid = int(pid_file.read_text())
    assert _gone(pid), f"backend process {pid} still running after cancel"
    assert not out.exists()


def test_cancel_keeps_preexisting_untouched_outputs(fake_backend, tmp_path):
    from qgis.core import QgsProcessingException, QgsProcessingFeedback

    from georay_qgis.runner import run_backend

    out, pid_file, other = tmp_path / "dsm.tif", tmp_path / "pid", tmp_path / "sigma.tif"
    other.write_text("an earlier result")
    feedback = QgsProcessingFeedback()
    feedback.progressChanged.connect(lambda value: feedback.cancel())
    with pytest.raises(QgsProcessingException):
        run_backend(fake_backend, "slow", [out, pid_file], feedback, outputs=[out, other])
    assert not out.exists()
    assert other.read_text() == "an earlier result"
