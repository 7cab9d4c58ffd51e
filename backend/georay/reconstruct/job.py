"""What ``georay reconstruct`` is asked to do: the job spec, the one owner of its defaults, its checks.

The command line (:mod:`georay.commands.reconstruct`) reads its defaults from here. Importing
this module imports neither torch nor rasterio.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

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
        reference_view: index into ``images`` of the view whose pixels are reconstructed.
        aoi: area of interest ``"minlon,minlat,maxlon,maxlat"`` degrees, or None.
        aoi_file: area of interest as a GeoJSON polygon file, or None.
        resolution_m: output cell size, metres; None = the reference view's ground sample distance.
        device: ``auto`` (CUDA when available), ``cpu`` or ``cuda``.
        model: model file; None = the embedded default (:func:`georay.embedded.default_model_path`).
        vertical_datum: heights above the WGS84 ellipsoid or EGM96 geoid heights.
        fusion, datum: ablation modes of the network's fusion and datum head; None = the model's own.
        window_px, overlap_px: inference window side and overlap, reference pixels.
        pointing_correction: correct each source view's pointing to the reference first.
        calibrate_sigma: apply the model's σ calibration (fitted by ``georay calibrate``), if it has one.
        estimator: one of :data:`ESTIMATORS`.
        sweep_steps: height hypotheses of the plane-sweep baseline.
        scheduler: None (in-process), ``threads``, ``local`` or ``tcp://host:port`` (Dask).
        workers: workers of ``threads`` / ``local``; None = the CPU cores.
        extra_tags: further GeoTIFF tags for both outputs.
    """

    images: list[str]
    out_dsm: str
    out_sigma: str
    reference_view: int = 0
    aoi: str | None = None
    aoi_file: str | None = None
    resolution_m: float | None = None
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
    sweep_steps: int = 64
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
    """Refuse a job that cannot run, saying which option to change.

    Raises:
        BadInput: too few or too many views, a reference index out of range, an unknown datum
            or estimator, a missing output folder, one file for both outputs, or a window and
            overlap that do not tile.
    """
    n = len(job.images)
    if n < 2:
        raise BadInput(f"Reconstruct needs at least two views of the same area; got {n}")
    if n > MAX_VIEWS:
        raise BadInput(f"Reconstruct takes at most {MAX_VIEWS} views; got {n}: choose the best-converging ones")
    if not 0 <= job.reference_view < n:
        raise BadInput(f"--reference-view {job.reference_view} is not an index of the {n} views (0..{n - 1})")
    if job.vertical_datum not in VERTICAL_DATUMS:
        raise BadInput(f"--vertical-datum {job.vertical_datum!r}: choose {' or '.join(VERTICAL_DATUMS)}")
    if job.estimator not in ESTIMATORS:
        raise BadInput(f"--estimator {job.estimator!r}: choose {' or '.join(ESTIMATORS)}")
    for out in (job.out_dsm, job.out_sigma):
        if not Path(out).parent.exists():
            raise BadInput(f"output folder {Path(out).parent} does not exist: create it or choose another path")
    if Path(job.out_dsm).resolve() == Path(job.out_sigma).resolve():
        raise BadInput("--out-dsm and --out-sigma must be two different files")
    if job.window_px < MIN_WINDOW_PX or job.overlap_px < 0 or job.overlap_px >= job.window_px // 2:
        raise BadInput(f"--window {job.window_px} / --overlap {job.overlap_px}: need window ≥ {MIN_WINDOW_PX} "
                       "and 0 ≤ overlap < window / 2")
