"""Run one command and measure it: wall time, peak RSS, exit status, the tail of its output.

Peak memory is taken two ways, both measured, never estimated, both from /proc sampled every 0.2 s
(a peak in a process's last 0.2 s, or a tree sum shorter than that, can be missed):
- ``peak_rss_mb``: the largest resident set any single process of the run had, its ``VmHWM`` (the
  high-water mark of the address space it got at exec, what the kernel keeps for it), the largest
  last-read value over the tree's processes. Not ``os.wait4``'s ``ru_maxrss``: Linux carries the
  *launcher's* high-water mark into a child at exec (this harness, after it made a 2000² px scene
  in-process, gave even ``/bin/true`` a ``ru_maxrss`` of 1.5 GB); that figure is kept as
  ``wait4_maxrss_mb`` for the record.
- ``peak_tree_rss_mb``: the largest sum of the resident sets of the whole process tree (S2P runs
  its C matchers as child processes next to its Python process, so the sum is what the machine
  had to hold).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

PAGE_KB = os.sysconf("SC_PAGE_SIZE") / 1024


def _children_map():
    kids = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        kids.setdefault(ppid, []).append(int(entry))
    return kids


def high_water_kb(pid: int | str = "self") -> float | None:
    """``VmHWM`` (kB) of ``pid`` (default: this process) from /proc/<pid>/status: its peak resident set since
    its exec; None when gone or not reported (a zombie)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1])
    except OSError:
        pass
    return None


def _tree_rss_kb(root: int, high_water: dict | None = None) -> float:
    """Sum of the resident sets (kB) of ``root`` and its descendants; each one's ``VmHWM`` into
    ``high_water`` (pid → kB, the last value read) when given."""
    kids, pending, total = _children_map(), [root], 0.0
    while pending:
        pid = pending.pop()
        pending.extend(kids.get(pid, []))
        try:
            with open(f"/proc/{pid}/statm") as f:
                total += int(f.read().split()[1]) * PAGE_KB
        except OSError:
            pass
        if high_water is not None and (hwm := high_water_kb(pid)) is not None:
            high_water[pid] = max(high_water.get(pid, 0.0), hwm)
    return total


def _kill_group(pid: int):
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def run_measured(cmd, log: Path, env=None, cwd=None, timeout_s: float = 3600.0) -> dict:
    """Run ``cmd`` (its output to ``log``) and return its measurements.

    Returns:
        dict with ``returncode`` (None when killed at the timeout), ``wall_s``, ``cpu_s`` (user +
        system, the whole tree), ``load_1min`` (the machine's 1-minute load before and after: this
        machine is shared, and wall time depends on it), ``peak_rss_mb``, ``peak_tree_rss_mb``,
        ``timed_out`` and ``tail`` (last lines of the output).
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()[0]
    with open(log, "w") as out:
        t0 = time.monotonic()
        proc = subprocess.Popen([str(c) for c in cmd], stdout=out, stderr=subprocess.STDOUT, env=env,
                                cwd=cwd, start_new_session=True)
        peak_tree, high_water = [0.0], {}
        done = threading.Event()

        def sample():
            while not done.is_set():
                peak_tree[0] = max(peak_tree[0], _tree_rss_kb(proc.pid, high_water))
                done.wait(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        timer = threading.Timer(timeout_s, _kill_group, (proc.pid,))
        timer.start()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.monotonic() - t0
        timer.cancel()
        done.set()
        sampler.join()
        proc.returncode = os.waitstatus_to_exitcode(status)
    killed = proc.returncode == -signal.SIGKILL and wall >= timeout_s
    return {"returncode": None if killed else proc.returncode, "timed_out": killed, "wall_s": round(wall, 2),
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
            "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
            "peak_rss_mb": round(max(high_water.values(), default=0.0) / 1024, 1),
            "peak_tree_rss_mb": round(peak_tree[0] / 1024, 1), "wait4_maxrss_mb": round(usage.ru_maxrss / 1024, 1),
            "tail": tail(log)}


RECONSTRUCT_CHILD = r"""
import json, sys, time
from georay.reconstruct import ReconstructJob, reconstruct
from georay.progress import Reporter
t0 = time.monotonic()
res = reconstruct(ReconstructJob(**json.loads(sys.argv[1])), Reporter("quiet"))
res["wall_s"] = time.monotonic() - t0
print(json.dumps(res))
"""


def reconstruct_measured(spec: dict, log: Path, timeout_s: float = 3600.0) -> dict:
    """``reconstruct`` of one job (``spec``: :class:`georay.reconstruct.ReconstructJob`'s fields) in a fresh
    process, measured: its result, with ``wall_s`` (the reconstruction itself), ``process_s`` (with the
    start-up) and ``peak_rss_mb`` (the process's own, :func:`run_measured`'s)."""
    m = run_measured([sys.executable, "-c", RECONSTRUCT_CHILD, json.dumps(spec)], log, timeout_s=timeout_s)
    if m["returncode"] != 0:
        raise RuntimeError(f"reconstruct failed (exit {m['returncode']}; {log}):\n{m['tail']}")
    res = next(json.loads(ln) for ln in reversed(log.read_text().splitlines()) if ln.startswith("{"))
    return {**res, "process_s": m["wall_s"], "peak_rss_mb": m["peak_rss_mb"]}


def tail(log: Path, lines: int = 15) -> str:
    """Last ``lines`` non-empty lines of a log (box-drawing frames of rich tracebacks dropped)."""
    try:
        text = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    keep = [ln.strip(" │╭╮╰╯─") for ln in text if ln.strip(" │╭╮╰╯─")]
    return "\n".join(keep[-lines:])
