"""Choosing between models (``georay compare-models``) on validation tiles below the held-out line.

Each validation tile is reconstructed by each model with its raw σ (no calibration), scored at
k = 0 against the tile's truth inside the area every view sees (:func:`georay.evaluation.score.score_files`),
and the tile means are the figures a choice between checkpoints rests on. Held-out seeds are
refused: they are for the final evaluation and never used to choose.
"""

from __future__ import annotations

#: the headline keys averaged over the tiles
KEYS = ("abs_mae_m", "aln_mae_m", "pag_c_2.5_pct", "rf_pct")


def compare_models(models, tiles, tier: str, seeds: str, size: int, log=print) -> dict:
    """Tile means of :data:`KEYS` per model: ``{model: {key: mean}}``.

    Args:
        models: model files; tiles: folder of the ``<tier>_<seed>`` tiles (made there when missing)
            and of the per-model reconstructions (cached, shared with ``georay calibrate``).
        tier: tier name; seeds: ``A-B`` text; size: tile size in px.
        log: called with one line per model.

    Raises:
        BadInput: a malformed seed range, or one reaching the held-out seeds.
    """
    import json

    import numpy as np

    from georay.evaluation.protocol import raw_sigma_reconstruction
    from georay.evaluation.score import headline, score_files
    from georay.synth.tiers import seed_range

    seed_list = seed_range(seeds, held_out=False)
    results = {}
    for model in models:
        rows = []
        for seed in seed_list:
            truth, dsm, sig = raw_sigma_reconstruction(tiles, tier, seed, size, model)
            result, _, _ = score_files(dsm, truth, sigma_path=sig, k=0)
            rows.append(headline(result.metrics))
        results[model] = {k: float(np.mean([r[k] for r in rows if r.get(k) is not None])) for k in KEYS}
        log(f"{model} " + json.dumps({k: round(v, 3) for k, v in results[model].items()}))
    return results
