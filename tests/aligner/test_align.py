"""align(): the API, its input checks, real-data accuracy, and the placematch align CLI."""
from __future__ import annotations

import csv
import importlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import networkx as nx
import numpy as np
import pytest

import aligner
from aligner.align import AlignError, Alignment, align, align_costs
from aligner.candidates import check_ranking
from aligner.costs import cost_volume
from aligner.matches import Matches
from aligner.windows import unit_rows
from placeenv.cli import main as cli_main
from placematch_io import MANIFEST

# `aligner.align` is the function (it shadows its module), so fetch the module itself.
align_module = importlib.import_module("aligner.align")


def route_frames(n: int, offset: int = 0, seed: int = 0, size=(64, 48), gain: float = 1.0, noise: float = 0.0) -> np.ndarray:
    """Frames of a walk along one textured strip: frame f shows the strip at (f - offset) * 8 px.

    A reference made with ``offset = s`` shows at frame ``j + s`` what the test
    (``offset = 0``) shows at frame ``j``: the true shift is ``k = +s``.
    """
    w, h = size
    world_rng = np.random.default_rng(1234)  # one world for every run
    strip = cv2.GaussianBlur(world_rng.random((h, 8 * (n + 40) + w)).astype(np.float32), (0, 0), 2.0)
    strip = (strip - strip.min()) / (strip.max() - strip.min())
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(n):
        x = 8 * (f - offset + 20)
        im = gain * strip[:, x : x + w] + noise * rng.standard_normal((h, w))
        frames.append(np.clip(255 * im, 0, 255).astype(np.uint8))
    return np.stack(frames)


def write_folder(folder: Path, frames: np.ndarray) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, im in enumerate(frames):
        cv2.imwrite(str(folder / f"img{i}.png"), im)
    return folder


def test_recovers_known_shifts_from_images():
    test = route_frames(60)
    refs = [route_frames(60, offset=2, seed=1, gain=0.8, noise=0.03), route_frames(60, offset=-1, seed=2, noise=0.05)]
    for formulation in ["paper", "exact"]:
        a = align(test, refs, k_max=4, formulation=formulation, size=(64, 48))
        assert isinstance(a, Alignment) and isinstance(a, Matches) and a.method == "maxflow"
        inner = slice(4, 56)
        assert (a.shift[0, inner] == 2).mean() > 0.9 and (a.shift[1, inner] == -1).mean() > 0.9
        ok = (a.best_frame >= 0) & (a.best_frame == np.arange(60) + np.where(a.best_ref == 0, 2, -1))
        assert ok[inner].mean() > 0.9


