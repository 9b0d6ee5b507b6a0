"""ABLE-M (Arroyo et al. 2015): binary descriptors matched over the last L frames.

Per reference, as published:

1. one global binary descriptor per frame (extractor ``"able"``: LDB of a 64x64 patch,
   from the illumination-invariant image with alpha = 0.47 when ``illumination_invariant``);
2. Hamming distance ``H[r, j]`` between reference frame ``r`` and test frame ``j``, counting
   differing bits;
3. the distance of candidate ``(r, j)`` is the sum of ``H[r - t, j - t]`` over the last
   ``L = 20`` frames ``t = 0 .. L-1`` (the paper's comparison uses L = 20; OpenABLE's loop
   actually sums L + 1 frames); lower is better, and this sum is the score.

Where fewer than L aligned pairs exist (the start of either sequence), the sum of the
available pairs is scaled by ``L / available``, as OpenABLE does (its ``mult``).
ABLE-M assumes equal speeds (one diagonal); ``velocities`` (default ``(1.0,)``) adds
trajectories ``H[r - round(v t), j - t]`` and keeps the lowest, for experiments.
``k_max`` restricts the match to ``|r - j| <= k_max``; ``None`` searches the whole reference.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from ..descriptors.binary import hamming
from ..matches import Matches
from . import BaselineError, SequenceLike, as_reference_list, describe_all, matches_from_scores, merge_conf

default_conf: dict[str, Any] = {
    "descriptor": "able",
    # the paper runs ABLE-M "with illumination invariance"; that needs colour frames
    "descriptor_conf": {"illumination_invariant": True, "alpha": 0.47},
    "size": None,
    "L": 20,
    "velocities": (1.0,),
    "k_max": None,
    "top_k": 10,
}


def sequence_distances(h: np.ndarray, length: int, vs: Sequence[float] = (1.0,)) -> np.ndarray:
    """``(m_ref, m)`` sum of ``h`` over the ``length`` frames ending at every ``(r, j)``.

    Missing pairs (before the start of either sequence) are left out and the sum scaled by
    ``length / available``.
    """
    m_ref, m = h.shape
    t = np.arange(length)
    offs = np.unique(np.round(np.asarray(vs, np.float64)[:, None] * t[None, :]).astype(np.int64), axis=0)
    pr = max(int(offs.max()), 0)
    pc = length - 1
    hp = np.zeros((m_ref + pr, m + pc))
    hp[pr:, pc:] = h
    vp = np.zeros((m_ref + pr, m + pc))
    vp[pr:, pc:] = 1.0
    best = np.full((m_ref, m), np.inf)
    for row in offs:
        acc = np.zeros((m_ref, m))
        cnt = np.zeros((m_ref, m))
        for o, dt in zip(row, t):
            if o < 0:  # a negative velocity is rejected before; keep the slice arithmetic honest
                raise BaselineError("baseline 'ablem': velocities must be positive")
            acc += hp[pr - o : pr - o + m_ref, pc - dt : pc - dt + m]
            cnt += vp[pr - o : pr - o + m_ref, pc - dt : pc - dt + m]
        # cnt >= 1 always: the pair (r, j) itself exists
        np.minimum(best, acc * (length / cnt), out=best)
    return best


def match(test: SequenceLike, references: Sequence[SequenceLike], conf: dict[str, Any] | None = None) -> Matches:
    """ABLE-M against every reference separately; the lowest distance over references wins."""
    conf = merge_conf(default_conf, conf, "ablem")
    length = int(conf["L"])
    if length < 1:
        raise BaselineError(f"baseline 'ablem': L must be >= 1, got {conf['L']}")
    vs = tuple(float(v) for v in conf["velocities"])
    if not vs or min(vs) <= 0:
        raise BaselineError(f"baseline 'ablem': velocities must be positive numbers, got {conf['velocities']!r}")
    refs = as_reference_list(references, "ablem")
    x, ys, t_desc = describe_all(test, refs, conf["descriptor"], conf["descriptor_conf"], conf["size"], "ablem")
    if x.dtype != np.uint8:
        raise BaselineError(f"baseline 'ablem': descriptor {conf['descriptor']!r} is not binary")
    t0 = time.perf_counter()
    scores = [sequence_distances(hamming(y, x).astype(np.float64), length, vs) for y in ys]
    info = {
        "L": length,
        "velocities": list(vs),
        "k_max": conf["k_max"],
        "bits": int(x.shape[1]) * 8,
        "descriptor_conf": dict(conf["descriptor_conf"] or {}),
        "describe_seconds": t_desc,
    }
    out = matches_from_scores("ablem", scores, conf["k_max"], conf["top_k"], info)
    out.info["match_seconds"] = time.perf_counter() - t0
    out.info["seconds"] = t_desc + out.info["match_seconds"]
    return out
