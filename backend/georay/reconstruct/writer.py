"""The DSM and σ GeoTIFFs (and the optional next-view gain), written block by block as window results arrive.

Each window's weighted cells are added into ``BLOCK`` × ``BLOCK`` output blocks; a block is
written as soon as every window touching it is in, so no full-scene array is ever held and
memory does not grow with the area. Files go through :mod:`georay.io` (atomic, ``NODATA``,
the shared GeoTIFF profile and overviews).
"""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from georay.grid import Grid
from georay.io import NODATA

BLOCK = 256  # output block side, cells (the GeoTIFF tile size)


def blocks_touched(cells) -> list[tuple[int, int]]:
    """Output blocks (bi, bj) a cell box (row0, col0, rows, cols) overlaps."""
    r0, c0, nr, nc = cells
    return [(bi, bj) for bi in range(r0 // BLOCK, (r0 + nr - 1) // BLOCK + 1)
            for bj in range(c0 // BLOCK, (c0 + nc - 1) // BLOCK + 1)]


class BlockWriter:
    """Adds window results into output blocks and writes each block once all its windows are in.

    Holds only the blocks some pending window still touches; with windows processed band by
    band, that is a bounded strip whatever the scene size.

    Args:
        dsm_ds, sigma_ds: rasterio datasets open for writing, on ``grid``.
        grid: the output grid.
        region: shapely polygon (lon, lat degrees); cells outside it are nodata.
        expected: block (bi, bj) → number of windows that touch it.
        vertical_datum: ``ellipsoid`` or ``egm96`` (heights converted on writing).
        gain_ds: the next-view gain's dataset, or None (then results carry no gain).
    """

    def __init__(self, dsm_ds, sigma_ds, grid: Grid, region, expected: dict, vertical_datum: str, gain_ds=None):
        self.dsm_ds, self.sigma_ds, self.gain_ds = dsm_ds, sigma_ds, gain_ds
        self.bands = 3 if gain_ds is None else 4  # Σ w·H, Σ w·σ, Σ w (, Σ w·gain)
        self.grid = grid
        self.region = region
        self.expected = dict(expected)  # block (bi, bj) -> windows still to come
        self.acc: dict = {}
        self.datum = vertical_datum
        self.valid = 0
        self.inside = 0
        self.peak_blocks = 0
        self.written: set = set()

    def _block_slice(self, bi, bj):
        r0, c0 = bi * BLOCK, bj * BLOCK
        return r0, c0, min(BLOCK, self.grid.height - r0), min(BLOCK, self.grid.width - c0)

    def add(self, res, blocks: list) -> None:
        """Add a :class:`georay.reconstruct.worker.WindowResult` into the ``blocks`` it touches."""
        gr0, gc0, nr, nc = res.cells
        for bi, bj in blocks:
            r0, c0, h, w = self._block_slice(bi, bj)
            acc = self.acc.get((bi, bj))
            if acc is None:
                acc = self.acc[(bi, bj)] = np.zeros((self.bands, h, w))
            # overlap of the window's cell box with the block
            a0, a1 = max(r0, gr0), min(r0 + h, gr0 + nr)
            b0, b1 = max(c0, gc0), min(c0 + w, gc0 + nc)
            if a0 < a1 and b0 < b1:
                src = (slice(a0 - gr0, a1 - gr0), slice(b0 - gc0, b1 - gc0))
                dst = (slice(a0 - r0, a1 - r0), slice(b0 - c0, b1 - c0))
                acc[0][dst] += res.h_w[src]
                acc[1][dst] += res.s_w[src]
                acc[2][dst] += res.w[src]
                if self.gain_ds is not None:
                    acc[3][dst] += res.g_w[src]
            self.expected[(bi, bj)] -= 1
            self.peak_blocks = max(self.peak_blocks, len(self.acc))
            if self.expected[(bi, bj)] == 0:
                self._flush(bi, bj)

    def _flush(self, bi, bj) -> None:
        import shapely
        from rasterio.windows import Window

        from georay.camera.geodesy import convert_heights, utm_to_lonlat

        r0, c0, h, w = self._block_slice(bi, bj)
        acc = self.acc.pop((bi, bj), None)
        if acc is None:
            acc = np.zeros((self.bands, h, w))
        x = self.grid.west_m + (c0 + np.arange(w) + 0.5) * self.grid.resolution_m
        y = self.grid.north_m - (r0 + np.arange(h) + 0.5) * self.grid.resolution_m
        gx, gy = np.meshgrid(x, y)
        glon, glat = utm_to_lonlat(gx, gy, self.grid.epsg)
        inside = shapely.contains_xy(self.region, glon, glat)
        with np.errstate(invalid="ignore", divide="ignore"):
            dsm = np.where(inside & (acc[2] > 0), acc[0] / acc[2], np.nan)
            sig = np.where(inside & (acc[2] > 0), acc[1] / acc[2], np.nan)
        if self.datum == "egm96":
            ok = np.isfinite(dsm)
            if ok.any():
                dsm[ok] = convert_heights(glon[ok], glat[ok], dsm[ok], "ellipsoid", "egm96")
        self.valid += int(np.isfinite(dsm).sum())
        self.inside += int(inside.sum())
        win = Window(c0, r0, w, h)
        self.dsm_ds.write(np.where(np.isfinite(dsm), dsm, NODATA).astype(np.float32)[None], window=win)
        self.sigma_ds.write(np.where(np.isfinite(sig), sig, NODATA).astype(np.float32)[None], window=win)
        if self.gain_ds is not None:  # where the DSM has a height
            with np.errstate(invalid="ignore", divide="ignore"):
                gain = np.where(np.isfinite(dsm), acc[3] / acc[2], np.nan)
            self.gain_ds.write(np.where(np.isfinite(gain), gain, NODATA).astype(np.float32)[None], window=win)
        self.written.add((bi, bj))

    def close(self) -> None:
        """Write every block no window touched (nodata) and any block still open."""
        nb_r = math.ceil(self.grid.height / BLOCK)
        nb_c = math.ceil(self.grid.width / BLOCK)
        for bi in range(nb_r):
            for bj in range(nb_c):
                if (bi, bj) not in self.written:
                    self._flush(bi, bj)


def product_tags(job, estimator, reference: str, bracket, pointing: list) -> dict:
    """GeoTIFF tags of every output: model, views, datum, bracket, σ calibration, pointing, the job.

    Args:
        job: the :class:`georay.reconstruct.job.ReconstructJob`.
        estimator: the estimator that made the heights (its name and σ calibration).
        reference: the reference view's path.
        bracket: the scene's ``(lo_m, hi_m)`` height bracket, metres.
        pointing: the pointing corrections (JSON-ready).
    """
    return {
        "GEORAY_MODEL": estimator.name, "GEORAY_VIEWS": ",".join(Path(p).name for p in job.images),
        "GEORAY_REFERENCE_VIEW": Path(reference).name, "VERTICAL_DATUM": job.vertical_datum,
        "GEORAY_CONTROL_K": "0", "GEORAY_BRACKET_M": f"{bracket[0]:.3f},{bracket[1]:.3f}",
        "GEORAY_SIGMA_CALIBRATION": json.dumps({"scale": estimator.sigma_scale, "datum_m": estimator.sigma_floor_m,
                                                "pointing_px": estimator.sigma_pointing_px}),
        "GEORAY_POINTING": json.dumps(pointing), "GEORAY_JOB": json.dumps(asdict(job)), "UNITS": "metre",
        **job.extra_tags,
    }


#: what each output is: GEORAY_PRODUCT tag, band description
PRODUCTS = (("DSM", "height"), ("SIGMA", "sigma"), ("NEXT_VIEW_GAIN", "next_view_gain"))
NEXT_VIEW_MEANING = "expected reduction of sigma (m) if one more view like the present ones were added"
#: the DSM's tag naming the σ raster written beside it (Apply Control reads σ at its points from it)
SIGMA_FILE_TAG = "GEORAY_SIGMA_FILE"


@contextlib.contextmanager
def output_rasters(out_dsm: str, out_sigma: str, grid: Grid, tags: dict, out_next_view: str | None = None):
    """Yield the DSM, σ and next-view gain datasets open for writing under temporary names.

    The gain's dataset is None when ``out_next_view`` is None. On success every dataset gets
    ``tags``, its band name and unit and overviews (the DSM also the name of its σ file,
    :data:`SIGMA_FILE_TAG`), and is renamed to its path; on failure no path is touched.
    """
    import rasterio

    from georay.io import atomic_output, build_overviews, geotiff_profile

    profile = geotiff_profile(grid.width, grid.height, grid.crs, grid.transform)
    profile.update(tiled=True, blockxsize=BLOCK, blockysize=BLOCK)
    paths = [p for p in (out_dsm, out_sigma, out_next_view) if p is not None]
    with contextlib.ExitStack() as stack:
        datasets = [stack.enter_context(rasterio.open(stack.enter_context(atomic_output(p)), "w", **profile))
                    for p in paths]
        yield datasets[0], datasets[1], datasets[2] if out_next_view is not None else None
        for ds, (product, name) in zip(datasets, PRODUCTS):
            extra = {"GEORAY_NEXT_VIEW": NEXT_VIEW_MEANING} if product == "NEXT_VIEW_GAIN" else \
                {SIGMA_FILE_TAG: Path(out_sigma).name} if product == "DSM" else {}
            ds.update_tags(**{k: str(v) for k, v in tags.items()}, GEORAY_PRODUCT=product, **extra)
            ds.set_band_description(1, name)
            ds.set_band_unit(1, "metre")
            build_overviews(ds)
