"""Progress reporting: the JSON-lines protocol of DESIGN.md §2, or a bar on a terminal.

JSON mode writes one object per stdout line and flushes it at once, so that the QGIS plugin
(which reads the backend's stdout line by line) sees every event as it happens::

    {"event": "progress", "fraction": 0.42, "stage": "matching"}
    {"event": "log", "level": "info", "message": "..."}
    {"event": "result", "outputs": {...}}
    {"event": "error", "message": "...", "kind": "BadInput"}

Bar mode draws a one-line bar on stderr and prints logs and the result readably.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any, TextIO


class Reporter:
    """Emit progress, log, result and error events.

    Args:
        mode: ``"json"`` (machine protocol on ``stream``), ``"bar"`` (human, terminal) or
            ``"quiet"`` (nothing but errors on stderr; for library use and tests).
        stream: where JSON lines go (default stdout).
    """

    def __init__(self, mode: str = "json", stream: TextIO | None = None):
        if mode not in ("json", "bar", "quiet"):
            raise ValueError(f"progress mode must be json, bar or quiet, not {mode!r}")
        self.mode = mode
        self.stream = stream if stream is not None else sys.stdout
        self._last_bar = 0.0
        self._bar_open = False
        self._t0 = time.monotonic()

    def _emit(self, obj: dict[str, Any]) -> None:
        self.stream.write(json.dumps(obj, allow_nan=False, default=json_default) + "\n")
        self.stream.flush()

    def progress(self, fraction: float, stage: str = "") -> None:
        """Report overall completion ``fraction`` in [0, 1] during ``stage``."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        if self.mode == "json":
            self._emit({"event": "progress", "fraction": round(fraction, 4), "stage": stage})
        elif self.mode == "bar":
            now = time.monotonic()
            if now - self._last_bar < 0.1 and fraction < 1.0:
                return
            self._last_bar = now
            width = 30
            filled = int(round(width * fraction))
            elapsed = now - self._t0
            sys.stderr.write(
                f"\r[{'#' * filled}{'.' * (width - filled)}] {100 * fraction:5.1f}%  "
                f"{stage[:28]:<28} {elapsed:6.1f}s"
            )
            sys.stderr.flush()
            self._bar_open = True

    def _close_bar(self) -> None:
        if self._bar_open:
            sys.stderr.write("\n")
            self._bar_open = False

    def log(self, message: str, level: str = "info") -> None:
        """Report a log line (``level`` one of debug, info, warning)."""
        if self.mode == "json":
            self._emit({"event": "log", "level": level, "message": message})
        elif self.mode == "bar":
            self._close_bar()
            sys.stderr.write(f"{level}: {message}\n" if level != "info" else f"{message}\n")

    def result(self, outputs: dict[str, Any]) -> None:
        """Report the final outputs (paths and numbers) of a successful job."""
        if self.mode == "json":
            self._emit({"event": "result", "outputs": outputs})
        elif self.mode == "bar":
            self._close_bar()
            for key, value in outputs.items():
                if isinstance(value, float):
                    value = f"{value:.4g}"
                elif isinstance(value, (list, dict)):
                    value = json.dumps(value, default=json_default)
                sys.stdout.write(f"{key}: {value}\n")
            sys.stdout.flush()

    def error(self, message: str, kind: str = "Error") -> None:
        """Report a failure; the process then exits non-zero."""
        if self.mode == "json":
            self._emit({"event": "error", "message": message, "kind": kind})
        else:
            self._close_bar()
            sys.stderr.write(f"error ({kind}): {message}\n")

    def stage(self, start: float, end: float) -> StageReporter:
        """A reporter whose fractions 0..1 map onto ``start..end`` of this one."""
        return StageReporter(self, start, end)


class StageReporter:
    """Maps a sub-task's progress into a slice of its parent's range."""

    def __init__(self, parent: Reporter | StageReporter, start: float, end: float):
        self.parent = parent
        self.start = start
        self.end = end

    def progress(self, fraction: float, stage: str = "") -> None:
        self.parent.progress(self.start + (self.end - self.start) * fraction, stage)

    def log(self, message: str, level: str = "info") -> None:
        self.parent.log(message, level)

    def stage(self, start: float, end: float) -> StageReporter:
        return StageReporter(self, start, end)


def json_default(value: Any) -> Any:
    """``json.dumps(default=...)`` of every GeoRay JSON writer: numpy scalars and paths become JSON values."""
    if hasattr(value, "item"):
        return value.item()
    if hasattr(value, "__fspath__"):
        return str(value)
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")
