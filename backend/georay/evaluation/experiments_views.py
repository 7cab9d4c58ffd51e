"""Experiment 5 of ``georay experiments``: counterfactuals on the views.

Each changes what the reconstruction is given and nothing else, and is scored by the project's
scorer at k = 0 (Abs. MAE beside the normal run's) and compared with the normal DSM cell by cell:

- **drop a view**: the last source view left out (N → N − 1 views; with two views there is
  nothing to drop);
- **swap two views' RPCs**: the last two views keep their images and exchange their cameras,
  so every ray of those views points at the wrong ground: the output must get much worse, or
  the reconstruction must refuse (no tie points), which is the better outcome;
- **permute the views**: the source views in reverse order, the reference unchanged (a
  different reference reconstructs other pixels): the network averages the views, the pointing
  correction treats each alone, so the DSM must not change beyond float noise.
"""

from __future__ import annotations

from georay.evaluation.experiments_runs import NORMAL, TileRuns, dsm_change, mae_row

PERMUTATION_TOLERANCE_M = 1e-3  #: the largest change a permutation of the views may make


def view_variants(runs: TileRuns) -> dict:
    """name → (the variant's view paths, reference first; what it changes, in words)."""
    paths = [str(p) for p in runs.views()]
    n = len(paths)
    out = {}
    if n > 2:
        out["drop_view"] = (paths[:-1], f"view_{n - 1} left out ({n - 1} views)")
    rpcs = runs.rpcs()
    i, j = (n - 2, n - 1) if n > 2 else (0, 1)
    swapped = list(rpcs)
    swapped[i], swapped[j] = rpcs[j], rpcs[i]
    out["swap_rpcs"] = (runs.write_variant("swap_rpcs", swapped), f"view_{i} and view_{j} exchange their RPCs")
    if n > 2:
        order = [0] + list(range(n - 1, 0, -1))
        out["permute_views"] = ([paths[k] for k in order], "views in the order " + ", ".join(f"view_{k}" for k in order))
    return out


def counterfactuals(runs: TileRuns, normal_row: dict) -> dict:
    """Experiment 5 on one tile (module docstring).

    Args:
        normal_row: the normal run's headline row (:func:`georay.evaluation.experiments_runs.mae_row`).

    Returns:
        ``normal_abs_mae_m`` and per variant: what it changes, its headline row (or ``error``), its
        change from the normal DSM (:func:`georay.evaluation.experiments_runs.dsm_change`) and
        ``abs_mae_ratio`` (its Abs. MAE over the normal one).
    """
    base = runs.run(NORMAL)
    out = {"normal_abs_mae_m": normal_row.get("abs_mae_m"), "variants": {}}
    for name, (paths, what) in view_variants(runs).items():
        run = runs.run(name, paths)
        row = mae_row(runs, run)
        entry = {"what": what, "score": row}
        if run.error is None:
            entry["change"] = dsm_change(base, run)
            mae, ref = row.get("abs_mae_m"), normal_row.get("abs_mae_m")
            entry["abs_mae_ratio"] = mae / ref if mae is not None and ref else None
        out["variants"][name] = entry
    return out
