"""Max-flow / min-cut solvers for a :class:`~aligner.network.FlowNetwork`.

Every solver returns a :class:`Cut`: the max-flow value and the source side of a
minimum cut as an ``(N, m, K)`` bool array, from which :mod:`aligner.surface` reads the
matching surface. All of them build their graph from the network's arrays (no Python
loop over nodes except in the networkx reference, which is what it is for).

- ``"networkx"``: the reference. An ``nx.DiGraph`` with the exact capacities (infinite
  edges carry no ``capacity`` attribute, networkx's own convention for infinity) and
  ``nx.minimum_cut`` with Boykov-Kolmogorov. Readable, slow: for tests and small problems.
- ``"maxflow"``: PyMaxflow (Boykov-Kolmogorov in C++), all edges added with one
  vectorised ``add_edges`` call per edge type (forward and reverse capacity of a pair in
  one arc pair) and ``add_grid_tedges`` for the terminals. The default for N > 1.
- ``"scipy"``: ``scipy.sparse.csgraph.maximum_flow(method="dinic")``. It takes int32
  capacities only (int64 input is silently narrowed, and a residual capacity
  ``c(u,v) + c(v,u)`` must not overflow either), so capacities are scaled by
  ``s = (2^30 - 1) / (2 cut_bound)`` (the flat-cut bound on the min cut maps to 2^29;
  larger capacities are clipped, harmless since they cannot be in a min cut) and
  rounded: every capacity is off by at most ``1 / (2 s) = cut_bound / 2^30``
  (``Cut.info["edge_rounding"]``: ~1e-6 at St Lucia size, ~1e-9 on small volumes).
  The returned cut is a min cut of the rounded graph, so its real capacity — the flow
  value reported — exceeds the true min cut by at most (edges in both cuts) x that.
- ``"dp"``: N = 1 only: :func:`aligner.dp.chain_dp`, exact for the exact graph; for
  the paper graph its result is checked (a one-comparison certificate, else relaxation
  sweeps on the dual grid) and where the paper graph's min cut cuts a column twice — no
  prefix labelling reaches it — it falls back to ``"maxflow"`` and says so in
  ``Cut.info``.
- ``"auto"``: ``"dp"`` when N = 1, else ``"maxflow"``. The compiled DP
  (:mod:`aligner.kernels`) is 8-80x faster than PyMaxflow at every N = 1 size measured
  ((1, 400, 5) to (1, 10000, 5) and (1, 3600, 60), ``scripts/bench_aligner.py``); its
  numpy twin (no numba, or ``PLACEMATCH_NO_JIT=1``) is slower than PyMaxflow up to
  ``K`` ~ 41 levels (3-7x at K = 11) and faster above, so without numba "auto" takes
  "maxflow" for ``K <=`` :data:`DP_NUMPY_MIN_LEVELS` when it knows ``K``.

Different solvers may return different min cuts where several have the same capacity
(PyMaxflow puts free nodes on the source side, networkx and scipy give the nodes
reachable from the source in the residual graph); their capacities agree.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .network import FlowNetwork, check_memory, edge_count, prefix_source_side

SOLVERS = ("auto", "maxflow", "networkx", "scipy", "dp")
#: without the compiled kernel, "auto" uses the numpy DP only above this many levels
DP_NUMPY_MIN_LEVELS = 41


class SolverError(ValueError):
    """An unknown solver or one that cannot take this network; the message says which."""


@dataclass
class Cut:
    """A minimum s-t cut.

    Attributes:
        flow_value: max-flow value = min-cut capacity.
        source_side: ``(N, m, K)`` bool, True for nodes on the source side.
        solver: the solver that produced it (after "auto" and any fallback).
        build_seconds, solve_seconds: graph construction and max-flow time.
        info: solver-specific details (JSON-friendly).
    """

    flow_value: float
    source_side: np.ndarray
    solver: str
    build_seconds: float = 0.0
    solve_seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


def check_solver(solver: object) -> str:
    if solver not in SOLVERS:
        raise SolverError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")
    return str(solver)


def resolve_solver(solver: str, num_references: int, levels: int | None = None) -> str:
    """The concrete solver "auto" stands for; "dp" needs N = 1.

    ``levels``: ``K``, when known: the faster of dp and maxflow by size (module docstring).
    """
    solver = check_solver(solver)
    if solver == "auto":
        if num_references != 1:
            return "maxflow"
        if levels is not None and levels <= DP_NUMPY_MIN_LEVELS:
            from .kernels import HAVE_NUMBA  # imported here: numba costs ~0.2 s to import

            return "dp" if HAVE_NUMBA else "maxflow"
        return "dp"
    if solver == "dp" and num_references != 1:
        raise SolverError(f"solver 'dp' handles one reference only, got N = {num_references}; use maxflow")
    return solver


def _finite(cap: np.ndarray, big: float) -> np.ndarray:
    return np.where(np.isinf(cap), big, cap)


def solve_maxflow(net: FlowNetwork) -> Cut:
    """PyMaxflow's Boykov-Kolmogorov, graph built from arrays.

    Lean: the edges are counted from the shape and added a reference at a time straight
    from the capacity arrays (int32 ids, no :attr:`FlowNetwork.edges` list), the graph
    reserves exactly the arc pairs it gets (the exact graph's reverse edges are the
    reverse capacities of the same arcs), and the memory is checked before anything is
    allocated. Edges are added in the same order as one call per edge type would, so
    the graph, hence the cut, is the same.
    """
    import maxflow

    t0 = time.perf_counter()
    N, m, K = net.shape
    check_memory(net.shape, net.formulation, "maxflow", net.occ_i.size > 0)
    big = net.infinity
    exact = net.formulation == "exact"
    ids = np.arange(net.num_nodes, dtype=np.int32).reshape(net.shape)
    g = maxflow.GraphFloat(net.num_nodes, edge_count(net.shape, net.occ_i.size > 0))
    first = g.add_nodes(net.num_nodes)
    # add_nodes numbers nodes from 0 in order: the same ids as the network's C order.
    assert first[0] == 0 and first[-1] == net.num_nodes - 1
    del first

    def add(lo: np.ndarray, hi: np.ndarray, cap: np.ndarray, reverse: float | None) -> None:
        if lo.size:
            c = _finite(cap, big).ravel()
            r = np.full(c.shape, big) if reverse == np.inf else (c if reverse is None else np.zeros_like(c))
            g.add_edges(lo.ravel(), hi.ravel(), c, r)

    # reverse capacity: exact -> infinite reverse shift edges, symmetric occlusion edges
    for i in range(N):
        add(ids[i, :, :-1], ids[i, :, 1:], net.shift[i], np.inf if exact else 0.0)
    for i in range(N):
        add(ids[i, :-1], ids[i, 1:], net.occ_j[i], None if exact else 0.0)
    for i in range(N - 1):
        add(ids[i], ids[i + 1], net.occ_i[i], None if exact else 0.0)
    ones = np.ones((N, m))
    g.add_grid_tedges(ids[..., 0], big * ones, 0 * ones)
    g.add_grid_tedges(ids[..., -1], 0 * ones, big * ones)
    t1 = time.perf_counter()
    flow = float(g.maxflow())
    source_side = ~g.get_grid_segments(ids)
    t2 = time.perf_counter()
    return Cut(flow, source_side, "maxflow", t1 - t0, t2 - t1)


def solve_networkx(net: FlowNetwork, flow_func: Callable | None = None) -> Cut:
    """The reference: ``nx.minimum_cut`` on an ``nx.DiGraph`` with the exact capacities."""
    import networkx as nx
    from networkx.algorithms.flow import boykov_kolmogorov

    t0 = time.perf_counter()
    e = net.edges
    G = nx.DiGraph()
    G.add_nodes_from(range(net.num_nodes + 2))
    finite = np.isfinite(e.capacity)
    G.add_edges_from(
        (int(u), int(v), {"capacity": float(c)})
        for u, v, c in zip(e.tails[finite], e.heads[finite], e.capacity[finite])
    )
    # No "capacity" attribute = infinite capacity, networkx's convention.
    G.add_edges_from((int(u), int(v)) for u, v in zip(e.tails[~finite], e.heads[~finite]))
    s, t = net.source, net.sink
    G.add_edges_from((s, int(v)) for v in net.source_nodes)
    G.add_edges_from((int(u), t) for u in net.sink_nodes)
    t1 = time.perf_counter()
    R = (flow_func or boykov_kolmogorov)(G, s, t)
    value = R.graph["flow_value"]
    # The source side from the residual network itself: nx.minimum_cut takes it from
    # boykov_kolmogorov's search trees, which can end with the source's tree holding the
    # source alone (a partition across infinite arcs, found by the property test).
    reach, todo = {s}, [s]
    while todo:
        u = todo.pop()
        for v, attr in R[u].items():
            if v not in reach and attr["flow"] < attr["capacity"]:
                reach.add(v)
                todo.append(v)
    t2 = time.perf_counter()
    side = np.zeros(net.num_nodes + 2, dtype=bool)
    side[list(reach)] = True
    return Cut(float(value), side[: net.num_nodes].reshape(net.shape), "networkx", t1 - t0, t2 - t1)


def solve_scipy(net: FlowNetwork) -> Cut:
    """scipy's Dinic on int32 capacities scaled from the real ones (see module docstring)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order, maximum_flow

    t0 = time.perf_counter()
    e = net.edges
    # A residual capacity can reach c(u,v) + c(v,u), so every capacity stays <= 2^30:
    # "infinite" edges get 2^30 - 1, finite ones at most half of that.
    big = np.iinfo(np.int32).max // 2
    # The flat cut bounds the min cut: map it to big / 2. Any edge worth more than that
    # bound can never be in a min cut, so clipping it to `big` changes nothing.
    # (Capped so that a tiny or subnormal bound cannot make it overflow to inf.)
    scale = min(big / (2.0 * net.cut_bound), 1e12) if net.cut_bound > 0 else 1.0
    n = net.num_nodes + 2
    s, t = net.source, net.sink
    tails = np.concatenate([e.tails, np.full(len(net.source_nodes), s), net.sink_nodes])
    heads = np.concatenate([e.heads, net.source_nodes, np.full(len(net.sink_nodes), t)])
    caps = np.concatenate([e.capacity, np.full(len(net.source_nodes) + len(net.sink_nodes), np.inf)])
    icap = np.where(np.isinf(caps), big, np.minimum(np.rint(caps * scale), big)).astype(np.int32)
    keep = icap > 0
    graph = sp.csr_array((icap[keep], (tails[keep], heads[keep])), shape=(n, n))
    t1 = time.perf_counter()
    res = maximum_flow(graph, s, t, method="dinic")
    # Source side = nodes reachable from s in the residual graph (capacity - flow > 0).
    flow = res.flow.tocsr() if hasattr(res.flow, "tocsr") else sp.csr_array(res.flow)
    residual = (graph.astype(np.int64) - flow.astype(np.int64)).tocsr()
    residual.data = (residual.data > 0).astype(np.int8)
    residual.eliminate_zeros()
    reach = breadth_first_order(residual, s, directed=True, return_predecessors=False)
    t2 = time.perf_counter()
    side = np.zeros(n, dtype=bool)
    side[reach] = True
    source_side = side[: net.num_nodes].reshape(net.shape)
    value = net.cut_capacity(source_side)
    info = {"scale": scale, "edge_rounding": 0.5 / scale, "rounded_flow_value": int(res.flow_value) / scale}
    return Cut(value, source_side, "scipy", t1 - t0, t2 - t1, info)


