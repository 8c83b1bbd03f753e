"""The communication network of the consensus protocols: time-varying graphs and lossy links.

The thesis's protocols (3.2.2)-(3.4.13), (4.3.6) and (5.4.1) assume every agent hears its
neighbours of ``[graph]`` at every step; its chapter 1 names what real links do instead
(dynamically changing topologies, packet drops) and cites the condition under which the
Laplacian protocols still agree: a rooted spanning tree in the *union* of the graphs over
every interval of some bounded length (Moreau 2005; Ren and Beard 2005). This module is the
one place that models it, for every family: a problem file's ``[network]`` table
(docs/problem-format.md, "Networks") gives

- a **schedule**: a list of graphs, each up for a number of steps (or a duration), cycled
  (``repeat = true``) or holding the last one;
- a **range**: an edge of the graph at step k is up only while its two agents are within
  ``range`` of each other (metres between positions for ``positions``; the great-circle
  angle between the unit vectors for ``sphere``; metres between the spacecraft's fixed
  positions for ``attitudes``);
- **message loss**: every directed edge drops its message with probability ``loss`` at each
  step, independently, drawn from ``numpy.random.default_rng((seed, k))`` (so a run is the
  same for the same seed, whatever else draws random numbers); the receiver then uses the
  last value it received from that neighbour (every agent knows every other's state at
  step 0).

The graph at step k is ``[graph]`` (the links that may exist, with their weights) masked by
the schedule's entry for k and by the range; the messages delivered at k are its edges less
the lost ones. A planner makes one :class:`Network` per run, calls :meth:`Network.step`
once per step with the states the agents broadcast, and uses the network in place of the
Laplacian: ``net @ z`` is ``sum_j a_ij(k) (z_i - zhat_ij)`` row by row, with ``zhat_ij``
the value agent i holds for j (``L(k) @ z`` when nothing is lost). Offsets are known
constants: ``net @ (x - x_off)`` uses ``zhat_ij = xhat_ij - x_off^j``.

Without a ``[network]`` table nothing here runs: the planners use ``[graph]``'s Laplacian as
before, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist

from trajopt.maths import graph as _graph

#: Metrics of the range test: ``euclidean`` (metres) or ``angle`` (rad between unit rows).
METRICS = ("euclidean", "angle")
#: Largest team a lossy network takes: each agent holds a value of every neighbour it
#: may hear, n x n x d numbers (2000 agents in 3D: 96 MB), updated every step.
MAX_LOSSY_AGENTS = 2000


@dataclass(frozen=True, kw_only=True, eq=False)
class Phase:
    """One entry of a schedule: the edges of ``[graph]`` that are up (bool mask (n, n),
    ``mask[i, j]``: agent i hears agent j) for ``steps`` consecutive steps."""

    mask: np.ndarray
    steps: int


@dataclass(frozen=True, kw_only=True, eq=False)
class NetworkSpec:
    """A problem's ``[network]`` table, in SI units (see the module docstring).

    Attributes
    ----------
    loss
        Probability that a message on a directed edge is lost at a step, in [0, 1).
    seed
        Seed of the loss draws (``default_rng((seed, k))`` at step k).
    range
        Communication range (metres, or rad for ``metric = "angle"``), or None.
    metric
        ``euclidean`` or ``angle``, by family.
    schedule
        The phases, in order; empty: ``[graph]`` at every step.
    repeat
        Cycle the schedule (True) or keep its last phase once it has run out.
    """

    loss: float = 0.0
    seed: int = 0
    range: float | None = None
    metric: str = "euclidean"
    schedule: tuple[Phase, ...] = ()
    repeat: bool = True

    @property
    def period(self) -> int:
        """Steps of one pass through the schedule (0 without one)."""
        return sum(ph.steps for ph in self.schedule)

    def mask_at(self, k: int) -> np.ndarray | None:
        """The schedule's mask at step ``k`` (bool (n, n)), or None without a schedule."""
        if not self.schedule:
            return None
        period = self.period
        if k >= period and not self.repeat:
            return self.schedule[-1].mask
        k = k % period
        for ph in self.schedule:
            if k < ph.steps:
                return ph.mask
            k -= ph.steps
        return self.schedule[-1].mask  # not reached

    def union_mask(self) -> np.ndarray | None:
        """The union of the schedule's graphs over one period (None without one)."""
        if not self.schedule:
            return None
        return np.logical_or.reduce([ph.mask for ph in self.schedule])


def _distances(where: np.ndarray, metric: str) -> np.ndarray:
    """Pairwise distances (n, n) of the rows of ``where``: metres or rad."""
    if metric == "angle":
        u = where / np.linalg.norm(where, axis=1, keepdims=True)
        return np.arccos(np.clip(u @ u.T, -1.0, 1.0))
    return cdist(where, where)


