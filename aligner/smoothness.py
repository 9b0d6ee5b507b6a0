"""``eta="auto"``: the smoothness weight chosen from the data, by a label-free criterion.

Costs are normalised (robust z-scores, :mod:`aligner.windows`), so ``eta`` already means
the same for any descriptor and dataset; what is left to choose is how much a sequence
should trust its neighbours over its own frames, and that depends on how informative the
frames are. The criterion is cross-validation on the sequence itself: **predict the cheap
positions of held-out columns**.

- The test frames are cut into blocks of :data:`BLOCK` frames; fold ``f`` (of
  :data:`FOLDS`) holds out every ``FOLDS``-th block, starting at block ``f``.
- For every ``eta`` of :data:`ETA_GRID` and every fold, the chain is solved with the
  held-out frames' evidence removed (their costs set to a constant), so their labels
  are predicted from the neighbouring frames through the velocity prior alone.
- A held-out frame is *hit* when its predicted reference frame is within
  :data:`HIT_TOLERANCE` of one of the :data:`CHEAPEST` frames its own costs rank cheapest
  (one is too noisy a target where single frames are ambiguous). The smoothest ``eta``
  whose hit count is within one binomial standard error of the best count wins (the
  one-standard-error rule of cross-validation: a count is that noisy).

Too small an ``eta`` lets the path follow noise into wrong neighbours, too large a one
holds it to a velocity the run does not have; both predict held-out frames badly. No
label is used. Chosen on the re-timed Gardens Point walks (36 test/reference pairs and
re-timings, per reference, within +-2 frames): the criterion as here 0.887; with only
the single cheapest frame as target 0.872, and without the one-SE rule 0.862; the best
fixed eta of the grid 0.865, the worst 0.72. The generated presets were not used to
choose it (docs/RESULTS.md reports them as held-out checks).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

#: the candidate weights (in units of normalised cost per frame of velocity error)
ETA_GRID = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
#: held-out block length (frames of the problem being solved)
BLOCK = 8
#: number of folds (each frame is held out exactly once)
FOLDS = 3
#: a predicted frame within this many frames of the held-out frame's cheapest one is a hit
HIT_TOLERANCE = 2
#: a prediction hits when it is near any of a held-out frame's this many cheapest positions
CHEAPEST = 3
#: how many standard errors below the best hit count still count as "as good" (0: the best)
ONE_SE = 1.0
#: the value held-out costs are set to (any constant: only differences matter)
HELD_OUT_COST = 0.0


def held_out(m: int, fold: int, block: int | None = None, folds: int | None = None) -> np.ndarray:
    """``(m,)`` bool: the frames fold ``fold`` holds out."""
    return ((np.arange(m) // (block or BLOCK)) % (folds or FOLDS)) == fold


def select_eta(
    unary: np.ndarray,
    frames: np.ndarray,
    solve: Callable[[np.ndarray, np.ndarray], np.ndarray],
    grid: tuple[float, ...] | None = None,
) -> tuple[float, dict[float, int]]:
    """The ``eta`` of ``grid`` whose chains best predict held-out frames (module docstring).

    Args:
        unary: ``(m, K)`` non-negative normalised costs of one chain.
        frames: ``(m, K)`` reference frame of every node (to measure hits in frames).
        solve: ``solve(unary_batch (B, m, K), eta_batch (B,)) -> labels (B, m)``, the
            chain solver (batched, so the whole grid runs as one dynamic program).

    Returns:
        the chosen ``eta`` and the hit count of every candidate.
    """
    grid = ETA_GRID if grid is None else tuple(grid)
    m, K = unary.shape
    if m < 2 * BLOCK * FOLDS:
        # Too short to hold anything out and still have neighbours: the grid's middle.
        return float(grid[len(grid) // 2]), {}
    masks = [held_out(m, f) for f in range(FOLDS)]
    batch = []
    for mask in masks:
        u = unary.copy()
        u[mask] = HELD_OUT_COST
        batch.append(u)
    U = np.stack([b for _ in grid for b in batch])
    E = np.repeat(np.asarray(grid, dtype=np.float64), FOLDS)
    labels = solve(U, E)
    rows = np.arange(m)
    order = np.argsort(unary, axis=1, kind="stable")[:, :CHEAPEST]
    cheapest = frames[rows[:, None], order]  # (m, CHEAPEST)
    hits: dict[float, int] = {}
    for g, eta in enumerate(grid):
        h = 0
        for f, mask in enumerate(masks):
            lab = labels[g * FOLDS + f]
            pred = frames[rows[mask], lab[mask]]
            h += int((np.abs(pred[:, None] - cheapest[mask]) <= HIT_TOLERANCE).any(axis=1).sum())
        hits[float(eta)] = h
    best = max(hits.values())
    n = int(sum(mask.sum() for mask in masks))
    # The one-standard-error rule of cross-validation: the smoothest eta whose hit count
    # is within one binomial standard error of the best (a count's noise is that large).
    slack = ONE_SE * np.sqrt(best * max(0.0, 1.0 - best / n)) if n else 0.0
    chosen = max(e for e, h in hits.items() if h >= best - slack)
    return chosen, hits
