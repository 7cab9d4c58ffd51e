"""The field's metrics (georay.evaluation.error_metrics, strata, land_cover) on hand-computed cases.

Errors [−1, 0, 1, 2, 10] m by hand: mean 2.4, median 1, RMSE √(106/5), |e − 1| = [2, 1, 0, 1, 9]
so NMAD = 1.4826 · 1; sorted |e| = [0, 1, 1, 2, 10], linear percentiles at ranks 0.68·4 = 2.72
and 0.9·4 = 3.6: z68 = 1 + 0.72 · 1 = 1.72, z90 = LE90 = 2 + 0.6 · 8 = 6.8.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import from_origin

from georay.errors import BadInput
from georay.evaluation.error_metrics import error_stats, frame_metrics
from georay.evaluation.land_cover import COVER_GROUPS, NO_CLASS, read_cover
from georay.evaluation.reference import read_tiles
from georay.evaluation.score import score_arrays
from georay.evaluation.strata import shifted_labels, slope_bins, slope_deg
from georay.evaluation.summary import summarize_tiles
from georay.grid import Grid

HAND = np.array([-1.0, 0.0, 1.0, 2.0, 10.0])
EPSG, X0, Y0 = 32740, 340_000.0, 7_660_000.0


@pytest.mark.parametrize("key, expected", [
    ("bias_mean_m", 2.4),
    ("bias_median_m", 1.0),
    ("median_m", 1.0),
    ("mae_m", 2.8),
    ("rmse_m", math.sqrt(106 / 5)),
    ("nmad_m", 1.4826),
    ("z68_m", 1.72),
    ("z90_m", 6.8),
    ("le90_m", 6.8),
])
def test_error_stats_of_the_hand_case(key, expected):
    stats = error_stats(HAND)
    assert stats[key] == pytest.approx(expected, abs=1e-12)
    assert stats["n"] == 5


def test_error_stats_of_no_error_are_undefined():
    stats = frame_metrics(np.array([]), 0)
    assert stats["n"] == 0 and stats["le90_m"] is None and stats["bias_mean_m"] is None
    assert stats["completeness_pct"] == {"0.5": None, "1": None, "3": None}


def test_completeness_and_correctness_by_hand():
    """Five predicted cells of ten reference cells: |e| < 0.5 for 2, < 1 for 3, < 3 for 4 of them."""
    m = frame_metrics(np.array([-0.9, 0.0, 0.3, 2.0, 10.0]), n_val=10)
    assert m["completeness_pct"] == pytest.approx({"0.5": 20.0, "1": 30.0, "3": 40.0})
    assert m["correctness_pct"] == pytest.approx({"0.5": 40.0, "1": 60.0, "3": 80.0})
    assert frame_metrics(np.array([1.0]), 1)["completeness_pct"]["1"] == 0.0  # "within τ" is strict, as PAG^c


@pytest.mark.parametrize("pixel_size", [(1.0, 1.0), (2.0, 2.0), (0.5, 2.0)])
def test_slope_of_planes_uses_the_cell_size(pixel_size):
    rows, cols = np.mgrid[0:8, 0:10].astype(float)
    east, north = cols * pixel_size[0], -rows * pixel_size[1]
    plane = 0.2 * east + 0.1 * north  # |∇| = √0.05 whatever the cell size
    assert np.allclose(slope_deg(plane, pixel_size), math.degrees(math.atan(math.sqrt(0.05))))
    steep = np.tan(np.radians(50.0)) * east
    assert np.allclose(slope_deg(steep, pixel_size), 50.0)


def test_slope_bins_edges_and_holes():
    slope = np.array([0.0, 4.99, 5.0, 9.9, 10.0, 24.9, 25.0, 44.9, 45.0, 80.0, np.nan])
    assert slope_bins(slope).tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, NO_CLASS]


def test_one_slope_bin_with_a_known_error():
    """Flat left half, a 60° plane on the right (cols ≥ 32) whose DSM is 3 m high. Central
    differences put only column 31 (40.9°) between the two."""
    rows, cols = np.mgrid[0:20, 0:64].astype(float)
    ref = 100.0 + np.where(cols >= 32, (cols - 31) * math.tan(math.radians(60.0)), 0.0)
    dsm = ref + np.where(cols >= 32, 3.0, 0.0)
    strata = score_arrays(dsm, ref, (1.0, 1.0), max_shift_m=0).metrics["strata"]["slope"]["abs"]
    assert strata["45+"]["n_val"] == strata["45+"]["n_eval"] == 20 * 32
    assert strata["45+"]["bias_mean_m"] == pytest.approx(3.0) and strata["45+"]["nmad_m"] == pytest.approx(0.0)
    assert strata["45+"]["completeness_pct"] == {"0.5": 0.0, "1": 0.0, "3": 0.0}
    assert strata["0-5"]["n_val"] == 20 * 31 and strata["0-5"]["rmse_m"] == pytest.approx(0.0)
    assert strata["0-5"]["correctness_pct"]["0.5"] == 100.0
    assert strata["25-45"]["n_val"] == 20 and strata["5-10"]["n_val"] == strata["10-25"]["n_val"] == 0
    assert strata["5-10"]["bias_mean_m"] is None


def _cover(shape):
    """Ground everywhere, a building block (rows 4–9, cols 4–13) and a pond (rows 12–15, cols 0–7)."""
    cover = np.full(shape, COVER_GROUPS.index("ground"), np.int8)
    cover[4:10, 4:14] = COVER_GROUPS.index("building")
    cover[12:16, :8] = COVER_GROUPS.index("water")
    return cover


def test_one_class_with_a_known_error_and_the_water_mask():
    ref = np.full((16, 16), 50.0)
    cover = _cover(ref.shape)
    dsm = ref + np.where(cover == COVER_GROUPS.index("building"), -5.0, 0.0)
    dsm[cover == COVER_GROUPS.index("water")] += 40.0  # matching fails on water
    m = score_arrays(dsm, ref, (1.0, 1.0), max_shift_m=0, cover=cover).metrics
    by_class = m["strata"]["cover"]["abs"]
    assert by_class["building"]["n_val"] == 60 and by_class["building"]["bias_median_m"] == pytest.approx(-5.0)
    assert by_class["water"]["n_val"] == 32 and by_class["water"]["bias_mean_m"] == pytest.approx(40.0)
    assert by_class["ground"]["n_val"] == 256 - 60 - 32 and by_class["ground"]["le90_m"] == pytest.approx(0.0)
    assert by_class["vegetation"]["n_val"] == 0 and not m["water_mask"]["applied"]
    assert m["abs"]["bias_mean_m"] == pytest.approx((60 * -5.0 + 32 * 40.0) / 256)

    masked = score_arrays(dsm, ref, (1.0, 1.0), max_shift_m=0, cover=cover, mask_water=True).metrics
    assert masked["water_mask"] == {"applied": True, "excluded_cells": 32,
                                    "protocol": "Sat-NeRF: water cells left out of every metric"}
    assert masked["counts"]["omega_val"] == 256 - 32 and masked["strata"]["cover"]["abs"]["water"]["n_val"] == 0
    assert masked["abs"]["bias_mean_m"] == pytest.approx(60 * -5.0 / (256 - 32))
    assert masked["abs"]["completeness_pct"]["1"] == pytest.approx(100.0 * (256 - 32 - 60) / (256 - 32))


def test_aligned_frame_strata_follow_the_shift():
    """DSM pixel (r, c) pairs with the reference at (r − d_row, c − d_col); the shift is rounded."""
    labels = np.arange(5, dtype=np.int8)[None, :].repeat(2, axis=0)
    moved = shifted_labels(labels, SimpleNamespace(accepted=True, shift_px=(0.0, 2.4)))
    assert moved.tolist() == [[NO_CLASS, NO_CLASS, 0, 1, 2]] * 2
    assert shifted_labels(labels, SimpleNamespace(accepted=False, shift_px=(0.0, 2.4))) is labels


def _write(path, data, dtype, transform, crs=f"EPSG:{EPSG}", nodata=None, tags=None):
    with rasterio.open(path, "w", driver="GTiff", width=data.shape[1], height=data.shape[0], count=1, dtype=dtype,
                       crs=crs, transform=transform, nodata=nodata) as dst:
        dst.write(data.astype(dtype), 1)
        if tags:
            dst.update_tags(**tags)
    return str(path)


def test_class_raster_on_another_grid_is_resampled_nearest(tmp_path):
    """A 2 m DFC2019 class raster over a 1 m DSM grid: each class cell covers 2 × 2 DSM cells."""
    grid = Grid(CRS.from_epsg(EPSG), from_origin(X0, Y0, 1.0, 1.0), 8, 8)
    codes = np.array([[2, 5, 6, 9], [17, 65, 2, 2], [2, 2, 2, 2], [3, 2, 2, 2]])  # 3: not a DFC2019 class
    path = _write(tmp_path / "cls.tif", codes, "uint8", from_origin(X0, Y0, 2.0, 2.0), nodata=0)
    warnings = []
    groups, info = read_cover(path, grid, log=warnings.append)
    expected = {2: "ground", 5: "vegetation", 6: "building", 9: "water", 17: "bridge"}
    want = np.array([[COVER_GROUPS.index(expected[c]) if c in expected else NO_CLASS for c in row] for row in codes])
    assert np.array_equal(groups, np.kron(want, np.ones((2, 2), int)))
    assert info["resampling"] == "nearest" and info["convention"] == "dfc2019" and info["unknown_codes"] == [3]
    assert info["code_counts"]["2"] == 4 * 10 and any("[3]" in w for w in warnings)
    # the same area as one building in geographic coordinates (another CRS, with a margin)
    from rasterio.warp import transform_bounds

    west, south, east, north = transform_bounds(grid.crs, "EPSG:4326", *grid.bounds)
    pad = 0.2 * (east - west)
    lonlat = _write(tmp_path / "cls_4326.tif", np.full((40, 40), 6), "uint8", rasterio.transform.from_bounds(
        west - pad, south - pad, east + pad, north + pad, 40, 40), crs="EPSG:4326")
    groups, info = read_cover(lonlat, grid)
    assert np.all(groups == COVER_GROUPS.index("building")) and info["crs"] == "EPSG:4326"


def test_synthetic_label_raster_by_its_tag(tmp_path):
    from georay.synth.terrain import GRASS, PANEL, ROAD, ROOF, TREE, WATER

    grid = Grid(CRS.from_epsg(EPSG), from_origin(X0, Y0, 1.0, 1.0), 3, 2)
    labels = np.array([[GRASS, TREE, ROOF], [WATER, ROAD, PANEL]])
    path = _write(tmp_path / "labels.tif", labels, "uint8", grid.transform, tags={"GEORAY_CLASS_CONVENTION": "georay-synth"})
    groups, info = read_cover(path, grid)
    names = [[COVER_GROUPS[g] for g in row] for row in groups]
    assert names == [["ground", "vegetation", "building"], ["water", "ground", "building"]]
    assert info["convention_source"] == "tag" and info["resampling"] == "none (same grid)"


def test_unusable_class_rasters_are_named(tmp_path):
    grid = Grid(CRS.from_epsg(EPSG), from_origin(X0, Y0, 1.0, 1.0), 8, 8)
    far = _write(tmp_path / "far.tif", np.full((8, 8), 2), "uint8", from_origin(X0 + 5000, Y0, 1.0, 1.0))
    floats = _write(tmp_path / "float.tif", np.full((8, 8), 2.5), "float32", grid.transform)
    no_crs = tmp_path / "nocrs.tif"
    with rasterio.open(no_crs, "w", driver="GTiff", width=8, height=8, count=1, dtype="uint8") as dst:
        dst.write(np.full((1, 8, 8), 2, np.uint8))
    for path, words in ((far, "does not overlap"), (floats, "integer class raster"), (no_crs, "no CRS"),
                        (tmp_path / "missing.tif", "does not exist")):
        with pytest.raises(BadInput, match=words) as caught:
            read_cover(path, grid)
        assert "--classes" in str(caught.value)
    with pytest.raises(BadInput, match="convention"):
        read_cover(_write(tmp_path / "tagged.tif", np.full((8, 8), 2), "uint8", grid.transform,
                          tags={"GEORAY_CLASS_CONVENTION": "corine"}), grid)


def test_tile_list_takes_a_classes_column(tmp_path):
    (tmp_path / "tiles.csv").write_text("dsm,sigma,reference,method,tile,classes\na.tif,,ref.tif,m,t0,cls.tif\n"
                                        "b.tif,,ref.tif,m,t1,\n")
    rows = read_tiles(tmp_path / "tiles.csv")
    assert rows[0]["classes"] == str(tmp_path / "cls.tif") and rows[1]["classes"] is None


def test_a_bias_nearer_zero_is_the_better_one():
    rows = [{"method": "a", "tile": f"t{i}", "abs_bias_m": -1.0, "abs_nmad_m": 1.0} for i in range(3)]
    rows += [{"method": "b", "tile": f"t{i}", "abs_bias_m": 2.0, "abs_nmad_m": 2.0} for i in range(3)]
    paired = summarize_tiles(rows, n_boot=50)["paired"][0]["metrics"]
    assert paired["abs_bias_m"]["a_better"] == 3 and paired["abs_nmad_m"]["a_better"] == 3
