"""Control points picked from a truth DSM for the SatGauge control budgets."""

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from georay.evaluation.control_points import read_points
from georay.evaluation.protocol import pick_control_points, write_points_csv


def test_control_points_are_spread_and_on_smooth_ground(tmp_path):
    x, y = np.meshgrid(np.arange(200.0), np.arange(200.0))
    z = 100 + 0.05 * x
    z[(x % 40 < 10) & (y % 40 < 10)] += 15.0  # boxes: their edges are steep
    z[150:190, 20:60] = 95.0  # a pond: perfectly level, the smoothest place of all
    path = tmp_path / "truth.tif"
    with rasterio.open(path, "w", driver="GTiff", width=200, height=200, count=1, dtype="float32",
                       crs="EPSG:32631", transform=from_origin(500000, 4000200, 1, 1)) as ds:
        ds.write(z.astype(np.float32)[None])
    points, crs = pick_control_points(path, 10, seed=1)
    assert len(points) == 10 and "32631" in crs
    xs = np.array([p["x"] for p in points]) - 500000
    ys = 4000200 - np.array([p["y"] for p in points])
    assert np.ptp(xs) > 80 and np.ptp(ys) > 80  # spread over the area (cells span its central 80 %)
    for p, c, r in zip(points, xs.astype(int), ys.astype(int)):
        assert abs(p["height_m"] - z[r, c]) < 1e-3
        window = z[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
        assert np.ptp(window) < 1.0  # never beside a 15 m step
        assert p["height_m"] != 95.0  # never on the water
    again, _ = pick_control_points(path, 10, seed=1)
    assert again == points
    csv_path = write_points_csv(points, tmp_path / "gcps.csv")
    back = read_points(csv_path, "height_m", crs="EPSG:32631")
    np.testing.assert_allclose(back.h, [p["height_m"] for p in points])


def test_evaluation_reference_keeps_the_area_every_view_sees(tmp_path):
    from georay.evaluation.protocol import evaluation_reference
    from georay.synth import make_scene

    make_scene("L1", 5, 64, 3, tmp_path / "s")
    out = evaluation_reference(tmp_path / "s", tmp_path / "truth_eval.tif")
    with rasterio.open(tmp_path / "s" / "truth_dsm.tif") as a, rasterio.open(out) as b:
        full, kept = a.read(1, masked=True), b.read(1, masked=True)
        assert a.transform == b.transform and a.crs == b.crs
    # a 64 px view at 0.5 m, less the 5 m shrink: about (32 - 10)² m² of 0.25 m² cells; the margin is cut
    assert 1000 < kept.count() < 0.5 * full.count()
    both = ~kept.mask
    np.testing.assert_array_equal(kept[both], full[both])  # heights untouched inside


def test_control_points_avoid_nodata(tmp_path):
    z = np.full((120, 120), np.nan, np.float32)
    z[40:80, 10:110] = 50.0  # valid only in a band: some layout cells are empty
    path = tmp_path / "band.tif"
    with rasterio.open(path, "w", driver="GTiff", width=120, height=120, count=1, dtype="float32", nodata=np.nan,
                       crs="EPSG:32631", transform=from_origin(500000, 4000120, 1, 1)) as ds:
        ds.write(z[None])
    points, _ = pick_control_points(path, 10, seed=3)
    assert len(points) == 10 and all(np.isfinite(p["height_m"]) for p in points)


def test_agreement_of_two_dsms_on_different_grids(tmp_path):
    from georay.errors import BadInput
    from georay.evaluation.protocol import agreement

    x, y = np.meshgrid(np.arange(120.0), np.arange(100.0))
    z = 50 + 0.1 * x + 3 * np.sin(y / 9)
    ours = z + 2.0  # a 2 m datum difference ...
    ours[:, :30] = np.nan  # ... and a quarter of our grid empty
    ours[40:44, 60:64] += 10.0  # one blunder
    kw = dict(driver="GTiff", count=1, dtype="float32", crs="EPSG:32631", nodata=np.nan)
    with rasterio.open(tmp_path / "ours.tif", "w", width=120, height=100,
                       transform=from_origin(500000, 4000100, 1, 1), **kw) as ds:
        ds.write(ours.astype(np.float32)[None])
    other = z[::2, ::2].copy()  # the peer at 2 m cells, its own quarter empty
    other[:13] = np.nan
    with rasterio.open(tmp_path / "other.tif", "w", width=60, height=50,
                       transform=from_origin(500000, 4000100, 2, 2), **kw) as ds:
        ds.write(other.astype(np.float32)[None])
    stats, arrays = agreement(tmp_path / "ours.tif", tmp_path / "other.tif")
    assert stats["median_diff_m"] == pytest.approx(2.0, abs=0.05)
    assert stats["median_abs_diff_after_datum_m"] < 0.2  # same relief, up to resampling (the blunder is no median)
    assert stats["dsm_valid_pct_of_its_grid"] == pytest.approx(75.0)
    assert stats["other_valid_pct_of_its_raster"] == pytest.approx(74.0)
    assert 6000 < stats["common_pixels"] <= 90 * 74  # our 90 valid columns x the peer's 74 valid rows
    assert arrays["diff"].shape == (100, 120)
    with rasterio.open(tmp_path / "empty.tif", "w", width=60, height=50,
                       transform=from_origin(500000, 4000100, 2, 2), **kw) as ds:
        ds.write(np.full((1, 50, 60), np.nan, np.float32))
    with pytest.raises(BadInput, match="no valid pixel in common"):
        agreement(tmp_path / "ours.tif", tmp_path / "empty.tif")


def test_seed_ranges_keep_to_their_side_of_the_held_out_line():
    from georay.errors import BadInput
    from georay.synth.tiers import seed_range

    assert seed_range("9000-9002", held_out=True) == [9000, 9001, 9002]
    assert seed_range("8000", held_out=False) == [8000]
    assert seed_range(" 8998 - 9001 ") == [8998, 8999, 9000, 9001]  # either side (synth-dataset)
    with pytest.raises(BadInput, match="held-out seeds only"):
        seed_range("8999-9001", held_out=True)
    with pytest.raises(BadInput, match="never used to fit or choose"):
        seed_range("8990-9000", held_out=False)


@pytest.mark.parametrize("text, says", [
    ("abc", "is not a seed range"), ("", "is not a seed range"), ("-3", "is not a seed range"),
    ("1-2-3", "is not a seed range"), ("9000.5", "is not a seed range"),
    ("9005-9001", "runs backwards; write the smaller seed first \\(9001-9005\\)"),
    ("0-3000000000", "below 2\\^31"), ("0-200000", "more than 100000"),
])
def test_malformed_seed_ranges_are_refused_clearly(text, says):
    from georay.errors import BadInput
    from georay.synth.tiers import seed_range

    with pytest.raises(BadInput, match=f"--seeds '{text}'.*{says}"):
        seed_range(text, held_out=True)
