"""``georay evaluate``, ``calibrate`` and ``compare-models``: the held-out line, arguments, a tiny run."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from georay.cli import main


def _last_event(capsys):
    return [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()][-1]


def test_parsing_the_commands_imports_nothing_heavy():
    """``georay --help`` stays instant: no torch, rasterio or synthetic-scene code at parse time."""
    probe = subprocess.run([sys.executable, "-c", "import sys; from georay.cli import build_parser; build_parser(); "
                            "print(sorted(m for m in ('torch', 'rasterio', 'georay.synth') if m in sys.modules))"],
                           capture_output=True, text=True, check=True)
    assert probe.stdout.strip() == "[]"
    for command in ("evaluate", "calibrate", "compare-models"):
        done = subprocess.run([sys.executable, "-m", "georay", command, "--help"], capture_output=True, text=True)
        assert done.returncode == 0 and "--seeds" in done.stdout, done.stderr


@pytest.mark.parametrize("argv, says", [
    (["evaluate", "--tiers", "L1", "--seeds", "8990-8990"], "held-out seeds only"),
    (["evaluate", "--seeds", "abc"], "is not a seed range"),
    (["evaluate", "--seeds", "9005-9001"], "runs backwards"),
    (["evaluate", "--tiers", "L9", "--seeds", "9000"], "not a tier"),
    (["calibrate", "--seeds", "8995-9001"], "never used to fit or choose"),
    (["calibrate", "--tier", "L9"], "not a tier"),
    (["calibrate", "--tier", "L1", "L9"], "not a tier"),  # every tier of a pooled fit is checked
])
def test_seeds_and_tiers_are_checked_before_any_work(tmp_path, capsys, argv, says):
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), "--progress", "json"]) == 2
    last = _last_event(capsys)
    assert last["event"] == "error" and last["kind"] == "BadInput" and says in last["message"]
    assert not out.exists()


def test_compare_models_refuses_held_out_seeds(tmp_path, capsys):
    from georay.embedded import default_model_path

    argv = ["compare-models", "--models", str(default_model_path()), "--tiles", str(tmp_path / "t"), "--seeds", "9000"]
    assert main([*argv, "--progress", "json"]) == 2
    assert "never used to fit or choose" in _last_event(capsys)["message"]
    assert main(["compare-models", "--models", str(tmp_path / "none.safetensors"), "--tiles", str(tmp_path),
                 "--progress", "json"]) == 2
    assert "no such model file" in _last_event(capsys)["message"]


def test_calibration_fit_recovers_a_known_scale():
    from georay.evaluation.calibration import coverage, fit_calibration

    rng = np.random.default_rng(0)
    sigmas = [rng.uniform(0.5, 2.0, 4000) for _ in range(4)]
    errors = [rng.normal(0.0, 2.0 * s) for s in sigmas]  # the model's σ is half the true spread
    scale, datum_m, pointing_px = fit_calibration(errors, sigmas)
    assert scale == pytest.approx(2.0, rel=0.08) and datum_m < 0.3 and pointing_px == 0.0
    before, after = coverage(errors, sigmas, 1.0, 0.0), coverage(errors, sigmas, scale, datum_m)
    assert before["0.683"] < 0.45 and after["0.683"] == pytest.approx(0.683, abs=0.02)
    assert after["0.95"] == pytest.approx(0.95, abs=0.02)


def test_calibration_fit_recovers_a_pointing_term_that_grows_with_the_height_per_pixel():
    """Errors of spread √((1.5σ)² + (0.8 px · m)²) on tiles of 0.4 to 2.6 m per px: the fit finds a
    and c, and only the pointing term brings every tier's coverage near nominal."""
    from georay.evaluation.calibration import coverage_by_group, fit_calibration

    rng = np.random.default_rng(1)
    m = [0.4, 0.4, 0.4, 2.6, 2.6, 2.6]
    groups = ["fine"] * 3 + ["coarse"] * 3
    sigmas = [rng.uniform(0.3, 1.0, 2000) for _ in m]
    errors = [rng.normal(0.0, np.hypot(1.5 * s, 0.8 * mi)) for s, mi in zip(sigmas, m)]
    a, b, c = fit_calibration(errors, sigmas, m, groups)
    assert c == pytest.approx(0.8, abs=0.15) and 1.1 < a < 1.7 and b < 0.6  # (a and b trade off a little)
    levels = (0.2, 0.5, 0.683, 0.9, 0.95)
    assert coverage_by_group(errors, sigmas, groups, a, b, c, m, levels)["worst_points"] < 3.0
    a0, b0, _ = fit_calibration(errors, sigmas, None, groups)  # scale and floor alone
    assert coverage_by_group(errors, sigmas, groups, a0, b0, levels=levels)["worst_points"] > 8.0


def test_coverage_by_group_names_the_worst_group():
    from georay.evaluation.calibration import coverage_by_group

    errors = [np.array([0.5, 1.5, 2.5, 0.1]), np.array([0.2, 0.2, 0.2, 3.0]), np.array([5.0, 5.0, 0.1, 0.1])]
    sigmas = [np.ones(4)] * 3
    out = coverage_by_group(errors, sigmas, ["L1", "L2", "L1"], 1.0, 0.0)
    # L1: tiles cover 2/4 and 2/4 within ±1σ, 3/4 and 2/4 within ±1.96σ; L2: 3/4 and 3/4
    assert out["groups"]["L1"] == pytest.approx({"0.683": 0.5, "0.95": 0.625})
    assert out["groups"]["L2"] == pytest.approx({"0.683": 0.75, "0.95": 0.75})
    assert out["worst_points"] == pytest.approx(100 * (0.95 - 0.625))


def test_evaluate_plane_sweep_on_one_tiny_tile(tmp_path, capsys):
    """End to end on one 128 px held-out tile with the classical baseline (no network): ~15 s."""
    out = tmp_path / "eval"
    t0 = time.monotonic()
    code = main(["evaluate", "--tiers", "L1", "--seeds", "9000", "--size", "128", "--methods",
                 "plane sweep (classical)", "--out", str(out), "--progress", "json"])
    assert code == 0, capsys.readouterr().out[-2000:]
    assert time.monotonic() - t0 < 60
    result = _last_event(capsys)["outputs"]
    assert result["n_rows"] == 3 and result["n_failed"] == 0
    saved = json.loads((out / "results.json").read_text())
    assert [r["k"] for r in saved["rows"]] == [0, 1, 10] and set(saved["summary"]) == {"L1/k=0", "L1/k=1", "L1/k=10"}
    md = (out / "results.md").read_text()
    assert md.startswith("Held-out SatGauge-synth, seeds 9000, 128 px tiles, 3 views")
    assert "| L1 | plane sweep (classical) | 0 | 1 |" in md
    assert main(["evaluate", "--out", str(out), "--render-only", "--progress", "json"]) == 0
    assert (out / "results.md").read_text() == md  # the tables are a function of results.json
