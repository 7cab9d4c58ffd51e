"""The GeoRay network: ray geometry, structural equivariance, view counterfactuals, checkpoints,
pluggable backbones. Every model here is tiny and randomly initialised (the properties tested
are structural: they hold for any weights)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from georay.camera.lattice import TOL_PX
from georay.camera.rpc import ImageBias, disparity_rate
from georay.camera.windows import source_window
from georay.errors import BadInput
from georay.model import Bracket, GeoRayModel, ModelConfig, Window, compute_ray_geometry, load_model, save_model
from georay.model.backbones import LoRALinear, TinyViT
from georay.model.checkpoint import resolve_device

from .model_scenes import TINY_MODEL, rendered_views

SIZE = 64
REF_WIN = (16, 16, 32, 32)
SRC_SIZE = (48, 48)
K = 12

TINY = TINY_MODEL


@pytest.fixture(scope="module")
def scene():
    """Three cameras, their rendered 64-px images, truth of view 0, a bracket and windows."""
    rpcs, images, truth0 = rendered_views(SIZE, seed=3)
    truth = truth0[16:48, 16:48]
    bracket = Bracket(float(truth.min()) - 6.0, float(truth.max()) + 6.0)
    wins = [Window(*source_window(rpcs[0], r, REF_WIN, (bracket.lo_m, bracket.hi_m), size=SRC_SIZE))
            for r in rpcs[1:]]
    return {"rpcs": rpcs, "images": images, "bracket": bracket, "src_windows": wins, "truth": truth}


def crops(scene, order=(1, 2)):
    from georay.model.rays import Window
    from georay.training.tiles import crop

    ref = crop(scene["images"][0], Window.of(REF_WIN))
    src = [crop(scene["images"][i], scene["src_windows"][i - 1]) for i in order]
    return ref, src


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return GeoRayModel(ModelConfig.from_dict(TINY)).eval()


def run(model, scene, rpcs=None, order=(1, 2), bracket=None, **kw):
    rpcs = rpcs or scene["rpcs"]
    ref, src = crops(scene, order)
    return model.infer(ref, src, rpcs[0], [rpcs[i] for i in order], REF_WIN,
                       [scene["src_windows"][i - 1] for i in order], bracket or scene["bracket"], **kw)


# ------------------------------------------------------------------------------ geometry
def test_ray_grid_is_the_rpc_projection_of_the_reference_ray(scene):
    ref, s1, s2 = scene["rpcs"]
    win = scene["src_windows"][0]
    geo = compute_ray_geometry(ref, [s1, s2], REF_WIN, scene["src_windows"], scene["bracket"], K, 2)
    assert geo.grid.shape == (2, K, 16, 16, 2) and geo.rho_px_per_m.shape == (2, 16, 16)
    i, j, k = 5, 9, 7
    h = scene["bracket"].hypotheses_m(K)[k]
    col, row = geo.ref_cols[i, j], geo.ref_rows[i, j]
    assert (col, row) == (16 + 2 * j + 1.0, 16 + 2 * i + 1.0)
    lon, lat = ref.localize(col, row, h)
    qc, qr = s1.project(lon, lat, h)
    x, y = geo.grid[0, k, i, j]
    # the rays reach the ground through the window's lattice (georay.camera.lattice), exact to TOL_PX
    assert abs((x + 1) / 2 * win.width + win.col0 - qc) < TOL_PX
    assert abs((y + 1) / 2 * win.height + win.row0 - qr) < TOL_PX
    # ρ (Eq. disprate) is the speed of the track along the hypotheses
    hc = scene["bracket"].centre_m
    rho, _ = disparity_rate(ref, s1, col, row, hc)
    assert geo.rho_px_per_m[0, i, j] == pytest.approx(float(rho), rel=1e-12)
    g = geo.grid[0, :, i, j] * np.array([win.width, win.height]) / 2
    track = np.linalg.norm(np.diff(g, axis=0), axis=1) / geo.step_m
    assert np.allclose(track, rho, rtol=0.02)
    assert 0.4 < geo.gsd_m[0] < 0.6  # Pleiades: 0.5 m
    assert 3.0 < geo.angle_deg[0] < 40.0 and 3.0 < geo.angle_deg[1] < 40.0
    assert geo.grid_valid.all()


def test_ray_geometry_is_invariant_to_a_vertical_shift(scene):
    ref, s1, s2 = scene["rpcs"]
    a = compute_ray_geometry(ref, [s1, s2], REF_WIN, scene["src_windows"], scene["bracket"], K, 2)
    d = 6.25
    b = compute_ray_geometry(ref.shifted_height(d), [s1.shifted_height(d), s2.shifted_height(d)], REF_WIN,
                             scene["src_windows"], scene["bracket"].shifted(d), K, 2)
    assert b.h_centre_m - a.h_centre_m == pytest.approx(d, abs=1e-12)
    for f in ("grid", "rho_px_per_m", "angle_deg", "gsd_m", "offsets_m"):
        assert np.max(np.abs(getattr(a, f) - getattr(b, f))) < 1e-9, f
    # without moving the RPCs, a moved bracket does move the rays: the test above can fail
    c = compute_ray_geometry(ref, [s1, s2], REF_WIN, scene["src_windows"], scene["bracket"].shifted(d), K, 2)
    assert np.max(np.abs(a.grid - c.grid)) > 1e-3


# ------------------------------------------------------------------------------ equivariance
def test_output_moves_with_the_vertical_origin(model, scene):
    """Seed Sec. III-D: RPC height offsets and bracket shifted by δ move the DSM by δ."""
    base = run(model, scene)
    deltas = np.array([-7.0, -4.3, -1.0, 0.5, 2.2, 5.9, 7.0])
    shifted = []
    for d in deltas:
        rpcs = [r.shifted_height(d) for r in scene["rpcs"]]
        out = run(model, scene, rpcs=rpcs, bracket=scene["bracket"].shifted(d))
        assert np.array_equal(out["h_mono_m"], base["h_mono_m"])  # the monocular relief is unchanged
        shifted.append(out["height_m"] - base["height_m"])
    dh = np.stack(shifted)  # [n, Ho, Wo]
    x = np.repeat(deltas, dh[0].size)
    slope = np.polyfit(x, dh.reshape(-1), 1)[0]
    err = np.abs(dh - deltas[:, None, None])
    assert abs(slope - 1.0) <= 1e-3
    assert np.percentile(err, 95) <= 0.01
    c_trk = err.mean()
    assert c_trk <= 1e-4
    # the test can fail: moving the bracket alone is not a vertical-origin shift
    moved = run(model, scene, bracket=scene["bracket"].shifted(5.0))
    assert np.abs(moved["height_m"] - base["height_m"] - 5.0).mean() > 0.05


@pytest.mark.parametrize("fusion,datum", [("mv-only", "full"), ("mono-only", "anchor-only"), ("fixed:0.3", "none")])
def test_equivariance_holds_in_every_ablation_mode(model, scene, fusion, datum):
    d = -3.7
    a = run(model, scene, fusion=fusion, datum=datum)
    b = run(model, scene, rpcs=[r.shifted_height(d) for r in scene["rpcs"]], bracket=scene["bracket"].shifted(d),
            fusion=fusion, datum=datum)
    assert np.abs(b["height_m"] - a["height_m"] - d).max() <= 1e-4


def test_shift_invariant_summaries_do_not_move(model, scene):
    """C_inv: geometry tokens and the pooled ray summary z_inv are unchanged by the shift."""
    from georay.model.network import make_batch

    ref, src = crops(scene)
    outs = []
    for d in (0.0, 4.4):
        r = [rpc.shifted_height(d) for rpc in scene["rpcs"]]
        geo = compute_ray_geometry(r[0], r[1:], REF_WIN, scene["src_windows"], scene["bracket"].shifted(d), K, 2)
        with torch.no_grad():
            outs.append(model(make_batch(ref, src, geo)))
    a, b = outs
    for key in ("geometry_token", "z_inv", "logits", "h_mono_m", "height_rel_m"):
        assert (a[key] - b[key]).abs().max() <= 1e-5, key


# ------------------------------------------------------------------------------ counterfactuals
def test_permuting_sources_with_their_rpcs_leaves_the_output_unchanged(model, scene):
    a = run(model, scene, order=(1, 2))
    b = run(model, scene, order=(2, 1))
    assert np.abs(a["height_m"] - b["height_m"]).max() < 1e-4
    assert np.abs(a["sigma_m"] - b["sigma_m"]).max() < 1e-4


def _spread_change(a, b):
    return float(np.abs(a["height_m"] - b["height_m"]).mean())


def test_wrong_rpcs_or_an_offset_view_change_the_output(model, scene):
    a = run(model, scene)
    r0, r1, r2 = scene["rpcs"]
    # images of views 1 and 2 paired with each other's RPCs (and windows stay with the images)
    swapped = run(model, scene, rpcs=[r0, r2, r1])
    # one view's RPC offset by 3 px across its parallax direction
    offset = run(model, scene, rpcs=[r0, r1.with_bias(ImageBias(3.0, 0.0)), r2])
    permuted = run(model, scene, order=(2, 1))
    noise = _spread_change(a, permuted)
    assert _spread_change(a, swapped) > 100 * max(noise, 1e-6)
    assert _spread_change(a, offset) > 100 * max(noise, 1e-6)


def test_source_crops_of_different_sizes_are_padded_and_masked(model, scene):
    """A crop cut short at an image border: zero padding, and its rays there see nothing."""
    from georay.model.rays import Window

    ref, (s1, s2) = crops(scene)
    w1, w2 = scene["src_windows"]
    short = Window(w2.col0, w2.row0, w2.width - 16, w2.height)
    r = scene["rpcs"]
    full = model.infer(ref, [s1, s2], r[0], r[1:], REF_WIN, [w1, w2], scene["bracket"])
    cut = model.infer(ref, [s1, s2[:, :-16]], r[0], r[1:], REF_WIN, [w1, short], scene["bracket"])
    assert cut["height_m"].shape == full["height_m"].shape and np.isfinite(cut["height_m"]).all()
    assert np.abs(cut["height_m"] - full["height_m"]).max() > 1e-4  # the lost columns count
    with pytest.raises(ValueError, match="source crop of shape"):
        model.infer(ref, [s1, s2[:, :-16]], r[0], r[1:], REF_WIN, [w1, w2], scene["bracket"])


# ------------------------------------------------------------------------------ heads and modes
def test_forward_outputs_and_fusion_modes(model, scene):
    from georay.model.network import make_batch

    ref, src = crops(scene)
    r = scene["rpcs"]
    geo = compute_ray_geometry(r[0], r[1:], REF_WIN, scene["src_windows"], scene["bracket"], K, 2)
    batch = make_batch(ref, src, geo)
    with torch.no_grad():
        out = model(batch)
        assert out["height_m"].dtype == torch.float64 and out["height_m"].shape == (1, 16, 16)
        assert out["pi"].shape == (1, K, 16, 16)
        assert torch.allclose(out["pi"].sum(1), torch.ones(1, 16, 16))
        # soft-argmin (Eq. dist readout) is Σ π_k h_k relative to the bracket centre
        assert torch.allclose(out["h_soft_rel_m"], (out["pi"] * batch["offsets_m"][:, :, None, None]).sum(1))
        w = out["fusion_weight"]
        assert ((w > 0) & (w < 1)).all()
        assert (out["sigma_m"] <= torch.minimum(out["sigma_mv_m"], out["sigma_mono_m"]) + 1e-6).all()
        assert float(out["h_mono_m"].flatten().median()) == 0.0  # centred monocular relief
        mv = model(batch, fusion="mv-only")
        assert (mv["fusion_weight"] == 1).all() and torch.equal(mv["sigma_m"], mv["sigma_mv_m"])
        centred = mv["h_mv_rel_m"] - mv["h_mv_rel_m"].flatten().median()
        assert torch.allclose(mv["height_rel_m"], mv["datum_rel_m"] + centred, atol=1e-5)
        mono = model(batch, fusion="mono-only")
        assert (mono["fusion_weight"] == 0).all()
        assert torch.allclose(mono["height_rel_m"], mono["datum_rel_m"] + mono["h_mono_m"], atol=1e-5)
        fixed = model(batch, fusion="fixed:0.3")
        assert torch.allclose(fixed["fusion_weight"], torch.full_like(w, 0.3))
        anchor = model(batch, datum="anchor-only")
        assert torch.allclose(anchor["datum_rel_m"], anchor["anchor_m"])  # med(H_mono) = 0
        none = model(batch, datum="none")
        assert float(none["datum_rel_m"]) == 0.0
    with pytest.raises(BadInput, match="fusion mode"):
        model(batch, fusion="fixed:1.5")


def test_ray_transformer_in_batches_of_rays_gives_the_same_numbers(model):
    rt = model.ray_transformer
    tokens = torch.randn(1, K, 16, 23, 29)  # 667 rays: not a multiple of the inference batch
    with torch.no_grad():
        chunked = rt(tokens)
    with torch.enable_grad():
        whole = rt(tokens)
    for a, b in zip(chunked, whole):
        assert torch.allclose(a, b.detach(), atol=1e-5)


def test_config_is_validated():
    with pytest.raises(BadInput, match="unknown key"):
        ModelConfig.from_dict({"num_hypotheses": 8, "colour": "red"})
    with pytest.raises(BadInput, match="power of two"):
        ModelConfig.from_dict({"backbone": {"stride": 3}})
    with pytest.raises(BadInput, match="datum mode"):
        ModelConfig.from_dict({"datum": "sometimes"})


def test_device_choice():
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu").type == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(BadInput, match="CUDA"):
            resolve_device("cuda")


# ------------------------------------------------------------------------------ checkpoints
def test_checkpoint_rebuilds_its_own_model(model, scene, tmp_path):
    path = save_model(model, tmp_path / "m.safetensors", {"note": "test"})
    loaded, info = load_model(path)
    assert info == {"note": "test"}
    assert loaded.cfg.to_dict() == model.cfg.to_dict()
    a, b = run(model, scene), run(loaded, scene)
    assert np.array_equal(a["height_m"], b["height_m"])


def test_sigma_calibration_of_a_model_file_is_applied_to_its_own_modes_only(model, scene, tmp_path):
    from georay.reconstruct.estimators import NetworkEstimator

    cal = {"scale": 1.7, "datum_m": 0.8}
    path = save_model(model, tmp_path / "cal.safetensors", {"sigma_calibration": cal})
    ref, src = crops(scene)
    rpcs = scene["rpcs"]
    args = (ref, src, rpcs[0], rpcs[1:], REF_WIN, scene["src_windows"], scene["bracket"])
    raw = run(model, scene)["sigma_m"].astype(np.float64)
    h, sigma = NetworkEstimator(str(path), "cpu")(*args)
    assert np.allclose(sigma, np.hypot(1.7 * raw, 0.8), rtol=1e-6)
    assert np.allclose(NetworkEstimator(str(path), "cpu", calibrate=False)(*args)[1], raw, rtol=1e-6)
    assert np.allclose(NetworkEstimator(str(path), "cpu", fusion="mv-only")(*args)[1],
                       run(model, scene, fusion="mv-only")["sigma_m"], rtol=1e-6)  # ablations: raw σ
    # with a pointing term: the floor grows with the window's height per pixel of disparity
    from georay.model.cascade import height_per_disparity_px

    with_pointing = save_model(model, tmp_path / "cal_c.safetensors",
                               {"sigma_calibration": dict(cal, pointing_px=0.6)})
    b = scene["bracket"]
    m = height_per_disparity_px(rpcs[0], rpcs[1:], Window.of(REF_WIN), 0.5 * (b.lo_m + b.hi_m))
    assert 0.05 < m < 20.0
    _, sigma_c = NetworkEstimator(str(with_pointing), "cpu")(*args)
    assert np.allclose(sigma_c, np.sqrt((1.7 * raw) ** 2 + 0.8 ** 2 + (0.6 * m) ** 2), rtol=1e-6)


def test_corrupted_or_foreign_checkpoints_are_refused(model, tmp_path):
    from safetensors.torch import save_file

    path = save_model(model, tmp_path / "m.safetensors")
    data = path.read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(BadInput, match="corrupted or truncated"):
        load_model(tmp_path / "cut.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(BadInput, match="not a readable"):
        load_model(tmp_path / "junk.safetensors")
    save_file({"w": torch.zeros(3)}, str(tmp_path / "foreign.safetensors"))
    with pytest.raises(BadInput, match="not a GeoRay model"):
        load_model(tmp_path / "foreign.safetensors")
    # weights of one architecture under the configuration of another
    other = dataclasses.replace(model.cfg, token_dim=32)
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = dict(f.metadata())
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    meta["config"] = json.dumps(other.to_dict())
    save_file(tensors, str(tmp_path / "wrong.safetensors"), metadata=meta)
    with pytest.raises(BadInput, match="do not fit the architecture"):
        load_model(tmp_path / "wrong.safetensors")
    with pytest.raises(BadInput, match="not found"):
        load_model(tmp_path / "missing.safetensors")


# ------------------------------------------------------------------------------ pluggable backbones
def test_frozen_vit_with_lora_from_a_local_file(scene, tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(1)
    vit = TinyViT(dim=32, depth=2, heads=2, patch=8)
    weights = tmp_path / "tiny_vit.safetensors"
    save_file({k: v.contiguous() for k, v in vit.state_dict().items()}, str(weights))
    cfg = dict(TINY, backbone={"kind": "vit", "vit_source": "georay:tiny", "vit_weights": str(weights),
                               "vit_dim": 32, "vit_depth": 2, "vit_heads": 2, "vit_patch": 8,
                               "channels": 16, "stride": 2, "lora_rank": 4, "lora_alpha": 8.0})
    m = GeoRayModel(ModelConfig.from_dict(cfg))
    loras = [mod for mod in m.backbone.vit.modules() if isinstance(mod, LoRALinear)]
    assert len(loras) == 2 * 2 + 2  # attention qkv + proj in both blocks, MLP fc1 + fc2 in the upper one
    frozen = [n for n, p in m.named_parameters() if not p.requires_grad]
    assert frozen and all(n.startswith("backbone.vit.") and "lora_" not in n for n in frozen)
    # the frozen weights are the file's, and a fresh adapter leaves the pretrained output unchanged
    x = torch.randn(1, 3, 32, 32)
    assert torch.allclose(m.backbone.vit.forward_features(x), vit.forward_features(x), atol=1e-6)
    out = run(m.eval(), scene)
    assert out["height_m"].shape == (16, 16) and np.isfinite(out["height_m"]).all()
    # equivariance is structural: it holds with this backbone too
    d = 5.5
    moved = run(m, scene, rpcs=[r.shifted_height(d) for r in scene["rpcs"]], bracket=scene["bracket"].shifted(d))
    assert np.abs(moved["height_m"] - out["height_m"] - d).max() <= 1e-4
    # the checkpoint keeps adapters and heads, not the pretrained weights (those stay in their file)
    path = save_model(m, tmp_path / "vit_model.safetensors")
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        keys = list(f.keys())
    assert any("lora_a" in k for k in keys) and not any(k.endswith("base.weight") for k in keys)
    loaded, _ = load_model(path)
    assert np.allclose(run(loaded, scene)["height_m"], out["height_m"], atol=1e-6)
    # weights of another ViT are refused
    save_file({k: v.contiguous() for k, v in TinyViT(dim=16, depth=2, heads=2).state_dict().items()},
              str(tmp_path / "other.safetensors"))
    cfg["backbone"] = dict(cfg["backbone"], vit_weights=str(tmp_path / "other.safetensors"))
    with pytest.raises(BadInput, match="do not fit"):
        GeoRayModel(ModelConfig.from_dict(cfg))


def test_optional_pretrained_packages_fail_clearly(tmp_path):
    import importlib.util

    weights = tmp_path / "w.safetensors"
    weights.write_bytes(b"")
    if importlib.util.find_spec("timm") is None:
        cfg = dict(TINY, backbone={"kind": "vit", "vit_source": "timm:vit_small_patch14_dinov2",
                                   "vit_weights": str(weights), "channels": 16})
        with pytest.raises(BadInput, match="pip install timm"):
            GeoRayModel(ModelConfig.from_dict(cfg))
    if importlib.util.find_spec("transformers") is None:
        cfg = dict(TINY, mono={"kind": "depth_anything", "weights": str(tmp_path)})
        with pytest.raises(BadInput, match="pip install transformers"):
            GeoRayModel(ModelConfig.from_dict(cfg))
    cfg = dict(TINY, backbone={"kind": "vit", "vit_source": "georay:tiny", "vit_weights": str(tmp_path / "no.pt"),
                               "channels": 16})
    with pytest.raises(BadInput, match="never downloads"):
        GeoRayModel(ModelConfig.from_dict(cfg))
