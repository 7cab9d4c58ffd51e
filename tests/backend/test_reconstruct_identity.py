"""The output of ``reconstruct`` with the embedded network on one synthetic scene, held to a reference.

Guards behaviour through refactoring: the DSM's and σ's grid, their valid cells and their means over
16 × 16-cell blocks must stay what the pipeline gave when the reference was written
(``tests/backend/data/identity_reference.npz``, by ``scripts/identity_reference.py``). Any change
that is meant to change the output (the model, the window plan, the gridding, a default) must write
the reference again knowingly, saying why, in the same change. History (until 2026-12-18 the test
held the sha256 of the float32 arrays; that is exact on one kind of CPU only: torch's convolutions
sum in another order on another instruction set, and on an AVX-512/AMX machine the committed sums
of the code that made them did not hold):

- the pipeline before it was split into one module per job (``reconstruct/``): the first sums;
- the coarse sweep keeps only heights every source view sees (a peak one view alone sees, near
  the image borders, is often a stray match that widened the bracket): the bracket and so the
  output grid and heights changed (279 → 280 rows); the network's batch refactoring
  (``model/batch.py``) and per-ray hypotheses were checked bit-identical before that change.
  From then on the sums are those of one torch thread, which the test sets: float sums in the
  network's convolutions depend on the thread count, and other tests (training) change it;
- the embedded default became the transfer model (issue 13: stage B of configs/transfer_stage_b.json,
  the coarse-to-fine cascade, σ calibration pooled over L1-L5): new weights, new sums; the grid is
  the same;
- the height brackets keep the 0.5–99.5 % range of the sweep heights (was 2–98 %) with wider margins
  (a fifth of the span for the scene, a quarter for a window): the 2 % cut off towers' roofs and hills
  in a tile's corner (validation seeds 8000–8003: Abs. MAE L1 1.05 → 0.98, L2 2.07 → 1.59, L3 10.90 →
  9.61 m); the grid is the same; then σ recalibrated for those brackets (σ' = √((1.68·σ)²), was
  √((1.89·σ)² + 0.05²)), which changes only the σ sum (a window keeping the scene bracket where the
  sweep knows under half its area changes none of this scene's windows);
- σ keeps what the cascade's refinements cannot reach (``reach_sigma_factor`` 2.5, chosen on the
  validation tiles 8000–8003: the coarse stage's error beyond a refinement's ± K·step/2, as
  N(0, (2.5·σ_mv)²)), and σ recalibrated for it (σ' = √((1.33·σ)² + 0.2²)): only the σ sum changes,
  the DSM's is the same;
- the embedded default became stage C of the transfer training (configs/transfer_stage_c.json: 600 more
  steps with L3 weighted up; chosen on validation seeds 8000–8009, 10 tiles a tier) and σ recalibrated on
  those 50 tiles (σ' = √((1.19·σ)² + 0.15²)): new weights, new sums; the grid is the same;
- the embedded default became stage D (configs/transfer_stage_d.json: 600 more steps with L3 and L4
  weighted up; chosen on the same validation tiles) and σ recalibrated on them with the pointing term
  (σ' = √(σ² + (0.45 px·m)²), m the window's height per pixel of disparity; the scale kept ≥ 1): new
  weights, new sums; the grid is the same;
- the stages of one pyramid level share their backbone features and monocular relief (the same
  numbers), and windows run side by side on the cores, each with one torch thread, their results
  written in window order (the same bits as one at a time, tested in test_scale.py): the same sums;
- the coarse stage on images reduced at least twice (``cascade.min_coarse_level`` 2; validation seeds
  8000–8009: Abs. MAE L1 0.754 → 0.768, L2 1.087 → 1.084, L4 2.463 → 2.443, L5 2.097 → 2.102 m; the
  Pleiades pair's windows 1.64 → 1.06 s) and σ recalibrated for it on the same 50 tiles (σ' = √(σ² +
  0.05² + (0.40 px·m)²), was √(σ² + (0.45 px·m)²)): this scene's windows already ran their coarse stage
  reduced, so only the σ sum changes;
- the cross-view aggregator's group correlation as a product and a sum (was an einsum) and its 1×1×1
  layers as 2-D convolutions (were ``Conv3d`` calls), for speed: the same sums;
- a window's rays and sub-rays reach the ground through a Chebyshev lattice of the reference camera's
  inverse (``georay.camera.lattice``: checked against Newton in every window, then every ray seen again
  by the camera, Newton for any ray not within 1e-6 px) instead of Newton per ray, for speed: new sums,
  from float rounding only (on this scene the DSM moves by at most 3.1e-5 m, one float32 step at its
  heights, in 1 574 of 84 840 cells; σ by at most 1.9e-5 m);
- the embedded default became stage F (configs/transfer_stage_f.json: stage D's weights trained on for
  refinements of K' = 16 hypotheses, ``cascade.refine_hypotheses`` 16, with the coarse stage at level 2 or
  coarser; chosen on validation seeds 8000–8009) and σ recalibrated on the same 50 tiles (σ' = √(σ² +
  (0.30 px·m)²)): new weights and a new search, new sums; the grid is the same;
- the network's heights refined photometrically (``georay.reconstruct.photometric``: NCC along each full-
  resolution pixel's ray, 7 hypotheses 0.25 px apart, taken where the peak is clear and within 0.75 px):
  new heights, and σ's sum moves with them (each cell keeps the σ of the ray it takes); the grid is the same.
- the uncertain heights (σ over 3 px of track) try their neighbours' heights by NCC before the
  refinement (``georay.reconstruct.propagation``, margin 0.2, floor 0.7): new heights; and the reference
  became block means with tolerances instead of sha256 sums (see above); the grid is the same;
- a cell keeps the highest of its rays whose σ is within 1.2× the cell's smallest
  (``georay.reconstruct.worker.SPLAT_SIGMA_RATIO``; was the highest ray, however unsure; validation seeds
  8000–8009: Abs. MAE L1 0.756 → 0.758, L2 1.054 → 1.046, L3 6.991 → 6.837, L4 2.254 → 2.247, L5 1.859 →
  1.847 m) and σ recalibrated on the same 50 tiles (σ' = √(σ² + (0.15 px·m)²), was 0.30 px, fitted before
  the refinement and the propagation): on this scene block means of the DSM move by at most 0.98 m (median
  0), of σ by at most 0.88 m; the grid and the valid cells are the same.
"""

