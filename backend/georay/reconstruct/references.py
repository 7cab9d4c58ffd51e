"""Every view in turn as the reference (``georay reconstruct --references all``), the passes merged.

One reference view sees only what it sees: between tall buildings the ground behind a block (seen
from that view) gets no ray of its own, and a street that a source view cannot see is matched
against the wrong surface. Another view as the reference sees other ground. So the job runs once
per view as the reference, every pass on the first pass's output grid and region
(:func:`georay.reconstruct.pipeline.reconstruct_pass`), and the passes are merged cell by cell
(:func:`merge_cells`): each cell takes the height of its surest pass (the smallest σ), and σ is the
passes' mixture about that height,

    σ² = Σ wᵢ·(σᵢ² + (Hᵢ − H)²) / Σ wᵢ,   wᵢ = 1/σᵢ²,

so that where the passes disagree, σ says so. A selection, not an average: the inverse-variance
mean was 1.7 % better on the L3 validation tiles but flattened the relief (RF 89 → 84 %; BENCHMARKS.md).
The next-view gain is the surest pass's. Each merge is exactly equivariant to a vertical shift of the heights.
The passes' files live in a temporary folder beside the outputs and are removed whatever happens;
the outputs are written atomically as in a single pass. N views take N times the time.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from georay.errors import BadInput
from georay.io import NODATA
from georay.reconstruct.writer import BLOCK, output_rasters

#: σ below this (m) weighs as this in the merge: a pass with σ ≈ 0 does not take a cell alone
MIN_SIGMA_M = 0.05


def merge_cells(heights: np.ndarray, sigmas: np.ndarray, gains: np.ndarray | None = None):
    """Merge P passes' cells: each takes the surest pass's height (and gain), σ the passes' mixture about it.

    σ² = Σ wᵢ·(σᵢ² + (Hᵢ − H)²) / Σ wᵢ with wᵢ = 1/max(σᵢ, :data:`MIN_SIGMA_M`)²: where the passes disagree,
    σ says so. Ties go to the earlier pass (the job's own reference first). NaN where no pass has a height.

    Args:
        heights, sigmas: [P, ...] metres, NaN where a pass has none.
        gains: [P, ...] next-view gains (m) or None.

    Returns:
        (H, σ, gain or None), each [...].
    """
    ok = np.isfinite(heights) & np.isfinite(sigmas)
    some = ok.any(axis=0)
    pick = np.argmin(np.where(ok, sigmas, np.inf), axis=0)[None]
    h = np.where(some, np.take_along_axis(np.where(ok, heights, 0.0), pick, axis=0)[0], np.nan)
    w = np.where(ok, 1.0 / np.maximum(np.where(ok, sigmas, 1.0), MIN_SIGMA_M) ** 2, 0.0)
    spread = np.where(ok, np.where(ok, sigmas, 0.0) ** 2 + (np.where(ok, heights, 0.0) - np.nan_to_num(h)) ** 2, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = np.where(some, np.sqrt((w * spread).sum(axis=0) / w.sum(axis=0)), np.nan)
    gain = None if gains is None else np.where(some, np.take_along_axis(gains, pick, axis=0)[0], np.nan)
    return h, sigma, gain


def reconstruct_every_reference(job, reporter, run_pass) -> dict:
    """Run ``job`` once per view as the reference (``job.reference_view`` first) and merge the passes.

    Args:
        run_pass: ``(job, reporter, layout) -> (outputs, (grid, region))``, one pass
            (:func:`georay.reconstruct.pipeline.reconstruct_pass`).

    A pass after the first that cannot run (another view as the reference may see mostly ground outside
    the others' footprints) is left out of the merge with a warning; the first pass's failure is the job's.

    Returns:
        The first pass's outputs (grid, bracket, device, …) with the merged files, the coverage of the
        merge, ``references``: per pass merged its reference image, coverage and seconds, and ``seconds``
        in all.

    Raises:
        BadInput: the first pass's.
    """
    t_start = time.monotonic()
    order = [job.reference_view] + [i for i in range(len(job.images)) if i != job.reference_view]
    out = Path(job.out_dsm)
    passes, infos, used, skipped, layout = [], [], [], [], None
    with tempfile.TemporaryDirectory(prefix=f".{out.stem}.references.", dir=out.parent or ".") as tmp:
        for n, ref in enumerate(order):
            names = {k: str(Path(tmp) / f"ref{ref}_{k}.tif") for k in ("dsm", "sigma", "gain")}
            one = replace(job, reference_view=ref, references="one", out_dsm=names["dsm"], out_sigma=names["sigma"],
                          out_next_view=names["gain"] if job.out_next_view else None)
            name = Path(job.images[ref]).name
            reporter.log(f"reference {n + 1} of {len(order)}: {name}")
            stage = reporter.stage(n / len(order) * 0.97, (n + 1) / len(order) * 0.97)
            try:
                info, pass_layout = run_pass(one, stage, layout)
            except BadInput as exc:
                if not n:  # the first reference's pass is the job's own: its failure is the job's
                    raise
                # another view as the reference may see mostly ground outside the others' footprints
                skipped.append(f"reference {name} left out of the merge: {exc}")
                reporter.log(skipped[-1], "warning")
                continue
            layout = layout or pass_layout
            passes.append(names)
            infos.append(info)
            used.append(ref)
        reporter.progress(0.97, "merging the references")
        coverage = _merge_files(passes, job, layout, _merged_tags(passes[0]["dsm"], used, job))
    reporter.progress(1.0, "done")
    first = infos[0]
    return {**first, "dsm": str(job.out_dsm), "sigma": str(job.out_sigma), "coverage": coverage,
            **({"next_view_gain": str(job.out_next_view)} if job.out_next_view else {}),
            "warnings": list(dict.fromkeys([w for i in infos for w in i["warnings"]] + skipped)),
            "references": [{"image": job.images[r], "coverage": i["coverage"], "seconds": i["seconds"]}
                           for r, i in zip(used, infos)],
            "seconds": time.monotonic() - t_start}


def _merged_tags(first_dsm: str, order: list[int], job) -> dict:
    """The first pass's product tags (those :func:`output_rasters` sets itself left out), with the job as asked
    and the references (``GEORAY_POINTING`` and the bracket stay the first pass's)."""
    import json
    from dataclasses import asdict

    import rasterio

    with rasterio.open(first_dsm) as ds:
        tags = {k: v for k, v in ds.tags().items() if k not in ("GEORAY_PRODUCT", "GEORAY_SIGMA_FILE", "AREA_OR_POINT")}
    tags["GEORAY_JOB"] = json.dumps(asdict(job))
    tags["GEORAY_REFERENCES"] = ", ".join(Path(job.images[i]).name for i in order)  # the merged ones
    tags["GEORAY_REFERENCES_MERGE"] = ("each cell the height of its surest pass; sigma^2 = sum w_i (sigma_i^2 + (H_i - H)^2) "
                                       "/ sum w_i, w_i = 1/sigma_i^2")
    return tags


def _merge_files(passes: list[dict], job, layout: tuple, tags: dict) -> float:
    """Merge the passes' rasters block by block into the job's outputs; returns the merged coverage.

    Args:
        passes: per pass its ``dsm``, ``sigma`` (and ``gain``) files on the layout's grid.
        layout: (grid, region) the passes share.
    """
    import rasterio
    from rasterio.windows import Window

    from georay.reconstruct.writer import region_cells

    grid, region = layout
    kinds = ("dsm", "sigma", "gain") if job.out_next_view else ("dsm", "sigma")
    inside = valid = 0
    with contextlib.ExitStack() as stack:
        src = [{k: stack.enter_context(rasterio.open(p[k])) for k in kinds} for p in passes]
        with output_rasters(job.out_dsm, job.out_sigma, grid, tags, job.out_next_view) as (dsm_ds, sig_ds, gain_ds):
            for r0 in range(0, grid.height, BLOCK):
                for c0 in range(0, grid.width, BLOCK):
                    h, w = min(BLOCK, grid.height - r0), min(BLOCK, grid.width - c0)
                    win = Window(c0, r0, w, h)
                    read = {k: np.stack([_read(s[k], win) for s in src]) for k in kinds}
                    height, sigma, gain = merge_cells(read["dsm"], read["sigma"], read.get("gain"))
                    inside += int(region_cells(grid, region, r0, c0, h, w)[0].sum())
                    valid += int(np.isfinite(height).sum())
                    for ds, arr in ((dsm_ds, height), (sig_ds, sigma), (gain_ds, gain)):
                        if ds is not None:
                            ds.write(np.where(np.isfinite(arr), arr, NODATA).astype(np.float32)[None], window=win)
    return valid / max(inside, 1)


def _read(ds, win) -> np.ndarray:
    """One band-1 block as float64 metres, NaN for nodata."""
    a = ds.read(1, window=win).astype(np.float64)
    return np.where(a == NODATA, np.nan, a)
