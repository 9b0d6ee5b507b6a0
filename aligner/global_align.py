"""The default alignment: sequence costs over the whole matrix, one exact global search.

``formulation="global"`` of :func:`aligner.align` (the default) runs this:

1. node costs per reference (:mod:`aligner.sequence_costs`): centred exact cosines, a
   robust z-score along each test frame's row, integers, the mean along the cheapest
   straight line through each node;
2. one chain over the test frames whose states are every frame of every reference plus a
   hidden "no match" state, searched exactly over the whole matrix
   (:mod:`aligner.global_dp`): free start and end, advances ``0 .. D_MAX`` per frame, jumps
   (a test that skips ahead or changes reference), hidden stretches;
3. per frame the optimum path's state, and confidences from min-marginals:
   - ``score`` (lower is better, what the PR threshold sweeps): the optimum minus the
     cheapest path that does *not* match this frame within ``TOLERANCE`` frames of the
     pick (it goes hidden, or elsewhere). Negative means the data prefers the pick;
   - ``matched``: the optimum path matches the frame (it is not hidden there);
   - ``no_match_evidence``: the cheapest path through a match minus the cheapest path
     through hidden at this frame (positive: the frame is better explained as no match);
   - ``ranked_ref`` / ``ranked_frame`` (recall@K): the pick, then the reference frames of
     lowest min-marginal (the cost of the best path forced through them), each more than
     ``TOLERANCE`` frames from the earlier ones in its reference (a frame of another
     reference is never suppressed), :data:`CANDIDATES` of them.

No velocity is estimated and no band is fixed before the search: nothing is committed
before all the evidence is in. Constants (:data:`HIDDEN_COST` and the line length in
:mod:`aligner.sequence_costs`) were chosen on the tuning half of ``placematch suite``.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from .global_dp import jump_count, path_energy, search
from .sequence_costs import HALF_LENGTH, SCALE, SLOPES, centred_unit, node_costs, sequence_filter

#: the descriptor of the default (chosen on the tuning half of the suite)
DEFAULT_DESCRIPTOR = "hog"
#: the largest advance per test frame (reference frames): a test at up to 4x the reference's speed
D_MAX = 4
#: the cost of a hidden frame, in z units of the sequence costs: a stretch is "no match"
#: where no line in reach stands out of its frames' background by more than this. Tuning
#: half (55 cases, line half-length 20, a frame right when matched within +-2 or, without a
#: true match, not matched): -0.5 -> 0.867, -1.0 -> 0.896, -1.5 -> 0.855. (A second robust
#: z-score of the line costs along each row, hidden at -2 / -3 / -4 of those: 0.874 / 0.846
#: / 0.768.)
HIDDEN_COST = -1.0
#: the cost of a jump (skip ahead, go back, change reference), in z units (tuning half:
#: 0.5 -> 0.948, 2.0 -> 0.949)
JUMP_COST = 2.0
#: frames either side of the pick that count as "the same match" for the score
TOLERANCE = 2
#: ranked candidates per frame (recall@K up to 10, VPR-Bench's)
CANDIDATES = 10
#: the search runs whole up to this many cells (m x all reference frames); above, the beam
#: search of aligner.beam (linear in m)
MAX_CELLS = 2 * 10**8


#: the second look at abstention: where the frames' no-match evidence falls into two
#: clearly separated populations -- the split of the sorted evidence of greatest Fisher
#: ratio ``(m1 - m0)^2 / (v0 + v1)`` reaches this, each side holding at least
#: :data:`SPLIT_MIN_SHARE` of the frames -- the upper population (nearer "no match")
#: abstains too. The hidden cost is one threshold for every run, but how strongly a true
#: match stands out differs by place and condition (Gardens Point's cross-condition
#: matches at about -1 z, the generated route's at -3 z, where its frames past the
#: reference's end sat at -1 to 0 z: ranked perfectly, AUC 1.000, yet 95 % matched).
#: Tuning half (121 cases): ratio 16 -> mean 0.936 but 9 cases lower (Gardens Point
#: synchronised pairs split in two), 20 -> 2 lower, 25 -> 0.929 (from 0.920) with no case
#: lower, 36 -> 0.924, 64 -> 0.920 (no split taken).
SPLIT_FISHER = 25.0
SPLIT_MIN_SHARE = 0.05


class GlobalAlignError(ValueError):
    """Inputs the global alignment cannot take; the message names them."""


def model_conf() -> dict[str, Any]:
    """The model's constants, as recorded with every result."""
    return {"d_max": D_MAX, "hidden_cost": HIDDEN_COST, "jump_cost": JUMP_COST, "line_half_length": HALF_LENGTH,
            "slopes": [str(s) for s in SLOPES], "scale": SCALE}