def test_result_arrays_are_consistent():
    rng = np.random.default_rng(0)
    test = rng.random((30, 16))
    refs = [rng.random((25, 16)), rng.random((40, 16))]
    a = align(test, refs, k_max=3, solver="maxflow", formulation="paper")
    N, m = 2, 30
    assert a.cost.shape == (N, m, 7) and a.shift.shape == (N, m) and a.source_side.shape == (N, m, 7)
    assert a.k_max == 3 and a.eta == 0.01 and a.formulation == "paper" and a.solver == "maxflow"
    assert a.ref_lengths == (25, 40)
    frame = np.arange(m) + a.shift
    inside = (frame >= 0) & (frame < np.array([[25], [40]]))
    np.testing.assert_array_equal(a.local_frame, np.where(inside, frame, -1))
    chosen = np.take_along_axis(a.cost, (a.shift + 3)[..., None], -1)[..., 0]
    np.testing.assert_array_equal(a.local_cost, np.where(inside, chosen, np.inf))
    # global best = the reference of lowest local cost
    np.testing.assert_array_equal(a.score, a.local_cost.min(axis=0))
    best = np.where(np.isfinite(a.score), a.local_cost.argmin(axis=0), -1)
    np.testing.assert_array_equal(a.best_ref, best)
    # ranked: the best match, then the band's frames of lowest cost, then the rest (suppressed)
    assert a.ranked_ref.shape == (m, 10) and (a.ranked_ref >= 0).all()
    np.testing.assert_array_equal(a.ranked_ref[:, 0], a.best_ref)
    np.testing.assert_array_equal(a.ranked_frame[:, 0], a.best_frame)
    check_ranking(a.ranked_ref, a.ranked_frame)
    in_band = np.abs(a.ranked_frame - np.arange(m)[:, None]) <= 3
    assert not (in_band[:, 2:] & ~in_band[:, 1:-1]).any()  # no band frame after one outside it
    cos = [1.0 - (unit_rows(r) @ unit_rows(test).T).astype(np.float64) for r in refs]  # the ranking's 1 - cos
    rc = np.array([[cos[r][f, j] for r, f in zip(a.ranked_ref[j], a.ranked_frame[j])] for j in range(m)])
    band_costs = np.where(in_band[:, 1:], rc[:, 1:], np.inf)
    assert (np.diff(band_costs, axis=1)[np.isfinite(band_costs[:, 1:])] >= 0).all()
    assert set(a.info["seconds"]) >= {"cost_volume", "build", "solve", "surface", "candidates", "total"}
    # the same pipeline from the cost volume (no descriptors: one candidate per reference)
    b = align_costs(cost_volume(test, refs, 3), solver="maxflow", ref_lengths=[25, 40])
    np.testing.assert_array_equal(a.best_frame, b.best_frame)
    assert a.flow_value == pytest.approx(b.flow_value)
    assert b.ranked_ref.shape == (m, N)
    np.testing.assert_array_equal(b.ranked_ref[:, 0], b.best_ref)


def test_default_k_max_is_half_the_shortest_reference():
    # the paper's rule, for the paper's formulation (the default formulation's k_max is "auto")
    rng = np.random.default_rng(1)
    a = align(rng.random((20, 4)), [rng.random((13, 4)), rng.random((30, 4))], formulation="paper")
    assert a.k_max == 6 and a.cost.shape[2] == 13


def test_k_max_zero_matches_frame_to_frame():
    rng = np.random.default_rng(2)
    a = align(rng.random((10, 4)), [rng.random((8, 4))], k_max=0, formulation="paper")
    np.testing.assert_array_equal(a.local_frame[0], [0, 1, 2, 3, 4, 5, 6, 7, -1, -1])
    assert a.flow_value == np.inf and a.solver == "none"


def test_solvers_give_the_same_alignment():
    rng = np.random.default_rng(3)
    test, refs = rng.random((40, 8)), [rng.random((40, 8))]
    flows = {s: align(test, refs, k_max=4, solver=s, formulation="exact").flow_value for s in ["dp", "maxflow", "networkx", "scipy"]}
    assert max(flows.values()) - min(flows.values()) <= 1e-6 * flows["networkx"]
    assert align(test, refs, k_max=4, formulation="paper").solver == "dp"  # auto with N = 1
    assert align(test, refs * 2, k_max=4, formulation="paper").solver == "maxflow"


# ------------------------------------------------------------------ bad inputs

