"""Training: data from tile folders, the six losses, δ-shift augmentation, schedule, checkpoints,
resume, JSON-lines logs with C_trk and C_inv, the CLI, and a tiny model that overfits one scene
and then needs the right RPCs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from georay.errors import BadInput
from georay.model import load_model
from georay.training.tiles import SamplerConfig, TileSampler, build_sample, find_tiles, load_tile
from georay.training.train import SEED_LOSS_WEIGHTS, TrainConfig, compute_losses, lr_factor, train

from .model_scenes import TINY_MODEL, make_tile


def config(tiles, out, **kw):
    base = {"data": [str(tiles)], "out_dir": str(out), "steps": 4, "batch_size": 2, "lr": 2e-3, "warmup_steps": 2,
            "log_every": 1, "monitor_every": 2, "checkpoint_every": 2, "threads": 1,
            "sampler": {"ref_crop_px": 32, "src_crop_px": 48}, "model": TINY_MODEL}
    base.update(kw)
    return TrainConfig.from_dict(base)


def test_config_uses_the_seed_loss_weights_and_refuses_unknown_keys(tiles, tmp_path):
    cfg = config(tiles, tmp_path)
    assert cfg.loss_weights == {"h": 1.0, "ray": 0.5, "mono": 0.2, "anc": 0.2, "nll": 0.1, "grad": 0.05}
    assert SEED_LOSS_WEIGHTS == cfg.loss_weights
    with pytest.raises(BadInput, match="unknown key"):
        TrainConfig.from_dict({"data": [], "stepz": 3})
    with pytest.raises(BadInput, match="unknown loss"):
        TrainConfig.from_dict({"loss_weights": {"h": 1, "perceptual": 1}})
    with pytest.raises(BadInput, match="sampler"):
        TrainConfig.from_dict({"sampler": {"crop": 3}})


#: settings of the shipped model that differ from its last training stage's configuration: inference-only
#: search settings set after training, each chosen on validation. None since stage F: it was trained with the
#: search it ships with (refinements of K' = 16, the coarse stage at level 2 or coarser)
AFTER_TRAINING: dict = {}


@pytest.mark.parametrize("name", ["default_cpu.json", "tiny_test.json", "embedded_default.json",
                                  "embedded_default_stage2.json", "transfer_stage_a.json", "transfer_stage_b.json",
                                  "transfer_stage_c.json", "transfer_stage_d.json", "transfer_stage_e.json",
                                  "transfer_stage_f.json", "transfer_stage_g.json", "transfer_stage_h.json"])
def test_shipped_configs_build_their_models(name, tmp_path):
    from pathlib import Path

    from georay.model import GeoRayModel, ModelConfig, save_model

    cfg = TrainConfig.from_file(Path(__file__).resolve().parents[2] / "configs" / name)
    assert cfg.loss_weights == SEED_LOSS_WEIGHTS and cfg.sampler["ref_crop_px"] % 2 == 0
    model = GeoRayModel(ModelConfig.from_dict(cfg.model))
    size = save_model(model, tmp_path / "m.safetensors").stat().st_size
    assert size <= 50e6  # the embedded default must stay ≤ 50 MB
    if name.startswith(("embedded_default", "transfer_stage")):  # the recipes of the shipped model, in order
        from georay.embedded import default_model_path
        from georay.model.checkpoint import read_checkpoint

        shipped, built = read_checkpoint(default_model_path())[0], ModelConfig.from_dict(cfg.model)
        assert shipped.weights_layout() == built.weights_layout()  # each stage goes on from the one before
        if name == "transfer_stage_f.json":  # the last stage: the shipped model is what it builds, with the
            # search settings changed after its training, each chosen on validation and named here
            expected = built.to_dict()
            for part, values in AFTER_TRAINING.items():
                expected[part] = dict(expected[part], **values)
            assert shipped.to_dict() == expected
        if name.startswith("transfer_stage"):  # with the cascade, every stage of it, 2-4 views
            assert built.cascade.enabled and cfg.sampler["refine_p"] > 0 and cfg.sampler["views"][0] == 2


def test_held_out_seeds_are_refused(tmp_path):
    make_tile(tmp_path / "held_out", seed=9001, size=48)
    with pytest.raises(BadInput, match="held out"):
        find_tiles([tmp_path])
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadInput, match="no synthetic tiles"):
        find_tiles([tmp_path / "empty"])
    with pytest.raises(BadInput, match="does not exist"):
        find_tiles([tmp_path / "missing"])


def test_delta_shift_moves_rpcs_bracket_and_truth_together(tiles):
    tile = load_tile(find_tiles([tiles])[0])
    s = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48, shift_p=1.0), 12, 2, seed=5)
    spec = s.spec()
    assert 0 < abs(spec.delta_m) <= 10.0
    d = spec.delta_m
    assert spec.ref_rpc.h_off - tile.rpcs[0].h_off == pytest.approx(d, abs=1e-12)
    assert all(r.h_off - tile.rpcs[1].h_off == pytest.approx(d, abs=1e-12) for r in spec.src_rpcs)
    w = spec.ref_window
    truth = tile.truth_view0[w.row0:w.row0 + w.height, w.col0:w.col0 + w.width]
    truth = truth.astype(np.float64).reshape(16, 2, 16, 2).mean(axis=(1, 3))
    assert np.allclose(spec.truth - truth, d, atol=1e-9, equal_nan=True)
    # the bracket (drawn without the shift, then shifted) contains the shifted truth
    assert spec.bracket.lo_m < np.nanmin(spec.truth) and np.nanmax(spec.truth) < spec.bracket.hi_m
    # the sample's relative target does not see the shift
    b = build_sample(spec, 12, 2)
    b0 = build_sample(spec, 12, 2, delta_m=-d)
    assert torch.allclose(b["target_rel_m"], b0["target_rel_m"], atol=1e-5)
    assert torch.allclose(b["grid"], b0["grid"], atol=1e-6)


def test_losses_reward_the_truth(tiles):
    from georay.model import GeoRayModel, ModelConfig

    tile = load_tile(find_tiles([tiles])[0])
    batch = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48), 12, 2, seed=1).sample()
    torch.manual_seed(0)
    out = GeoRayModel(ModelConfig.from_dict(TINY_MODEL))(batch)
    losses = compute_losses(out, batch, SEED_LOSS_WEIGHTS)
    assert set(losses) >= {"h", "ray", "mono", "anc", "nll", "grad", "total"}
    assert all(torch.isfinite(v) for v in losses.values())
    total = sum(SEED_LOSS_WEIGHTS[k] * losses[k] for k in ("h", "ray", "mono", "anc", "nll", "grad"))
    assert torch.allclose(losses["total"], total)
    # a prediction equal to the truth scores better on every height loss
    t = batch["target_rel_m"]
    perfect = dict(out)
    for key in ("height_rel_m", "h_mv_rel_m"):
        perfect[key] = t.clone()
    perfect["h_mono_m"] = t - t.flatten().median()
    perfect["datum_rel_m"] = t.flatten().median()[None]
    k = batch["offsets_m"].shape[1]
    # π equal to the truth's split between its two neighbouring hypotheses
    from georay.model.batch import ray_offsets

    u = ((t - ray_offsets(batch)[:, 0]) / batch["step_m"]).clamp(0, k - 1)
    lo = u.floor().long().clamp(max=k - 2)
    two_hot = torch.zeros(1, k, *t.shape[1:])
    two_hot.scatter_(1, lo[:, None], (1 - (u - lo))[:, None])
    two_hot.scatter_add_(1, (lo + 1)[:, None], (u - lo)[:, None])
    perfect["logits"] = torch.log(two_hot + 1e-9)
    good = compute_losses(perfect, batch, SEED_LOSS_WEIGHTS)
    for key in ("h", "ray", "mono", "anc", "grad"):
        assert good[key] < losses[key], key
    assert good["h"] == 0 and good["grad"] == 0 and good["mae_m"] == 0


def test_multi_view_stream_is_supervised_in_the_rpc_frame(tiles):
    from georay.model import GeoRayModel, ModelConfig

    tile = load_tile(find_tiles([tiles])[0])
    batch = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48), 12, 2, seed=2).sample()
    torch.manual_seed(0)
    out = GeoRayModel(ModelConfig.from_dict(TINY_MODEL))(batch)
    t = batch["target_rel_m"]
    costs = []
    for offset in (0.0, 3.0):
        b = dict(batch, datum_offset_m=torch.tensor([offset]))
        o = dict(out, h_mv_rel_m=t + 3.0, height_rel_m=t.clone())
        costs.append(compute_losses(o, b, SEED_LOSS_WEIGHTS))
    assert costs[1]["h"] == 0 and costs[0]["h"] > 0  # H_mv = truth + offset is right in the RPC frame


def test_schedule_warms_up_then_decays():
    f = [lr_factor(s, 10, 100, 0.05) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(f[10:], f[11:]))
    assert f[-1] == pytest.approx(0.05, abs=1e-3)


def test_training_writes_logs_checkpoints_and_identities(tiles, tmp_path):
    res = train(config(tiles, tmp_path / "run"))
    lines = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2, 3, 4]
    for name in ("h", "ray", "mono", "anc", "nll", "grad", "total"):
        assert all(np.isfinite(r[f"loss_{name}"]) for r in lines)
    monitored = [r for r in lines if "C_trk_m" in r]
    assert [r["step"] for r in monitored] == [2, 4]
    assert all(r["C_trk_m"] <= 1e-4 and r["C_inv"] <= 1e-5 and r["monitor_delta_m"] != 0 for r in monitored)
    latest = json.loads((tmp_path / "run" / "latest.json").read_text())
    assert latest["step"] == 4
    model, info = load_model(res["model"])
    assert info["steps"] == 4 and res["trainable_parameters"] == sum(p.numel() for p in model.parameters())


def test_resume_continues_exactly(tiles, tmp_path):
    straight = train(config(tiles, tmp_path / "a", steps=4))
    train(config(tiles, tmp_path / "b", steps=2))
    resumed = train(config(tiles, tmp_path / "b", steps=4), resume=True)
    a, _ = load_model(straight["model"])
    b, _ = load_model(resumed["model"])
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.allclose(pa, pb, atol=1e-6), name
    log = [json.loads(x)["step"] for x in (tmp_path / "b" / "train_log.jsonl").read_text().splitlines()]
    assert log == [1, 2, 3, 4]
    with pytest.raises(BadInput, match="no checkpoint"):
        train(config(tiles, tmp_path / "c"), resume=True)
    with pytest.raises(BadInput, match="another model configuration"):
        train(config(tiles, tmp_path / "b", steps=6, model=dict(TINY_MODEL, token_dim=8, transformer_heads=2)),
              resume=True)


def test_a_non_finite_gradient_changes_no_weight_and_many_in_a_row_stop_the_run(tiles, tmp_path, monkeypatch):
    first = train(config(tiles, tmp_path / "a", steps=2))
    real_backward = torch.Tensor.backward

    def poisoned(self, *args, **kwargs):  # a NaN gradient, as one bad batch gives
        real_backward(self, *args, **kwargs)
        next(p for p in self_params if p.grad is not None).grad.fill_(float("nan"))

    self_params = []
    monkeypatch.setattr(torch.Tensor, "backward", poisoned)
    from georay.model import GeoRayModel  # train() builds its model from this class: remember its parameters

    real_init = GeoRayModel.__init__

    def remember(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        self_params[:] = list(self.parameters())

    monkeypatch.setattr(GeoRayModel, "__init__", remember)
    skipped = train(config(tiles, tmp_path / "s", steps=3, init=first["model"]))
    a, _ = load_model(first["model"])
    s, _ = load_model(skipped["model"])
    for (name, pa), ps in zip(a.state_dict().items(), s.state_dict().values()):
        assert torch.equal(pa, ps), name  # every batch was skipped: the weights it started from
    assert skipped["last"]["skipped_batches"] == 3
    with pytest.raises(RuntimeError, match="diverged at step 8: 8 batches in a row"):
        train(config(tiles, tmp_path / "d", steps=12, init=first["model"]))


def test_init_starts_from_a_model_file_with_a_fresh_schedule(tiles, tmp_path):
    first = train(config(tiles, tmp_path / "a", steps=2))
    zero = train(config(tiles, tmp_path / "z", steps=1, lr=0.0, warmup_steps=1, init=first["model"]))
    a, _ = load_model(first["model"])
    z, _ = load_model(zero["model"])  # lr 0: the weights it started from, unchanged
    for (name, pa), pz in zip(a.state_dict().items(), z.state_dict().values()):
        assert torch.equal(pa, pz), name
    fresh = train(config(tiles, tmp_path / "f", steps=1, lr=0.0, warmup_steps=1))
    f, _ = load_model(fresh["model"])
    assert not all(torch.equal(pa, pf) for pa, pf in zip(a.state_dict().values(), f.state_dict().values()))
    with pytest.raises(BadInput, match="another model configuration"):
        train(config(tiles, tmp_path / "x", steps=1, init=first["model"], model=dict(TINY_MODEL, token_dim=8)))


def test_cli_train(tiles, tmp_path, capsys):
    from georay.cli import main

    cfg_path = tmp_path / "c.json"
    cfg_path.write_text(json.dumps({"data": [str(tiles)], "steps": 2, "batch_size": 1, "log_every": 1,
                                    "monitor_every": 2, "checkpoint_every": 2, "threads": 1,
                                    "sampler": {"ref_crop_px": 32, "src_crop_px": 48}, "model": TINY_MODEL}))
    code = main(["train", "--config", str(cfg_path), "--out", str(tmp_path / "cli"), "--progress", "json"])
    events = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert code == 0 and events[-1]["event"] == "result"
    assert (tmp_path / "cli" / "model.safetensors").is_file()
    code = main(["train", "--config", str(tmp_path / "nope.json"), "--progress", "json"])
    events = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert code == 2 and events[-1]["kind"] == "BadInput"


@pytest.mark.slow
def test_overfit_model_needs_the_right_rpcs(tiles, tmp_path):
    """Seed Sec. V-E counterfactuals on a model that has learnt two tiny scenes: wrong RPC pairing
    and an offset view degrade its error; permuting views with their RPCs does not."""
    res = train(config(tiles, tmp_path / "fit", steps=150, lr=3e-3, warmup_steps=10, log_every=20,
                       monitor_every=150, checkpoint_every=150, batch_size=2))
    model, _ = load_model(res["model"])
    sampler = TileSampler([load_tile(p) for p in find_tiles([tiles])], SamplerConfig(ref_crop_px=32, src_crop_px=48, shift_p=0.0), 12, 2, seed=99)
    from georay.camera.rpc import ImageBias

    errs = {f"{c}/{f}": [] for c in ("right", "permuted", "swapped", "offset") for f in ("learned", "mv-only")}
    for _ in range(8):
        spec = sampler.spec()
        r0, (r1, r2) = spec.ref_rpc, spec.src_rpcs
        w1, w2 = spec.src_windows
        i1, i2 = spec.src_images
        cases = {"right": ([r1, r2], [i1, i2], [w1, w2]), "permuted": ([r2, r1], [i2, i1], [w2, w1]),
                 "swapped": ([r2, r1], [i1, i2], [w1, w2]),
                 "offset": ([r1.with_bias(ImageBias(2.5, -2.5)), r2], [i1, i2], [w1, w2])}
        for name, (rpcs, imgs, wins) in cases.items():
            for fusion in ("learned", "mv-only"):
                out = model.infer(spec.ref_image, imgs, r0, rpcs, spec.ref_window, wins, spec.bracket, fusion=fusion)
                ok = np.isfinite(spec.truth)
                errs[f"{name}/{fusion}"].append(np.abs(out["height_m"] - spec.truth)[ok].mean())
    mae = {k: float(np.mean(v)) for k, v in errs.items()}
    print(json.dumps(mae))
    for f in ("learned", "mv-only"):
        assert mae[f"right/{f}"] < 1.0, mae
        assert abs(mae[f"permuted/{f}"] - mae[f"right/{f}"]) < 1e-3, mae
        assert mae[f"offset/{f}"] > 1.2 * mae[f"right/{f}"], mae
    # the multi-view stream is where geometry acts; the overfit monocular branch softens the fused error
    assert mae["swapped/mv-only"] > 1.5 * mae["right/mv-only"], mae
    assert mae["swapped/learned"] > 1.1 * mae["right/learned"], mae


def test_training_on_a_synth_tile(tmp_path):
    """The real generator's folder format: RPC-frame bracket from scene.json's datum offset."""
    scene_mod = pytest.importorskip("georay.synth.scene")
    scene = scene_mod.make_scene("L1", 7, size_px=96, n_views=3, out_dir=tmp_path / "L1_7")
    tile = load_tile(tmp_path / "L1_7")
    assert tile.datum_offset_m == pytest.approx(scene["datum_offset_m"]["total"])
    s = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=64, shift_p=0.0, bracket_jitter=0.0,
                                          bracket_margin_m=(2.0, 2.0), bracket_widen=(1.0, 1.0)), 12, 2, seed=3)
    spec = s.spec()
    w = spec.ref_window
    truth = tile.truth_view0[w.row0:w.row0 + w.height, w.col0:w.col0 + w.width]
    lo, hi = np.nanpercentile(truth, [2, 98])
    assert spec.bracket.centre_m == pytest.approx(0.5 * (lo + hi) + tile.datum_offset_m)
    assert float(build_sample(spec, 12, 2)["datum_offset_m"]) == pytest.approx(tile.datum_offset_m, abs=1e-6)
    res = train(config(tmp_path / "L1_7", tmp_path / "run", steps=2, sampler={"ref_crop_px": 32, "src_crop_px": 64}))
    lines = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert res["steps"] == 2 and lines[-1]["C_trk_m"] <= 1e-4


def test_training_with_refinements_of_their_own_k(tiles, tmp_path):
    """A model whose refinements search K' < K hypotheses trains on refinement batches of K' per ray,
    with C_trk and C_inv monitored on them (every batch a refinement here; the mix of stages is the
    sampler's test in test_cascade.py)."""
    model = dict(TINY_MODEL, cascade={"enabled": True, "refine_hypotheses": 6})
    res = train(config(tiles, tmp_path / "run", model=model,
                       sampler={"ref_crop_px": 32, "src_crop_px": 48, "refine_p": 1.0,
                                "refine_levels": [1, 2]}))
    lines = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2, 3, 4] and all(np.isfinite(r["loss_total"]) for r in lines)
    monitored = [r for r in lines if "C_trk_m" in r]
    assert [r["step"] for r in monitored] == [2, 4]
    assert all(r["C_trk_m"] <= 1e-4 and r["C_inv"] <= 1e-5 for r in monitored)
    trained, _ = load_model(res["model"])
    assert trained.cfg.cascade.refine_hypotheses == 6
