"""Real data: Gardens Point day_left (test) against day_right (reference), frame j = frame j.

Figures measured at 320x180 with a +-3 frame tolerance (the paper's), AUC:

=====================  =========  ===============
method                 +-5 frames whole reference
=====================  =========  ===============
nearest (HOG, 1-cos)   0.610      0.183
max-flow (eta 0.01)    0.635      (0.154 at k_max=100)
SeqSLAM                0.937      0.389
ABLE-M (invariant)     0.979      0.901
random                 0.41       0.005
=====================  =========  ===============
"""
from __future__ import annotations

import pytest

from aligner.baselines import load_colour, run_baseline
from aligner.baselines import ablem
from aligner.metrics import GroundTruth, auc, pr_curve
from aligner.sequences import load_sequence

SIZE = (320, 180)


@pytest.fixture(scope="module")
def day(gardens_point):
    return {
        "test": load_sequence(gardens_point / "day_left", SIZE),
        "ref": load_sequence(gardens_point / "day_right", SIZE),
    }


@pytest.fixture(scope="module")
def gt():
    return GroundTruth.identity(200, 1, tolerance=3)


def score(m, gt) -> float:
    return auc(pr_curve(m, gt))


def test_sequences_beat_single_frames_in_the_papers_window(day, gt):
    from aligner.align import align

    nn = score(run_baseline("nearest", day["test"], [day["ref"]], {"k_max": 5}), gt)
    seq = score(run_baseline("seqslam", day["test"], [day["ref"]], {"k_max": 5}), gt)
    mf = score(align(day["test"], [day["ref"]], k_max=5, eta=0.01, formulation="paper"), gt)
    rnd = score(run_baseline("random", 200, [200], {"k_max": 5, "seed": 0}), gt)
    assert seq > nn + 0.2  # 0.937 vs 0.610
    assert mf > nn  # 0.635 vs 0.610: the paper's eta = 0.01 smooths very little
    assert min(nn, seq, mf) > rnd + 0.15  # the window alone: ~0.41


def test_whole_reference_search(day, gardens_point, gt):
    nn = score(run_baseline("nearest", day["test"], [day["ref"]]), gt)
    seq = score(run_baseline("seqslam", day["test"], [day["ref"]]), gt)
    colour = [load_colour(gardens_point / n, SIZE) for n in ("day_left", "day_right")]
    able = score(run_baseline("ablem", colour[0], [colour[1]]), gt)
    whole_patch = score(run_baseline("ablem", colour[0], [colour[1]], ablem.variants["whole-patch"]), gt)
    assert seq > nn + 0.1  # 0.389 vs 0.183
    # LDB over 20 frames is strong on day vs day: OpenABLE's layout (default) 0.783, the
    # project's earlier whole-patch LDB counting bits 0.921
    assert able > 0.7
    assert whole_patch > 0.8
