"""The main job, `placematch demo`, end to end on the cached demo scenario."""
from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import pytest

from placeenv.cli import main as cli
from placematch_io import MANIFEST

pytestmark = pytest.mark.slow

OUTPUTS = {"table.md", "table.json", "pr.png", "surface.png", "match_sheet.png", "route_map.png",
           "matches.csv", "experience.graphml", "demo.json"}  # what the README promises


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("demo-cache")


@pytest.fixture(scope="module")
def demo_out(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    mp = pytest.MonkeyPatch()
    mp.setenv("PLACEMATCH_CACHE", str(cache))
    out = tmp_path_factory.mktemp("demo") / "out"
    assert cli(["demo", "--out", str(out), "--quiet"]) == 0
    mp.undo()
    return out


def test_demo_writes_every_output(demo_out: Path) -> None:
    assert OUTPUTS <= {p.name for p in demo_out.iterdir()}
    assert [p.name for p in demo_out.iterdir() if p.name.startswith(".")] == [MANIFEST]  # no temp files left
    record = json.loads((demo_out / "demo.json").read_text())
    assert set(record["outputs"]) == OUTPUTS
    rows = {r["name"]: r for r in record["rows"]}
    assert {"maxflow", "maxflow:paper", "seqslam", "ablem", "nearest", "dag", "random"} <= set(rows)
    assert all(r["window"] == "whole" for n, r in rows.items() if n not in ("diagonal", "maxflow:paper", "maxflow:exact,uncoupled"))
    assert rows["maxflow:paper"]["window"].startswith("±")  # the paper's rule: half the shortest reference
    # The aligner does real work: far above the random floor over the same range.
    assert rows["maxflow"]["auc"] > rows["random"]["auc"] + 0.3
    assert rows["maxflow"]["recall@1"] > rows["random"]["recall@1"] + 0.3
    rm = record["route_map"]
    assert rm["tp"] + rm["fn"] + rm["fp"] <= sum(1 for _ in open(demo_out / "matches.csv")) - 1


def test_experience_graph_connects_every_run(demo_out: Path) -> None:
    record = json.loads((demo_out / "demo.json").read_text())
    g = nx.read_graphml(demo_out / "experience.graphml")
    frames = record["frames"]
    assert g.number_of_nodes() == sum(frames.values())
    kinds = [d["kind"] for _, _, d in g.edges(data=True)]
    assert kinds.count("temporal") == sum(n - 1 for n in frames.values())
    # every test frame has one global best match edge
    best = [(u, v) for u, v, d in g.edges(data=True) if d["kind"] == "match" and d["best"]]
    assert len(best) == frames[record["test"]]
    assert {g.nodes[n]["run"] for n in g.nodes} == set(frames)


def test_demo_is_deterministic(demo_out: Path, cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PLACEMATCH_CACHE", str(cache))
    again = tmp_path / "again"
    assert cli(["demo", "--out", str(again), "--quiet"]) == 0
    assert (again / "matches.csv").read_bytes() == (demo_out / "matches.csv").read_bytes()

    def no_seconds(path: Path) -> list:
        return [{k: v for k, v in r.items() if k != "seconds"} for r in json.loads(path.read_text())["rows"]]

    assert no_seconds(again / "table.json") == no_seconds(demo_out / "table.json")


@pytest.mark.parametrize("args, message", [
    (["--k-max", "-1"], "k_max"),
    (["--scenario", "atlantis"], "atlantis"),
    (["--tolerance-m", "0"], "tolerance_m"),
])
def test_bad_arguments_exit_2_before_any_work(args, message, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "cache"))
    with pytest.raises(SystemExit) as e:
        cli(["demo", "--out", str(tmp_path / "out"), *args])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "out").exists()
