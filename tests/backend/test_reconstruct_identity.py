"""The exact output of ``reconstruct`` with the embedded network on one synthetic scene.

Guards behaviour through refactoring: the sha256 of the DSM and σ float32 arrays must stay
what the pipeline gave before it was split into one module per job (``reconstruct/``). Any
change that is meant to change the output (the model, the window plan, the gridding, a
default) must update these checksums knowingly, saying why, in the same change.
"""

import hashlib

import rasterio

from georay.progress import Reporter
from georay.reconstruct import ReconstructJob, reconstruct
from georay.synth import make_scene

SHA256 = {
    "dsm": "6b40972908d76024df2e1e8a69bec97574e3f5c09a70f9e067163efa394734e0",
    "sigma": "2ce2f2fc4a40102238fc915db062a5382cab4ceade8a624251a1cd960d900251",
}
SHAPE = (279, 303)


def test_embedded_network_output_is_bit_identical(tmp_path):
    scene = tmp_path / "scene"
    make_scene("L1", 9101, 256, 3, scene)
    views = sorted(str(p) for p in scene.glob("view_*.tif"))
    out = {"dsm": tmp_path / "dsm.tif", "sigma": tmp_path / "sigma.tif"}
    reconstruct(ReconstructJob(images=views, out_dsm=str(out["dsm"]), out_sigma=str(out["sigma"]),
                               estimator="network"), Reporter("quiet"))
    for kind, path in out.items():
        with rasterio.open(path) as ds:
            band = ds.read(1)
        assert band.shape == SHAPE and band.dtype.name == "float32"
        assert hashlib.sha256(band.tobytes()).hexdigest() == SHA256[kind], f"{kind} changed"