def solve_dp(net: FlowNetwork) -> Cut:
    """N = 1 by dynamic programming; exact (see :mod:`aligner.dp`), else a maxflow fallback.

    For the paper graph the DP's cheap certificate can fail without the DP being wrong;
    then relaxation sweeps on the dual grid give the true min-cut value, and only if it
    is below the DP's (a column really is cut twice) does PyMaxflow find the cut.
    """
    from .dp import chain_dp, chain_min_cut_value

    N, m, K = net.shape
    if N != 1:
        raise SolverError(f"solver 'dp' handles one reference only, got N = {N}")
    t0 = time.perf_counter()
    sol = chain_dp(net.shift[0], net.occ_j[0], net.formulation)
    info: dict[str, Any] = {}
    if not sol.certified:
        best = chain_min_cut_value(net.shift[0], net.occ_j[0], net.formulation, solution=sol)
        info["certified_by"] = "sweeps"
        if best < sol.value - 1e-9 * max(1.0, abs(sol.value)):
            t1 = time.perf_counter()
            cut = solve_maxflow(net)
            cut.solver = "dp->maxflow"
            cut.info.update(
                dp_value=sol.value,
                min_cut_value=best,
                fallback="the paper graph's min cut cuts a column twice: no prefix labelling reaches it",
            )
            cut.solve_seconds += t1 - t0
            return cut
    t1 = time.perf_counter()
    side = prefix_source_side(sol.labels, K)[None]
    return Cut(sol.value, side, "dp", 0.0, t1 - t0, info)


_SOLVE = {"maxflow": solve_maxflow, "networkx": solve_networkx, "scipy": solve_scipy, "dp": solve_dp}


def solve(net: FlowNetwork, solver: str = "auto") -> Cut:
    """Min cut of ``net`` with the named solver ("auto": dp for N = 1, else maxflow)."""
    return _SOLVE[resolve_solver(solver, net.shape[0], net.shape[2])](net)
