"""Run one command and measure it: wall time, peak RSS, exit status, the tail of its output.

Peak memory is taken two ways, both measured, never estimated:
- ``peak_rss_mb``: the largest resident set of any single process of the run (``os.wait4``'s
  ``ru_maxrss``: the child and every descendant it waited for; what ``/usr/bin/time -v`` prints as
  "Maximum resident set size").
- ``peak_tree_rss_mb``: the largest sum of the resident sets of the whole process tree, sampled from
  /proc every 0.2 s (S2P runs its C matchers as child processes next to its Python process, so the
  sum is what the machine had to hold; a spike shorter than the sampling period can be missed).
"""

from __future__ import annotations

import os
import signal
import subprocess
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


def _tree_rss_kb(root: int) -> float:
    kids, pending, total = _children_map(), [root], 0.0
    while pending:
        pid = pending.pop()
        pending.extend(kids.get(pid, []))
        try:
            with open(f"/proc/{pid}/statm") as f:
                total += int(f.read().split()[1]) * PAGE_KB
        except OSError:
            pass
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
        peak_tree = [0.0]
        done = threading.Event()

        def sample():
            while not done.is_set():
                peak_tree[0] = max(peak_tree[0], _tree_rss_kb(proc.pid))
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
            "peak_rss_mb": round(usage.ru_maxrss / 1024, 1), "peak_tree_rss_mb": round(peak_tree[0] / 1024, 1),
            "tail": tail(log)}


def tail(log: Path, lines: int = 15) -> str:
    """Last ``lines`` non-empty lines of a log (box-drawing frames of rich tracebacks dropped)."""
    try:
        text = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    keep = [ln.strip(" │╭╮╰╯─") for ln in text if ln.strip(" │╭╮╰╯─")]
    return "\n".join(keep[-lines:])