def line_half_length(m: int, ref_lengths: Sequence[int], half: int = HALF_LENGTH) -> int:
    """The half-length of the lines for these runs: at most a quarter of the shorter run (on
    a 10-frame pair a 41-frame line has too few taps inside the matrix, and the true match's
    line, which leaves it wherever the test starts elsewhere, was not taken)."""
    return min(int(half), max(0, (min([int(m), *map(int, ref_lengths)]) - 1) // 4))


def global_costs(test_desc: np.ndarray, ref_descs: Sequence[np.ndarray], half: int = HALF_LENGTH) -> np.ndarray:
    """``(m, S)`` int32 sequence costs of the references side by side, lines of
    :func:`line_half_length`."""
    half = line_half_length(len(test_desc), [len(r) for r in ref_descs], half)
    test = centred_unit(test_desc, "test", np.float32)
    # each reference's costs filtered in place (one (m, n) array of them at a time, and no
    # copy to join them when there is one reference)
    parts = [sequence_filter(node_costs(test, centred_unit(r, f"reference {i}", np.float32)), SLOPES, half, in_place=True)
             for i, r in enumerate(ref_descs)]
    return parts[0] if len(parts) == 1 else np.ascontiguousarray(np.concatenate(parts, axis=1))


def evidence_split(evidence: np.ndarray, fisher: float = SPLIT_FISHER, min_share: float = SPLIT_MIN_SHARE) -> float | None:
    """The threshold between two separated populations of no-match evidence (see
    :data:`SPLIT_FISHER`), or None where the frames form one population."""
    x = np.sort(np.asarray(evidence, dtype=np.float64))
    n = len(x)
    lo = max(2, int(n * min_share))
    if n - lo <= lo:
        return None
    k = np.arange(lo, n - lo)
    cs, cs2 = np.cumsum(x), np.cumsum(x * x)
    m0 = cs[k - 1] / k
    m1 = (cs[-1] - cs[k - 1]) / (n - k)
    v0 = cs2[k - 1] / k - m0 * m0
    v1 = (cs2[-1] - cs2[k - 1]) / (n - k) - m1 * m1
    ratio = (m1 - m0) ** 2 / (v0 + v1 + 1e-12)
    best = int(np.argmax(ratio))
    if not ratio[best] >= fisher:
        return None
    return float((x[k[best] - 1] + x[k[best]]) / 2)


def energy_of(cost: np.ndarray, lengths: Sequence[int], ref: np.ndarray, frame: np.ndarray,
              hidden: float = HIDDEN_COST, jump: float = JUMP_COST) -> int:
    """The model's energy of a path given as (reference, frame) per test frame (-1: no match)."""
    offsets = np.cumsum((0,) + tuple(lengths))[:-1]
    ref = np.asarray(ref, dtype=np.int64)
    state = np.where(ref >= 0, offsets[np.maximum(ref, 0)] + np.asarray(frame, dtype=np.int64), -1)
    return path_energy(cost, tuple(lengths), state, d_max=D_MAX, hidden=int(round(hidden * SCALE)),
                       jump=int(round(jump * SCALE)))


def align_global(
    test_desc: np.ndarray,
    ref_descs: Sequence[np.ndarray],
    *,
    hidden_cost: float = HIDDEN_COST,
    jump_cost: float = JUMP_COST,
    half_length: int = HALF_LENGTH,
    keep_costs: bool = True,
    max_cells: int = MAX_CELLS,
    beam_conf: dict[str, Any] | None = None,
    tile_frames: int | None = None,
    executor: Any = None,
    costs: np.ndarray | None = None,
) -> Any:
    """The global formulation for ready descriptors -> :class:`aligner.align.Alignment`.

    ``costs``: the sequence costs :func:`global_costs` made of these descriptors at this
    ``half_length`` (a study of the search's settings makes them once per case); whole-matrix
    searches only.

    Up to ``max_cells`` cells the whole matrix is searched; above, the beam search of
    :mod:`aligner.beam` (the same model on bands around a few hypotheses, linear in ``m``;
    ``beam_conf`` over its defaults; no cost matrix is kept; with ``tile_frames``, in tiles
    of the run on ``executor``, :mod:`aligner.tiles`). ``info["search"]`` says which ran.
    """
    from .align import Alignment

    lengths = tuple(len(r) for r in ref_descs)
    m = len(test_desc)
    h, J = int(round(hidden_cost * SCALE)), int(round(jump_cost * SCALE))
    whole = m * sum(lengths) <= max_cells
    t0 = time.perf_counter()
    if costs is not None and (not whole or np.shape(costs) != (m, sum(lengths))):
        raise GlobalAlignError(f"costs must be the whole ({m}, {sum(lengths)}) matrix of global_costs, got shape "
                               f"{np.shape(costs)}" + ("" if whole else " (above max_cells the beam search makes its own)"))
    if whole:
        cost = global_costs(test_desc, ref_descs, half_length) if costs is None else costs
    t1 = time.perf_counter()
    # two spare candidates: where the pick is not the first (a tie of the optimum's marginal)
    # it may suppress up to two of them (they are > TOLERANCE apart)
    if whole:
        gp = search(cost, lengths, d_max=D_MAX, hidden=h, jump=J, window=TOLERANCE, candidates=CANDIDATES + 2)
    else:
        from .beam import beam_search

        cost, keep_costs = None, False
        gp = beam_search(test_desc, ref_descs, half=line_half_length(m, lengths, half_length), d_max=D_MAX, hidden=h,
                         jump=J, window=TOLERANCE, candidates=CANDIDATES + 2, conf=beam_conf,
                         tile_frames=tile_frames, executor=executor)
    t2 = time.perf_counter()
    N = len(lengths)
    offsets = np.cumsum((0,) + lengths)[:-1]
    block = np.searchsorted(offsets, np.arange(sum(lengths)), side="right") - 1

    def split(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ok = state >= 0
        s = np.maximum(state, 0)
        return np.where(ok, block[s], -1), np.where(ok, s - offsets[block[s]], -1)

    path_ref, path_frame = split(gp.state)
    matched = gp.state >= 0  # the path's: the picks, scores and local costs follow it
    # the pick: the optimum path's state where it matches, else the best match state by marginal
    pick_state = np.where(matched, gp.state, gp.best_state)
    best_ref, best_frame = split(pick_state)
    alt = np.minimum(gp.far_marginal, gp.hidden_marginal)
    score = np.where(matched, gp.value - alt, gp.best_marginal - gp.value).astype(np.float64) / SCALE
    no_match_evidence = (gp.best_marginal - gp.hidden_marginal).astype(np.float64) / SCALE
    local_frame = gp.block_state - offsets[:, None]
    # a reference's local score: how much worse the best path through its best frame is
    local_cost = (gp.block_marginal - gp.value).astype(np.float64) / SCALE
    # where several paths are optimal (integer costs tie) the picked reference's local match
    # is the pick itself, not another state of the same marginal
    cols = np.arange(m)
    local_frame[best_ref, cols] = best_frame
    local_cost[best_ref, cols] = np.where(matched, 0.0, local_cost[best_ref, cols])
    ranked_ref, ranked_frame = split(_ranked_states(gp.cand_state, pick_state, block))
    energy = int(gp.value)
    info: dict[str, Any] = {
        "formulation": "global",
        **model_conf(),
        "hidden_cost": float(hidden_cost),
        "jump_cost": float(jump_cost),
        "line_half_length": line_half_length(m, lengths, half_length),  # as run: short runs shrink it
        "energy": energy / SCALE,
        "matched_frames": int(matched.sum()),
        "hidden_frames": int((~matched).sum()),
        "jumps": jump_count(lengths, gp.state, D_MAX),
        "couple_references": True,
        "solver": "dp",
        "search": "whole" if whole else "beam",
        "seconds": {"costs": t1 - t0, "search": t2 - t1},
    }
    if not whole:
        info["beam"] = {k: v for k, v in gp.stats.items()}
    result = Alignment(
        method="maxflow",
        best_ref=best_ref,
        best_frame=best_frame,
        score=score,
        local_frame=local_frame,
        local_cost=local_cost,
        ranked_ref=ranked_ref,
        ranked_frame=ranked_frame,
        info=info,
        cost=(cost[None] if keep_costs else None),
        shift=np.where(local_frame >= 0, local_frame - np.arange(m)[None, :], 0),
        source_side=None,
        cuts_per_column=np.ones((N, m), dtype=np.int64),
        flow_value=float("nan"),
        k_max=0,
        eta=float("nan"),
        formulation="global",
        solver="dp",
        ref_lengths=lengths,
    )
    threshold = evidence_split(no_match_evidence)
    abstain = matched & (no_match_evidence >= threshold) if threshold is not None else np.zeros(m, bool)
    info["evidence_split"] = threshold
    info["abstained_by_split"] = int(abstain.sum())
    result.matched = matched & ~abstain
    result.no_match_evidence = no_match_evidence
    result.path_ref, result.path_frame = path_ref, path_frame
    return result


def _ranked_states(cand: np.ndarray, pick: np.ndarray, block: np.ndarray) -> np.ndarray:
    """``(m, CANDIDATES)`` states: the pick, then the DP's candidates it does not suppress.

    The DP's first candidate is the lowest-marginal match state; the pick is the optimum
    path's state, which ties it wherever the path matches, so the two differ only in a tie
    (or nowhere). Where they differ, the candidates within TOLERANCE of the pick give way.
    """
    m = len(pick)
    c = np.maximum(cand, 0)
    near = (cand < 0) | ((block[c] == block[pick][:, None]) & (np.abs(cand - pick[:, None]) <= TOLERANCE))
    order = np.argsort(near, axis=1, kind="stable")  # the free candidates first, in their order
    rest = np.take_along_axis(np.where(near, -1, cand), order, axis=1)
    out = np.concatenate([pick[:, None], rest[:, : CANDIDATES - 1]], axis=1)
    same = cand[:, 0] == pick
    out[same] = cand[same, :CANDIDATES]
    return out.reshape(m, CANDIDATES)


__all__ = ["align_global", "global_costs", "line_half_length", "energy_of", "evidence_split", "model_conf", "GlobalAlignError", "HIDDEN_COST", "JUMP_COST",
           "D_MAX", "TOLERANCE"]
