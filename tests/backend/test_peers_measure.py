"""benchmarks/peers/measure.py: the peak memory of a measured command is its own, not its launcher's."""

from __future__ import annotations

import sys

import numpy as np

from .conftest import benchmark_script


def test_peak_rss_is_the_childs_own_even_when_the_launcher_is_large(tmp_path):
    measure = benchmark_script("peers/measure")
    held = np.ones(400 * 2**20 // 8)  # the launcher holds 400 MB, as the harness does after making a scene
    child = "import time; b = bytearray(150 * 2**20); time.sleep(0.8)"  # bytearray(n) is zero-filled: resident
    res = measure.run_measured([sys.executable, "-c", child], tmp_path / "log.txt")
    assert res["returncode"] == 0
    # the child's 150 MB and its interpreter, not the launcher's 400 MB that wait4's ru_maxrss may carry over
    assert 150 <= res["peak_rss_mb"] < 260, res
    assert res["peak_tree_rss_mb"] >= 150
    assert held[-1] == 1.0