D = np.ones((10, 4))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(test=D, references=[D], k_max=-1, formulation="paper"), "k_max must be >= 0"),
        (dict(test=D, references=[D], k_max=2.5, formulation="paper"), "k_max must be a non-negative integer"),
        (dict(test=D, references=[D], k_max=2), "k_max does not apply to formulation='global'"),
        (dict(test=D, references=[D], eta=-0.1, formulation="paper"), "eta must be in"),
        (dict(test=D, references=[D], eta=float("nan"), formulation="exact"), "eta must be in"),
        (dict(test=D, references=[D], solver="maxflow"), "does not solve formulation='global'"),
        (dict(test=D, references=[D], formulation="ishikawa"), "unknown formulation"),
        (dict(test=D, references=[D], solver="cplex"), "unknown solver"),
        (dict(test=D, references=[D, D], solver="dp", formulation="paper"), "one reference only"),
        (dict(test=D, references=[]), "no reference"),
        (dict(test=D, references=D), "list of sequences"),
        (dict(test=np.full((10, 4), np.nan), references=[D]), "test: descriptor of frame 0 has a non-finite value"),
        (dict(test=D, references=[np.full((10, 4), np.inf)]), "reference 0: descriptor of frame 0"),
        (dict(test=np.ones((10, 0)), references=[np.ones((10, 0))]), "length 0"),
        (dict(test=D, references=[np.ones((0, 4))]), "reference 0: no descriptors"),
        (dict(test=D, references=[D, np.ones((10, 5))]), "descriptor lengths differ"),
        (dict(test=D, references=[np.zeros((5, 8, 8), np.uint8)]), "mix descriptors and images"),
        (dict(test=np.ones((10, 4), int), references=[D]), "must be float"),
        (dict(test=np.zeros((0, 8, 8), np.uint8), references=[np.zeros((3, 8, 8), np.uint8)]), "test: the image stack is empty"),
        (dict(test=np.zeros((3, 8, 8)), references=[np.zeros((3, 8, 8), np.uint8)]), "must be uint8"),
        (dict(test=np.zeros((3, 8, 8), np.uint8), references=[np.zeros((3, 8, 8), np.uint8)], size=(0, 8)), "size"),
        (dict(test=np.zeros((3, 8, 8), np.uint8), references=[np.zeros((3, 8, 8), np.uint8)], descriptor="sift"), "unknown descriptor"),
        (dict(test="/nonexistent/test", references=[D]), "test: sequence folder /nonexistent/test does not exist"),
    ],
)
def test_bad_inputs_fail_before_any_work(kwargs, match, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("work started before the inputs were checked")

    monkeypatch.setattr(align_module, "load_sequence", no_work)
    monkeypatch.setattr(align_module, "cost_volume", no_work)
    with pytest.raises(ValueError, match=match):
        align(**kwargs)


def test_bad_folders_are_named(tmp_path):
    (tmp_path / "empty").mkdir()
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "readme.txt").write_text("not an image")
    broken = write_folder(tmp_path / "broken", route_frames(3))
    (broken / "img1.png").write_bytes(b"\x89PNG but not really")
    good = write_folder(tmp_path / "good", route_frames(3))
    with pytest.raises(ValueError, match=r"reference 0: sequence folder .*empty holds no images"):
        align(good, [tmp_path / "empty"])
    with pytest.raises(ValueError, match=r"holds no images \(it holds 1 other files, e.g. readme.txt\)"):
        align(good, [notes])
    with pytest.raises(ValueError, match=r"reference 0: image file .*img1.png cannot be read"):
        align(good, [broken])


# ------------------------------------------------------------------ real data


def random_guess_accuracy(m: int, k_max: int, tol: int) -> float:
    """Expected share correct of a guess drawn uniformly from frames j-k_max..j+k_max (inside)."""
    j = np.arange(m)
    lo, hi = np.maximum(0, j - k_max), np.minimum(m - 1, j + k_max)
    good = np.minimum(hi, j + tol) - np.maximum(lo, j - tol) + 1
    return float(np.mean(good / (hi - lo + 1)))


@pytest.mark.slow
def test_gardens_point_beats_a_random_guess(gardens_point):
    """Test day_left against day_right + night_right, k_max = 5, the paper's eta = 0.01.

    A uniform guess inside the ±5 window is right (within ±3) with p ≈ 0.64 (7/11 away
    from the ends; computed exactly below). Over 200 frames such a guesser scores
    p ± 0.034 (binomial s.d.); we require p + 0.08, i.e. ~2.4 s.d. above it — a random
    guess gets there less than 1% of the time. Measured: paper 0.77, exact 0.785.
    """
    m, k_max, tol = 200, 5, 3
    p = random_guess_accuracy(m, k_max, tol)
    assert 0.63 < p < 0.66
    a = align(gardens_point / "day_left", [gardens_point / "day_right", gardens_point / "night_right"], k_max=k_max,
              formulation="paper")
    assert a.cost.shape == (2, m, 11) and a.info["size"] == [320, 180]
    j = np.arange(m)
    correct = lambda r: float(((r.best_frame >= 0) & (np.abs(r.best_frame - j) <= tol)).mean())
    paper = correct(a)
    exact = align_costs(a.cost, eta=0.01, formulation="exact")
    print(f"Gardens Point within ±{tol}: paper {paper:.3f}, exact {correct(exact):.3f}, random {p:.3f}")
    assert paper >= p + 0.08
    assert correct(exact) >= p + 0.08
    assert a.double_cut_columns == 0


