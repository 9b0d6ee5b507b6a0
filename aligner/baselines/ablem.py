"""ABLE-M (Arroyo et al. 2015) as OpenABLE runs it: binary descriptors matched over L + 1 frames.

Per reference, following OpenABLE's sources (``src/OpenABLE.cpp``; re-implemented):

1. one global binary descriptor per frame (extractor ``"able"``, ``layout="openable"``:
   OpenABLE's 1384-bit LDB of a 64x64 ``INTER_LINEAR`` patch, from the illumination-
   invariant image with alpha = 0.47 when ``illumination_invariant``; see
   :mod:`aligner.descriptors.binary`);
2. distance ``H[r, j]`` between reference frame ``r`` and test frame ``j``:
   ``distance="xor-bytes"`` (default) sums the XOR byte values, as OpenABLE's
   ``hamming_matching`` does; ``"bits"`` counts differing bits (the textbook Hamming);
3. the distance of candidate ``(r, j)`` is the sum of ``H[r - t, j - t]`` over
   ``frames="L+1"`` (default; OpenABLE's loop ``for k = L .. 0``) or ``"L"`` frames, with
   ``L = 20`` as in the paper's comparison; lower is better, and this sum is the score.

Where fewer pairs exist (the start of either sequence), the available ``a`` pairs are
summed and scaled by ``L / a`` -- OpenABLE's ``mult``, which scales to ``L`` even though
a full sum has ``L + 1`` terms.

:data:`variants` names the settings: ``"openable"`` (the defaults) and
``"whole-patch"``, this project's earlier ABLE-M (1386-bit LDB over the whole
``INTER_AREA`` patch, bit counts, L frames), kept as an option.
ABLE-M assumes equal speeds (one diagonal); ``velocities`` (default ``(1.0,)``) adds
trajectories ``H[r - round(v t), j - t]`` and keeps the lowest, for experiments.
``k_max`` restricts the match to ``|r - j| <= k_max``; ``None`` searches the whole reference.

Candidates for recall@K (``top_k = 10``): the match, then the reference frames of lowest
sequence distance of the query, each more than two frames from the earlier ones in its
reference (:mod:`aligner.candidates`); with ``k_max`` the
window's frames first, then the rest of the reference.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from ..descriptors.binary import hamming, xor_byte_distance
from ..matches import Matches
from . import BaselineError, SequenceLike, as_reference_list, describe_all, matches_from_scores, merge_conf

default_conf: dict[str, Any] = {
    "descriptor": "able",
    # the paper runs ABLE-M "with illumination invariance"; that needs colour frames
    "descriptor_conf": {"illumination_invariant": True, "alpha": 0.47},
    "size": None,
    "L": 20,
    "frames": "L+1",  # or "L"
    "distance": "xor-bytes",  # or "bits"
    "velocities": (1.0,),
    "k_max": None,
    "top_k": 10,
}


#: named settings, merged over :data:`default_conf` (``conf={**variants["whole-patch"], ...}``)
variants: dict[str, dict[str, Any]] = {
    "openable": {},
    "whole-patch": {
        "descriptor_conf": {**default_conf["descriptor_conf"], "layout": "whole-patch"},
        "frames": "L",
        "distance": "bits",
    },
}


def sequence_distances(
    h: np.ndarray, length: int, vs: Sequence[float] = (1.0,), frames: int | None = None
) -> np.ndarray:
    """``(m_ref, m)`` sum of ``h`` over the ``frames`` (default ``length``) pairs ending at every ``(r, j)``.

    Missing pairs (before the start of either sequence) are left out; a sum of ``a`` pairs,
    fewer than ``frames``, is scaled by ``length / a`` (OpenABLE's ``mult``).
    """
    m_ref, m = h.shape
    frames = length if frames is None else int(frames)
    t = np.arange(frames)
    offs = np.unique(np.round(np.asarray(vs, np.float64)[:, None] * t[None, :]).astype(np.int64), axis=0)
    pr = max(int(offs.max()), 0)
    pc = frames - 1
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
        np.minimum(best, np.where(cnt < frames, acc * (length / cnt), acc), out=best)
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
    if conf["frames"] not in ("L+1", "L"):
        raise BaselineError(f"baseline 'ablem': frames must be 'L+1' (OpenABLE) or 'L', got {conf['frames']!r}")
    if conf["distance"] not in ("xor-bytes", "bits"):
        raise BaselineError(
            f"baseline 'ablem': distance must be 'xor-bytes' (OpenABLE) or 'bits', got {conf['distance']!r}")
    refs = as_reference_list(references, "ablem")
    x, ys, t_desc = describe_all(test, refs, conf["descriptor"], conf["descriptor_conf"], conf["size"], "ablem")
    if x.dtype != np.uint8:
        raise BaselineError(f"baseline 'ablem': descriptor {conf['descriptor']!r} is not binary")
    t0 = time.perf_counter()
    dist = xor_byte_distance if conf["distance"] == "xor-bytes" else hamming
    frames = length + 1 if conf["frames"] == "L+1" else length
    scores = [sequence_distances(dist(y, x).astype(np.float64), length, vs, frames) for y in ys]
    info = {
        "L": length,
        "frames": frames,
        "distance": conf["distance"],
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
