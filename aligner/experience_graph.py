"""The experience graph: what "connecting visual experiences" produces.

One node per frame of every run (the test run and each reference), temporal edges
between consecutive frames of a run, and match edges from each test frame to its local
match in every reference (from the matching surface), carrying the match cost and
whether it is the global best. Saved as GraphML so that any graph tool can read it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import networkx as nx
import numpy as np

from .atomic import atomic_path
from .matches import Matches


def node_id(run: str, frame: int) -> str:
    """GraphML node ids are strings: ``"<run>/<frame>"``."""
    return f"{run}/{int(frame)}"


def build_experience_graph(
    matches: Matches,
    test_name: str,
    ref_names: Sequence[str],
    ref_lengths: Sequence[int],
    positions: dict[str, np.ndarray] | None = None,
) -> nx.Graph:
    """Connect the test run to every reference through ``matches``.

    Args:
        matches: any matcher's result; its local matches become match edges.
        test_name, ref_names: run names (node id prefixes).
        ref_lengths: number of frames of each reference.
        positions: optional ``{run: (n, 2|3) array}`` of known positions (x, y[, s]).

    Nodes carry ``run``, ``index`` and, where known, ``x``, ``y`` (and ``s``). Temporal
    edges have ``kind="temporal"``; match edges ``kind="match"``, ``cost`` and ``best``.
    """
    ref_names = list(ref_names)
    if len(ref_names) != matches.num_references or len(ref_lengths) != len(ref_names):
        raise ValueError(
            f"experience graph: {len(ref_names)} reference names and {len(ref_lengths)} lengths "
            f"for matches against {matches.num_references} references"
        )
    if test_name in ref_names or len(set(ref_names)) != len(ref_names):
        raise ValueError(f"experience graph: run names must be distinct, got test {test_name!r} and {ref_names}")
    positions = positions or {}
    g = nx.Graph(test=test_name, references=",".join(ref_names), method=matches.method)
    runs = [(test_name, matches.num_queries)] + list(zip(ref_names, map(int, ref_lengths)))
    for run, n in runs:
        pos = positions.get(run)
        if pos is not None and len(pos) != n:
            raise ValueError(f"experience graph: {len(pos)} positions for {n} frames of run {run!r}")
        for f in range(n):
            attrs = {"run": run, "index": f}
            if pos is not None:
                attrs.update(x=float(pos[f][0]), y=float(pos[f][1]))
                if len(pos[f]) > 2:
                    attrs["s"] = float(pos[f][2])
            g.add_node(node_id(run, f), **attrs)
        g.add_edges_from(((node_id(run, f), node_id(run, f + 1)) for f in range(n - 1)), kind="temporal")
    for i, ref in enumerate(ref_names):
        for j in np.flatnonzero(matches.local_frame[i] >= 0):
            f = int(matches.local_frame[i, j])
            if f >= ref_lengths[i]:
                raise ValueError(f"experience graph: match to frame {f} of {ref!r}, which has {ref_lengths[i]} frames")
            g.add_edge(
                node_id(test_name, j),
                node_id(ref, f),
                kind="match",
                cost=float(matches.local_cost[i, j]),
                best=bool(matches.best_ref[j] == i and matches.best_frame[j] == f),
            )
    return g


def write_graphml(graph: nx.Graph, path: str | Path) -> Path:
    """Write GraphML atomically (temporary file beside ``path``, then rename)."""
    path = Path(path)
    # ".tmp", not the target's suffix: networkx would gzip a temporary name ending in .gz
    with atomic_path(path, ".tmp") as tmp:
        nx.write_graphml(graph, tmp)
    return path
