"""benchmarks/stratified_tables.py on a hand-built ``georay evaluate`` folder: pooled strata, paired differences.

Two flat tiles (every cell in the 0-5° bin) of different sizes and building shares; each method's
DSM is the truth plus a constant error per land-cover group, so every pooled absolute-frame number
is a ratio of cell counts (the aligned frame is checked against the tiles' own strata: on a flat
tile the alignment may shift the building rows off the grid). A tile mean instead of the
cell-weighted pool would give 2.0 m, not 2.5 m, for GeoRay's buildings.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from rasterio.transform import from_origin

from georay.io import write_geotiff

from .conftest import benchmark_script

GROUND, BUILDING, WATER = 2, 6, 9  # DFC2019 codes (the classes' default convention)
#: tile → (side px, building rows, water cells (rows, cols) or None)
TILES = {"L1_9000": (16, 4, None), "L1_9001": (24, 8, (slice(20, 24), slice(0, 5)))}
#: method → tile → error (m) per class code
ERRORS = {"GeoRay": {"L1_9000": {BUILDING: 1.0, GROUND: 0.0}, "L1_9001": {BUILDING: 3.0, GROUND: 0.0, WATER: 2.0}},
          "plane sweep (classical)": {"L1_9000": {BUILDING: 0.5, GROUND: 0.0},
                                      "L1_9001": {BUILDING: 0.5, GROUND: -1.0, WATER: 4.0}}}


def _load_script():
    return benchmark_script("stratified_tables")


def _write(path, data, nodata=-9999.0):
    path.parent.mkdir(parents=True, exist_ok=True)
    write_geotiff(path, data, "EPSG:32740", from_origin(340_000.0, 7_660_000.0, 1.0, 1.0), nodata=nodata,
                  overviews=False)


def _evaluate_folder(root):
    """tiles/<tile>/truth_eval.tif, truth_classes.tif and rec/<tile>/<slug>/dsm.tif; L1_9002 has no DSM."""
    for tile, (side, building_rows, water) in {**TILES, "L1_9002": (16, 4, None)}.items():
        codes = np.full((side, side), GROUND, np.uint8)
        codes[:building_rows] = BUILDING
        if water:
            codes[water] = WATER
        truth = np.full((side, side), 100.0)
        _write(root / "tiles" / tile / "truth_eval.tif", truth)
        _write(root / "tiles" / tile / "truth_classes.tif", codes, nodata=None)
        for method, slug in (("GeoRay", "GeoRay"), ("plane sweep (classical)", "plane_sweep_classical")):
            if tile in ERRORS[method]:
                error = np.vectorize(ERRORS[method][tile].get)(codes).astype(float)
                _write(root / "rec" / tile / slug / "dsm.tif", truth + error)


def test_pooled_strata_are_cell_weighted_and_paired_differences_per_tile(tmp_path, capsys):
    _evaluate_folder(tmp_path / "eval")
    script = _load_script()
    md = script.main(["--eval", str(tmp_path / "eval"), "--tiers", "L1", "L2", "--out", str(tmp_path / "out")])
    doc = json.loads((tmp_path / "out" / "stratified.json").read_text())
    assert (tmp_path / "out" / "stratified.md").read_text() == md and md in capsys.readouterr().out
    assert sorted(doc["tiles"]["L1"]) == ["L1_9000", "L1_9001"] and doc["tiles"]["L2"] == {}
    assert any("L1_9002 GeoRay" in s for s in doc["skipped"]) and any(s.startswith("L2") for s in doc["skipped"])

    pooled = doc["summary"]["L1"]["pooled"]
    geo, sweep = pooled["GeoRay"]["cover"], pooled["plane sweep (classical)"]["cover"]
    cells = 16 * 16 + 24 * 24  # 832: 256 building, 20 water, 556 ground
    expect = {  # (method block, stratum): (share %, pooled MAE m, tiles with the stratum)
        (0, "building"): (100 * 256 / cells, (64 * 1.0 + 192 * 3.0) / 256, 2),
        (0, "ground"): (100 * 556 / cells, 0.0, 2),
        (0, "water"): (100 * 20 / cells, 2.0, 1),
        (0, "all"): (100.0, (64 * 1.0 + 192 * 3.0 + 20 * 2.0) / cells, 2),
        (1, "building"): (100 * 256 / cells, 0.5, 2),
        (1, "ground"): (100 * 556 / cells, 364 * 1.0 / 556, 2),
        (1, "all"): (100.0, (256 * 0.5 + 364 * 1.0 + 20 * 4.0) / cells, 2),
    }
    for (which, name), (share, mae, n_tiles) in expect.items():
        s = (geo, sweep)[which][name]
        assert s["share_pct"] == pytest.approx(share) and s["n_tiles"] == n_tiles
        assert s["abs"]["mae_m"] == pytest.approx(mae)
    for method, block in pooled.items():  # aligned frame: whatever the alignment did, pooled by its cells per tile
        per_tile = [t[method]["strata"]["cover"]["aln"]["building"] for t in doc["tiles"]["L1"].values()]
        weighted = sum(b["n"] * b["mae_m"] for b in per_tile) / sum(b["n"] for b in per_tile)
        assert block["cover"]["building"]["aln"]["mae_m"] == pytest.approx(weighted)
    assert geo["building"]["aln"]["nmad_m"] == pytest.approx(0.0) and geo["bridge"]["n_tiles"] == 0
    slope = pooled["GeoRay"]["slope"]["0-5"]
    assert slope["share_pct"] == pytest.approx(100.0)
    assert slope["abs"]["mae_m"] == pytest.approx(geo["all"]["abs"]["mae_m"])

    diff = doc["summary"]["L1"]["paired"]["cover"]
    assert diff["building"]["abs"]["mean_diff_m"] == pytest.approx(((1 - 0.5) + (3 - 0.5)) / 2)
    assert diff["building"]["abs"]["ci95"] == pytest.approx([0.5, 2.5]) and diff["building"]["abs"]["n_tiles"] == 2
    assert diff["ground"]["abs"]["mean_diff_m"] == pytest.approx((0.0 + 1.0 * -1) / 2)
    assert diff["water"]["abs"]["n_tiles"] == 0 and diff["water"]["abs"]["mean_diff_m"] is None  # 20 cells < 50
    assert "| building | 30.8 | 2.50 | " in md and "| 2 | 30.8 | 0.50 | " in md and "| +1.50 [+0.50, +2.50] (2) |" in md
