"""Single-frame nearest neighbour: every test frame on its own, no sequence at all.

The same descriptors and cost as the max-flow aligner (HOG, ``1 - cos``, eq. 1), so the
difference between the two is exactly what the flow network adds. Binary descriptors are
compared by Hamming distance (bit counts) instead. ``k_max`` restricts the search to
reference frames ``j + k``, ``|k| <= k_max`` (the aligner's range); ``None`` searches the
whole reference.

Candidates for recall@K (``top_k = 10``): the frames of lowest cost, each more than two
frames from the earlier ones in its reference (:mod:`aligner.candidates`), VPR-Bench's
retrieval with non-maximum suppression; with ``k_max`` the window's frames first, then the
rest of the reference.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from ..descriptors import get_extractor
from ..descriptors.binary import hamming
from ..matches import Matches
from . import SequenceLike, as_reference_list, describe_all, matches_from_scores, merge_conf

default_conf: dict[str, Any] = {
    "descriptor": "hog",
    "descriptor_conf": None,
    "size": None,
    "k_max": None,
    "top_k": 10,
}


def cosine_cost(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(m, D)`` test x ``(m_ref, D)`` reference -> ``(m_ref, m)`` ``1 - cos``; a zero vector costs 1."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    nx = np.linalg.norm(x, axis=1)
    ny = np.linalg.norm(y, axis=1)
    xs = np.divide(x, nx[:, None], out=np.zeros_like(x), where=nx[:, None] > 0)
    ys = np.divide(y, ny[:, None], out=np.zeros_like(y), where=ny[:, None] > 0)
    return 1.0 - ys @ xs.T


def match(test: SequenceLike, references: Sequence[SequenceLike], conf: dict[str, Any] | None = None) -> Matches:
    """Best single reference frame per test frame (within ``k_max``), best over references."""
    conf = merge_conf(default_conf, conf, "nearest")
    refs = as_reference_list(references, "nearest")
    x, ys, t_desc = describe_all(test, refs, conf["descriptor"], conf["descriptor_conf"], conf["size"], "nearest")
    t0 = time.perf_counter()
    binary = get_extractor(conf["descriptor"], conf["descriptor_conf"]).binary
    scores = [hamming(y, x).astype(np.float64) if binary else cosine_cost(x, y) for y in ys]
    info = {
        "k_max": conf["k_max"],
        "descriptor": conf["descriptor"] if isinstance(conf["descriptor"], str) else conf["descriptor"].name,
        "distance": "hamming" if binary else "1-cos",
        "describe_seconds": t_desc,
    }
    out = matches_from_scores("nearest", scores, conf["k_max"], conf["top_k"], info)
    out.info["match_seconds"] = time.perf_counter() - t0
    out.info["seconds"] = t_desc + out.info["match_seconds"]
    return out