class Network:
    """The network of one run: the graph and the values every agent holds, step by step.

    Use it where the protocol uses the Laplacian: ``net @ z`` (see the module docstring).
    :meth:`step` must be called before the first use and then once per step.

    Parameters
    ----------
    spec
        The problem's :class:`NetworkSpec`.
    adjacency
        ``[graph]``'s weighted adjacency (n, n).
    x0
        The states the agents broadcast at step 0, (n, d): what every agent holds at first.
    """

    def __init__(self, spec: NetworkSpec, adjacency: np.ndarray, x0: np.ndarray) -> None:
        self.spec = spec
        self.base = np.asarray(adjacency, float)
        n = self.base.shape[0]
        x0 = np.asarray(x0, float)
        self.held = np.repeat(x0[None], n, axis=0) if spec.loss > 0 else None  # (n, n, d)
        self.heard = np.full((n, n), -1, dtype=np.int64)  # last step each edge delivered
        self.k = -1
        self.A = self.base
        self.L = _graph.laplacian(self.base)
        self.stale: np.ndarray | None = None
        self.stats = {"messages": 0, "lost": 0, "edges_up_min": int((self.base != 0).sum()),
                      "edges_up_max": 0}

    def step(self, k: int, x: np.ndarray, where: np.ndarray | None = None) -> None:
        """Step ``k``: agents broadcast ``x`` (n, d); the graph of step k is formed (schedule,
        range measured on ``where`` (n, m), default ``x``), messages are lost or delivered
        and the held values updated. A repeated call for the same ``k`` does nothing."""
        if k == self.k:
            return
        self.k = k
        x = np.asarray(x, float)
        up = self.base != 0
        mask = self.spec.mask_at(k)
        if mask is not None:
            up = up & mask
        if self.spec.range is not None:
            pos = x if where is None else np.asarray(where, float)
            up = up & (_distances(pos, self.spec.metric) <= self.spec.range)
        delivered = up
        if self.spec.loss > 0:
            drop = np.random.default_rng((self.spec.seed, k)).random(up.shape) < self.spec.loss
            delivered = up & ~drop
            self.stats["lost"] += int((up & drop).sum())
        self.stats["messages"] += int(up.sum())
        self.stats["edges_up_min"] = min(self.stats["edges_up_min"], int(up.sum()))
        self.stats["edges_up_max"] = max(self.stats["edges_up_max"], int(up.sum()))
        self.heard[delivered] = k
        self.A = np.where(up, self.base, 0.0)
        self.L = _graph.laplacian(self.A)
        if self.held is not None:
            i, j = np.nonzero(delivered)
            self.held[i, j] = x[j]
            # sum_j a_ij (x_j - xhat_ij): what the stale values add to L(k) @ x
            self.stale = np.einsum("ij,ijd->id", self.A, x[None, :, :] - self.held)

    def __matmul__(self, z: np.ndarray) -> np.ndarray:
        """``sum_j a_ij(k) (z_i - zhat_ij)`` (n, d): ``L(k) @ z`` plus the stale values'
        share (frozen at the last :meth:`step`, so a look-ahead on predicted ``z`` keeps
        the delay of the messages it had)."""
        out = self.L @ z
        return out if self.stale is None else out + self.stale

    def union(self, since: int) -> np.ndarray:
        """Adjacency (bool (n, n)) of the edges that delivered a message at a step >=
        ``since``: the union of the graphs the team actually used."""
        return self.heard >= since

    def diagnosis(self, since: int | None = None, names: Sequence[str] | None = None) -> str:
        """Why the team cannot agree, or "" when it can: the union of the delivered graphs
        over the steps from ``since`` (default: the second half of the run) has no rooted
        spanning tree. Names (``names``, default the indices) the groups that hear nobody
        outside themselves."""
        n = self.base.shape[0]
        if n < 2 or self.k < 0:
            return ""
        since = self.k // 2 if since is None else since
        U = self.union(since)
        if _graph.has_spanning_tree(U.astype(float)):
            return ""
        return (f"the union of the communication graphs over steps {since}-{self.k} has no "
                f"spanning tree, so the team cannot agree and splits into groups that hear "
                f"nobody outside themselves: {'; '.join(self._groups(U, names))}")

    def _groups(self, U: np.ndarray, names: Sequence[str] | None = None) -> list[str]:
        _, label = connected_components(U, directed=True, connection="strong")
        out = []
        for c in np.unique(label):
            inside = label == c
            if not (U[inside][:, ~inside]).any():  # hears nobody outside
                out.append("{" + ", ".join(str(int(i)) if names is None else str(names[i])
                                           for i in np.flatnonzero(inside)) + "}")
        return out


def make(spec: NetworkSpec | None, adjacency: np.ndarray, x0: np.ndarray) -> Network | None:
    """A :class:`Network` for one run, or None without a ``[network]`` table."""
    return None if spec is None else Network(spec, adjacency, x0)


def agreement(x: np.ndarray, off: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Where a team without a prescribed place agrees: (targets (n, d) = mean of
    ``x - off`` plus ``off``, and the spread: the largest distance of a row of ``x - off``
    from that mean). Under a lossy or switching network the consensus value of a rendezvous
    or formation is not known in advance; the run has converged when the spread is within
    the goal tolerance."""
    z = x if off is None else x - off
    c = z.mean(axis=0)
    spread = float(np.linalg.norm(z - c, axis=1).max())
    target = np.repeat(c[None, :], len(z), axis=0)
    return (target if off is None else target + off), spread
