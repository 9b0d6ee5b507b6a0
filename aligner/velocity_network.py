"""The velocity formulation as one min cut (Ishikawa 2003), built from numpy arrays.

The energy of :mod:`aligner.velocity` — unary costs on the band plus
``eta |d - v|`` on every advance ``d`` of the matched reference frame, with hard bounds
``d_min <= d <= d_max`` — has convex pairwise terms of label differences, so one s-t
min cut minimises it exactly. This module builds that graph for ``N`` chains (the
references; they share no edge: the formulation aligns them independently, and the
global pick fuses them) and solves it with PyMaxflow or networkx. It is the reference
the dynamic program of :func:`aligner.velocity.chain_dp` is tested against; the DP is
what runs by default (same optimum, far less memory).

Nodes
    Column ``(i, j)`` has ``K + 1`` nodes ``p = 0..K``; node ``0`` is tied to the source
    and node ``K`` to the sink by infinite edges, and infinite reverse edges
    ``p + 1 -> p`` make every finite cut a prefix: label ``L`` in ``[0, K-1]`` = source
    side ``{0..L}``, cutting edge ``L -> L+1`` whose capacity is ``u[i, j, L]``.

Pairwise terms
    With ``delta = c_{j+1} - c_j`` (band centres), the advance is
    ``d = L' - L + delta``; ``|d - v| = |L' - L - s|`` with ``s = v - delta``. A fractional
    ``s = t + f`` is ``(1 - f) |L' - L - t| + f |L' - L - t - 1|`` (exact for integers).
    ``lam |L' - L - t|`` = ``lam max(0, L + t - L')`` + ``lam max(0, L' - L - t)``, and
    ``max(0, L + t - L')`` counts the ``p`` with ``L' - t < p <= L``: one edge
    ``(j, p) -> (j+1, p + t)`` of capacity ``lam`` per ``p`` (cut iff ``p <= L`` and
    ``p + t > L'``). Edges that would reach a node below 0 (always source side) or above
    ``K`` (always sink side) become terminal edges or constants. The hard bounds are the
    same construction with infinite capacity (``t = d_min - delta`` forward,
    ``t = d_max - delta`` backward).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .velocity import VelocityError, _check_chain


@dataclass(frozen=True)
class VelocityGraph:
    """The graph: ``(B, m, K+1)`` nodes, edges as arrays (capacity ``inf`` = infinite).

    ``source_caps`` / ``sink_caps`` are ``(B, m, K+1)`` terminal capacities; ``constant``
    is the energy no cut can avoid (added to the flow value to get the energy).
    """

    shape: tuple[int, int, int]
    tails: np.ndarray
    heads: np.ndarray
    caps: np.ndarray
    source_caps: np.ndarray
    sink_caps: np.ndarray
    constant: float

    @property
    def num_nodes(self) -> int:
        B, m, K1 = self.shape
        return B * m * K1


def _l1_edges(ids, K, t, lam, tails, heads, caps, src, snk, const, rows_u, rows_v):
    """Edges for ``lam * max(0, L_u + t - L_v)`` between columns u (``rows_u``) and v."""
    P = np.arange(-K, K + 1)[None, :]
    q = P + t[:, None]
    lamb = np.broadcast_to(lam[:, None], q.shape)
    use = (q > 0) & (P < K) & (lamb > 0)
    inner = use & (P > 0) & (q < K)
    from_src = use & (P <= 0) & (q < K)
    to_snk = use & (P > 0) & (q >= K)
    always = use & (P <= 0) & (q >= K)
    r_idx = np.broadcast_to(np.arange(len(t))[:, None], q.shape)
    if inner.any():
        tails.append(ids[rows_u[r_idx[inner]], P.repeat(len(t), 0)[inner]])
        heads.append(ids[rows_v[r_idx[inner]], q[inner]])
        caps.append(lamb[inner])
    if from_src.any():
        np.add.at(src, (rows_v[r_idx[from_src]], q[from_src]), lamb[from_src])
    if to_snk.any():
        np.add.at(snk, (rows_u[r_idx[to_snk]], P.repeat(len(t), 0)[to_snk]), lamb[to_snk])
    if always.any():
        const[0] += float(lamb[always].sum())


def build_velocity_graph(
    unary: np.ndarray,
    centre: np.ndarray,
    v: np.ndarray,
    eta: float | np.ndarray,
    d_max: int,
    d_min: int = 0,
) -> VelocityGraph:
    """The min-cut graph of ``B`` velocity chains (module docstring)."""
    u, c, vv, e, d_min, d_max = _check_chain(unary, centre, v, eta, d_min, d_max)
    if not np.isfinite(u).all() or (u < 0).any():
        raise VelocityError("unary costs of the graph must be finite and >= 0")
    B, m, K = u.shape
    ids = np.arange(B * m * (K + 1), dtype=np.int64).reshape(B * m, K + 1)
    flat = lambda b, j: b * m + j  # noqa: E731
    tails: list[np.ndarray] = [ids[:, :-1].ravel(), ids[:, 1:].ravel()]
    heads: list[np.ndarray] = [ids[:, 1:].ravel(), ids[:, :-1].ravel()]
    caps: list[np.ndarray] = [u.reshape(B * m, K).ravel(), np.full(B * m * K, np.inf)]
    src = np.zeros((B * m, K + 1))
    snk = np.zeros((B * m, K + 1))
    src[:, 0] = np.inf
    snk[:, K] = np.inf
    const = [0.0]
    if m > 1:
        bb, jj = np.meshgrid(np.arange(B), np.arange(m - 1), indexing="ij")
        ru, rv = flat(bb, jj).ravel(), flat(bb, jj + 1).ravel()
        delta = (c[:, 1:] - c[:, :-1]).ravel()
        s = vv.ravel() - delta
        t0 = np.floor(s).astype(np.int64)
        f = s - t0
        lam = np.repeat(e, m - 1)
        for t, w in ((t0, lam * (1 - f)), (t0 + 1, lam * f)):
            _l1_edges(ids, K, t, w, tails, heads, caps, src, snk, const, ru, rv)  # L_u + t - L_v
            _l1_edges(ids, K, -t, w, tails, heads, caps, src, snk, const, rv, ru)  # L_v - t - L_u
        inf = np.full(len(ru), np.inf)
        _l1_edges(ids, K, d_min - delta, inf, tails, heads, caps, src, snk, const, ru, rv)  # L_v >= L_u + d_min - delta
        _l1_edges(ids, K, -(d_max - delta), inf, tails, heads, caps, src, snk, const, rv, ru)  # L_v <= L_u + d_max - delta
    if not np.isfinite(const[0]):
        raise VelocityError(f"the bounds {d_min}..{d_max} cannot be met inside the band")
    return VelocityGraph(
        shape=(B, m, K + 1),
        tails=np.concatenate(tails), heads=np.concatenate(heads), caps=np.concatenate(caps),
        source_caps=src.reshape(B, m, K + 1), sink_caps=snk.reshape(B, m, K + 1), constant=const[0],
    )


def _labels(source_side: np.ndarray) -> np.ndarray:
    return source_side.sum(axis=-1) - 1


def solve_velocity_graph(graph: VelocityGraph, solver: str = "maxflow") -> tuple[np.ndarray, float]:
    """``(labels (B, m), energy)`` of the min cut, with PyMaxflow or networkx."""
    finite = np.isfinite(graph.caps)
    big = float(graph.caps[finite].sum() + graph.source_caps[np.isfinite(graph.source_caps)].sum()
                + graph.sink_caps[np.isfinite(graph.sink_caps)].sum() + 1.0)
    fin = lambda a: np.where(np.isfinite(a), a, big)  # noqa: E731
    n = graph.num_nodes
    if solver == "maxflow":
        import maxflow

        g = maxflow.GraphFloat(n, len(graph.tails))
        nodes = g.add_grid_nodes(graph.shape)
        g.add_edges(graph.tails.astype(np.int32), graph.heads.astype(np.int32), fin(graph.caps), np.zeros(len(graph.caps)))
        g.add_grid_tedges(nodes, fin(graph.source_caps), fin(graph.sink_caps))
        flow = float(g.maxflow())
        side = ~g.get_grid_segments(nodes)
    elif solver == "networkx":
        import networkx as nx
        from networkx.algorithms.flow import boykov_kolmogorov

        G = nx.DiGraph()
        G.add_nodes_from(range(n + 2))
        s, t = n, n + 1
        for a, b, cap in zip(graph.tails.tolist(), graph.heads.tolist(), fin(graph.caps).tolist()):
            cap0 = G[a][b]["capacity"] if G.has_edge(a, b) else 0.0
            G.add_edge(a, b, capacity=cap0 + cap)
        for node, cap in enumerate(fin(graph.source_caps).ravel().tolist()):
            if cap > 0:
                G.add_edge(s, node, capacity=cap)
        for node, cap in enumerate(fin(graph.sink_caps).ravel().tolist()):
            if cap > 0:
                G.add_edge(node, t, capacity=cap)
        # Boykov-Kolmogorov, as the paper graph's reference solver: networkx's default
        # preflow-push can report a non-minimal partition with float capacities.
        flow, (reach, _) = nx.minimum_cut(G, s, t, flow_func=boykov_kolmogorov)
        side = np.zeros(n + 2, dtype=bool)
        side[list(reach)] = True
        side = side[:n].reshape(graph.shape)
    else:
        raise VelocityError(f"unknown graph solver {solver!r}; choose maxflow or networkx")
    return _labels(side), float(flow) + graph.constant
