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
"""

import hashlib

import rasterio

from georay.progress import Reporter
from georay.reconstruct import ReconstructJob, reconstruct
from georay.synth import make_scene

SHA256 = {
    "dsm": "a894be6903fc625202f00af93ef4a3a0834ecffd80029701dbbd7916f9fc9bb0",
    "sigma": "b7f2b8e96f49661b633ac84f64e56cacaac79a7d3172eb5e785dc40a2fc860aa",
}
SHAPE = (280, 303)


def test_embedded_network_output_is_bit_identical(tmp_path):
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
