"""The three methods run side by side: GeoRay, S2P and CARS, each as its own process.

Each ``run_<method>(job)`` writes its configuration and log into ``job.workdir``, runs the method
with :func:`measure.run_measured` and returns that measurement plus ``dsm`` (the path of the DSM it
made, or None) and ``config`` (what it was given beyond the images). Every method gets the same
images, in the same order (view 0 first, the reference), the same output cell size, and the same
number of cores.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from install import ROOT, venv_python
from measure import run_measured


@dataclass
class Job:
    """One method on one input.

    Attributes:
        images: image paths with RPCs in their GeoTIFF RPC tags; the first is the reference view.
        resolution_m: output cell size, metres.
        epsg: output CRS (UTM) EPSG code.
        workdir: folder for this method's config, log and outputs.
        cores: processes/threads the method may use.
        timeout_s: wall-clock limit; a run past it is killed and recorded as failed.
        cars_initial_elevation_m: flat initial elevation for CARS (metres), None: the reference
            view's RPC HEIGHT_OFF.
        cars_resolutions: CARS's epipolar resolutions, coarse to fine (None: its default, 4 then 1).
        model: GeoRay's model file (None: the embedded default).
    """

    images: list
    resolution_m: float
    epsg: int
    workdir: Path
    cores: int = 1
    timeout_s: float = 3600.0
    cars_initial_elevation_m: float | None = None
    cars_resolutions: list | None = None
    model: str | None = None


def _threads_env(cores: int) -> dict:
    n = str(cores)
    return {**os.environ, "OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n,
            "NUMBA_NUM_THREADS": n}


def _result(measured: dict, dsm: Path, config) -> dict:
    return {**measured, "dsm": str(dsm) if dsm.is_file() and measured["returncode"] == 0 else None,
            "config": config}


def run_georay(job: Job) -> dict:
    """GeoRay: ``georay reconstruct`` with the embedded default model (or ``job.model``), in-process, on the CPU."""
    job.workdir.mkdir(parents=True, exist_ok=True)
    dsm, sigma = job.workdir / "dsm.tif", job.workdir / "sigma.tif"
    args = ["--resolution", str(job.resolution_m), "--device", "cpu", "--workers", str(job.cores)]
    if job.model:
        args += ["--model", str(job.model)]
    cmd = [ROOT / ".venv" / "bin" / "python", "-m", "georay", "reconstruct", "--progress", "json",
           "--images", *job.images, *args, "--out-dsm", dsm, "--out-sigma", sigma]
    env = _threads_env(job.cores)
    # GeoRay keeps numpy's BLAS at one thread (georay/__init__.py); more threads there fight the
    # windows' own threads (measured: 40 % slower with OPENBLAS_NUM_THREADS=2 on 2 cores)
    env.pop("OPENBLAS_NUM_THREADS")
    measured = run_measured(cmd, job.workdir / "log.txt", env=env, timeout_s=job.timeout_s)
    return _result(measured, dsm, {"args": args, "threads": job.cores})


def run_s2p(job: Job) -> dict:
    """S2P 1.0b25 with its defaults, whole reference image, no SRTM (no internet at run time)."""
    job.workdir.mkdir(parents=True, exist_ok=True)
    out = job.workdir / "out"
    config = {
        "out_dir": str(out),
        "temporary_dir": str(job.workdir / "tmp"),
        "images": [{"img": str(p)} for p in job.images],  # RPCs read from the tif tags by rpcm
        "full_img": True,
        "dsm_resolution": job.resolution_m,
        "out_crs": f"epsg:{job.epsg}",
        "use_srtm": False,
        "max_processes": job.cores,
        "omp_num_threads": 1,
    }
    path = job.workdir / "config.json"
    path.write_text(json.dumps(config, indent=1))
    cmd = [venv_python("s2p").parent / "s2p", path]
    measured = run_measured(cmd, job.workdir / "log.txt", env=_threads_env(1), cwd=job.workdir,
                            timeout_s=job.timeout_s)
    return _result(measured, out / "dsm.tif", {k: v for k, v in config.items() if k != "images"})


def run_cars(job: Job) -> dict:
    """CARS 1.3.0: pairs (0, i), a flat initial elevation, ±100 m disparity margins, ellipsoid heights.

    Its defaults fail on these inputs: with no initial elevation it works at sea level and the
    footprints miss each other; the 500/1000 m disparity margins around the SIFT range leave
    nothing to match on small tiles.
    """
    job.workdir.mkdir(parents=True, exist_ok=True)
    out = job.workdir / "out"
    height = job.cars_initial_elevation_m
    if height is None:
        height = _rpc_tags(job.images[0])["HEIGHT_OFF"]
    dem = job.workdir / "initial_elevation.tif"
    _write_flat_dem(dem, job.images, height)
    orchestrator = {"mode": "sequential"} if job.cores == 1 else {"mode": "multiprocessing",
                                                                  "nb_workers": job.cores}
    config = {
        "input": {
            "sensors": {str(i): {"image": str(p)} for i, p in enumerate(job.images)},  # RPCs from tags
            "pairing": [["0", str(i)] for i in range(1, len(job.images))],
            # the DEM's heights are read as above CARS's EGM96 geoid: an offset of the geoid
            # undulation, well inside the ±100 m margins ("geoid": false is refused here)
            "initial_elevation": {"dem": str(dem)},
        },
        "output": {"directory": str(out), "geoid": False, "epsg": job.epsg, "resolution": job.resolution_m},
        "orchestrator": orchestrator,
        "tie_points": {"applications": {"all": {"sparse_matching": {
            "disparity_bounds_estimation": {"lower_margin": 100, "upper_margin": 100}}}}},
    }
    if job.cars_resolutions:
        config["subsampling"] = {"advanced": {"resolutions": list(job.cars_resolutions)}}
    path = job.workdir / "config.json"
    path.write_text(json.dumps(config, indent=1))
    cmd = [venv_python("cars").parent / "cars", path]
    measured = run_measured(cmd, job.workdir / "log.txt", env=_threads_env(job.cores), cwd=job.workdir,
                            timeout_s=job.timeout_s)
    summary = {"initial_elevation_m": round(float(height), 2), "orchestrator": orchestrator,
               "disparity_margins_m": [100, 100], "output_geoid": False,
               "resolutions": job.cars_resolutions or "default (4, 1)"}
    return _result(measured, out / "dsm" / "dsm.tif", summary)


def _rpc_tags(image) -> dict:
    import rasterio

    with rasterio.open(image) as src:
        tags = src.tags(ns="RPC")
    return {k: float(v) for k, v in tags.items() if " " not in v.strip()}


def _write_flat_dem(path: Path, images, height_m: float, cell_deg: float = 0.0005):
    """A constant-height EPSG:4326 GeoTIFF over the RPC validity boxes of all images, plus 0.01°."""
    import rasterio
    from rasterio.transform import from_origin

    boxes = []
    for image in images:
        t = _rpc_tags(image)
        boxes.append((t["LONG_OFF"] - t["LONG_SCALE"], t["LAT_OFF"] - t["LAT_SCALE"],
                      t["LONG_OFF"] + t["LONG_SCALE"], t["LAT_OFF"] + t["LAT_SCALE"]))
    west, south = min(b[0] for b in boxes) - 0.01, min(b[1] for b in boxes) - 0.01
    east, north = max(b[2] for b in boxes) + 0.01, max(b[3] for b in boxes) + 0.01
    width, height = int(np.ceil((east - west) / cell_deg)), int(np.ceil((north - south) / cell_deg))
    profile = dict(driver="GTiff", width=width, height=height, count=1, dtype="float32", crs="EPSG:4326",
                   transform=from_origin(west, north, cell_deg, cell_deg))
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(np.full((height, width), height_m, np.float32), 1)


METHODS = {"georay": run_georay, "s2p": run_s2p, "cars": run_cars}
