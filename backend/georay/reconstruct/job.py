"""What ``georay reconstruct`` is asked to do: the job spec, the one owner of its defaults, its checks.

The command line (:mod:`georay.commands.reconstruct`) reads its defaults from here. Importing
this module imports neither torch nor rasterio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from georay.embedded import default_model_path
from georay.errors import BadInput

MAX_VIEWS = 6
ESTIMATORS = ("network", "sweep")  # the GeoRay network, or the classical plane-sweep baseline
VERTICAL_DATUMS = ("ellipsoid", "egm96")
MIN_WINDOW_PX = 32


@dataclass
class ReconstructJob:
    """Everything ``georay reconstruct`` needs (config as data, JSON-ready).

    Attributes:
        images: 2..6 image paths, each with its RPC camera.
        out_dsm, out_sigma: GeoTIFF paths to write (two different files).
        out_next_view: optional third GeoTIFF on the DSM grid: the expected σ reduction (m) if one
            more view were added (:mod:`georay.reconstruct.next_view`); None = not written.
        reference_view: index into ``images`` of the view whose pixels are reconstructed.
        aoi: area of interest ``"minlon,minlat,maxlon,maxlat"`` degrees, or None.
        aoi_file: area of interest as a GeoJSON polygon file, or None.
        resolution_m: output cell size, metres; None = the reference view's ground sample distance.
        band: the image band to match, 1-based, the same in every view.
        device: ``auto`` (CUDA when available), ``cpu`` or ``cuda``.
        model: model file; None = the embedded default (:func:`georay.embedded.default_model_path`).
        vertical_datum: heights above the WGS84 ellipsoid or EGM96 geoid heights.
        fusion, datum: ablation modes of the network's fusion and datum head; None = the model's own.
        window_px, overlap_px: inference window side and overlap, reference pixels.
        pointing_correction: correct each source view's pointing to the reference first.
        calibrate_sigma: apply the model's σ calibration (fitted by ``georay calibrate``), if it has one.
        estimator: one of :data:`ESTIMATORS`.
        sweep_steps: height hypotheses per stage of the plane-sweep baseline (it searches coarse to
            fine like the network's cascade, :mod:`georay.reconstruct.sweep_cascade`).
        scheduler: None (in-process), ``threads``, ``local`` or ``tcp://host:port`` (Dask).
        workers: workers of ``threads`` / ``local``, or in-process on a CPU the threads that run
            windows side by side; None = the CPU cores (in-process on a GPU: one window at a time).
        extra_tags: further GeoTIFF tags for every output.
    """

    images: list[str]
    out_dsm: str
    out_sigma: str
    out_next_view: str | None = None
    reference_view: int = 0
    aoi: str | None = None
    aoi_file: str | None = None
    resolution_m: float | None = None
    band: int = 1
    device: str = "auto"
    model: str | None = None
    vertical_datum: str = "ellipsoid"
    fusion: str | None = None
    datum: str | None = None
    window_px: int = 160  # windows of this size fit a CPU cache best (BENCHMARKS.md)
    overlap_px: int = 48
    pointing_correction: bool = True
    calibrate_sigma: bool = True
    estimator: str = "network"
    sweep_steps: int = 32
    scheduler: str | None = None
    workers: int | None = None
    extra_tags: dict = field(default_factory=dict)

    def estimator_spec(self) -> dict:
        """The estimator this job names, as the JSON-ready spec a worker builds it from."""
        return {"kind": self.estimator, "model": self.model, "device": self.device, "fusion": self.fusion,
                "datum": self.datum, "steps": self.sweep_steps, "calibrate": self.calibrate_sigma}


def job_default(name: str):
    """The default of a :class:`ReconstructJob` field (for the command line's help and defaults)."""
    return {f.name: f.default for f in fields(ReconstructJob)}[name]


def check_job(job: ReconstructJob) -> None:
    """Refuse a job that cannot run, saying which option to change (from the arguments alone, instantly).

    Raises:
        BadInput: too few or too many views, a reference index out of range, an unknown datum
            or estimator, a resolution that is not a positive number, a band below 1, a missing
            model file, a missing output folder, one file for two outputs, a next-view output
            with an ablation fusion, or a window and overlap that do not tile.
    """
    _check_views(job)
    if job.vertical_datum not in VERTICAL_DATUMS:
        raise BadInput(f"--vertical-datum {job.vertical_datum!r}: choose {' or '.join(VERTICAL_DATUMS)}")
    if job.estimator not in ESTIMATORS:
        raise BadInput(f"--estimator {job.estimator!r}: choose {' or '.join(ESTIMATORS)}")
    _check_numbers(job)
    if job.estimator == "network":
        model_file(job.model)
    _check_outputs(job)
    from georay.io import refuse_overwrite  # no output may be an input (a view, its RPC file, the model)

    refuse_overwrite(_outputs(job),
                     {"--images": job.images, "--model": job.model, "--aoi-file": job.aoi_file}, ("--images",))


def _check_views(job: ReconstructJob) -> None:
    n = len(job.images)
    if n < 2:
        raise BadInput(f"Reconstruct needs at least two views of the same area; got {n}")
    if n > MAX_VIEWS:
        raise BadInput(f"Reconstruct takes at most {MAX_VIEWS} views; got {n}: choose the best-converging ones")
    if not 0 <= job.reference_view < n:
        raise BadInput(f"--reference-view {job.reference_view} is not an index of the {n} views (0..{n - 1})")


def _check_numbers(job: ReconstructJob) -> None:
    res = job.resolution_m
    if res is not None and not (math.isfinite(res) and res > 0):
        raise BadInput(f"--resolution {res:g}: the output cell size must be a positive number of metres; "
                       "leave it out for the reference view's ground sample distance")
    if job.band < 1:
        raise BadInput(f"--band {job.band}: bands are numbered from 1 (the first band)")
    if job.window_px < MIN_WINDOW_PX or job.overlap_px < 0 or job.overlap_px >= job.window_px // 2:
        raise BadInput(f"--window {job.window_px} / --overlap {job.overlap_px}: need window ≥ {MIN_WINDOW_PX} "
                       "and 0 ≤ overlap < window / 2")
    if job.workers is not None and job.workers < 1:
        raise BadInput(f"--workers {job.workers}: give 1 or more (or leave it out for one per CPU core)")


def model_file(model: str | None) -> Path:
    """The network's model file: ``model``, or the embedded default when None.

    Raises:
        BadInput: the file does not exist (checked before torch is imported; loading comes later).
    """
    path = Path(model) if model else default_model_path()
    if not path.is_file():
        raise BadInput(f"model file {path} not found: give --model PATH, or reinstall GeoRay (the embedded "
                       "default ships inside the georay package, in georay/embedded/)")
    return path


def _outputs(job: ReconstructJob) -> dict[str, str]:
    """Option name → path of every output the job writes."""
    outputs = {"--out-dsm": job.out_dsm, "--out-sigma": job.out_sigma, "--out-next-view": job.out_next_view}
    return {name: path for name, path in outputs.items() if path}


def _check_outputs(job: ReconstructJob) -> None:
    seen: dict[Path, str] = {}
    for name, out in _outputs(job).items():
        if not Path(out).parent.exists():
            raise BadInput(f"output folder {Path(out).parent} does not exist: create it or choose another path")
        key = Path(out).resolve()
        if key in seen:
            raise BadInput(f"{seen[key]} and {name} must be two different files")
        seen[key] = name
    if job.out_next_view and job.fusion not in (None, "learned"):
        raise BadInput(f"--out-next-view needs the model's own fusion (it combines σ_mv and σ_mono as the model "
                       f"does): leave --fusion {job.fusion} out, or --out-next-view")
