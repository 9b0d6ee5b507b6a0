"""Tiles by place: tiled = untiled on 10^4 synthetic-city frames, tiles that follow positions,
bad tile plans refused before any work."""
from __future__ import annotations

import numpy as np
import pytest

from aligner import tiles
from aligner.global_align import align_global
from placematch_io.execution import Executor
from scenes import city


@pytest.mark.slow
def test_tiled_equals_untiled_on_ten_thousand_frames(tmp_path):
    # one reference keeps it to seconds; the test is the stitching, not the reference count
    folder = city.generate({"test_frames": 10_000, "references": 1, "coverage": [[0.0, 1.0]], "seed": 3},
                           tmp_path / "city")
    test, refs, tpos, rpos = city.load(folder)  # memory maps: the tiles get their paths
    assert tiles._spec(test)[0] == "npy"
    untiled = align_global(test, refs, max_cells=0)
    tiled = align_global(test, refs, max_cells=0, tile_frames=2560, executor=Executor(workers=2))
    assert tiled.info["beam"]["tiles"] == [[0, 2560], [2560, 5120], [5120, 7680], [7680, 10000]]
    for name in ("best_ref", "best_frame", "path_ref", "path_frame", "matched", "score", "no_match_evidence"):
        np.testing.assert_array_equal(getattr(tiled, name), getattr(untiled, name), err_msg=name)
    # the pick heads the ranked candidates; the lower ones are the min-marginals of the
    # windows a chunk has, and a tile's warm-up may bring it other windows than the
    # untiled chunk had (measured: 5.6 % of the lower entries differ here)
    np.testing.assert_array_equal(tiled.ranked_frame[:, 0], untiled.ranked_frame[:, 0])
    assert tiled.info["energy"] == untiled.info["energy"]
    acc = city.accuracy(tiled.best_ref, tiled.best_frame, tiled.matched, tpos, rpos)
    assert acc["matched_accuracy"] > 0.95


def test_tiles_follow_positions():
    # a run that stands still for its first half: tiles of 500 m hold very different frame counts
    pos = np.concatenate([np.zeros(2048), np.arange(6144) * 1.0])
    plan = tiles.plan(len(pos), 512, chunk=128, half=20, positions=pos, tile_m=1500.0)
    starts = [a for a, _ in plan]
    assert starts[0] == 0 and all(a % 128 == 0 for a in starts)
    assert plan[-1][1] == len(pos) and all(b == c for (_, b), (c, _) in zip(plan, plan[1:]))
    travelled = [pos[b - 1] - pos[a] for a, b in plan]
    # every tile but the first spans ~1500 m of place (snapped to the chunk grid); the first
    # holds the 2048 frames of standing still
    assert all(1300 <= t <= 1700 for t in travelled[1:-1])
    assert plan[0][1] - plan[0][0] > 2048
    # 2-D coordinates: the same metres
    xy = np.stack([pos * 0.6, pos * 0.8], axis=1)
    assert tiles.plan(len(pos), 512, chunk=128, half=20, positions=xy, tile_m=1500.0) == plan


@pytest.mark.parametrize("kw, word", [
    ({"tile_frames": 60}, "shorter than two lines"),
    ({"tile_frames": 200}, "multiple of the beam"),
    ({"tile_frames": 512, "positions": np.zeros(10), "tile_m": 5.0}, "positions"),
    ({"tile_frames": 512, "positions": np.zeros(1000), "tile_m": 0}, "metres"),
    ({"tile_frames": 512.0}, "integer"),
])
def test_bad_tile_plans_refused_by_name(kw, word):
    with pytest.raises(tiles.TileError, match=word):
        tiles.plan(1000, chunk=128, half=20, **kw)


def test_refused_before_any_tile_runs():
    class NoExecutor:  # entering it would start work
        def __enter__(self):
            raise AssertionError("the executor was used before the plan was checked")

    t = np.ones((1000, 8), np.float32)
    with pytest.raises(tiles.TileError, match="shorter than two lines"):
        align_global(t, [t], max_cells=0, tile_frames=64, executor=NoExecutor())
