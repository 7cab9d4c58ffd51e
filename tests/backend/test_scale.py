"""Scale-out (issue 7): windows as Dask tasks, a streaming block writer, a worker lost mid-run.

One synthetic 1024 × 1024 px scene (two views) is reconstructed with the classical plane-sweep
estimator (the windowing, writing and scheduling are what is tested, not the network) in
process, on a 2-worker LocalCluster, and on a cluster one of whose workers is killed.
"""

import os
import platform
import signal
import threading

import numpy as np
import pytest
import rasterio

from georay.progress import Reporter
from georay.reconstruct import ReconstructJob, reconstruct
from georay.reconstruct.writer import BLOCK
from georay.synth import make_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene1024")
    make_scene("L1", 4242, 1024, 2, out)
    return out


def _job(scene, out, **kw):
    return ReconstructJob(images=[str(scene / "view_0.tif"), str(scene / "view_1.tif")],
                          out_dsm=str(out / "dsm.tif"), out_sigma=str(out / "sigma.tif"),
                          estimator="sweep", sweep_steps=24, window_px=256, overlap_px=48, **kw)


@pytest.fixture(scope="module")
def single(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("single")
    res = reconstruct(_job(scene, out, workers=1), Reporter("quiet"))
    with rasterio.open(out / "dsm.tif") as ds:
        return res, ds.read(1, masked=True)


def test_single_process_streams_blocks(single):
    res, dsm = single
    assert res["windows"] >= 16 and res["scheduler"] == "in-process"
    # the writer never held more than a strip of blocks, not the whole grid
    n_blocks = -(-res["width"] // BLOCK) * -(-res["height"] // BLOCK)
    assert res["peak_open_blocks"] < n_blocks
    assert res["coverage"] > 0.95 and dsm.count() > 0.5 * dsm.size


def test_windows_on_two_threads_give_the_same_bits_as_one_at_a_time(scene, single, tmp_path):
    res, dsm = single
    assert res["threads"] == 1
    out = reconstruct(_job(scene, tmp_path, workers=2), Reporter("quiet"))
    assert out["scheduler"] == "in-process" and out["threads"] == 2 and out["windows"] == res["windows"]
    with rasterio.open(tmp_path / "dsm.tif") as ds:
        other = ds.read(1, masked=True)
    assert (other.mask == dsm.mask).all() and np.array_equal(other.filled(0), dsm.filled(0))


def test_local_cluster_matches_single_process(scene, single, tmp_path):
    res, dsm = single
    out = reconstruct(_job(scene, tmp_path, scheduler="local", workers=2), Reporter("quiet"))
    assert out["workers"] == 2
    with rasterio.open(tmp_path / "dsm.tif") as ds:
        other = ds.read(1, masked=True)
    assert (other.mask == dsm.mask).all()
    assert np.abs(other - dsm).max() < 1e-3


def test_local_cluster_workers_keep_glibcs_own_mmap_threshold():
    # in a fresh process: Dask's nanny writes its worker environment into the launching process's own
    # (os.environ), so any earlier cluster of this test session would hand it on
    import json
    import subprocess
    import sys

    code = ("import json, os\nfrom georay.reconstruct.scheduler import _client\nc = _client('local', 1)\n"
            "print(json.dumps(list(c.run(lambda: [os.environ.get('MALLOC_TRIM_THRESHOLD_'),"
            " os.environ.get('OMP_NUM_THREADS')]).values())))\nc.close(); c.cluster.close()")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    (trim, omp), = json.loads(out.stdout.strip().splitlines()[-1])
    assert trim is None  # not Dask's 65536, which fixes glibc's mmap threshold
    assert omp == "1"  # the rest of Dask's worker environment stays


class _KillOnce(Reporter):
    """Kills one worker process of a cluster when the third window result comes in."""

    def __init__(self, cluster):
        super().__init__("quiet")
        self.cluster = cluster
        self.killed = None

    def progress(self, fraction, stage=""):
        if self.killed is None and stage.startswith("inference 3/"):
            nanny = next(iter(self.cluster.workers.values()))
            self.killed = nanny.process.pid
            os.kill(self.killed, signal.SIGKILL)


def test_a_worker_killed_mid_run_still_gives_the_full_result(scene, single, tmp_path):
    from distributed import LocalCluster

    _, dsm = single
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        rep = _KillOnce(cluster)
        job = _job(scene, tmp_path, scheduler=cluster.scheduler_address)
        box = {}
        t = threading.Thread(target=lambda: box.setdefault("res", reconstruct(job, rep)))
        t.start()
        t.join(timeout=600)
        assert not t.is_alive()
    finally:
        cluster.close()
    assert rep.killed is not None
    assert box["res"]["windows"] == single[0]["windows"]
    with rasterio.open(tmp_path / "dsm.tif") as ds:
        other = ds.read(1, masked=True)
    assert (other.mask == dsm.mask).all() and np.abs(other - dsm).max() < 1e-3



_KEEP_THREADS = """
import sys
import torch  # first: which OpenMP runtime torch's threads use depends on what loaded before it
torch.set_num_threads(3)
from georay.progress import Reporter
from georay.reconstruct import ReconstructJob, reconstruct
scene, out, scheduler = sys.argv[1], sys.argv[2], sys.argv[3] or None
job = ReconstructJob(images=[f"{scene}/view_0.tif", f"{scene}/view_1.tif"], out_dsm=f"{out}/dsm.tif",
                     out_sigma=f"{out}/sigma.tif", estimator="sweep", sweep_steps=16, window_px=128,
                     overlap_px=32, scheduler=scheduler, workers=2)
res = reconstruct(job, Reporter("quiet"))
print(res["windows"], torch.get_num_threads())
"""


@pytest.mark.parametrize("scheduler", ["", "threads"])
def test_windows_side_by_side_leave_the_callers_torch_threads_as_they_were(scheduler, tmp_path):
    """Each window task sets one torch thread for itself; the caller (a long-lived backend) keeps its own count.

    In a process of its own that loads torch first: there torch's thread count is one for the whole
    process, so a task's setting reaches the caller unless the scheduler puts it back.
    """
    import subprocess
    import sys

    make_scene("L1", 4243, 256, 2, tmp_path / "scene")
    run = subprocess.run([sys.executable, "-c", _KEEP_THREADS, str(tmp_path / "scene"), str(tmp_path), scheduler],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    windows, after = (int(v) for v in run.stdout.split()[-2:])
    assert windows >= 4 and after == 3


_FRAGMENTED = """
import threading
import numpy as np
from georay.reconstruct.worker import release_freed_memory

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20

out = {}
def window_like():
    big = np.ones(2**18)  # 2 MB: mapped on its own, and freeing it lifts glibc's mmap threshold above 1 MB
    del big
    arrays = [np.ones(2**17) for _ in range(300)]  # 300 × 1 MB, now from this thread's arena
    last = arrays[-1]  # held: the arena cannot shrink from its top
    del arrays
    out["freed"] = rss_mb()
    release_freed_memory()
    out["released"] = rss_mb()
    out["held"] = last.size
t = threading.Thread(target=window_like)
t.start()
t.join()
print(out["freed"], out["released"])
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_memory_a_window_thread_freed_goes_back_to_the_system():
    """What a window frees stays in its thread's malloc arena until release_freed_memory (run after every window)."""
    import subprocess
    import sys

    # glibc's own settings off (Dask's nanny sets MALLOC_TRIM_THRESHOLD_ in this process's environment,
    # which fixes the mmap threshold: then nothing of this size stays in the arena to give back)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    run = subprocess.run([sys.executable, "-c", _FRAGMENTED], capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    freed, released = (float(v) for v in run.stdout.split()[-2:])
    assert freed - released > 200, (freed, released)  # of the ~300 MB freed


_ARENAS = """
import ctypes
import sys
import threading
import numpy as np
from georay.reconstruct.worker import share_one_arena

if sys.argv[1] == "one":
    share_one_arena()
held, both = [], threading.Barrier(2)
def window_like():
    both.wait()  # both threads alive at once: neither can take over the other's arena when it ends
    big = np.ones(2**18)  # 2 MB mapped and freed: glibc's mmap threshold rises above 1 MB
    del big
    held.append([np.ones(2**17) for _ in range(20)])  # 20 × 1 MB from this thread's arena
    both.wait()
threads = [threading.Thread(target=window_like) for _ in range(2)]
for t in threads:
    t.start()
for t in threads:
    t.join()
ctypes.CDLL(None).malloc_stats()  # one "Arena N:" block per arena, on stderr
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_windows_side_by_side_share_one_malloc_arena():
    """share_one_arena (set before windows run on threads): threads allocate from one arena, not one each."""
    import re
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    arenas = {}
    for mode in ("one", "default"):
        run = subprocess.run([sys.executable, "-c", _ARENAS, mode], capture_output=True, text=True, timeout=120,
                             env=env)
        assert run.returncode == 0, run.stderr[-2000:]
        arenas[mode] = len(re.findall(r"^Arena \d+:", run.stderr, re.M))
    assert arenas == {"one": 1, "default": 3}, arenas
