from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from aligner.experience_graph import build_experience_graph, node_id, write_graphml
from aligner.matches import Matches


def _matches() -> Matches:
    # 4 test frames, 2 references (lengths 5 and 3); reference 1 has no match for frame 3.
    local_frame = np.array([[0, 1, 2, 4], [0, 1, 2, -1]])
    local_cost = np.array([[0.2, 0.1, 0.5, 0.3], [0.1, 0.3, 0.4, np.inf]])
    best_ref = np.argmin(local_cost, axis=0)
    return Matches(
        "maxflow",
        best_ref=best_ref,
        best_frame=local_frame[best_ref, np.arange(4)],
        score=local_cost.min(axis=0),
        local_frame=local_frame,
        local_cost=local_cost,
    )


def test_structure_and_roundtrip(tmp_path):
    pos = {"ref_a": np.c_[np.arange(5.0), np.zeros(5), np.arange(5.0) * 2]}
    g = build_experience_graph(_matches(), "test", ["ref_a", "ref_b"], [5, 3], positions=pos)
    assert g.number_of_nodes() == 4 + 5 + 3
    kinds = nx.get_edge_attributes(g, "kind")
    assert sum(k == "temporal" for k in kinds.values()) == 3 + 4 + 2
    match_edges = [e for e, k in kinds.items() if k == "match"]
    assert len(match_edges) == 4 + 3  # the unmatched (-1) frame gets no edge
    assert g.edges[node_id("test", 3), node_id("ref_a", 4)]["cost"] == pytest.approx(0.3)
    best = [e for e in match_edges if g.edges[e]["best"]]
    assert len(best) == 4  # exactly one global best per test frame
    assert g.edges[node_id("test", 0), node_id("ref_b", 0)]["best"]
    assert g.nodes[node_id("ref_a", 2)]["s"] == pytest.approx(4.0)
    assert "x" not in g.nodes[node_id("ref_b", 0)]

    path = write_graphml(g, tmp_path / "sub" / "experience.graphml")
    h = nx.read_graphml(path)
    assert h.number_of_nodes() == g.number_of_nodes() and h.number_of_edges() == g.number_of_edges()
    assert not list(path.parent.glob(".*.tmp"))


def test_bad_input():
    with pytest.raises(ValueError, match="2 reference names"):
        build_experience_graph(_matches(), "test", ["a", "b"], [5], None)
    with pytest.raises(ValueError, match="distinct"):
        build_experience_graph(_matches(), "a", ["a", "b"], [5, 3])
    with pytest.raises(ValueError, match="has 2 frames"):
        build_experience_graph(_matches(), "test", ["a", "b"], [5, 2])
    with pytest.raises(ValueError, match="positions"):
        build_experience_graph(_matches(), "test", ["a", "b"], [5, 3], {"a": np.zeros((2, 2))})
