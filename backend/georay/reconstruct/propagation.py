"""Propagation: uncertain heights tested against their neighbours' heights by NCC along their rays.

Where the network is unsure — on L3's streets between tall blocks, the network's coarse stage often
settles between the roofs and the street, and the refinements cannot reach the street from there —
a neighbour a few pixels away often has the right height. PatchMatch stereo (Bleyer et al., 2011)
and its multi-view descendants (COLMAP, ACMM) spread good hypotheses that way: each pixel tries its
neighbours' heights and keeps the one that matches best. Here the pixels that may change are those
whose σ exceeds ``SIGMA_TRACK_PX`` pixels of track in the most oblique view (far beyond what the
photometric refinement can move); each tries the heights of the pixels ``OFFSETS_PX`` away in eight
directions, scored by NCC over a ``PATCH`` × ``PATCH`` window averaged over the source views that
see it, and takes the best if it beats its own score by ``MARGIN`` and reaches ``MIN_NCC``;
``ITERATIONS`` rounds let a good height travel further. Confident pixels keep their heights.

The constants were chosen on validation tiles (seeds 8000–8009, L1–L5, BENCHMARKS.md): with a
margin of 0.1 and a floor of 0.5, L3's aligned error grew (roof heights spread into the streets
they had already filled); with 0.2 and 0.7 every tier's absolute error fell, by 0.1–1.1 %. It is a
small lever: on L3 about half of the cells off by more than 5 m have no neighbour within 5 m that holds
the right height.

The candidates are heights of the same window, and NCC at a height is a property of the rays, so a
vertical-origin shift moves every candidate and every score with it: the equivariance of DESIGN.md
§4 holds. σ is not changed.
"""

from __future__ import annotations

import numpy as np

#: a pixel may take a neighbour's height when its σ exceeds this many pixels of track
SIGMA_TRACK_PX = 3.0
#: distances (reference pixels) of the neighbours whose heights a pixel tries, in eight directions
OFFSETS_PX = (3, 8, 20)
#: rounds of propagation
ITERATIONS = 2
#: NCC a neighbour's height must gain over the pixel's own
MARGIN = 0.2
#: the smallest NCC a taken height may have
MIN_NCC = 0.7
#: NCC window side, pixels
PATCH = 7

_DIRECTIONS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def shifted(a: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """``a`` moved so that each pixel holds the value of the pixel (dr, dc) away; NaN off the edge."""
    out = np.full(a.shape, np.nan)
    h, w = a.shape
    if abs(dr) >= h or abs(dc) >= w:
        return out
    src = a[max(dr, 0):h + min(dr, 0), max(dc, 0):w + min(dc, 0)]
    out[max(-dr, 0):h + min(-dr, 0), max(-dc, 0):w + min(-dc, 0)] = src
    return out


def propagate(height: np.ndarray, may_change: np.ndarray, score_of, offsets_px=OFFSETS_PX,
              iterations: int = ITERATIONS, margin: float = MARGIN, min_ncc: float = MIN_NCC) -> np.ndarray:
    """Heights of the pixels ``may_change`` replaced by a neighbour's where it matches clearly better.

    Args:
        height: [h, w] heights (m), NaN = none.
        may_change: [h, w] bool, the uncertain pixels.
        score_of: heights [h, w] → NCC [h, w] (NaN where unscored).

    Returns:
        [h, w] float64 heights; NaN stays NaN.
    """
    h = np.asarray(height, np.float64).copy()
    change = may_change & np.isfinite(h)
    if not change.any():
        return h
    score = np.nan_to_num(score_of(h), nan=-1.0)
    for _ in range(iterations):
        for d in offsets_px:
            for dr, dc in _DIRECTIONS:
                cand = shifted(h, dr * d, dc * d)
                s = np.nan_to_num(score_of(np.where(np.isfinite(cand), cand, h)), nan=-1.0)
                better = change & np.isfinite(cand) & (s > score + margin) & (s >= min_ncc)
                h = np.where(better, cand, h)
                score = np.where(better, s, score)
    return h
