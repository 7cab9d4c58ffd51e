"""The strata of issue 16 (georay.evaluation.view_strata) on a hand-built tile whose answers are counted by hand.

Three real Pleiades cameras (cropped) look at flat ground 2300 m high; a grid of 30 × 30 cells of
1 m lies around their common point. Each view's first-surface truth is the ground, except a block
of view 0's pixels that something 10 m higher hides: exactly the cells that project into that
block are seen by two views, every other cell by all three.
"""

from __future__ import annotations

import json

import numpy as np

from georay.camera.geodesy import lonlat_to_utm, utm_epsg
from georay.evaluation.view_strata import tile_strata, views_seeing
from georay.grid import Grid
from georay.synth.tile_writers import write_truth_view, write_view

from .model_scenes import GROUND_H_M, cameras

SIZE, CELLS = 128, 30


def _tile(tmp_path, texture_rows: int = 0):
    rpcs, (lon, lat) = cameras(SIZE)
    epsg = utm_epsg(lon, lat)
    x, y = (float(v) for v in lonlat_to_utm(lon, lat, epsg))
    grid = Grid.north_up(epsg, np.floor(x) - CELLS / 2, np.floor(y) + CELLS / 2, 1.0, CELLS, CELLS)
    views = []
    rng = np.random.default_rng(0)
    for i, rpc in enumerate(rpcs):
        first = np.full((SIZE, SIZE), GROUND_H_M, np.float32)
        if i == 0:
            first[50:70, 40:60] = GROUND_H_M + 10.0
        write_truth_view(tmp_path / f"truth_view_{i}.tif", first)
        image = rng.integers(100, 4000, (SIZE, SIZE)).astype(np.uint16)
        image[:texture_rows] = 1000  # a featureless band across the top of each view
        write_view(tmp_path / f"view_{i}.tif", image, rpc)
        views.append({"truth": f"truth_view_{i}.tif", "rpc_unbiased": rpc.to_dict()})
    scene = {"gsd_m": 0.5, "datum_offset_m": {"total": 0.0}, "views": views}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    return rpcs, grid


def test_a_cell_hidden_in_one_view_is_seen_by_two(tmp_path):
    rpcs, grid = _tile(tmp_path)
    truth = np.full((CELLS, CELLS), GROUND_H_M)
    seen, (col, row) = views_seeing(tmp_path, truth, grid)
    in_block = (row >= 50) & (row < 70) & (col >= 40) & (col < 60)
    assert 0 < in_block.sum() < truth.size  # the block hides some cells, not all
    np.testing.assert_array_equal(seen[0], ~in_block)
    assert seen[1].all() and seen[2].all()
    strata = tile_strata(tmp_path, truth, grid)
    np.testing.assert_array_equal(strata["two_views"], in_block)
    np.testing.assert_array_equal(strata["all_views"], ~in_block)
    assert not strata["one_view"].any() and not strata["water"].any()


def test_edge_strip_low_texture_and_cells_without_truth(tmp_path):
    rpcs, grid = _tile(tmp_path, texture_rows=SIZE // 2)
    truth = np.full((CELLS, CELLS), np.nan)
    truth[2:28, 3:27] = GROUND_H_M  # 26 × 24 valid cells of 1 m
    strata = tile_strata(tmp_path, truth, grid)
    assert strata["all"].sum() == 26 * 24
    assert strata["edge_strip"].sum() == 26 * 24 - 6 * 4  # ten rings of 1 m cells inside the edge
    low = strata["low_texture"]
    assert not (low & ~strata["all"]).any()
    _, (col, row) = views_seeing(tmp_path, truth, grid)
    flat = strata["all"] & (row < SIZE // 2 - 4)  # patches wholly inside the featureless band: contrast 0
    assert flat.sum() > 0.1 * strata["all"].sum()  # more than a tenth of the cells: all of them, ties included
    assert (low == (flat | (low & (row < SIZE // 2 + 4)))).all() and flat[low].sum() == flat.sum()
