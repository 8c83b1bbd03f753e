"""Communication graphs and their matrices (thesis chapter 2).

Convention (the thesis's, section 2.1.2): an edge ``(i, j)`` means *agent i uses the
state of agent j*; it sets ``A[i, j] = 1``. The out-degree matrix ``D`` holds the row
sums of ``A`` and the Laplacian is ``L = D - A``, so that ``xdot = -L x`` moves every
agent towards the agents it listens to. Indices are 0-based (the thesis's vehicle 1, the
leader, is index 0). All functions take and return plain NumPy arrays.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

#: Named topologies, as used by problem files (``graph.topology``).
TOPOLOGIES = (
    "leader_follower",
    "complete",
    "cycle_with_leader",
    "cycle",
    "virtual_leaders",
)


def adjacency_from_edges(
    n: int,
    edges: Iterable[Sequence[int]],
    *,
    directed: bool = True,
    weights: Iterable[float] | None = None,
) -> np.ndarray:
    """Weighted adjacency matrix of ``n`` agents from an edge list.

    Parameters
    ----------
    n
        Number of agents.
    edges
        Pairs ``(i, j)``: agent ``i`` uses the state of agent ``j``.
    directed
        If False, every edge is added in both directions.
    weights
        Positive edge weights ``w_ij`` (default 1).

    Returns
    -------
    ndarray, shape (n, n)
    """
    A = np.zeros((n, n))
    edges = [tuple(int(v) for v in e) for e in edges]
    ws = [1.0] * len(edges) if weights is None else [float(w) for w in weights]
    if len(ws) != len(edges):
        raise ValueError("weights must have one entry per edge")
    for (i, j), w in zip(edges, ws, strict=True):
        if not (0 <= i < n and 0 <= j < n):
            raise ValueError(f"edge ({i}, {j}) names an agent outside 0..{n - 1}")
        if i == j:
            raise ValueError(f"edge ({i}, {j}) is a self-loop")
        if w <= 0:
            raise ValueError(f"edge ({i}, {j}) has non-positive weight {w}")
        A[i, j] = w
        if not directed:
            A[j, i] = w
    return A


def topology(name: str, n: int) -> np.ndarray:
    """Adjacency matrix of a named topology of ``n`` agents (agent 0 is the leader).

    - ``leader_follower`` (thesis Topology 1): a directed chain rooted at the leader;
      agent ``i >= 1`` uses agent ``i - 1``. The leader uses nobody.
    - ``complete`` (Topology 2): every agent uses every other agent.
    - ``cycle_with_leader`` (Topology 3): an undirected ring ``0-1-...-(n-1)-0`` whose
      edges into the leader are removed, so the leader uses nobody.
    - ``cycle`` (Topology 4): the directed cycle of Theorem 2.2, agent ``i`` uses agent
      ``(i + 1) mod n``; its Laplacian is circulant.
    - ``virtual_leaders`` (figure 5.4): no edges between the real agents; each agent is
      pulled to its own static virtual leader at its goal (see :func:`virtual_leader_laplacian`).
    """
    if n < 1:
        raise ValueError("a graph needs at least one agent")
    A = np.zeros((n, n))
    if name == "leader_follower":
        for i in range(1, n):
            A[i, i - 1] = 1.0
    elif name == "complete":
        A = np.ones((n, n)) - np.eye(n)
    elif name == "cycle_with_leader":
        for i in range(1, n):
            A[i, (i - 1) % n] = 1.0
            A[i, (i + 1) % n] = 1.0
        if n == 2:
            A[1, 0] = 1.0
    elif name == "cycle":
        if n >= 2:
            for i in range(n):
                A[i, (i + 1) % n] = 1.0
    elif name == "virtual_leaders":
        pass
    else:
        raise ValueError(f"unknown topology '{name}'; known: {', '.join(TOPOLOGIES)}")
    return A


def out_degree(A: np.ndarray) -> np.ndarray:
    """Out-degree matrix ``D`` (diagonal of the row sums of ``A``), shape (n, n)."""
    return np.diag(A.sum(axis=1))


def in_degree(A: np.ndarray) -> np.ndarray:
    """In-degree matrix (diagonal of the column sums of ``A``), shape (n, n)."""
    return np.diag(A.sum(axis=0))


def laplacian(A: np.ndarray) -> np.ndarray:
    """Graph Laplacian ``L = D - A`` (rows sum to zero), shape (n, n)."""
    return out_degree(A) - A


def _inverse_degrees(A: np.ndarray) -> np.ndarray:
    d = A.sum(axis=1)
    inv = np.zeros_like(d)
    nz = d > 0
    inv[nz] = 1.0 / d[nz]  # d_ii^-1 = 0 where the out-degree is 0 (thesis 2.1.2)
    return np.diag(inv)


def normalized_adjacency(A: np.ndarray) -> np.ndarray:
    """``D^-1 A`` with ``d_ii^-1 = 0`` for agents of out-degree 0."""
    return _inverse_degrees(A) @ A


def normalized_laplacian(A: np.ndarray) -> np.ndarray:
    """``D^-1 L`` with ``d_ii^-1 = 0`` for agents of out-degree 0."""
    return _inverse_degrees(A) @ laplacian(A)


def incidence(A: np.ndarray) -> np.ndarray:
    """Incidence matrix, shape (n, m): +1 where edge ``e`` leaves a vertex, -1 where it
    enters. Edges are enumerated row by row, ``(i, j)`` for ``A[i, j] != 0``, and the edge
    ``(i, j)`` is taken to leave ``i`` and enter ``j``."""
    rows, cols = np.nonzero(A)
    B = np.zeros((A.shape[0], rows.size))
    for e, (i, j) in enumerate(zip(rows, cols, strict=True)):
        B[i, e] = 1.0
        B[j, e] = -1.0
    return B


def perron(A: np.ndarray, eps: float) -> np.ndarray:
    """Perron matrix ``P = I - eps L``; row-stochastic and nonnegative for
    ``0 < eps <= 1 / max_degree``."""
    return np.eye(A.shape[0]) - eps * laplacian(A)


def max_perron_step(A: np.ndarray) -> float:
    """Largest ``eps`` for which :func:`perron` is nonnegative: ``1 / max out-degree``."""
    dmax = float(A.sum(axis=1).max(initial=0.0))
    return np.inf if dmax == 0 else 1.0 / dmax


def is_symmetric(A: np.ndarray) -> bool:
    """True when every edge has its reverse with the same weight."""
    return bool(np.allclose(A, A.T))


def is_strongly_connected(A: np.ndarray) -> bool:
    """True when every agent reaches every other along directed edges."""
    n, _ = connected_components(A != 0, directed=True, connection="strong")
    return n == 1


def is_weakly_connected(A: np.ndarray) -> bool:
    """True when the graph is connected once edge directions are ignored."""
    n, _ = connected_components(A != 0, directed=True, connection="weak")
    return n == 1


def spanning_tree_roots(A: np.ndarray) -> list[int]:
    """Agents from which information reaches every agent (roots of a directed spanning tree).

    Information flows against the edge direction: edge ``(i, j)`` carries ``j``'s state
    to ``i``. The graph has a rooted directed spanning tree, the sufficient condition for
    consensus under ``xdot = -L x`` (Ren et al. 2005), exactly when this list is non-empty.

    Linear in the number of edges (``scipy.sparse.csgraph``): the roots are the agents of
    the one strongly connected component that no other component sends information to;
    with two or more such source components nobody reaches everyone. ``A`` may be dense
    or a SciPy sparse matrix.
    """
    n = A.shape[0]
    if n == 0:
        return []
    flow = sp.csr_matrix(A).T.tocsr()  # flow[j, i] != 0: j's state reaches i in one step
    flow.eliminate_zeros()
    ncomp, label = connected_components(flow, directed=True, connection="strong")
    coo = flow.tocoo()
    between = label[coo.row] != label[coo.col]
    has_input = np.zeros(ncomp, dtype=bool)
    has_input[label[coo.col[between]]] = True  # a component some other component feeds
    sources = np.flatnonzero(~has_input)
    if sources.size != 1:
        return []
    return [int(r) for r in np.flatnonzero(label == sources[0])]


def has_spanning_tree(A: np.ndarray) -> bool:
    """True when the graph contains a rooted directed spanning tree."""
    return len(spanning_tree_roots(A)) > 0


def algebraic_connectivity(A: np.ndarray) -> float:
    """``lambda_2``: the second smallest real part of the Laplacian's eigenvalues.

    For an undirected graph this is Fiedler's algebraic connectivity (positive iff the
    graph is connected). For a digraph the real parts are used; it is positive iff the
    graph has a spanning tree.
    """
    n = A.shape[0]
    if n < 2:
        return 0.0
    ev = np.linalg.eigvals(laplacian(A))
    return float(np.sort(ev.real)[1])


def consensus_weights(A: np.ndarray) -> np.ndarray:
    """Left null vector ``w`` of ``L`` with ``w >= 0`` and ``sum(w) = 1``, shape (n,).

    For ``xdot = -L x`` on a graph with a spanning tree, every agent converges to
    ``w @ x(0)``; for a balanced graph ``w`` is uniform (the average).
    """
    if not has_spanning_tree(A):
        raise ValueError("the graph has no spanning tree: there is no single consensus value")
    L = laplacian(A)
    u, s, vt = np.linalg.svd(L.T)
    w = vt[-1]
    w = w / w.sum()
    w[np.abs(w) < 1e-12] = 0.0
    return w


def virtual_leader_laplacian(n: int) -> np.ndarray:
    """Laplacian of ``n`` leader-follower pairs (figure 5.4), shape (2n, 2n).

    State order ``[x_v^1, x^1, x_v^2, x^2, ...]``: each pair has the block
    ``[[0, 0], [-1, 1]]`` (the follower tracks its static leader; SPEC item 7 corrects the
    thesis's printed ``[[0, 0], [0, -1]]``).
    """
    block = np.array([[0.0, 0.0], [-1.0, 1.0]])
    return np.kron(np.eye(n), block)
