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
    assert "nan" not in t and "flow" not in t and "band ±3 frames around the coarse match" in t and "N=2, m=30" in t
    paper = SimpleNamespace(cost=cost, band_centre=None, eta=0.01, flow_value=1.25, formulation="paper")
    assert default_title(paper) == "max-flow alignment: N=2, m=30, k_max=3, eta=0.01, paper graph, flow 1.25"
    paper.flow_value = float("inf")  # k_max = 0: every column tied to both terminals, no finite flow
    assert default_title(paper).endswith("paper graph")


def test_every_method_has_its_own_colour_and_line_style_in_every_figure(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.colors import to_rgba

    from aligner.compare_confs import METHODS, confs
    from aligner.metrics import GroundTruth, pr_curve
    from aligner.plots.pr import plot_pr_curves
    from aligner.plots.styles import METHOD_STYLES, method_style
    from placeenv.agents import AGENTS

    names = set(METHODS) | set(AGENTS) | {k for c in confs.values() for k in c["methods"]}
    names |= {"maxflow:exact,uncoupled"}  # the demo's extra row
    assert names <= set(METHOD_STYLES), sorted(names - set(METHOD_STYLES))
    looks = {n: (to_rgba(method_style(n).colour), str(method_style(n).linestyle)) for n in names}
    # the complaints: maxflow and maxflow:paper both red; seqslam and dag both solid blue
    assert looks["maxflow"] != looks["maxflow:paper"] and looks["seqslam"] != looks["dag"]
    assert len(set(looks.values())) == len(looks), "two methods look alike"
    # a variant or a per-reference run never looks like its method's own (solid) row, and
    # is the same in every process (no hash())
    for derived in ("maxflow:eta=0.3", "seqslam[day_right]", "seqslam[night_right]"):
        st = method_style(derived)
        assert st.colour == method_style(derived.split(":")[0].split("[")[0]).colour and st.linestyle != "-"
        assert method_style(derived) == st
    # per-reference runs of one figure: one dash per reference, in the figure's order
    refs = ["day", "dusk", "winter", "spring", "autumn"]
    assert len({str(method_style(f"seqslam[{r}]", refs).linestyle) for r in refs}) == 5
    # the PR figure draws exactly these styles
    m = _matches(20)
    curve = pr_curve(m, GroundTruth.identity(20, 2, 1))
    from aligner.plots import pr as pr_module

    drawn = {}
    real_save = pr_module.save_figure

    def keep(fig, path, *a, **k):
        for line in fig.axes[0].get_lines():
            drawn[line.get_label().split(" (AUC")[0]] = (to_rgba(line.get_color()), line.get_linestyle())
        return real_save(fig, path, *a, **k)

    pr_module.save_figure = keep
    try:
        plot_pr_curves({"maxflow": curve, "maxflow:paper": curve, "dag": curve, "seqslam": curve}, tmp_path / "pr.png")
    finally:
        pr_module.save_figure = real_save
    assert len(set(drawn.values())) == 4
    assert drawn["maxflow"][0] == to_rgba(METHOD_STYLES["maxflow"].colour)
    assert drawn["dag"][0] == to_rgba(METHOD_STYLES["dag"].colour) != drawn["seqslam"][0]


def test_surface_title_clears_the_first_panel_and_axes_speak_frames(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from matplotlib.figure import Figure

    from aligner.plots import surface

    N, m, K = 2, 30, 7
    rng = np.random.default_rng(0)
    band = np.tile(np.arange(m), (N, 1))
    alignment = SimpleNamespace(cost=rng.random((N, m, K)), band_centre=band, local_frame=band + 1, eta=5.0,
                                flow_value=float("nan"), formulation="velocity", best_ref=np.zeros(m, int),
                                score=rng.random(m), shift=np.ones((N, m), int))
    seen = {}
    real = Figure.savefig

    def keep(fig, *a, **k):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        seen["suptitle"] = fig._suptitle.get_window_extent(r)
        seen["panel"] = fig.axes[0].title.get_window_extent(r)
        seen["ylabel"] = fig.axes[0].get_ylabel()
        return real(fig, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep)
    surface.plot_surface(alignment, tmp_path / "s.png", ["day", "dusk"], title="matching surface: demo (seed 0): "
                         "night against day, dusk")
    assert seen["suptitle"].y0 > seen["panel"].y1, (seen["suptitle"], seen["panel"])  # above, not over it
    assert "coarse path" not in seen["ylabel"] and "frames" in seen["ylabel"]


def test_match_sheet_says_only_the_picked_reference_has_a_border(tmp_path, monkeypatch):
    import matplotlib.figure

    titles = []
    real = matplotlib.figure.Figure.suptitle

    def keep(fig, text, *a, **k):
        titles.append(text)
        return real(fig, text, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "suptitle", keep)
    frames = np.zeros((20, 24, 32, 3), np.uint8)
    plot_match_sheet(_matches(20), frames, [frames, frames], tmp_path / "a.png", rows=2, correct=np.ones(20, bool))
    plot_match_sheet(_matches(20), frames, [frames, frames], tmp_path / "b.png", rows=2, title="mine")
    assert "border: only the picked (global best) reference's frame; green right, red wrong" in titles[0]
    assert titles[1].startswith("mine\n") and "only the picked" in titles[1] and "green" not in titles[1]


def test_route_map_title_agrees_with_its_legend():
    from placeenv.demo import route_map_title

    has_true = np.ones(10, bool)
    correct = np.arange(10) < 6
    # 70 % never reached: every match accepted, and the title says so (no "threshold inf")
    t = route_map_title("night", 0.7, float("inf"), np.ones(10, bool), correct, has_true, 5.0)
    assert "inf" not in t and "every match accepted: recall 60%, 70% is never reached" in t
    t = route_map_title("night", 0.5, 0.25, np.arange(10) < 5, correct, has_true, 5.0)
    assert "score <= 0.250, recall 50%" in t
