"""benchmarks/fusion_strata.py's pooling on hand-built per-tile figures (the gain of fusion and the two-view ratio)."""

from __future__ import annotations

import pytest

from .conftest import benchmark_script


@pytest.fixture(scope="module")
def fusion_strata():
    return benchmark_script("fusion_strata")


def test_gain_is_the_mean_of_per_tile_gains_and_two_views_a_ratio(fusion_strata):
    tiles = {
        "L1_9000": {"all": {"cells": 100, "normal": 0.8, "mv_only": 1.0, "mono_only": 3.0},
                    "water": {"cells": 60, "normal": 1.0, "mv_only": 2.0, "mono_only": 1.5},
                    "N = 2": {"cells": 90, "normal": 1.2, "mv_only": 1.5, "three_views": 0.8}},
        "L1_9001": {"all": {"cells": 300, "normal": 0.9, "mv_only": 0.9, "mono_only": 2.0},
                    "water": {"cells": 10, "normal": None, "mv_only": None, "mono_only": None},
                    "N = 2": {"cells": 250, "normal": 1.8, "mv_only": 1.8, "three_views": 0.9}},
    }
    pooled = fusion_strata.pool(tiles)
    assert pooled["all"]["gain_pct"] == pytest.approx(10.0)  # (20 % + 0 %) / 2
    assert pooled["all"]["mae_normal_m"] == pytest.approx(0.85) and pooled["all"]["cells"] == 400
    assert pooled["water"]["gain_pct"] == pytest.approx(50.0) and pooled["water"]["gain_tiles"] == 1
    assert pooled["N = 2"]["two_over_three"] == pytest.approx(1.75)  # (1.5 + 2.0) / 2
    assert pooled["N = 2"]["gain_pct"] == pytest.approx(10.0)
    md = fusion_strata.render({"L1": pooled})
    assert "| water | 2 | 70 | 1.00 | 2.00 | 1.50 | +50.0" in md and "ratio 1.75" in md
