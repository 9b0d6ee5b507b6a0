"""DAG shortest path (Naseer, Spinello, Burgard, Stachniss, AAAI 2014, "network flows").

Every test frame (query) ``j`` has one *match* node per reference frame ``r`` (cost: the
cosine distance ``1 - cos``, the aligner's eq. 1) and one *hidden* node per ``r`` ("no
match here", a fixed cost): the hidden nodes let the path cross stretches where nothing
matches without being forced onto a wrong frame. Edges go from query ``j`` to query
``j + 1`` and advance the reference by ``0 .. v_max`` frames (Naseer's fan-out); the path
may start and end anywhere. The shortest path is found by dynamic programming over the
queries (a DAG: no cycles), exact and ``O(m n v_max)``.

As published, a node costs ``1 / similarity`` (``cost="inverse"``, the default: ``1 / cos``,
cosines below 1e-3 clipped there); ``cost="cosine"`` gives the ``1 - cos`` of every other
method of this project instead, to isolate the graph. The hidden cost defaults to ``"auto"``:
the median over queries of the median cost of the query's row — the cost of a typical
non-match, so a hidden node wins only where nothing in reach is better than that.

Queries on hidden nodes are reported as no match (frame -1, score inf): they are never
accepted, as in the paper. Per reference one path; the global pick is the lowest cost.

Candidates for recall@K (``top_k = 10``): the path's match, then the query's cheapest
nodes (the node costs: inside the window, then outside it), each more than two frames from
the earlier ones in its reference (:mod:`aligner.candidates`). A query on a hidden node keeps rank 1 empty
(no match, as above) and gets its cheapest nodes from rank 2.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from ..descriptors import get_extractor
from ..candidates import suppressed_top_k, window_first
from ..matches import Matches
from . import BaselineError, SequenceLike, as_reference_list, describe_all, merge_conf, window_mask
from .nearest import cosine_cost

default_conf: dict[str, Any] = {
    "descriptor": "hog",
    "descriptor_conf": None,
    "size": None,
    "k_max": None,
    "v_max": 4,
    "hidden_cost": "auto",
    "cost": "inverse",
    "top_k": 10,
}


def shortest_path(cost: np.ndarray, v_max: int, hidden: float) -> tuple[np.ndarray, np.ndarray]:
    """The DAG's shortest path through a ``(m, n)`` cost matrix (inf = no node).

    Returns ``(frame, matched)``: the reference frame of every query on the path and
    whether the path used its match node (False: the hidden node).
    """
    m, n = cost.shape
    best_node = np.minimum(cost, hidden)  # each (j, r): the cheaper of its two nodes
    D = best_node[0].copy()
    back = np.zeros((m, n), dtype=np.int16)
    for j in range(1, m):
        prev, arg = D.copy(), np.zeros(n, dtype=np.int16)
        for d in range(1, min(v_max, n - 1) + 1):
            cand = np.full(n, np.inf)
            cand[d:] = D[:-d]
            better = cand < prev
            prev = np.where(better, cand, prev)
            arg = np.where(better, d, arg)
        D = prev + best_node[j]
        back[j] = arg
    frame = np.empty(m, dtype=np.int64)
    frame[-1] = int(np.argmin(D))
    for j in range(m - 1, 0, -1):
        frame[j - 1] = frame[j] - back[j, frame[j]]
    rows = np.arange(m)
    matched = cost[rows, frame] <= hidden
    return frame, matched


def auto_hidden_cost(cost: np.ndarray) -> float:
    """The median over queries of the query's median cost (a typical non-match)."""
    finite = np.where(np.isfinite(cost), cost, np.nan)
    return float(np.nanmedian(np.nanmedian(finite, axis=1)))


def match(test: SequenceLike, references: Sequence[SequenceLike], conf: dict[str, Any] | None = None) -> Matches:
    """The DAG shortest path against every reference; best over references per query."""
    conf = merge_conf(default_conf, conf, "dag")
    v = conf["v_max"]
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise BaselineError(f"baseline 'dag': v_max must be an integer >= 1, got {v!r}")
    h = conf["hidden_cost"]
    if h != "auto" and (isinstance(h, bool) or not isinstance(h, (int, float)) or not np.isfinite(h)):
        raise BaselineError(f"baseline 'dag': hidden_cost must be 'auto' or a finite number, got {h!r}")
    if conf["cost"] not in ("inverse", "cosine"):
        raise BaselineError(f"baseline 'dag': cost must be 'inverse' (Naseer's 1 / similarity) or 'cosine', got {conf['cost']!r}")
    refs = as_reference_list(references, "dag")
    extractor = get_extractor(conf["descriptor"], conf["descriptor_conf"])
    if extractor.binary:
        raise BaselineError("baseline 'dag': needs a real-valued descriptor (cosine cost), not a binary one")
    x, ys, t_desc = describe_all(test, refs, conf["descriptor"], conf["descriptor_conf"], conf["size"], "dag")
    t0 = time.perf_counter()
    m = len(x)
    local_frame = np.full((len(ys), m), -1, dtype=np.int64)
    local_cost = np.full((len(ys), m), np.inf)
    hidden_used, rank = [], []
    for i, y in enumerate(ys):
        c = cosine_cost(x, y).T  # (m, n)
        if conf["cost"] == "inverse":
            c = 1.0 / np.maximum(1.0 - c, 1e-3)
        inside = window_mask(len(y), m, conf["k_max"])
        rank.append((c.T, inside))
        c = np.where(inside.T, c, np.inf)
        hidden = auto_hidden_cost(c) if h == "auto" else float(h)
        frame, matched = shortest_path(c, int(v), hidden)
        local_frame[i] = np.where(matched, frame, -1)
        local_cost[i] = np.where(matched, c[np.arange(m), frame], np.inf)
        hidden_used.append(hidden)
    best_ref = np.argmin(local_cost, axis=0)
    score = local_cost[best_ref, np.arange(m)]
    found = np.isfinite(score)
    info = {
        "k_max": conf["k_max"], "v_max": int(v), "hidden_cost": hidden_used, "cost": conf["cost"],
        "descriptor": conf["descriptor"] if isinstance(conf["descriptor"], str) else conf["descriptor"].name,
        "describe_seconds": t_desc, "match_seconds": time.perf_counter() - t0,
    }
    best_ref = np.where(found, best_ref, -1)
    best_frame = np.where(found, local_frame[np.maximum(best_ref, 0), np.arange(m)], -1)
    # candidates: the path's match first, then the best frames of the DAG's node costs (its
    # own score matrix, inside the window) with suppression; a hidden query's start with
    # its cheapest node
    ranked_ref, ranked_frame = suppressed_top_k(window_first([r for r, _ in rank], [w for _, w in rank]), best_ref,
                                                best_frame, int(conf["top_k"]))
    info["seconds"] = t_desc + info["match_seconds"]
    return Matches("dag", best_ref, best_frame, score, local_frame, local_cost, ranked_ref, ranked_frame, info)