from pathlib import Path

import numpy as np
import pytest
import rasterio

from georay.progress import Reporter
from georay.reconstruct import ReconstructJob, reconstruct
from georay.synth import make_scene

REFERENCE = Path(__file__).with_name("data") / "identity_reference.npz"
SHAPE = (280, 303)
BLOCK = 16
#: float rounding on another CPU moves a block mean by ~1e-5 m; a changed height in one cell of a block
#: by its change / 256: 2 cm is a real change in a block, not rounding
TOLERANCE_M = 0.02
#: valid cells may differ by this share (a gate that one rounding step tips, at a window's edge)
VALID_SHARE = 1e-3


@pytest.fixture()
def one_torch_thread():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def block_means(band: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """Means of the finite cells of each block × block block (NaN where none); the edge blocks are partial."""
    h, w = band.shape
    ph, pw = -h % block, -w % block
    a = np.pad(band.astype(np.float64), ((0, ph), (0, pw)), constant_values=np.nan)
    a = a.reshape((h + ph) // block, block, (w + pw) // block, block)
    ok = np.isfinite(a)
    n = ok.sum(axis=(1, 3))
    total = np.where(ok, a, 0.0).sum(axis=(1, 3))
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def reconstruct_scene(tmp_path) -> dict:
    """DSM and σ of the identity scene, one torch thread: {"dsm": [H, W], "sigma": [H, W]} float32."""
    scene = tmp_path / "scene"
    # the tile as SatGauge-synth drew it before its datum conventions became zero-mean (L1's
    # fixed +1.2 m): the same RPCs, so the same output
    make_scene("L1", 9101, 256, 3, scene, datum_offset_m=1.2)
    views = sorted(str(p) for p in scene.glob("view_*.tif"))
    out = {"dsm": tmp_path / "dsm.tif", "sigma": tmp_path / "sigma.tif"}
    reconstruct(ReconstructJob(images=views, out_dsm=str(out["dsm"]), out_sigma=str(out["sigma"]),
                               estimator="network"), Reporter("quiet"))
    bands = {}
    for kind, path in out.items():
        with rasterio.open(path) as ds:
            bands[kind] = ds.read(1, masked=True).filled(np.nan)
    return bands


def test_embedded_network_output_matches_the_reference(tmp_path, one_torch_thread):
    bands = reconstruct_scene(tmp_path)
    ref = np.load(REFERENCE)
    for kind, band in bands.items():
        assert band.shape == SHAPE and band.dtype.name == "float32"
        valid = int(np.isfinite(band).sum())
        assert abs(valid - int(ref[f"{kind}_valid"])) <= VALID_SHARE * band.size, f"{kind}: valid cells changed"
        got, want = block_means(band), ref[f"{kind}_blocks"]
        assert np.array_equal(np.isfinite(got), np.isfinite(want)), f"{kind}: blocks with cells changed"
        worst = float(np.nanmax(np.abs(got - want)))
        assert worst <= TOLERANCE_M, f"{kind} changed: a block mean moved by {worst:.4f} m"


def test_the_block_means_see_a_change_of_one_cell():
    """The guard's own resolution: 6 m in one cell of a block moves its mean by more than the tolerance."""
    band = np.full(SHAPE, 100.0, np.float32)
    moved = band.copy()
    moved[40, 40] += 6.0
    assert np.nanmax(np.abs(block_means(moved) - block_means(band))) > TOLERANCE_M
    band[0, :5] = np.nan
    assert block_means(band)[0, 0] == 100.0 and block_means(band).shape == (18, 19)
