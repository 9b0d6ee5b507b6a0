"""``eta="auto"``: the smoothness weight chosen from the data, by label-free criteria.

Costs are normalised (robust z-scores, :mod:`aligner.windows`), so ``eta`` already means
the same for any descriptor and dataset; what is left to choose is how much a sequence
should trust its neighbours over its own frames, and that depends on how informative the
frames are. The two passes of :mod:`aligner.velocity_align` ask different questions, so
each has its criterion:

**Coarse pass: the evidence** (:func:`evidence_eta`). The chain is a hidden Markov model:
the matched reference frame advances by ``d`` with probability ``p(d) ∝ exp(-eta |d - v|)``
over the allowed advances, and a frame's normalised costs are standard normal except at
its true match, where they are shifted down by ``mu`` (the contrast of a match). The
likelihood ratio of "frame ``j`` matches ``a``" is then ``exp(-mu z_ja - mu²/2)``, and the
model's evidence for ``(eta, mu)`` is, in the Viterbi approximation, the best path's
``-mu Σ z - m mu²/2 + Σ log p(d)``. ``mu`` is maximised out (alternating with the path)
and the ``eta`` of :data:`ETA_GRID` with the highest evidence wins. The normaliser of ``p(d)`` is what makes this work: a small
``eta`` spreads the prior over every advance and pays ``log`` of their number at every
frame; a large one pays ``eta |d - v|`` wherever the run changes speed.

A test run slower than the reference (``v < 1``) sees each stretch between two reference
frames in ``1 / v`` frames, and their costs against the reference share that stretch's
errors: counting them as independent looks overstates the data by ``1 / v`` against the
prior, and the evidence then prefers chains rough enough to follow those shared errors. The
data term is therefore weighted by ``w = min(1, v)`` (floored at :data:`WEIGHT_MIN`): a test
frame counts for the new ground it covers. On the half-speed Gardens Point walk (every
frame twice) the unweighted evidence chose ``eta`` 1 for the day_right reference where 2 and
5 score 2-4 points more; the other cases of the suite keep their choices.

**Fine pass: predicting held-out frames** (:func:`select_eta`). In the band, the expected
velocity follows the coarse path stretch by stretch, so what is left is how closely the
fine chain should follow it:

- The test frames are cut into blocks of :data:`BLOCK` frames; fold ``f`` (of
  :data:`FOLDS`) holds out every ``FOLDS``-th block, starting at block ``f``.
- For every ``eta`` of :data:`ETA_GRID` and every fold, the chain is solved with the
  held-out frames' evidence removed (their costs set to a constant), so their labels
  are predicted from the neighbouring frames through the velocity prior alone.
- A held-out frame is *hit* when its predicted reference frame is within
  :data:`HIT_TOLERANCE` of one of the :data:`CHEAPEST` frames its own costs rank cheapest.
  The smoothest ``eta`` whose hit count is within one binomial standard error of the best
  count wins (the one-standard-error rule of cross-validation).

Why not one criterion for both. Held-out prediction on the coarse pass prefers small
``eta``: neighbouring frames share their confusions (a stretch of test frames that all
resemble the same wrong place), so a rough chain "predicts" a held-out frame's cheapest
frames by copying its neighbours' mistakes. It chose 0.2-0.5 where 2 was right on the
re-timed Gardens Point walks, and the coarse path it gave lost up to 18 points. The
evidence does not reward copying. On the fine pass the evidence chose rougher chains than
the held-out criterion and lost 1.6 points on average. Measured on the Gardens Point suite
(:mod:`placeenv.desync_suite`, 10 re-timed cases, with the sequence-score pick and the
realised velocity): held-out prediction on both passes averages 0.928; evidence on both
passes 0.953; evidence coarse and held-out fine 0.965; the best fixed ``eta`` of the grid
0.954. The generated presets were not used to choose (docs/RESULTS.md reports them as
held-out checks).
"""
from __future__ import annotations

from typing import Any, Callable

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
#: the evidence's match contrast (how far below the rest a true match's z-score lies):
#: where its alternating maximisation starts, how many rounds, and its floor
MU_START = 2.0
MU_ROUNDS = 3
MU_MIN = 0.05
#: the floor of the evidence's data weight ``min(1, v)`` (a test run that barely moves)
WEIGHT_MIN = 0.05


def evidence_eta(
    z: np.ndarray,
    advances: np.ndarray,
    v: float | np.ndarray,
    solve: Callable[[np.ndarray], Any],
    grid: tuple[float, ...] | None = None,
) -> tuple[float, dict[float, float]]:
    """The ``eta`` of ``grid`` with the highest (Viterbi) evidence (module docstring).

    For a path with match costs ``S = Σ z`` and prior deviations ``D = Σ |d - v|``, the log
    evidence is ``w (-mu S - m mu²/2) - eta D - Σ log norm(eta)``, with the data weight
    ``w = min(1, mean v)`` of a slow run (module docstring). The best path for
    ``(eta, mu)`` is the chain at smoothness ``eta / (w mu)`` (the energy is ``w mu`` times the
    chain's), and the best ``mu`` for a path is ``-S / m`` (its matches' mean z): the two
    are alternated from ``mu`` = :data:`MU_START`, :data:`MU_ROUNDS` times, each round one
    batched DP over the grid; every round can only raise the evidence.

    Args:
        z: ``(m, K)`` normalised costs of one chain (standard normal away from matches).
        advances: ``(m-1, nd)`` (or ``(nd,)``) the allowed advances ``d`` per step.
        v: expected advance (scalar or ``(m-1,)``).
        solve: ``solve(smoothness (B,)) -> ChainResult`` of the chains on ``z - z.min()``
            (``labels`` (B, m) and ``value`` (B,)), batched: one DP per round.

    Returns:
        the chosen ``eta`` and every candidate's log evidence.
    """
    grid = ETA_GRID if grid is None else tuple(grid)
    eta = np.asarray(grid, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    m = z.shape[0]
    z0 = float(z.min())
    vv = np.broadcast_to(np.asarray(v, dtype=np.float64), (max(m - 1, 0),))
    d = np.broadcast_to(np.asarray(advances, dtype=np.float64), (len(vv), np.shape(advances)[-1]))
    dev = np.abs(d - vv[:, None])  # (m-1, nd)
    # the prior's log normaliser summed over the steps, per candidate
    log_norm = np.array([float(np.logaddexp.reduce(-e * dev, axis=1).sum()) for e in eta])
    w = data_weight(vv)
    mu = np.full(len(eta), MU_START)
    best = np.full(len(eta), -np.inf)
    rows = np.arange(m)
    for _ in range(MU_ROUNDS):
        lam = eta / (w * mu)
        res = solve(lam)
        S = z[rows[None, :], res.labels].sum(axis=1)  # match costs of each path (unshifted)
        D = (res.value - (S - m * z0)) / lam  # the paths' prior deviations
        mu = np.maximum(-S / m, MU_MIN)
        best = np.maximum(best, w * (-mu * S - m * mu ** 2 / 2) - eta * D - log_norm)
    chosen = float(eta[int(np.argmax(best))])
    return chosen, {float(e): float(b) for e, b in zip(eta, best)}


def data_weight(v: float | np.ndarray) -> float:
    """The evidence's weight of a frame's costs, ``min(1, mean v)`` floored at
    :data:`WEIGHT_MIN`: a test frame of a run slower than the reference counts for the share
    of a reference frame's stretch it newly covers (module docstring)."""
    vv = np.asarray(v, dtype=np.float64)
    mean = float(vv.mean()) if vv.size else 1.0
    return float(min(1.0, max(WEIGHT_MIN, mean)))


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
