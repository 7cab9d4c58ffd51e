"""The monocular training stage (issue 16): a deeper monocular UNet, its crops, that only the
monocular branch trains and that the rest of the model is kept bit for bit, and a fresh start of
one part of an init model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from georay.errors import BadInput
from georay.model import GeoRayModel, ModelConfig, load_model
from georay.model.heads import SmallUNet
from georay.training.mono import MonoSampler, mono_losses
from georay.training.tiles import load_tile
from georay.training.train import TrainConfig, train

from .model_scenes import TINY_MODEL

DEEP_MONO = dict(TINY_MODEL, mono={"width": 8, "levels": 4})


def config(tiles, out, **kw):
    base = {"data": [str(tiles)], "out_dir": str(out), "steps": 3, "batch_size": 2, "lr": 5e-3, "warmup_steps": 1,
            "log_every": 1, "checkpoint_every": 3, "threads": 1, "stage": "mono", "mono_crop_px": 48,
            "model": DEEP_MONO}
    base.update(kw)
    return TrainConfig.from_dict(base)


def _reach(levels: int, size: int = 64) -> bool:
    """Whether the UNet's output at one corner responds to the input at the opposite corner
    (through its convolutions: the group norms, which pool a whole map, are taken out)."""
    from georay.model.backbones import ResBlock

    torch.manual_seed(0)
    net = SmallUNet(1, 8, 1, levels)
    for block in net.modules():
        if isinstance(block, ResBlock):
            block.norm1 = block.norm2 = torch.nn.Identity()
    torch.nn.init.normal_(net.out.weight)
    x = torch.randn(1, 1, size, size, requires_grad=True)
    net(x)[0, 0, :4, :4].sum().backward()
    return bool(x.grad[0, 0, -4:, -4:].abs().max() > 0)


def test_deeper_unet_sees_the_whole_window_and_keeps_any_size():
    assert not _reach(2)  # the heads' two levels: a local receptive field
    assert _reach(5)  # five levels: the far corner of a 64-cell map is seen
    for shape in ((80, 80), (37, 45), (9, 7)):
        assert SmallUNet(3, 8, 2, 5)(torch.randn(2, 3, *shape)).shape == (2, 2, *shape)
    two = {n for n, _ in SmallUNet(3, 8, 2).named_parameters()}
    assert {"enc.conv1.weight", "down.conv1.weight", "mid.conv1.weight", "dec.conv1.weight", "out.weight"} <= two
    with pytest.raises(BadInput, match="mono.levels"):
        ModelConfig.from_dict(dict(TINY_MODEL, mono={"levels": 1}))


def test_monocular_alone_gives_what_the_full_model_fuses(tiles):
    from georay.training.tiles import SamplerConfig, TileSampler, build_sample

    torch.manual_seed(3)
    model = GeoRayModel(ModelConfig.from_dict(DEEP_MONO)).eval()
    torch.nn.init.normal_(model.mono.unet.out.weight, std=0.1)
    sampler = TileSampler([load_tile(p) for p in sorted(tiles.iterdir())], SamplerConfig(ref_crop_px=48, src_crop_px=64),
                          model.num_hypotheses, model.stride, seed=1)
    batch = build_sample(sampler.spec(2), model.num_hypotheses, model.stride)
    with torch.no_grad():
        full = model(batch)
        h, s, _, scale = model.monocular(batch["ref_image"], batch["gsd_m"][:, 0])
    assert torch.equal(h, full["h_mono_m"]) and torch.equal(s, full["sigma_mono_m"])
    assert torch.equal(scale, full["mono_scale_m"]) and float(h.abs().max()) > 0


def test_sampler_gives_window_sized_crops_gsd_and_centred_truth(tiles):
    from georay.model.rays import ground_sample_distance

    tile_list = [load_tile(p) for p in sorted(tiles.iterdir())]
    s = MonoSampler(tile_list, 48, 2, seed=4)
    b = s.batch(3)
    assert b["ref_image"].shape == (3, 1, 48, 48) and b["target_rel_m"].shape == (3, 24, 24)
    for t, ok in zip(b["target_rel_m"], b["target_valid"]):
        assert ok.float().mean() >= 0.8
        assert abs(float(torch.median(t[ok]))) < 0.5  # centred on the crop's median
    t0 = tile_list[0]
    lon, lat = t0.rpcs[0].localize(40.0, 40.0, 0.0)
    assert 0.2 < float(ground_sample_distance(t0.rpcs[0], lon, lat, 0.0)) < 5.0
    assert all(0.2 < g < 5.0 for g in b["gsd_m"].tolist())
    with pytest.raises(BadInput, match="smaller than the 96 px"):
        MonoSampler(tile_list, 96, 2)
    with pytest.raises(BadInput, match="multiple of the stride"):
        MonoSampler(tile_list, 47, 2)


def test_losses_reward_the_truth(tiles):
    class Oracle(torch.nn.Module):  # H_mono = the target (+ an offset), σ given; its shape and scale exact
        def __init__(self, batch, offset, sigma, scale=1.0):
            super().__init__()
            t, m = batch["target_rel_m"], batch["target_valid"].float()
            spread = (t.abs() * m).sum((1, 2)) / m.sum((1, 2))
            self.h, self.s = t + offset, torch.full_like(t, sigma)
            self.r, self.scale = t / spread[:, None, None], spread * scale

        def monocular(self, image, gsd):
            return self.h, self.s, self.r, self.scale

    b = MonoSampler([load_tile(p) for p in sorted(tiles.iterdir())], 48, 2, seed=5).batch(2)
    w = {"mono": 1.0, "nll": 0.5}
    exact, off = mono_losses(Oracle(b, 0.0, 1.0), b, w), mono_losses(Oracle(b, 2.0, 1.0), b, w)
    assert float(exact["mono"]) == pytest.approx(0.0, abs=1e-6) and float(off["mono"]) == pytest.approx(2.0, rel=1e-5)
    assert float(off["nll"]) == pytest.approx(2.0, rel=1e-5)  # 0.5·(2/1)² + log 1
    assert float(off["total"]) == pytest.approx(2.0 + 0.5 * 2.0, rel=1e-5)
    wide = mono_losses(Oracle(b, 2.0, 2.0), b, w)  # σ = |error| is the better σ for an error of 2
    assert float(wide["nll"]) < float(off["nll"])
    assert float(exact["shape"]) == pytest.approx(0.0, abs=1e-5) and float(exact["scale"]) == pytest.approx(0.0, abs=1e-5)
    twice = mono_losses(Oracle(b, 0.0, 1.0, scale=2.0), b, w, shape_weight=2.0, scale_weight=1.0)
    assert float(twice["scale"]) == pytest.approx(np.log(2.0), rel=1e-5)  # |log 2s − log s|
    assert float(twice["total"]) == pytest.approx(np.log(2.0) + 0.5 * float(twice["nll"]), rel=1e-5)
    flat = Oracle(b, 0.0, 1.0)
    flat.r = torch.zeros_like(flat.r)  # a flat relief: the shape term is the truth's own mean |t̃| = 1
    assert float(mono_losses(flat, b, w)["shape"]) == pytest.approx(1.0, abs=0.02)


def test_mono_stage_trains_the_monocular_branch_alone(tiles, tmp_path):
    base = train(TrainConfig.from_dict({"data": [str(tiles)], "out_dir": str(tmp_path / "base"), "steps": 2,
                                        "batch_size": 1, "threads": 1, "checkpoint_every": 2,
                                        "sampler": {"ref_crop_px": 32, "src_crop_px": 48}, "model": TINY_MODEL}))
    with pytest.raises(BadInput, match="another model configuration"):  # a monocular branch of another size
        train(config(tiles, tmp_path / "x", init=base["model"]))
    with pytest.raises(BadInput, match="not parts of the model"):
        train(config(tiles, tmp_path / "y", init=base["model"], init_fresh=["monocular"]))
    with pytest.raises(BadInput, match="needs an init model"):
        config(tiles, tmp_path / "z", stage="full", init_fresh=["mono"])
    with pytest.raises(BadInput, match="freezes the rest"):
        config(tiles, tmp_path / "z")
    with pytest.raises(BadInput, match="stage must be"):
        config(tiles, tmp_path / "z", stage="relief")
    res = train(config(tiles, tmp_path / "m", init=base["model"], init_fresh=["mono"], steps=12))
    a, _ = load_model(base["model"])
    m, _ = load_model(res["model"])
    sa, sm = a.state_dict(), m.state_dict()
    for name, t in sm.items():
        if not name.startswith("mono."):
            assert torch.equal(t, sa[name]), name  # everything but the monocular branch: bit for bit
    assert res["trainable_parameters"] == sum(p.numel() for n, p in m.named_parameters() if n.startswith("mono."))
    lines = res["last"]
    assert "C_trk_m" not in lines and np.isfinite(lines["loss_mono"]) and np.isfinite(lines["loss_nll"])
    log = [__import__("json").loads(x) for x in (tmp_path / "m" / "train_log.jsonl").read_text().splitlines()]
    assert np.mean([r["loss_mono"] for r in log[-4:]]) < np.mean([r["loss_mono"] for r in log[:4]])


def test_sampler_turns_image_and_truth_together(tiles):
    t = load_tile(sorted(tiles.iterdir())[0])
    t.truth_view0 = np.tile(np.arange(80, dtype=np.float32), (80, 1))  # a ramp in columns
    t.images[0] = (1000 + 10 * np.tile(np.arange(80), (80, 1))).astype(np.uint16)  # the same ramp in the image
    s = MonoSampler([t], 48, 2, seed=6)
    turned = 0
    for _ in range(16):
        img, _, rel = s.sample()
        gi = np.sign(np.diff(img[::2, ::2].mean(0)).mean()), np.sign(np.diff(img[::2, ::2].mean(1)).mean())
        gt = np.sign(np.diff(rel.mean(0)).mean()), np.sign(np.diff(rel.mean(1)).mean())
        assert gi == gt  # the image's ramp and the truth's point the same way
        turned += gi != (1.0, 0.0)
    assert turned >= 8


def test_stage_m_config_and_its_kept_weights():
    """configs/transfer_stage_m.json builds its model, and the weights it left (kept, not shipped) are those
    it started from (stage D's) everywhere but the monocular branch, as a frozen stage must leave them."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    cfg = TrainConfig.from_file(root / "configs" / "transfer_stage_m.json")
    assert cfg.stage == "mono" and cfg.init_fresh == ["mono"] and cfg.mono_crop_px % 2 == 0
    built = ModelConfig.from_dict(cfg.model)
    m, _ = load_model(root / "checkpoints" / "transfer_stage_m" / "step_0005000.safetensors")
    assert cfg.init == "checkpoints/transfer_stage_d/step_0001000.safetensors"
    start, _ = load_model(root / cfg.init)
    assert m.cfg.to_dict() == built.to_dict() and m.cfg.mono.levels == 5
    sm, ss = m.state_dict(), start.state_dict()
    assert {n for n in sm if not n.startswith("mono.")} == {n for n in ss if not n.startswith("mono.")}
    for name, t in sm.items():
        if not name.startswith("mono."):
            assert torch.equal(t, ss[name]), name
