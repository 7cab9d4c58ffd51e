"""The exact output of ``reconstruct`` with the embedded network on one synthetic scene.

Guards behaviour through refactoring: the sha256 of the DSM and σ float32 arrays must stay
what the pipeline gives. Any change that is meant to change the output (the model, the window
plan, the gridding, a default) must update these checksums knowingly, saying why, in the same
change. History:

- the pipeline before it was split into one module per job (``reconstruct/``): the first sums;
- the coarse sweep keeps only heights every source view sees (a peak one view alone sees, near
  the image borders, is often a stray match that widened the bracket): the bracket and so the
  output grid and heights changed (279 → 280 rows); the network's batch refactoring
  (``model/batch.py``) and per-ray hypotheses were checked bit-identical before that change.
  From then on the sums are those of one torch thread, which the test sets: float sums in the
  network's convolutions depend on the thread count, and other tests (training) change it;
- the embedded default became the transfer model (issue 13: stage B of configs/transfer_stage_b.json,
  the coarse-to-fine cascade, σ calibration pooled over L1-L5): new weights, new sums; the grid is
  the same.
"""

import hashlib

import pytest
import rasterio

from georay.progress import Reporter
from georay.reconstruct import ReconstructJob, reconstruct
from georay.synth import make_scene

SHA256 = {
    "dsm": "20a3a0603a8d205dabad7f58b1f12b5144535146814836734c140019f09d7f49",
    "sigma": "d5182f3eeede1461146006cc12ecfdbe2f05290bd2c3ee1c09b06147a621aaa3",
}
SHAPE = (280, 303)


@pytest.fixture()
def one_torch_thread():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_embedded_network_output_is_bit_identical(tmp_path, one_torch_thread):
    scene = tmp_path / "scene"
    # the tile as SatGauge-synth drew it before its datum conventions became zero-mean (L1's
    # fixed +1.2 m): the same RPCs, so the same output
    make_scene("L1", 9101, 256, 3, scene, datum_offset_m=1.2)
    views = sorted(str(p) for p in scene.glob("view_*.tif"))
    out = {"dsm": tmp_path / "dsm.tif", "sigma": tmp_path / "sigma.tif"}
    reconstruct(ReconstructJob(images=views, out_dsm=str(out["dsm"]), out_sigma=str(out["sigma"]),
                               estimator="network"), Reporter("quiet"))
    for kind, path in out.items():
        with rasterio.open(path) as ds:
            band = ds.read(1)
        assert band.shape == SHAPE and band.dtype.name == "float32"
        assert hashlib.sha256(band.tobytes()).hexdigest() == SHA256[kind], f"{kind} changed"
