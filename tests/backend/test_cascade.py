"""The coarse-to-fine height search in image units: levels from the disparity rate, per-ray
hypotheses, exact equivariance and view-permutation invariance through every stage, the same
search in the plane-sweep baseline, and training samples of every stage."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from georay.camera.windows import source_window
from georay.model import GeoRayModel, ModelConfig
from georay.model.batch import make_batch, per_ray
from georay.model.cascade import (
    coarse_level,
    max_disparity_rate,
    refinement_step,
    stage_levels,
    unreached_variance_m2,
)
from georay.model.config import CascadeConfig
from georay.model.rays import Bracket, Window, compute_ray_geometry
from georay.training.tiles import crop

from .model_scenes import TINY_MODEL, rendered_views

SIZE = 128
REF_WIN = (32, 32, 64, 64)
K = 12
TINY = TINY_MODEL


@pytest.fixture(scope="module")
def scene():
    rpcs, images, truth0 = rendered_views(SIZE, seed=5)
    truth = truth0[32:96, 32:96]
    return {"rpcs": rpcs, "images": images, "truth": truth}


def windows(scene, bracket, order=(1, 2), rpcs=None):
    rpcs = rpcs or scene["rpcs"]
    boxes = [source_window(rpcs[0], rpcs[i], REF_WIN, (bracket.lo_m, bracket.hi_m)) for i in order]
    size = (max(b[2] for b in boxes), max(b[3] for b in boxes))
    return [Window(*source_window(rpcs[0], rpcs[i], REF_WIN, (bracket.lo_m, bracket.hi_m), size=size))
            for i in order]


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    cfg = ModelConfig.from_dict({**TINY, "cascade": {"enabled": True}})
    return GeoRayModel(cfg).eval()


def infer(model, scene, bracket, rpcs=None, order=(1, 2)):
    rpcs = rpcs or scene["rpcs"]
    wins = windows(scene, bracket, order, rpcs)
    ref = crop(scene["images"][0], Window.of(REF_WIN))
    src = [crop(scene["images"][i], w) for i, w in zip(order, wins)]
    return model.infer(ref, src, rpcs[0], [rpcs[i] for i in order], REF_WIN, wins, bracket)


# ------------------------------------------------------------------------------ levels
def test_the_coarse_level_keeps_hypotheses_within_the_spacing_and_refinements_reach_full_resolution():
    cfg = CascadeConfig(enabled=True)
    # L3-like: 2.8 px/m over a 100 m bracket with K = 32 is 8.75 px between hypotheses
    f = coarse_level(2.8, 100.0, 32, 512, cfg, 2)
    assert f == 8 and 2.8 * 100.0 / 32 / f <= cfg.coarse_spacing_px
    assert stage_levels(f) == [8, 4, 2, 1]
    # a 160-px window keeps 32 px a side at its coarsest level: f = 4, 2.2 px apart
    assert coarse_level(2.8, 100.0, 32, 160, cfg, 2) == 4
    # a narrow L1-like bracket needs no reduction, and still gets a refinement at full resolution
    assert coarse_level(1.15, 30.0, 32, 160, cfg, 2) == 1 and stage_levels(1) == [1, 1]
    # the window caps the level: a 64-px window keeps 32 px a side
    assert coarse_level(2.8, 1000.0, 32, 64, cfg, 2) == 2
    # a floor on the coarse level: the narrow bracket's coarse stage on images reduced twice,
    # a wide bracket's level as before, and the window's cap above the floor
    floor = CascadeConfig(enabled=True, min_coarse_level=2)
    assert coarse_level(1.15, 30.0, 32, 160, floor, 2) == 2 and stage_levels(2) == [2, 1]
    assert coarse_level(2.8, 100.0, 32, 512, floor, 2) == 8
    assert coarse_level(1.15, 30.0, 32, 32, floor, 2) == 1
    # a refinement's step: 1 px at its level, never coarser than half the previous step
    assert refinement_step(2, 2.0, 10.0, cfg) == pytest.approx(1.0)
    assert refinement_step(1, 2.0, 0.4, cfg) == pytest.approx(0.2)


def test_per_ray_hypotheses_trace_each_rays_own_heights(scene):
    rpcs = scene["rpcs"]
    bracket = Bracket(2250.0, 2350.0)
    wins = windows(scene, bracket)
    rng = np.random.default_rng(0)
    centre = rng.uniform(-20, 20, (32, 32))
    geo = compute_ray_geometry(rpcs[0], rpcs[1:], REF_WIN, wins, bracket, K, 2, ray_centre_m=centre, ray_step_m=0.7)
    assert geo.offsets_m.shape == (K, 32, 32) and geo.centre_m.shape == (32, 32)
    assert np.allclose(geo.offsets_m.mean(axis=0), centre)
    assert np.allclose(np.diff(geo.offsets_m, axis=0), 0.7)
    # one ray, one hypothesis, by hand: localise at its own height, project into source 1
    i, j, k = 5, 17, 9
    h = bracket.centre_m + geo.offsets_m[k, i, j]
    lon, lat = rpcs[0].localize(geo.ref_cols[i, j], geo.ref_rows[i, j], h)
    qc, qr = rpcs[1].project(lon, lat, h)
    w = wins[0]
    expect = [2 * (qc - w.col0) / w.width - 1, 2 * (qr - w.row0) / w.height - 1]
    assert np.allclose(geo.grid[0, k, i, j], expect, atol=1e-9)


def one_pass_batch(scene, bracket):
    """The batch of one pass over REF_WIN with the bracket's hypotheses."""
    wins = windows(scene, bracket)
    rpcs = scene["rpcs"]
    geo = compute_ray_geometry(rpcs[0], rpcs[1:], REF_WIN, wins, bracket, K, 2)
    ref = crop(scene["images"][0], Window.of(REF_WIN))
    src = [crop(scene["images"][i], w) for i, w in zip((1, 2), wins)]
    return make_batch(ref, src, geo)


