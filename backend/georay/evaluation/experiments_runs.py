"""The reconstructions of the mechanism experiments (``georay experiments``): a tile's variants, each made once.

A *variant* of a held-out synthetic tile is its views with changed cameras (every RPC's height
offset moved, an image-space perturbation, two views' RPCs swapped), written beside the tile, or
its own views in another order or number; each is reconstructed by ``georay reconstruct``'s
pipeline with one fusion mode. Every variant of a tile is reconstructed at the cell size of the
tile's normal run, so all DSMs of a tile lie on grids snapped to one lattice (:meth:`Grid.for_bounds`)
and compare cell by cell, without resampling (:func:`on_grid`).

Layout under the output folder: ``tiles/<tile>/`` (the tile, :func:`georay.evaluation.protocol.synthetic_tile`),
``variants/<tile>/<variant>/view_<i>.tif`` (changed views), ``rec/<model stem>/<tile>/<variant>/``
(``dsm.tif``, ``sigma.tif``, ``reconstruct.json``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from georay.camera.rpc import RPCModel
from georay.io import write_text

NORMAL = "normal"  #: the tile's own views, the model's own fusion: what a user gets


@dataclass
class Run:
    """One reconstruction of a variant: its files and outputs, or why it failed.

    Attributes:
        variant: the variant's name; dsm, sigma: the GeoTIFFs (None when it failed).
        info: what :func:`georay.reconstruct.reconstruct` returned; error: the failure's message.
    """

    variant: str
    dsm: Path | None = None
    sigma: Path | None = None
    info: dict = field(default_factory=dict)
    error: str | None = None


@dataclass
class TileRuns:
    """The variants of one tile and their reconstructions by one model.

    Attributes:
        out: the experiments' output folder; tile: the tile's folder; truth: its evaluation truth DSM.
        model: the model file; device: ``auto``, ``cpu`` or ``cuda``; log: called with one line per run.
    """

    out: Path
    tile: Path
    truth: Path
    model: str
    device: str = "auto"
    log: object = print
    _runs: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.tile.name

    def views(self) -> list[Path]:
        """The tile's view images, reference (view_0) first."""
        return sorted(self.tile.glob("view_*.tif"))

    def rpcs(self) -> list[RPCModel]:
        """The delivered cameras of the tile's views, in :meth:`views` order."""
        from georay.camera.rpc_readers import load_rpc

        return [load_rpc(p) for p in self.views()]

    def write_variant(self, variant: str, rpcs: list[RPCModel], images: list[int] | None = None) -> list[str]:
        """Views whose i-th file holds image ``images[i]`` (default: i) with camera ``rpcs[i]``, made once.

        Returns:
            The variant's view paths, reference first.
        """
        from georay.synth.tile_writers import write_view

        folder = self.out / "variants" / self.name / variant
        folder.mkdir(parents=True, exist_ok=True)
        sources = self.views()
        images = list(range(len(rpcs))) if images is None else images
        paths = []
        for i, (j, rpc) in enumerate(zip(images, rpcs)):
            path = folder / f"view_{i}.tif"
            if not path.is_file():
                write_view(path, _read_counts(sources[j]), rpc)
            paths.append(str(path))
        return paths

    def run(self, variant: str, images: list[str] | None = None, fusion: str | None = None) -> Run:
        """The reconstruction of ``variant`` (its views ``images``, default the tile's), made once.

        Every run but the normal one uses the normal run's cell size; the σ calibration is the
        model's own (the estimator applies it to the model's own fusion only). A run that fails
        with bad input (no tie point, no common ground) is a result: :attr:`Run.error`.
        """
        from georay.errors import BadInput
        from georay.evaluation.protocol import reconstruct_once

        if variant in self._runs:
            return self._runs[variant]
        rec = self.out / "rec" / Path(self.model).stem / self.name / variant
        job = {"model": self.model, "device": self.device, "fusion": fusion}
        if variant != NORMAL:
            job["resolution_m"] = self.run(NORMAL).info["resolution_m"]
        run = Run(variant)
        try:
            if images is None:
                dsm, sig, info = reconstruct_once(self.tile, rec, **job)
            else:
                dsm, sig, info = _reconstruct_views(images, rec, job)
        except BadInput as exc:
            if variant == NORMAL:
                raise
            run.error = str(exc)
            self.log(f"{self.name} {variant}: reconstruction failed: {exc}")
        else:
            if info is not None:
                write_text(rec / "reconstruct.json", json.dumps(info, indent=1, default=str))
            run.dsm, run.sigma = dsm, sig
            run.info = info if info is not None else json.loads((rec / "reconstruct.json").read_text())
        self._runs[variant] = run
        return run


