"""``georay reconstruct`` with the network estimator: the whole pipeline, a tiny random model.

The equivariance of the datum head is structural (seed Sec. III-D), so it must hold through the
whole pipeline — sweep, per-window brackets, pointing correction, network, rasterisation — for
any weights: shifting every view's RPC height offset by δ moves the DSM by δ.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio

from georay.camera.rpc_readers import load_rpc
from georay.cli import main
from georay.synth import make_scene

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from georay.model.checkpoint import save_model
    from georay.model.config import ModelConfig
    from georay.model.network import GeoRayModel

    cfg = json.loads((ROOT / "configs" / "tiny_test.json").read_text())["model"]
    import torch

    torch.manual_seed(0)
    model = GeoRayModel(ModelConfig.from_dict(cfg))
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    save_model(model, path)
    return path


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    make_scene("L1", 77, 160, 3, out)
    return out


def _shifted_copy(scene: Path, out: Path, delta: float) -> list[str]:
    """The scene's views with every RPC height offset moved by δ (pixels unchanged)."""
    out.mkdir()
    paths = []
    for i in range(3):
        src = scene / f"view_{i}.tif"
        rpc = load_rpc(src).shifted_height(delta)
        with rasterio.open(src) as ds:
            profile, data = ds.profile, ds.read()
        dst = out / src.name
        with rasterio.open(dst, "w", **profile) as ds:
            ds.write(data)
            ds.update_tags(ns="RPC", **rpc.to_gdal_dict())
        paths.append(str(dst))
    return paths


def _reconstruct(images, out: Path, model, capsys, extra=()):
    out.mkdir(exist_ok=True)
    code = main(["reconstruct", "--images", *images, "--model", str(model), "--window", "96", "--overlap", "16",
                 "--out-dsm", str(out / "dsm.tif"), "--out-sigma", str(out / "sigma.tif"), "--progress", "json",
                 *extra])
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    return code, events


def test_network_reconstruct_and_its_equivariance(scene, tiny_model, tmp_path, capsys):
    views = [str(scene / f"view_{i}.tif") for i in range(3)]
    code, events = _reconstruct(views, tmp_path / "a", tiny_model, capsys)
    assert code == 0, events[-1]
    res = events[-1]["outputs"]
    assert res["estimator"] == "georay:tiny.safetensors" and res["device"] == "cpu"
    assert any("estimator georay:tiny.safetensors on cpu" in e.get("message", "") for e in events)
    with rasterio.open(tmp_path / "a" / "dsm.tif") as ds:
        base = ds.read(1, masked=True)
        assert ds.tags()["GEORAY_MODEL"] == "georay:tiny.safetensors"
        assert ds.tags()["GEORAY_SIGMA_FILE"] == "sigma.tif"  # Apply Control reads σ at its points from it
    with rasterio.open(tmp_path / "a" / "sigma.tif") as ds:
        assert float(ds.read(1, masked=True).min()) > 0
    assert base.count() > 0.5 * base.size
    for delta in (-6.5, 4.0):
        shifted = _shifted_copy(scene, tmp_path / f"s{delta}", delta)
        code, events = _reconstruct(shifted, tmp_path / f"r{delta}", tiny_model, capsys)
        assert code == 0, events[-1]
        with rasterio.open(tmp_path / f"r{delta}" / "dsm.tif") as ds:
            moved = ds.read(1, masked=True)
        both = ~base.mask & ~moved.mask
        assert both.mean() > 0.95 * (~base.mask).mean()
        d = (moved - base)[both].compressed() - delta
        assert np.percentile(np.abs(d), 95) <= 0.01


def test_bad_checkpoints_are_refused_without_output(scene, tiny_model, tmp_path, capsys):
    views = [str(scene / f"view_{i}.tif") for i in range(3)]
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(tiny_model.read_bytes()[:500])
    code, events = _reconstruct(views, tmp_path / "o1", broken, capsys)
    assert code == 2 and "broken.safetensors" in events[-1]["message"]
    assert list((tmp_path / "o1").iterdir()) == []
    code, events = _reconstruct(views, tmp_path / "o2", tmp_path / "missing.safetensors", capsys)
    assert code == 2 and "not found" in events[-1]["message"]
    assert list((tmp_path / "o2").iterdir()) == []