def test_the_per_ray_form_of_a_batch_gives_the_same_outputs(model, scene):
    batch = one_pass_batch(scene, Bracket(2250.0, 2350.0))
    a, b = model(batch), model(per_ray(batch))
    for key in ("height_m", "sigma_m", "h_mv_rel_m", "z_inv", "geometry_token"):
        assert torch.equal(a[key], b[key]), key


def test_a_floor_on_the_coarse_level_must_be_a_power_of_two():
    from georay.errors import BadInput

    for bad in (0, 3, 2.0):
        with pytest.raises(BadInput, match="min_coarse_level"):
            ModelConfig.from_dict({**TINY, "cascade": {"enabled": True, "min_coarse_level": bad}})


def test_the_image_cache_gives_the_numbers_of_a_fresh_pass(model, scene):
    batch = one_pass_batch(scene, Bracket(2250.0, 2350.0))
    cache: dict = {}
    with torch.no_grad():
        fresh = model(batch)
        first, again = model(batch, image_cache=cache), model(batch, image_cache=cache)
    assert set(cache) == {"ref_feat", "src_feat", "mono"}
    for key in ("height_m", "sigma_m", "h_mono_m", "sigma_mono_m", "z_inv"):
        assert torch.equal(fresh[key], first[key]) and torch.equal(fresh[key], again[key]), key
    # what the cache holds is what the pass used: a different cached relief changes the result
    h, s_mono, r_std, scale = cache["mono"]
    cache["mono"] = (h + 1.0, s_mono, r_std, scale)
    with torch.no_grad():
        other = model(batch, image_cache=cache)
    assert not torch.equal(other["h_mono_m"], fresh["h_mono_m"])


def test_a_floored_coarse_level_keeps_the_cascade_exact(model, scene):
    floored = GeoRayModel(dataclasses.replace(
        model.cfg, cascade=dataclasses.replace(model.cfg.cascade, min_coarse_level=2))).eval()
    floored.load_state_dict(model.state_dict())
    bracket = Bracket(2295.0, 2305.0)  # narrow: level 1 alone would do
    a, b = infer(model, scene, bracket), infer(floored, scene, bracket)
    assert [s["level"] for s in a["stages"]] == [1, 1] and [s["level"] for s in b["stages"]] == [2, 1]
    assert a["height_m"].shape == b["height_m"].shape
    delta = -4.1
    c = infer(floored, scene, bracket.shifted(delta), rpcs=[r.shifted_height(delta) for r in scene["rpcs"]])
    assert np.abs(c["height_m"] - b["height_m"] - delta).max() < 1e-9


# ------------------------------------------------------------------------------ inference
def test_cascade_output_moves_exactly_with_the_vertical_origin(model, scene):
    bracket = Bracket(2100.0, 2500.0)  # 400 m: the coarse stage runs on reduced images
    a = infer(model, scene, bracket)
    assert a["stages"][0]["level"] > 1 and a["stages"][-1]["level"] == 1
    assert all(s["hypotheses"] == K for s in a["stages"])
    assert a["height_m"].shape == (32, 32)
    delta = 7.3
    b = infer(model, scene, bracket.shifted(delta), rpcs=[r.shifted_height(delta) for r in scene["rpcs"]])
    assert np.abs(b["height_m"] - a["height_m"] - delta).max() < 1e-9
    assert np.array_equal(a["sigma_m"], b["sigma_m"])
    assert [s["step_m"] for s in a["stages"]] == pytest.approx([s["step_m"] for s in b["stages"]])