def _reconstruct_views(images: list[str], rec: Path, job: dict):
    """:func:`georay.evaluation.protocol.reconstruct_once` of a list of view files (made once)."""
    from georay.progress import Reporter
    from georay.reconstruct import ReconstructJob, reconstruct

    rec.mkdir(parents=True, exist_ok=True)
    dsm, sig = rec / "dsm.tif", rec / "sigma.tif"
    if dsm.is_file():
        return dsm, sig, None
    info = reconstruct(ReconstructJob(images=list(images), out_dsm=str(dsm), out_sigma=str(sig), **job),
                       Reporter("quiet"))
    return dsm, sig, info


def _read_counts(path: Path) -> np.ndarray:
    """The first band of a view image, as stored (uint16 counts)."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(path) as ds:
            return ds.read(1)


def read_dsm(path) -> tuple[np.ndarray, tuple[float, float, float]]:
    """A DSM or σ raster as float64 (NaN = nodata) and its (west, north, cell size) in metres."""
    import rasterio

    with rasterio.open(path) as ds:
        band = ds.read(1, masked=True).astype(np.float64).filled(np.nan)
        t = ds.transform
    if t.b != 0 or t.d != 0 or abs(t.a + t.e) > 1e-9 * abs(t.a):
        raise ValueError(f"{path}: not a north-up grid of square cells")
    return band, (t.c, t.f, t.a)


def on_grid(base_path, other_path) -> np.ndarray:
    """``other_path``'s raster on ``base_path``'s grid: the same cells moved by whole cells, NaN elsewhere.

    Both rasters must share the cell size and lattice (the variants of a tile do: :class:`TileRuns`).
    """
    base, (bw, bn, res) = read_dsm(base_path)
    other, (ow, on, ores) = read_dsm(other_path)
    dc, dr = (ow - bw) / res, (bn - on) / res
    if abs(ores - res) > 1e-9 * res or abs(dc - round(dc)) > 1e-6 or abs(dr - round(dr)) > 1e-6:
        raise ValueError(f"{other_path} is not on the cell lattice of {base_path}")
    dc, dr = int(round(dc)), int(round(dr))
    out = np.full(base.shape, np.nan)
    r0, c0 = max(dr, 0), max(dc, 0)
    r1, c1 = min(base.shape[0], dr + other.shape[0]), min(base.shape[1], dc + other.shape[1])
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = other[r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    return out


def dsm_change(base: Run, other: Run) -> dict:
    """How a variant's DSM differs from the normal one on the cells both have (metres).

    Returns:
        ``common_cells``, ``mean_abs_m``, ``max_abs_m``, ``mean_m`` and the cells only one of them has.
    """
    h0 = read_dsm(base.dsm)[0]
    h1 = on_grid(base.dsm, other.dsm)
    both = np.isfinite(h0) & np.isfinite(h1)
    d = (h1 - h0)[both]
    return {"common_cells": int(both.sum()), "mean_abs_m": float(np.mean(np.abs(d))) if d.size else None,
            "max_abs_m": float(np.max(np.abs(d))) if d.size else None, "mean_m": float(np.mean(d)) if d.size else None,
            "cells_only_normal": int((np.isfinite(h0) & ~np.isfinite(h1)).sum()),
            "cells_only_variant": int((~np.isfinite(h0) & np.isfinite(h1)).sum())}


def score_run(runs: TileRuns, run: Run):
    """The project's scorer on a run at k = 0 (:class:`georay.evaluation.score.ScoreResult`), None if it failed."""
    from georay.evaluation.score import score_files

    if run.error is not None:
        return None
    return score_files(run.dsm, runs.truth, sigma_path=run.sigma, k=0)[0]


def mae_row(runs: TileRuns, run: Run) -> dict:
    """Abs. MAE and the other headline numbers of a run (:func:`georay.evaluation.score.headline`), or its error."""
    from georay.evaluation.score import headline

    scored = score_run(runs, run)
    return {"error": run.error} if scored is None else headline(scored.metrics)