# ------------------------------------------------------------------ CLI


@pytest.fixture
def small_run(tmp_path):
    test = write_folder(tmp_path / "test", route_frames(30))
    r1 = write_folder(tmp_path / "run_a" / "frames", route_frames(30, offset=1, seed=1, noise=0.03))
    r2 = write_folder(tmp_path / "night", route_frames(25, offset=-2, seed=2, gain=0.6, noise=0.05))
    return test, r1, r2


def test_cli_writes_its_files(small_run, tmp_path, capsys):
    test, r1, r2 = small_run
    out = tmp_path / "out" / "deeper"
    rc = cli_main(["align", "--test", str(test), "--ref", str(r1), "--ref", str(r2), "--k-max", "3", "--formulation", "exact", "--size", "64x48", "--out", str(out)])
    assert rc == 0
    said = capsys.readouterr().out
    assert "aligned 30 test frames to 2 reference(s) (run_a: 30, night: 25)" in said and "k_max=3" in said
    rows = list(csv.DictReader((out / "matches.csv").open()))
    assert len(rows) == 30
    assert list(rows[0])[:7] == ["test_frame", "test_name", "best_ref", "best_ref_name", "best_frame", "best_frame_name", "cost"]
    assert {"ref0_frame", "ref0_cost", "ref1_frame", "ref1_cost"} <= set(rows[0])
    assert rows[10]["test_name"] == "img10.png"
    interior = [r for r in rows if 3 <= int(r["test_frame"]) < 22]
    shifts = [int(r["ref0_frame"]) - int(r["test_frame"]) for r in interior]
    assert shifts.count(1) >= 0.9 * len(shifts)
    for r in rows:
        b = int(r["best_ref"])
        assert float(r["cost"]) == float(r[f"ref{b}_cost"]) and r["best_frame"] == r[f"ref{b}_frame"]
        assert r["best_ref_name"] == ["run_a", "night"][b]
    record = json.loads((out / "alignment.json").read_text())
    assert record["params"]["k_max"] == 3 and record["params"]["formulation"] == "exact"
    assert record["params"]["size"] == [64, 48] and record["references"][1]["frames"] == 25
    assert record["flow_value"] > 0 and record["seconds"]["total"] > 0
    png = (out / "surface.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [MANIFEST]  # no temp files left
    assert not (out / "experience.graphml").exists()  # only with --graph


def test_cli_scores_use_compares_metric_names(small_run, tmp_path, capsys):
    # align and compare print the same figures under the same names: two P@100R exist
    test, r1, _ = small_run
    out = tmp_path / "out"
    assert cli_main(["align", "--test", str(test), "--ref", str(r1), "--truth", "synchronised", "--size", "64x48",
                     "--no-plot", "--out", str(out)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("scores"))
    # the velocity default has no flow network: its flow value is null in the JSON, not "nan"
    text = (out / "alignment.json").read_text()
    assert json.loads(text)["flow_value"] is None and '"nan"' not in text and "NaN" not in text
    for name in ("R@1 ", "P@100R (paper) ", "P@100R (VPR_Tutorial) ", "AUC ", "R@100P "):
        assert name in line, (name, line)
    assert line.count("P@100R") == 2
    # --truth synchronised, as compare takes it (it was "a file that does not exist")
    assert line.startswith("scores (tolerance 2 frames)")
    assert json.loads((out / "alignment.json").read_text())["scores"]["truth_file"] == "synchronised"
    _, _, night = small_run  # 25 frames against the test's 30
    with pytest.raises(SystemExit) as e:
        cli_main(["align", "--test", str(test), "--ref", str(night), "--truth", "synchronised", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert f"--ref {night} has 25 frames but --test {test} has 30" in capsys.readouterr().err


def test_cli_velocity_with_k_max_logs_the_diagonal_window(small_run, tmp_path, capsys):
    # an integer --k-max gives the velocity formulation the paper's window around the
    # diagonal, not its band around a coarse pass: the log says which
    test, r1, _ = small_run
    assert cli_main(["align", "--test", str(test), "--ref", str(r1), "--formulation", "velocity", "--k-max", "4",
                     "--size", "64x48", "--no-plot", "--out", str(tmp_path / "a")]) == 0
    said = capsys.readouterr().out
    assert "window ±4 frames around the diagonal (--k-max)" in said and "coarse pass" not in said
    assert cli_main(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--size", "64x48",
                     "--no-plot", "--out", str(tmp_path / "b")]) == 0
    said = capsys.readouterr().out
    assert "frames around a coarse pass" in said and "diagonal" not in said


def test_cli_writes_the_experience_graph(small_run, tmp_path):
    test, r1, r2 = small_run
    out = tmp_path / "out"
    args = ["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--ref", str(r2), "--k-max", "3", "--size", "64x48"]
    assert cli_main([*args, "--out", str(out), "--graph"]) == 0
    g = nx.read_graphml(out / "experience.graphml")
    assert g.number_of_nodes() == 30 + 30 + 25
    rows = list(csv.DictReader((out / "matches.csv").open()))
    for r in rows[5:8]:  # the graph's best edge is the CSV's global best match
        ref = ["run_a", "night"][int(r["best_ref"])]
        edge = g.edges[f"test/{r['test_frame']}", f"{ref}/{r['best_frame']}"]
        assert edge["kind"] == "match" and edge["best"] and edge["cost"] == pytest.approx(float(r["cost"]))
    assert "experience.graphml" in json.loads((out / "alignment.json").read_text())["outputs"]


def test_cli_uncoupled(small_run, tmp_path):
    test, r1, r2 = small_run
    out = tmp_path / "out"
    args = ["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--ref", str(r2), "--k-max", "3", "--size", "64x48"]
    assert cli_main([*args, "--solver", "dp", "--uncoupled", "--out", str(out)]) == 0
    params = json.loads((out / "alignment.json").read_text())["params"]
    assert params["couple_references"] is False and params["solver"] == "dp"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--formulation", "paper", "--k-max", "-1"], "--k-max must be >= 0"),
        (["--formulation", "paper", "--eta", "nan"], "--eta: eta must be in [0, inf], got nan"),
        (["--formulation", "exact", "--eta", "-2"], "--eta: eta must be in"),
        (["--k-max", "3"], "--k-max does not apply to the default"),
        (["--eta", "0.5"], "--eta does not apply to the default"),
        (["--solver", "maxflow"], "does not solve --formulation global"),
        (["--solver", "dp", "--formulation", "paper"], "one reference only"),
        (["--size", "wide"], "size 'wide' is not WIDTHxHEIGHT"),
        (["--descriptor", "sift"], "--descriptor 'sift' is unknown"),
    ],
)
def test_cli_bad_arguments_exit_2_before_work(small_run, tmp_path, capsys, extra, message):
    test, r1, r2 = small_run
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as e:
        cli_main(["align", "--test", str(test), "--ref", str(r1), "--ref", str(r2), "--out", str(out), *extra])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_bad_folders_and_outputs(small_run, tmp_path, capsys):
    test, r1, _ = small_run
    (tmp_path / "empty").mkdir()
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    cases = [
        (["--test", str(tmp_path / "missing"), "--ref", str(r1)], "--test: sequence folder"),
        (["--test", str(test), "--ref", str(tmp_path / "empty")], "--ref: sequence folder"),
        (["--test", str(test), "--ref", str(r1), "--out", str(blocker)], "exists and is not a folder"),
        (["--test", str(test), "--ref", str(r1), "--out", str(blocker / "sub")], "is not a writable folder"),
    ]
    for args, message in cases:
        if "--out" not in args:
            args = args + ["--out", str(tmp_path / "o")]
        with pytest.raises(SystemExit) as e:
            cli_main(["align", *args])
        assert e.value.code == 2
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # argparse: --test is required
        cli_main(["align", "--ref", str(r1), "--out", str(tmp_path / "o")])
    assert e.value.code == 2


def test_no_plot_writes_no_png_and_never_imports_matplotlib_networkx_or_gymnasium(small_run, tmp_path):
    test, r1, r2 = small_run
    plotted = tmp_path / "plotted"
    assert cli_main(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--ref", str(r2), "--k-max", "3", "--out", str(plotted)]) == 0
    out = tmp_path / "lean"
    args = ["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--ref", str(r2), "--k-max", "3", "--no-plot", "--out", str(out)]
    code = ("import sys; from placeenv.cli import main; rc = main(sys.argv[1:]); "
            "print('LOADED', [m for m in ('matplotlib', 'networkx', 'gymnasium') if m in sys.modules]); sys.exit(rc)")
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "LOADED []" in done.stdout
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "alignment.json", "matches.csv"]
    assert json.loads((out / "alignment.json").read_text())["outputs"] == ["matches.csv", "alignment.json"]
    assert (out / "matches.csv").read_bytes() == (plotted / "matches.csv").read_bytes()  # same results


def test_cli_as_a_subprocess(small_run, tmp_path):
    test, r1, r2 = small_run
    exe = Path(sys.executable).with_name("placematch")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "placeenv.cli"]
    out = tmp_path / "sub"
    done = subprocess.run(cmd + ["align", "--test", str(test), "--ref", str(r1), "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "global search over the whole matrix" in done.stdout  # the default
    assert (out / "matches.csv").exists() and (out / "surface.png").exists() and (out / "alignment.json").exists()
    bad = subprocess.run(cmd + ["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--k-max", "-1", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "placematch align: error: --k-max must be >= 0" in bad.stderr


def test_package_exports():
    assert aligner.align is align and aligner.Alignment is Alignment
    assert aligner.cost_volume is cost_volume


# ------------------------------------------------------------------ uncoupled references


def test_uncoupled_references_are_independent_chains():
    rng = np.random.default_rng(7)
    c = rng.random((3, 40, 9))
    free = align_costs(c, eta=0.3, formulation="paper", couple_references=False)
    assert free.solver == "dp" and free.info["couple_references"] is False
    singles = [align_costs(c[i : i + 1], eta=0.3, formulation="paper") for i in range(3)]
    assert np.array_equal(free.local_frame, np.concatenate([s.local_frame for s in singles]))
    assert free.flow_value == pytest.approx(sum(s.flow_value for s in singles), rel=1e-9)
    # the same graph with zero-capacity edges between references, solved as one network
    joint = align_costs(c, eta=0.3, formulation="paper", solver="maxflow", couple_references=False)
    assert joint.flow_value == pytest.approx(free.flow_value, rel=1e-9)
    assert np.array_equal(joint.shift, free.shift)


def test_coupling_ties_the_shift_across_references():
    """Reference 0 is cheapest at k = +2, reference 1 at k = -2, in every column.

    Uncoupled, each keeps its own shift. Coupled in the exact graph with a large eta, a
    different shift per reference pays an occlusion edge at every level between them in
    every column, more than either reference gains, so both take one shift.
    """
    m, k_max = 20, 3
    c = np.full((2, m, 2 * k_max + 1), 0.6)
    c[0, :, k_max + 2] = 0.1
    c[1, :, k_max - 2] = 0.1
    free = align_costs(c, eta=10.0, formulation="exact", couple_references=False)
    assert (free.shift[0] == 2).all() and (free.shift[1] == -2).all()
    tied = align_costs(c, eta=10.0, formulation="exact")
    assert (tied.shift[0] == tied.shift[1]).all()


def test_couple_references_must_be_a_bool():
    with pytest.raises(AlignError, match="couple_references"):
        align_costs(np.ones((2, 5, 3)), couple_references="no")
    with pytest.raises(AlignError, match="couple_references"):
        align(np.ones((5, 4)), [np.ones((5, 4))], couple_references=1)


def test_cli_paper_formulation_uses_the_papers_descriptor_unless_one_is_named(small_run, tmp_path):
    test, r1, _ = small_run
    base = ["align", "--formulation", "velocity", "--test", str(test), "--ref", str(r1), "--k-max", "3", "--size", "64x48", "--no-plot"]
    used = {}
    for name, extra in {"paper": ["--formulation", "paper"], "paper+hog": ["--formulation", "paper", "--descriptor", "hog"],
                        "exact": ["--formulation", "exact"]}.items():
        out = tmp_path / name
        assert cli_main([*base, *extra, "--out", str(out)]) == 0
        used[name] = json.loads((out / "alignment.json").read_text())["params"]["descriptor"]
    assert used == {"paper": "hog-paper", "paper+hog": "hog", "exact": "hog"}


def test_summary_percentiles_are_numpys_to_the_bit():
    """The terminal's 5/50/95 % of the scores (computed without np.percentile, which imports
    numpy.ma) equal np.percentile's linear method exactly, for odd and even counts and ties."""
    from aligner.commands.align import _percentiles

    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 8, 199, 200):
        for scale in (1.0, 1e-5, 1e5):
            x = rng.standard_normal(n) * scale
            if n > 3:
                x[: n // 3] = x[0]  # ties
            assert np.array_equal(np.array(_percentiles(x, (5, 50, 95))), np.percentile(x, [5, 50, 95]))


def test_localise_takes_several_maps_a_held_out_run_and_a_truth(tmp_path, capsys):
    # two map folders, one run held out and localised against the rest, scored as synchronised
    maps = tmp_path / "maps"
    write_folder(maps / "a" / "day", route_frames(20, seed=1, noise=0.03))
    write_folder(maps / "a" / "dusk", route_frames(20, seed=2, gain=0.8, noise=0.03))
    write_folder(maps / "b" / "winter", route_frames(20, seed=3, gain=0.7, noise=0.04))
    out = tmp_path / "out"
    assert cli_main(["localise", "--map", str(maps / "a"), "--map", str(maps / "b"), "--hold-out", "dusk",
                     "--test", str(maps / "a" / "dusk"), "--truth", "synchronised", "--size", "64x48",
                     "--no-plot", "--workers", "1", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [r["test"] for r in rows] == ["dusk"]
    assert {"best from day", "best from winter"} <= set(rows[0]) and "best from dusk" not in rows[0]
    assert float(rows[0]["R@1"]) >= 0.9 and "P@100R (paper)" in rows[0] and "AUC" in rows[0]
    record = json.loads((out / "dusk" / "alignment.json").read_text())
    assert [r["name"] for r in record["references"]] == ["day", "winter"]
    capsys.readouterr()
    # a name that is not in the map, and a one-test-run truth file for several runs, are named
    for extra, message in ((["--hold-out", "spring"], "--hold-out 'spring' is not a run of the map"),):
        with pytest.raises(SystemExit):
            cli_main(["localise", "--map", str(maps / "a"), *extra, "--test", str(maps / "b"), "--out", str(tmp_path / "x")])
        assert message in capsys.readouterr().err
    corr = tmp_path / "c.csv"
    corr.write_text("test_frame,ref_frame\n0,0\n")
    with pytest.raises(SystemExit):
        cli_main(["localise", "--map", str(maps / "b"), "--test", str(maps / "a"), "--truth", str(corr),
                  "--out", str(tmp_path / "y")])
    assert "pairs the frames of one test run, but 2 test runs" in capsys.readouterr().err