def test_cascade_output_does_not_depend_on_the_order_of_the_source_views(model, scene):
    bracket = Bracket(2100.0, 2500.0)
    a = infer(model, scene, bracket, order=(1, 2))
    b = infer(model, scene, bracket, order=(2, 1))
    assert np.abs(a["height_m"] - b["height_m"]).max() < 1e-3


def test_the_unreached_variance_is_the_mean_square_beyond_reach():
    # hand-computed: R = 0 keeps all of E[X²] = σ²; σ = 1, R = 1: 2·(2·Φ(−1) − φ(1)) = 2·(0.3173105 − 0.2419707) = 0.1506796
    assert unreached_variance_m2(np.array([2.0]), 0.0)[0] == pytest.approx(4.0)
    assert unreached_variance_m2(np.array([1.0]), 1.0)[0] == pytest.approx(0.1506796, abs=1e-7)
    # and by sampling: σ = 3 m, R = 4 m
    x = np.random.default_rng(0).normal(0.0, 3.0, 2_000_000)
    assert unreached_variance_m2(np.array([3.0]), 4.0)[0] == pytest.approx(np.mean(np.maximum(np.abs(x) - 4.0, 0) ** 2),
                                                                         rel=0.01)
    # nothing beyond reach: a sure stage, or none
    assert np.array_equal(unreached_variance_m2(np.array([0.0, np.nan, 0.1]), 16.0), [0.0, 0.0, 0.0])


def test_what_the_refinements_cannot_reach_stays_in_sigma_and_nothing_else_changes(model, scene):
    bracket = Bracket(2100.0, 2500.0)
    a = infer(model, scene, bracket)
    assert not np.any(a["sigma_unreached_m"])  # γ = 0: not counted, σ as the last stage gave it
    reach = dataclasses.replace(model.cfg.cascade, reach_sigma_factor=3.0)
    wide = GeoRayModel(dataclasses.replace(model.cfg, cascade=reach)).eval()
    wide.load_state_dict(model.state_dict())
    b = infer(wide, scene, bracket)
    assert np.array_equal(a["height_m"], b["height_m"])  # the heights are the search's, untouched
    u = b["sigma_unreached_m"]
    assert u.max() > 0 and np.allclose(b["sigma_m"], np.hypot(a["sigma_m"], u), rtol=1e-6)
    assert np.all(u[~b["valid"]] == 0)  # no multi-view stream, nothing of it to reach (w = 0)
    # and it is shift-invariant like every σ of the search
    delta = 7.3
    c = infer(wide, scene, bracket.shifted(delta), rpcs=[r.shifted_height(delta) for r in scene["rpcs"]])
    assert np.array_equal(b["sigma_m"], c["sigma_m"])


def test_fewer_refinement_hypotheses_search_a_narrower_range_exactly(model, scene):
    def variant(**kw):
        m = GeoRayModel(dataclasses.replace(model.cfg, cascade=dataclasses.replace(model.cfg.cascade, **kw))).eval()
        m.load_state_dict(model.state_dict())
        return m

    bracket = Bracket(2100.0, 2500.0)
    full, few = infer(variant(reach_sigma_factor=3.0), scene, bracket), variant(reach_sigma_factor=3.0,
                                                                                refine_hypotheses=4)
    a = infer(few, scene, bracket)
    assert [s["hypotheses"] for s in a["stages"]] == [K] + [4] * (len(a["stages"]) - 1)
    assert [s["step_m"] for s in a["stages"]] == pytest.approx([s["step_m"] for s in full["stages"]])
    assert not np.array_equal(a["height_m"], full["height_m"])
    # ±2 steps instead of ±6 around the previous stage's height: more of its error is beyond reach
    assert a["sigma_unreached_m"].mean() > full["sigma_unreached_m"].mean() > 0
    delta = -3.7
    b = infer(few, scene, bracket.shifted(delta), rpcs=[r.shifted_height(delta) for r in scene["rpcs"]])
    assert np.abs(b["height_m"] - a["height_m"] - delta).max() < 1e-9
    assert np.array_equal(a["sigma_m"], b["sigma_m"])


