"""benchmarks/peers/run_peers.py's paired table: GeoRay − peer per tile on the common cells, on hand-built results."""

from __future__ import annotations

import pytest

from .conftest import benchmark_script


def _tile(georay: float, peer: float | None) -> dict:
    common = {"error": "a DSM is missing"} if peer is None else {
        "georay": {"abs_mae_m": georay, "aln_mae_m": georay / 2, "aln_rmse_m": georay * 2},
        "cars": {"abs_mae_m": peer, "aln_mae_m": peer / 2, "aln_rmse_m": peer * 2}}
    return {"common": {"cars": common}}


def test_paired_differences_skip_failed_tiles_and_count_georays_wins():
    peers = benchmark_script("peers/run_peers")
    res = {"peers": ["cars"], "tiles": [_tile(1.0, 0.5), _tile(0.4, 0.6), _tile(2.0, None), _tile(0.8, 1.0)]}
    row = peers.paired_on_common(res)["cars"]
    assert row["tiles"] == 3  # the tile the peer failed on is left out
    # differences +0.5, −0.2, −0.2 (Abs. MAE); halved and doubled for the other two metrics
    assert row["abs_mae_m"]["mean"] == pytest.approx(0.1 / 3)
    assert row["aln_rmse_m"]["mean"] == pytest.approx(0.2 / 3)
    assert row["abs_mae_m"]["georay_lower"] == 2
    # the tile-bootstrap interval of a mean of three: from all −0.2 to all +0.5 at most
    assert -0.2 - 1e-12 <= row["abs_mae_m"]["low"] < row["abs_mae_m"]["mean"] < row["abs_mae_m"]["high"] <= 0.5 + 1e-12
