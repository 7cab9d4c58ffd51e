"""``georay experiments``: the mechanism measurements on one tiny held-out tile, and their statistics.

One 128 px L1 tile (seed 9000) and the tiny test network (``TINY_MODEL``, random weights): the
mechanisms that hold for any weights must hold exactly (gauge tracking, invariance, permutation
of the views); the rest must have the right shape. About 10 reconstructions of the tile, run
once for the module (``georay experiments`` itself), then read back from its JSON.
"""

import json

import numpy as np
import pytest

from georay.cli import main
from georay.evaluation.experiments_stats import binned_correlation, spearman

from .model_scenes import TINY_MODEL


def _last_event(capsys):
    return [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()][-1]


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    """(output folder, experiments.json, the command's result) of one tiny run."""
    import torch

    from georay.model import GeoRayModel, ModelConfig, save_model

    root = tmp_path_factory.mktemp("experiments")
    torch.manual_seed(0)
    model = save_model(GeoRayModel(ModelConfig.from_dict(TINY_MODEL)), root / "tiny.safetensors")
    out = root / "out"
    argv = ["experiments", "--tier", "L1", "--seeds", "9000", "--size", "128", "--out", str(out), "--model", str(model),
            "--deltas", "3", "--permutations", "200", "--device", "cpu", "--progress", "quiet"]
    assert main(argv) == 0
    return out, json.loads((out / "experiments.json").read_text())


def test_spearman_and_the_permutation_null_on_hand_made_cases():
    rng = np.random.default_rng(3)
    label = rng.uniform(0.1, 5.0, 3000)
    groups = np.repeat([0, 1, 2], 1000)
    monotone = binned_correlation(label, 2.0 * label + rng.normal(0, 0.05, label.size), groups, n_perm=1000, seed=1)
    assert monotone["rho"] == pytest.approx(1.0) and monotone["p_value"] <= 2 / 1001
    assert len(monotone["bin_mean"]) == 10 and sum(monotone["bin_count"]) == label.size
    assert np.all(np.diff(monotone["bin_centre"]) > 0)
    unrelated = binned_correlation(label, rng.normal(0, 1, label.size), groups, n_perm=1000, seed=1)
    assert unrelated["p_value"] > 0.05 and abs(unrelated["rho"]) < 1
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 3], [5, 5, 5]) is None


def test_the_tilt_is_the_linear_image_bias_it_stands_for(experiments):
    """The out-of-family perturbation is written as an exact RPC00B model: the same as the row drift bias."""
    from georay.camera.rpc import ImageBias
    from georay.camera.rpc_readers import load_rpc
    from georay.evaluation.experiments_gauge import with_row_drift

    out, _ = experiments
    rpc = load_rpc(out / "tiles" / "L1_9000" / "view_1.tif")
    lon, lat = rpc.localize(np.array([3.5, 64.0, 120.0]), np.array([7.5, 64.0, 100.0]), np.full(3, rpc.h_off))
    h = np.full(3, rpc.h_off)
    drift = ImageBias(A=((0.0, 0.0), (0.0, 0.04)), centre=(64.0, 64.0))
    got = np.array(with_row_drift(rpc, 0.04, 64.0).project(lon, lat, h))
    want = np.array(rpc.with_bias(drift).project(lon, lat, h))
    assert np.max(np.abs(got - want)) < 1e-9


