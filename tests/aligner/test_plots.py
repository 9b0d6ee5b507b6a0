from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from aligner.atomic import atomic_path
from aligner.matches import Matches
from aligner.plots.match_sheet import pick_rows, plot_match_sheet
from aligner.plots.route_map import outcome_masks, plot_route_map


def _matches(m: int = 20) -> Matches:
    j = np.arange(m)
    local_frame = np.stack([j, np.clip(j + 2, 0, m - 1)])
    local_cost = np.stack([np.full(m, 0.3), np.full(m, 0.2)])
    return Matches("maxflow", np.ones(m, int), local_frame[1], local_cost[1], local_frame, local_cost)


def test_outcome_masks_partition_the_queries():
    accepted = np.array([1, 1, 0, 0, 1], bool)
    correct = np.array([1, 0, 1, 0, 0], bool)
    has_true = np.array([1, 1, 1, 0, 1], bool)
    masks = outcome_masks(accepted, correct, has_true)
    assert masks["TP"].tolist() == [True, False, False, False, False]
    assert masks["FP"].tolist() == [False, True, False, False, True]
    assert masks["FN"].tolist() == [False, False, True, False, False]
    with pytest.raises(ValueError, match="differ"):
        outcome_masks(accepted[:3], correct, has_true)


def test_route_map_and_match_sheet_write_pngs(tmp_path):
    m = 20
    t = np.linspace(0, 3, m)
    xy = np.c_[np.cos(t), np.sin(t)] * 50
    out = plot_route_map(xy, np.arange(m) % 3 > 0, np.arange(m) % 2 == 0, np.ones(m, bool), tmp_path / "map.png")
    assert Image.open(out).size[0] > 300
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (m, 24, 32, 3), dtype=np.uint8)
    mt = _matches(m)
    sheet = plot_match_sheet(mt, frames, [frames, frames], tmp_path / "sheet.png", rows=4, correct=np.ones(m, bool))
    assert Image.open(sheet).size[1] > 200
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png", "sheet.png"]  # no temp files left
    with pytest.raises(ValueError, match="reference stacks"):
        plot_match_sheet(mt, frames, [frames], tmp_path / "x.png")
    with pytest.raises(ValueError, match="xy"):
        plot_route_map(xy[:5], np.ones(m, bool), np.ones(m, bool), np.ones(m, bool), tmp_path / "y.png")


def test_pick_rows_spreads_inside_the_sequence():
    rows = pick_rows(200, 6)
    assert len(rows) == 6 and rows.min() >= 10 and rows.max() <= 189
    assert pick_rows(3, 10).tolist() == [0, 1, 2]


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "f.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        tmp.write_text("whole")
    assert target.read_text() == "whole" and list(tmp_path.iterdir()) == [target]
    assert target.stat().st_mode & 0o044  # readable by others, like a plain open()


def test_surface_default_title_names_what_ran():
    from types import SimpleNamespace

    from aligner.plots.surface import default_title

    cost = np.zeros((2, 30, 7))
    velocity = SimpleNamespace(cost=cost, band_centre=np.zeros((2, 30), int), eta=5.0, flow_value=float("nan"),
                               formulation="velocity")
    t = default_title(velocity)
    assert "nan" not in t and "flow" not in t and "band +-3" in t and "N=2, m=30" in t
    paper = SimpleNamespace(cost=cost, band_centre=None, eta=0.01, flow_value=1.25, formulation="paper")
    assert default_title(paper) == "max-flow alignment: N=2, m=30, k_max=3, eta=0.01, paper graph, flow 1.25"
    paper.flow_value = float("inf")  # k_max = 0: every column tied to both terminals, no finite flow
    assert default_title(paper).endswith("paper graph")