def test_refinement_hypotheses_are_zero_or_from_two_to_k():
    from georay.errors import BadInput

    assert ModelConfig.from_dict({**TINY, "cascade": {"enabled": True, "refine_hypotheses": 2}}).cascade.refine_hypotheses == 2
    for bad in (1, K + 1, -4, 8.0):
        with pytest.raises(BadInput, match="refine_hypotheses"):
            ModelConfig.from_dict({**TINY, "cascade": {"enabled": True, "refine_hypotheses": bad}})


def test_an_old_model_keeps_its_one_pass(scene):
    torch.manual_seed(0)
    old = GeoRayModel(ModelConfig.from_dict(TINY)).eval()
    out = infer(old, scene, Bracket(2250.0, 2350.0))
    assert "stages" not in out and not old.cfg.cascade.enabled


def test_weights_load_across_search_settings(tmp_path, model):
    from georay.model import save_model
    from georay.training.train import _load_same_model

    path = save_model(model, tmp_path / "m.safetensors")
    one_pass = GeoRayModel(ModelConfig.from_dict(TINY))
    _load_same_model(one_pass, path, one_pass.cfg, "layout differs")
    assert torch.equal(one_pass.state_dict()["aggregator.mix.weight"], model.state_dict()["aggregator.mix.weight"])


# ------------------------------------------------------------------------------ plane sweep
def test_track_table_matches_the_exact_rays(scene):
    from georay.reconstruct.sweep_cascade import track_at, track_table

    a, b = scene["rpcs"][0], scene["rpcs"][1]
    table = track_table(a, b, 1900.0, 2700.0, (40, 50))
    h = np.random.default_rng(1).uniform(1900.0, 2700.0, (40, 50))
    qc, qr = track_at(table, h)
    cols, rows = np.meshgrid(np.arange(50) + 0.5, np.arange(40) + 0.5)
    lon, lat = a.localize(cols, rows, h)
    ec, er = b.project(lon, lat, h)
    assert max(np.abs(qc - ec).max(), np.abs(qr - er).max()) < 1e-3


def test_cascade_plane_sweep_finds_the_surface_in_a_wide_bracket(scene):
    from georay.reconstruct.estimators import SweepEstimator

    truth = scene["truth"]
    bracket = Bracket(float(truth.min()) - 200.0, float(truth.max()) + 200.0)
    wins = windows(scene, bracket)
    ref = crop(scene["images"][0], Window.of(REF_WIN)).astype(np.float32)
    src = [crop(scene["images"][i], w).astype(np.float32) for i, w in zip((1, 2), wins)]
    rpcs = scene["rpcs"]
    height, sigma = SweepEstimator(32)(ref, src, rpcs[0], rpcs[1:], REF_WIN, wins, (bracket.lo_m, bracket.hi_m))
    err = np.abs(height - truth)[8:-8, 8:-8]
    assert np.isfinite(err).mean() > 0.8
    assert np.nanmedian(err) < 1.0
    # shifted vertical origin: the same heights, moved
    d = 5.0
    h2, _ = SweepEstimator(32)(ref, src, rpcs[0].shifted_height(d), [r.shifted_height(d) for r in rpcs[1:]], REF_WIN,
                               wins, (bracket.lo_m + d, bracket.hi_m + d))
    both = np.isfinite(height) & np.isfinite(h2)
    assert np.abs(h2 - height - d)[both].max() < 1e-6


def test_max_disparity_rate_is_the_most_oblique_view(scene):
    rpcs = scene["rpcs"]
    win = Window.of(REF_WIN)
    rates = [max_disparity_rate(rpcs[0], [r], win, 2300.0) for r in rpcs[1:]]
    assert max_disparity_rate(rpcs[0], rpcs[1:], win, 2300.0) == max(rates)


def test_height_per_pixel_of_disparity_combines_the_views(scene):
    """m = 1/√Σρᵢ²: one view alone gives 1/ρ; two views a smaller height per pixel than either."""
    from georay.model.cascade import height_per_disparity_px

    rpcs, win = scene["rpcs"], Window.of(REF_WIN)
    rates = [max_disparity_rate(rpcs[0], [r], win, 2300.0) for r in rpcs[1:]]
    assert height_per_disparity_px(rpcs[0], rpcs[1:2], win, 2300.0) == pytest.approx(1 / rates[0], rel=1e-9)
    both = height_per_disparity_px(rpcs[0], rpcs[1:], win, 2300.0)
    assert both == pytest.approx(1 / np.sqrt(sum(r * r for r in rates)), rel=1e-9) and both < 1 / max(rates)
    assert height_per_disparity_px(rpcs[0], [], win, 2300.0) == 0.0