def test_the_command_writes_both_files_with_every_experiment(experiments):
    out, result = experiments
    assert result["seeds"] == [9000] and result["tier"] == "L1" and result["model"] == "tiny.safetensors"
    assert result["date"] and result["deltas_m"] == [-10.0, 10.0] and result["permutations"] == 200
    assert set(result["pooled"]) >= {"tracking", "proposition_1", "gain_law", "calibration", "counterfactuals"}
    tile = result["tiles"][0]
    assert set(tile) >= {"score", "tracking", "network_identities", "proposition_1", "gain", "calibration",
                         "counterfactuals"}
    assert all(set(c) >= {"holds", "value", "criterion"} for c in result["checks"].values())
    page = (out / "experiments.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and "In short" in page and page.count("data:image/png;base64,") >= 6
    assert page.index("In short") < page.index("1. Gauge tracking")


def test_gauge_tracking_is_exact_for_any_weights(experiments):
    _, result = experiments
    tile, pooled = result["tiles"][0], result["pooled"]["tracking"]
    for t in (tile["tracking"], pooled):
        assert t["slope"] == pytest.approx(1.0, abs=1e-6) and abs(t["intercept"]) < 1e-6
    assert tile["tracking"]["c_trk_m"] <= tile["tracking"]["float32_spacing_m"]  # the DSM files are float32
    assert [r["delta_m"] for r in tile["tracking"]["per_delta"]] == [-10.0, 10.0]
    net = tile["network_identities"]
    assert net["c_trk_m"] < 1e-6 and net["c_inv"] < 1e-6 and net["h_mono_max_change_m"] < 1e-6
    assert 0 < net["float32_spacing_m"] < 1e-4  # the gap between float32 numbers at its relative heights
    assert net["c_trk_exact_inputs_max_m"] < 1e-9  # on the inputs exact arithmetic gives: the float64 sum's rounding
    assert 0 <= net["inputs_changed_max"] <= net["inputs_total"] and net["inputs_total"] > 1000
    for key in ("tracking_slope", "tracking_c_trk_dsm", "tracking_c_trk_network", "tracking_c_trk_network_exact_inputs",
                "c_inv", "mono_relief_unchanged"):
        assert result["checks"][key]["holds"] is True, key


def test_the_exact_input_identity_sees_a_network_that_uses_its_height_centre(experiments, monkeypatch):
    """A network whose relief depended on the absolute height centre would fail the exact-input identity by
    what it adds, while the camera-input one could not tell it from rounding."""
    import torch

    import georay.model as model_pkg
    from georay.evaluation import experiments_gauge as gauge
    from georay.evaluation.experiments_runs import TileRuns

    out, result = experiments
    real_load = model_pkg.load_model

    class Leaky(torch.nn.Module):  # adds 1e-6 × the height centre (m): a few mm at these heights
        def __init__(self, inner):
            super().__init__()
            self.inner = inner
            self.stride, self.num_hypotheses = inner.stride, inner.num_hypotheses

        def forward(self, batch):
            res = dict(self.inner(batch))
            res["height_m"] = res["height_m"] + 1e-6 * batch["h_centre_m"].reshape(-1, 1, 1)
            return res

    def leaky_load(path, device):
        model, info = real_load(path, device)
        return Leaky(model), info

    monkeypatch.setattr(model_pkg, "load_model", leaky_load)
    tile = out / "tiles" / "L1_9000"
    runs = TileRuns(out, tile, tile / "truth_eval.tif", result["model_path"], "cpu", lambda *_: None)
    net = gauge.network_identities(runs, [10.0], "cpu")
    assert net["c_trk_exact_inputs_max_m"] == pytest.approx(1e-5, rel=1e-3)  # 1e-6 × δ = 10 m


def test_proposition_one_measures_both_perturbations(experiments):
    _, result = experiments
    p = result["tiles"][0]["proposition_1"]
    assert len(p["constant_shifts_px"]) == 3 and p["largest_shift_px"] > 0
    assert p["tilt_largest_shift_px"] == pytest.approx(p["largest_shift_px"])
    assert abs(p["constant"]["constant_m"] - p["delta_m"]) < 0.5  # the constant mode moves the DSM as a height change
    for key in ("constant", "tilt"):
        assert p[key]["residual_rms_m"] >= 0 and p[key]["cells"] > 0
    assert p["ratio_tilt_to_constant"] > 0 and p["camera_level"]["constant_bump_ratio"] > 1e3


def test_gain_law_and_calibration_have_their_shapes(experiments):
    _, result = experiments
    law = result["pooled"]["gain_law"]
    assert law["cells"] > 1000
    for frame in ("abs", "relief"):
        for series in ("sigma_mono", "sigma_mv", "sigma_ratio"):
            r = law[frame][series]
            assert len(r["bin_mean"]) == len(r["bin_centre"]) == 10 and sum(r["bin_count"]) == law["cells"]
            if len(set(r["bin_centre"])) == 1:  # a constant σ (the untrained tiny model's σ_mono can be): no ρ
                assert r["rho"] is None and r["p_value"] is None
            else:
                assert -1 <= r["rho"] <= 1 and 0 < r["p_value"] <= 1
            assert r["n_perm"] == 200
    assert 0 <= law["diagnostics"]["fusion_weight_mean"] <= 1
    cal = result["pooled"]["calibration"]
    for frame in ("abs", "relief"):
        assert len(cal[frame]["reliability_pct"]) >= 10
        assert len(cal[frame]["sparsification_mae_m"]) == len(cal[frame]["oracle_mae_m"]) == len(cal["fractions"])
        assert cal[frame]["nll"] is not None and cal[frame]["ause_m"] >= -1e-9
    assert cal["sigma_mean_m"] > 0


def test_counterfactuals_on_the_views(experiments):
    _, result = experiments
    variants = result["tiles"][0]["counterfactuals"]["variants"]
    assert set(variants) == {"drop_view", "swap_rpcs", "permute_views"}
    assert variants["permute_views"]["change"]["max_abs_m"] <= 1e-3
    assert variants["permute_views"]["change"]["cells_only_normal"] == 0
    swap = variants["swap_rpcs"]
    assert "error" in swap["score"] or swap["change"]["mean_abs_m"] > 1.0  # the wrong cameras: refused or far off
    assert variants["drop_view"]["score"]["abs_mae_m"] > 0
    assert result["checks"]["permutation_invariance"]["holds"] is True


@pytest.mark.parametrize("seeds", ["8990", "8995-9001"])
def test_seeds_below_the_held_out_line_are_refused(tmp_path, capsys, seeds):
    out = tmp_path / "out"
    assert main(["experiments", "--seeds", seeds, "--size", "128", "--out", str(out), "--progress", "json"]) == 2
    last = _last_event(capsys)
    assert last["event"] == "error" and last["kind"] == "BadInput" and "held-out seeds only" in last["message"]
    assert not out.exists()


def test_the_network_tracking_check_allows_one_float32_step_of_its_relief():
    """One rounding step of the float32 relief (what a float32 sampling coordinate one step apart gives) is
    equivariance to float precision; ten steps are not."""
    from georay.evaluation.experiments import checks

    step = float(np.spacing(np.float32(40.0)))  # 2**-18 m: relative heights of 32-64 m
    for c_trk, holds in ((step, True), (10 * step, False)):
        tracking = {"slope": 1.0, "c_trk_dsm_max_m": 0.0, "float32_spacing_max_m": 6e-5, "network_c_trk_max_m": c_trk,
                    "network_float32_spacing_max_m": step, "c_inv_max": 0.0, "h_mono_max_change_m": 0.0}
        pooled = {"tracking": tracking, "proposition_1": {"ratio_tilt_to_constant": None}, "gain_law": {},
                  "calibration": {}, "counterfactuals": {}}
        assert checks(pooled)["tracking_c_trk_network"]["holds"] is holds
