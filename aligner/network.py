"""The 3D flow network of section IV (eqs. 2-5), built from numpy arrays.

Nodes
    ``(i, j, a)`` for reference ``i < N``, test frame ``j < m``, level ``a < K``,
    ``K = 2 k_max + 1``; level ``a`` is the shift ``k = a - k_max``. Node id = the ravel
    index of ``(i, j, a)`` in an ``(N, m, K)`` C-order array; the source and the sink are
    ids ``N m K`` and ``N m K + 1`` where a solver needs ids for them.

Edges, ``formulation="paper"`` (the directed graph exactly as written)
    - shift ``(i,j,a) -> (i,j,a+1)``, capacity ``(C[i,j,a] + C[i,j,a+1]) / 2`` (eq. 4);
    - occlusion ``(i,j,a) -> (i,j+1,a)`` and ``(i,j,a) -> (i+1,j,a)``, capacity
      ``eta (C[u] + C[v]) / 2`` (eq. 5);
    - source -> ``(i,j,0)`` and ``(i,j,K-1)`` -> sink, infinite (eq. 3).

``formulation="exact"`` (Ishikawa 2003) adds
    - infinite reverse shift edges ``(i,j,a+1) -> (i,j,a)``, and
    - every occlusion edge in both directions with the same capacity.

From a cut to a labelling
    Column ``(i, j)`` has ``K`` nodes and ``K - 1`` shift edges. Its bottom node is tied to
    the source and its top node to the sink by infinite edges, so in any finite cut node
    ``0`` is on the source side and node ``K - 1`` on the sink side: the column's source
    side, read upwards, starts True and ends False, hence **at least one shift edge
    ``a -> a+1`` of every column is cut** (the paper's claim in IV-D, with its proof).
    The infinite terminal edges do *not* force the surface to level 0 or ``K - 1``: they
    only pin the two end nodes, and any of the ``K - 1`` shift edges can be the cut one.
    In the exact graph the infinite reverse edges forbid a sink-side node below a
    source-side one, so the source side of a column is exactly a prefix ``{0..L}`` and
    ``L`` in ``[0, K - 2]`` is the column's label (one cut per column). The paper's graph
    has no reverse edges, so a column *may* be cut more than once (see below).

    A cut shift edge ``a -> a+1`` sits between two candidate matches, levels ``a`` and
    ``a + 1``; its capacity is the mean of their costs. :mod:`aligner.surface` takes, per
    column, the lowest-cost endpoint over all the column's cut shift edges (IV-D: "the
    vertex with the lowest value of cost(u)"). Taking only the tail would make
    ``k = +k_max`` unreachable and only the head ``k = -k_max``; both endpoints keep the
    whole range ``[-k_max, k_max]`` reachable and the rule symmetric.

Energy of a labelling (prefix cuts, labels ``L``)
    ``E(L) = sum_{i,j} sh[i,j,L_ij] + sum over neighbouring columns u -> v of
    occ(u, v, L_u, L_v)`` where, with ``w_l`` the occlusion capacity at level ``l``
    between the two columns, an edge ``u_l -> v_l`` is cut iff ``l <= L_u`` and
    ``l > L_v``:

    - paper: ``occ = sum_{l = L_v + 1}^{L_u} w_l`` if ``L_v < L_u``, else 0 — only a
      *drop* of the surface along ``+j`` (or ``+i``) is paid, a rise is free: the
      paper's smoothing is one-sided;
    - exact: ``occ = sum of w_l for l strictly above min(L_u, L_v) up to max(L_u, L_v)``
      — both directions paid. Note it is the sum of the capacities between the two
      levels, not ``eta |L_u - L_v|``.

Paper graph: columns cut twice
    With no reverse edge, a column's source side can be ``{0..a} U {b+1..c}`` (cut edges
    ``a -> a+1`` and ``c -> c+1``, edge ``b -> b+1`` going sink -> source is free). That
    pays an extra shift edge to choose *in which gap* each level of a drop of the surface
    is paid, and wins only when occlusion capacities differ between neighbouring gaps by
    more than a shift capacity — which needs eta of order 1, or costs that jump between
    neighbouring columns. Measured (PyMaxflow's cut; tests/aligner/test_network.py and
    scripts/bench_aligner.py):

    - Gardens Point, each folder against the other two and against each one alone,
      k_max in {5, 20, 50}, eta in {0.01, 0.1, 1, 10}: no column cut twice;
    - synthetic route volumes up to (5, 900, 50): none;
    - random cost volumes (N = 1, m = 3-6, K = 5-7, eta 0.3-20): 1 in 3,000, and then
      the min cut is strictly below the best prefix labelling; the hand-built case in
      the tests shows one (0.35 against 0.4).

    What the one-sided smoothing does to the labelling: a rise of the surface along
    +j or +i is free, so the paper graph follows the cost valley upwards without
    penalty and smooths only its descents; its flow is lower than the exact graph's
    and the labellings differ: on Gardens Point (k_max = 5) 88% of the shifts k* are
    the same at eta = 0.01, 65% at eta = 0.1; within ±3 frames the paper graph gets
    0.770 / 0.895 and the exact graph 0.785 / 0.960 at eta = 0.01 / 0.1.

"Infinite" capacities
    Capacities are float64 with ``np.inf`` for infinite edges. Solvers that need a number
    use :attr:`FlowNetwork.infinity`: the capacity of the *flat* cut (every column cut at
    the same level ``a``, the best ``a``) is finite — a flat surface cuts no occlusion
    edge in either formulation — so the min cut is at most :attr:`FlowNetwork.cut_bound`,
    and an edge of capacity above that bound can never be in a min cut. ``infinity`` =
    ``2 cut_bound + 1`` leaves room for float (or, in scipy, integer) rounding.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

FORMULATIONS = ("paper", "exact")


class NetworkError(ValueError):
    """A cost volume or parameter that cannot make a flow network; the message names it."""


def check_eta(eta: object) -> float:
    """``eta`` as a float in ``[0, inf]``, or an error naming it."""
    if isinstance(eta, bool) or not isinstance(eta, (int, float, np.integer, np.floating)):
        raise NetworkError(f"eta must be a number in [0, inf], got {eta!r}")
    eta = float(eta)
    if np.isnan(eta) or eta < 0:
        raise NetworkError(f"eta must be in [0, inf], got {eta}")
    return eta


def check_formulation(formulation: object) -> str:
    if formulation not in FORMULATIONS:
        raise NetworkError(f"unknown formulation {formulation!r}; choose from {', '.join(FORMULATIONS)}")
    return str(formulation)


def check_cost(cost: object) -> np.ndarray:
    """A ``(N, m, K)`` finite, non-negative cost volume with odd ``K >= 3``."""
    c = np.asarray(cost, dtype=np.float64) if not isinstance(cost, np.ndarray) or cost.dtype != np.float64 else cost
    if c.ndim != 3:
        raise NetworkError(f"cost volume must be (N, m, K), got shape {c.shape}")
    N, m, K = c.shape
    if N == 0 or m == 0:
        raise NetworkError(f"cost volume {c.shape} is empty")
    if K < 3 or K % 2 == 0:
        raise NetworkError(
            f"cost volume has K = {K} levels; the network needs K = 2 k_max + 1 with k_max >= 1"
            " (with k_max = 0 every column has one node tied to both terminals: nothing to cut)"
        )
    if not np.isfinite(c).all():
        raise NetworkError("cost volume has NaN or infinite entries")
    if (c < 0).any():
        raise NetworkError(f"cost volume has negative entries (min {c.min()}); capacities must be >= 0")
    return c


def _occlusion(eta: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if np.isinf(eta):
        # eta = inf means "never cut an occlusion edge", whatever the costs (inf * 0 would be NaN).
        return np.full(np.broadcast(a, b).shape, np.inf)
    return eta * (a + b) / 2.0


@dataclass(frozen=True)
class EdgeList:
    """All internal edges as flat arrays (terminal edges are separate, see FlowNetwork)."""

    tails: np.ndarray
    heads: np.ndarray
    capacity: np.ndarray  # float64, np.inf for infinite edges
    kind: np.ndarray  # int8 index into EDGE_KINDS


EDGE_KINDS = ("shift", "shift_reverse", "occlusion_j", "occlusion_j_reverse", "occlusion_i", "occlusion_i_reverse")


@dataclass(frozen=True)
class FlowNetwork:
    """The graph of one cost volume, as dense per-edge-type capacity arrays.

    Attributes:
        shape: ``(N, m, K)``.
        formulation: "paper" or "exact".
        eta: the occlusion weight.
        shift: ``(N, m, K-1)``, capacity of ``(i,j,a) -> (i,j,a+1)``.
        occ_j: ``(N, m-1, K)``, capacity of ``(i,j,a) -> (i,j+1,a)`` (and of the reverse
            edge in the exact graph).
        occ_i: ``(N-1, m, K)``, capacity of ``(i,j,a) -> (i+1,j,a)`` (idem).
    """

    shape: tuple[int, int, int]
    formulation: str
    eta: float
    shift: np.ndarray
    occ_j: np.ndarray
    occ_i: np.ndarray

    @property
    def num_nodes(self) -> int:
        N, m, K = self.shape
        return N * m * K

    @property
    def source(self) -> int:
        return self.num_nodes

    @property
    def sink(self) -> int:
        return self.num_nodes + 1

    @cached_property
    def node_ids(self) -> np.ndarray:
        return np.arange(self.num_nodes, dtype=np.int64).reshape(self.shape)

    @property
    def source_nodes(self) -> np.ndarray:
        """Ids of the nodes tied to the source by an infinite edge (level 0)."""
        return self.node_ids[..., 0].ravel()

    @property
    def sink_nodes(self) -> np.ndarray:
        """Ids of the nodes tied to the sink by an infinite edge (level K-1)."""
        return self.node_ids[..., -1].ravel()

    @cached_property
    def cut_bound(self) -> float:
        """Capacity of the best flat cut: an upper bound on the min cut (finite)."""
        return float(self.shift.sum(axis=(0, 1)).min())

    @cached_property
    def infinity(self) -> float:
        """A finite stand-in for infinite capacities that no min cut can contain."""
        return 2.0 * self.cut_bound + 1.0

    @cached_property
    def edges(self) -> EdgeList:
        """Every internal edge (infinite ones with capacity ``np.inf``)."""
        ids = self.node_ids
        exact = self.formulation == "exact"
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        lo, hi = ids[..., :-1].ravel(), ids[..., 1:].ravel()
        parts.append((lo, hi, self.shift.ravel(), 0))
        if exact:
            parts.append((hi, lo, np.full(lo.shape, np.inf), 1))
        lo, hi = ids[:, :-1, :].ravel(), ids[:, 1:, :].ravel()
        parts.append((lo, hi, self.occ_j.ravel(), 2))
        if exact:
            parts.append((hi, lo, self.occ_j.ravel(), 3))
        lo, hi = ids[:-1].ravel(), ids[1:].ravel()
        parts.append((lo, hi, self.occ_i.ravel(), 4))
        if exact:
            parts.append((hi, lo, self.occ_i.ravel(), 5))
        return EdgeList(
            tails=np.concatenate([p[0] for p in parts]),
            heads=np.concatenate([p[1] for p in parts]),
            capacity=np.concatenate([p[2] for p in parts]).astype(np.float64),
            kind=np.concatenate([np.full(len(p[0]), p[3], dtype=np.int8) for p in parts]),
        )

    def cut_edges(self, source_side: np.ndarray) -> np.ndarray:
        """Boolean mask over :attr:`edges`: edges from the source side to the sink side."""
        s = np.asarray(source_side, dtype=bool).ravel()
        if s.size != self.num_nodes:
            raise NetworkError(f"source_side has {s.size} entries, the network {self.num_nodes} nodes")
        e = self.edges
        return s[e.tails] & ~s[e.heads]

    def cut_capacity(self, source_side: np.ndarray) -> float:
        """Capacity of the cut whose source side (besides the source) is ``source_side``.

        ``inf`` when the cut separates an infinite edge: a level-0 node on the sink
        side, a level-(K-1) node on the source side, or an infinite internal edge cut.
        """
        s = np.asarray(source_side, dtype=bool).reshape(self.shape)
        if not s[..., 0].all() or s[..., -1].any():
            return float("inf")
        caps = self.edges.capacity[self.cut_edges(s)]
        return float(caps.sum()) if caps.size else 0.0

    def cuts_per_column(self, source_side: np.ndarray) -> np.ndarray:
        """``(N, m)`` number of cut shift edges in every column."""
        s = np.asarray(source_side, dtype=bool).reshape(self.shape)
        return (s[..., :-1] & ~s[..., 1:]).sum(axis=-1)


def build_network(
    cost: np.ndarray, eta: float = 0.01, formulation: str = "paper", couple_references: bool = True
) -> FlowNetwork:
    """The flow network of a ``(N, m, K)`` cost volume (eqs. 2-5), from arrays only.

    ``couple_references=False`` (beyond the paper) gives the occlusion edges between
    references, ``(i,j,k) -> (i+1,j,k)``, zero capacity: the references are then aligned
    independently. The paper's edge ties the *same shift* across references, which is
    only right when the references are synchronised with each other (docs/RESULTS.md).

    Raises:
        NetworkError: bad shape (K must be odd and >= 3), NaN/inf/negative costs,
            eta < 0 or NaN, unknown formulation.
    """
    eta = check_eta(eta)
    formulation = check_formulation(formulation)
    c = check_cost(cost)
    shift = (c[..., :-1] + c[..., 1:]) / 2.0
    occ_j = _occlusion(eta, c[:, :-1, :], c[:, 1:, :])
    occ_i = _occlusion(eta, c[:-1], c[1:]) if couple_references else np.zeros_like(c[:-1])
    return FlowNetwork(tuple(int(v) for v in c.shape), formulation, eta, shift, occ_j, occ_i)


def prefix_source_side(labels: np.ndarray, K: int) -> np.ndarray:
    """Source side of the prefix cut with label ``L`` per column: levels ``0..L``.

    ``labels`` has any shape ``S`` with values in ``[0, K-2]``; returns ``S + (K,)`` bool.
    """
    labels = np.asarray(labels)
    if labels.size and (labels.min() < 0 or labels.max() > K - 2):
        raise NetworkError(f"labels must be in [0, {K - 2}], got range [{labels.min()}, {labels.max()}]")
    return np.arange(K) <= labels[..., None]


def labelling_energy(network: FlowNetwork, labels: np.ndarray) -> float:
    """Capacity of the prefix cut given by ``labels`` (``(N, m)`` in ``[0, K-2]``)."""
    return network.cut_capacity(prefix_source_side(labels, network.shape[2]))


# --------------------------------------------------------------------------- memory
#: PyMaxflow's Boykov-Kolmogorov graph (double capacities): bytes per node and per arc
#: (``struct node``: 3 pointers, 2 ints, flags, a double; ``struct arc``: 3 pointers, a double).
BK_NODE_BYTES = 48
BK_ARC_BYTES = 32


def edge_count(shape: tuple[int, int, int], couple_references: bool = True) -> int:
    """Internal edges one solver call adds, one arc pair each (forward and reverse capacity)."""
    N, m, K = (int(v) for v in shape)
    return N * m * (K - 1) + N * (m - 1) * K + ((N - 1) * m * K if couple_references else 0)


def estimate_memory(
    shape: tuple[int, int, int], formulation: str = "paper", solver: str = "maxflow", couple_references: bool = True
) -> int:
    """Bytes the cost volume, its network and the named solver need together (peak, estimated).

    ``maxflow``: the cost volume and the network's three capacity arrays (float64, 32 B
    a node), PyMaxflow's nodes and two arcs per edge (:func:`edge_count`; the exact
    graph's reverse edges are the reverse capacities of the same arcs, so both
    formulations reserve the same arcs), the int32 ids and the cut. ``dp``: the volume,
    the network and the DP's gap distances (8 B a node). Other solvers (networkx, scipy)
    are for small problems; they are estimated from their edge lists (about 10x maxflow).
    """
    N, m, K = (int(v) for v in shape)
    nodes = N * m * K
    arrays = 32 * nodes
    if solver == "dp":
        return arrays + 8 * nodes
    # + 16 B a node: int32 ids, the cut, the terminal arrays (measured: bench_aligner.py)
    graph = BK_NODE_BYTES * nodes + 2 * BK_ARC_BYTES * edge_count(shape, couple_references) + 16 * nodes
    return arrays + (graph if solver in ("maxflow", "auto") else 10 * graph)


def available_memory() -> int | None:
    """Bytes the system can still give, or None if unknown (:func:`aligner.resources.available_memory`)."""
    from .resources import available_memory as free  # one reading of /proc/meminfo for the project

    return free()


def check_memory(
    shape: tuple[int, int, int],
    formulation: str = "paper",
    solver: str = "maxflow",
    couple_references: bool = True,
    available: int | None = None,
) -> int:
    """The estimate of :func:`estimate_memory`, or a :class:`NetworkError` if it cannot fit.

    Called before anything is allocated (by :func:`aligner.align.align` before the cost
    volume, by the solvers before the graph) so an impossible size is a clear error
    rather than the allocator killing the process with no message.
    """
    need = estimate_memory(shape, formulation, solver, couple_references)
    have = available_memory() if available is None else int(available)
    if have is not None and need > have:
        N, m, K = (int(v) for v in shape)
        raise NetworkError(
            f"a {solver} network of (N, m, K) = ({N}, {m}, {K}) = {N * m * K:,} nodes needs ~{need / 2**30:.1f} GiB;"
            f" {have / 2**30:.1f} GiB available: use fewer or shorter references, a smaller k_max,"
            " formulation='velocity' (a band per reference), or couple_references=False (one DP per reference)"
        )
    return need