# ------------------------------------------------------------------------------ training samples
def test_training_samples_of_every_stage_stack_into_one_batch(tmp_path):
    from georay.model.network import collate
    from georay.training.tiles import SamplerConfig, TileSampler, build_sample, load_tile

    from .model_scenes import make_tile

    tile = load_tile(make_tile(tmp_path / "t", seed=4, size=160))
    cascade = CascadeConfig(enabled=True)
    sampler = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48, refine_p=0.5, views=(2, 3),
                                                refine_levels=(1, 2)), K, 2, seed=3, cascade=cascade)
    specs = [sampler.spec(3) for _ in range(12)]
    assert {s.ray_centre_m is not None for s in specs} == {True, False}
    assert {s.level for s in specs} >= {1, 2}
    batch = collate([build_sample(s, K, 2) for s in specs])
    assert batch["offsets_m"].shape == (12, K, 16, 16) and batch["centre_m"].shape == (12, 16, 16)
    for s in specs:
        assert s.ref_image.shape == (32, 32) and len(s.src_rpcs) == 2
        if s.ray_centre_m is not None:  # centred near the truth (RPC frame), within the K hypotheses
            err = np.abs(s.ray_centre_m + s.bracket.centre_m - s.truth - s.datum_offset_m)
            assert np.nanmedian(err) < 0.5 * K * s.ray_step_m
    assert sampler.draw_views() in (2, 3)
    with pytest.raises(Exception, match="views"):
        TileSampler([tile], dataclasses.replace(SamplerConfig(), views=(2, 5)), K, 2)


def test_a_refinement_samples_step_lies_in_its_configured_range_of_pixels(tmp_path):
    """``refine_step_px`` (× fine_spacing_px): each refinement sample's step, in pixels of its level's track."""
    from georay.model.cascade import max_disparity_rate
    from georay.training.tiles import SamplerConfig, TileSampler, load_tile

    from .model_scenes import make_tile

    tile = load_tile(make_tile(tmp_path / "t", seed=4, size=160))
    cascade = CascadeConfig(enabled=True)
    for lo, hi in ((0.5, 1.0), (0.15, 0.3)):
        sampler = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48, refine_p=1.0, refine_levels=(1,),
                                                    refine_step_px=(lo, hi)), K, 2, seed=5, cascade=cascade)
        steps_px = []
        for _ in range(8):
            s = sampler.spec(3)
            rho = max_disparity_rate(s.ref_rpc, s.src_rpcs, s.ref_window, s.bracket.centre_m)
            steps_px.append(s.ray_step_m * rho / cascade.fine_spacing_px)
        assert lo - 1e-9 <= min(steps_px) and max(steps_px) <= hi + 1e-9 and max(steps_px) - min(steps_px) > 0


def test_refinements_with_their_own_k_train_in_batches_of_one_stage(tmp_path):
    """cascade.refine_hypotheses = K': a refinement sample gets K' hypotheses at the refinements'
    spacing, a coarse one K, and a batch is all of one stage, so that its samples stack."""
    from georay.model.network import collate
    from georay.training.tiles import SamplerConfig, TileSampler, build_sample, load_tile

    from .model_scenes import make_tile

    tile = load_tile(make_tile(tmp_path / "t", seed=4, size=160))
    k_ref = K // 2
    cascade = CascadeConfig(enabled=True, refine_hypotheses=k_ref)
    sampler = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48, refine_p=0.5, views=(2, 3),
                                                refine_levels=(1, 2)), K, 2, seed=3, cascade=cascade)
    stages = set()
    for _ in range(8):
        specs = sampler.batch_specs(3, 3)
        refine = {s.ray_centre_m is not None for s in specs}
        assert len(refine) == 1  # one stage a batch
        ks = {sampler.hypotheses(s) for s in specs}
        assert ks == ({k_ref} if refine == {True} else {K})
        batch = collate([build_sample(s, sampler.hypotheses(s), 2) for s in specs])
        assert batch["offsets_m"].shape[1] == ks.pop()
        stages |= refine
    assert stages == {True, False}
    # without a K' of their own, samples draw their stages one by one, as before: mixed batches of one K
    plain = TileSampler([tile], SamplerConfig(ref_crop_px=32, src_crop_px=48, refine_p=0.5, refine_levels=(1, 2)),
                        K, 2, seed=3, cascade=CascadeConfig(enabled=True))
    specs = [s for _ in range(4) for s in plain.batch_specs(4, 2)]
    assert {plain.hypotheses(s) for s in specs} == {K}
    assert any(len({s.ray_centre_m is not None for s in specs[i:i + 4]}) == 2 for i in range(0, 16, 4))
