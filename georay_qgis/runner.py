"""The one backend runner: start ``georay <command>``, stream its JSON lines into the feedback.

Protocol (DESIGN.md §2), one JSON object per stdout line: ``progress`` → the progress bar,
``log`` → the log, ``result`` → the outputs, ``error`` → a QgsProcessingException carrying the
backend's message. Exit code 0 only with a result. When the user cancels, the backend gets
SIGTERM (then SIGKILL if it does not stop) and whatever output it wrote is removed.
"""

import json
import os
import queue
import shlex
import signal
import subprocess
import sys
import threading

from qgis.core import QgsProcessingException

from .backend import process_options

POLL_S = 0.1
TERMINATE_GRACE_S = 10.0
TAIL_LINES = 20


class BackendRun:
    """Feeds one backend process's output lines into a ``QgsProcessingFeedback``."""

    def __init__(self, feedback, command):
        self.feedback = feedback
        self.command = command
        self.result = None
        self.error = None
        self.error_kind = None
        self.stage = None
        self.tail = []

    def handle_line(self, line):
        """Dispatch one line of the backend's merged stdout/stderr."""
        line = line.rstrip("\r\n")
        if not line.strip():
            return
        event = None
        if line.lstrip().startswith("{"):
            try:
                event = json.loads(line)
            except ValueError:
                event = None
        if not isinstance(event, dict) or "event" not in event:
            self.tail = (self.tail + [line])[-TAIL_LINES:]
            self.feedback.pushConsoleInfo(line)
            return
        kind = event["event"]
        if kind == "progress":
            self._progress(event)
        elif kind == "log":
            self._log(event)
        elif kind == "result":
            outputs = event.get("outputs")
            self.result = outputs if isinstance(outputs, dict) else {}
        elif kind == "error":
            self.error = str(event.get("message") or "the backend reported an error without a message")
            self.error_kind = event.get("kind")
        else:
            self.feedback.pushDebugInfo(line)

    def _progress(self, event):
        try:
            fraction = float(event.get("fraction", 0.0))
        except (TypeError, ValueError):
            return
        stage = event.get("stage") or ""
        if stage and stage != self.stage:
            self.stage = stage
            self.feedback.setProgressText(stage)
        self.feedback.setProgress(100.0 * min(max(fraction, 0.0), 1.0))

    def _log(self, event):
        message = str(event.get("message", ""))
        level = event.get("level", "info")
        if level == "warning":
            self.feedback.pushWarning(message)
        elif level == "debug":
            self.feedback.pushDebugInfo(message)
        else:
            self.feedback.pushInfo(message)


def _snapshot(paths):
    state = {}
    for path in paths:
        try:
            st = os.stat(path)
            state[path] = (st.st_mtime_ns, st.st_size)
        except OSError:
            state[path] = None
    return state


def remove_new_outputs(snapshot):
    """Delete outputs (and their GDAL side-cars) that this run created or changed."""
    for path, before in snapshot.items():
        if _snapshot([path])[path] in (None, before):
            continue
        for victim in (path, path + ".aux.xml", path + ".ovr"):
            try:
                os.remove(victim)
            except OSError:
                pass


def _popen(argv):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(argv, bufsize=1, env=env, **process_options(own_group=True))


def _read_lines(stream, lines):
    for line in stream:
        lines.put(line)
    lines.put(None)


def stop(process):
    """SIGTERM (the backend cancels cleanly), then SIGKILL; then reap any leftover workers."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(TERMINATE_GRACE_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    if sys.platform != "win32":
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def run_backend(backend, command, args, feedback, outputs=()):
    """Run ``georay <command> <args>`` and return the ``outputs`` of its result event.

    Args:
        backend: a :class:`georay_qgis.backend.Backend`.
        command: the backend sub-command (``reconstruct``, ``score``, ...).
        args: its arguments (strings), as built by the algorithm's pure argument builder.
        feedback: the algorithm's ``QgsProcessingFeedback``.
        outputs: paths the command writes; removed again when it fails or is cancelled.

    Raises:
        QgsProcessingException: with the backend's own message on an error event, or saying
            that the run was cancelled, or that the backend stopped without a result.
    """
    argv = backend.argv(command, args)
    feedback.pushCommandInfo(" ".join(shlex.quote(a) for a in argv))
    snapshot = _snapshot([str(p) for p in outputs if p])
    try:
        process = _popen(argv)
    except OSError as exc:
        raise QgsProcessingException(f"Could not start the GeoRay backend {backend.describe()}: {exc}") from None
    run = BackendRun(feedback, command)
    lines = queue.Queue()
    reader = threading.Thread(target=_read_lines, args=(process.stdout, lines), daemon=True)
    reader.start()
    cancelled = eof = False
    try:
        while True:
            if feedback.isCanceled():
                cancelled = True
                break
            try:
                line = lines.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if line is None:
                eof = True
                break
            run.handle_line(line)
    finally:
        if not eof:  # cancelled, or the feedback raised: the backend must not outlive the run
            stop(process)
        returncode = process.wait()
        reader.join(timeout=5)
        process.stdout.close()
    if cancelled:
        remove_new_outputs(snapshot)
        raise QgsProcessingException(f"GeoRay {command} was cancelled; the backend was stopped and no output was written.")
    if run.error is not None:
        remove_new_outputs(snapshot)
        raise QgsProcessingException(run.error)
    if returncode != 0 or run.result is None:
        remove_new_outputs(snapshot)
        last = run.tail[-1] if run.tail else "no message"
        raise QgsProcessingException(
            f"The GeoRay backend stopped (exit code {returncode}) without a result; its last output was: {last}"
        )
    return run.result
