"""Goal assignment of the positions family: interchangeable goals matched to vehicles.

The file's ``[assignment]`` table marks goals interchangeable -- ``groups = "all"`` (every
vehicle) or ``groups = [["p1", "p2", ...], ...]`` (per group, by agent name; a vehicle in
no group keeps its own goal, e.g. a goalkeeper) -- and names the cost:

- ``cost = "distance"`` (default): the sum of straight-line distances from each vehicle
  to its goal, metres (the shortest total straight path);
- ``cost = "squared"``: the sum of squared distances, m^2 (penalises one long trip more;
  its optimum also has no two straight paths that cross in a way a swap would shorten).

Each group is solved with :func:`scipy.optimize.linear_sum_assignment` (exact, Hungarian
type) before planning: the goals (and the waypoints) of the group's vehicles are permuted
and the problem is then planned as if the file had listed them so. A tour is assigned leg
by leg: leg 0 from the starts, leg k from the positions the assignment of leg k-1 gives.
The summary reports the assignment and its cost (``assignment``, ``assignment_cost``,
``assignment_cost_file``: the cost of the file's own order).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

COSTS = ("distance", "squared")


@dataclass(frozen=True, kw_only=True)
class Assignment:
    """What :func:`apply` did.

    Attributes
    ----------
    cost_kind
        ``"distance"`` or ``"squared"``.
    groups
        Agent indices of each interchangeable group.
    owners
        Per leg (waypoints..., goal), shape (n,): vehicle ``i`` flies to the leg goal the
        file gave to vehicle ``owners[k][i]``.
    cost, cost_file
        Total cost of the assignment and of the file's order, over every leg (metres or
        m^2, see :attr:`cost_kind`).
    """

    cost_kind: str
    groups: tuple[tuple[int, ...], ...]
    owners: tuple[np.ndarray, ...]
    cost: float
    cost_file: float

    def describe(self, names: list[str]) -> str:
        """``"a->b's goal, ..."`` per leg (only the vehicles whose goal changed)."""
        legs = []
        for k, own in enumerate(self.owners):
            moved = [f"{names[i]}->{names[j]}" for i, j in enumerate(own) if i != j]
            tag = f"leg {k + 1}: " if len(self.owners) > 1 else ""
            legs.append(tag + (", ".join(moved) if moved else "as in the file"))
        return "; ".join(legs)


def _cost(a: np.ndarray, b: np.ndarray, kind: str) -> np.ndarray:
    """Cost matrix (m, m): from points ``a`` (m, d) to goals ``b`` (m, d)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return d if kind == "distance" else d ** 2


def assign(starts: np.ndarray, goals: np.ndarray, kind: str = "distance"
           ) -> tuple[np.ndarray, float]:
    """Optimal matching of ``goals`` (m, d) to ``starts`` (m, d): (owner (m,) with vehicle
    ``i`` taking ``goals[owner[i]]``, total cost)."""
    from scipy.optimize import linear_sum_assignment

    C = _cost(np.asarray(starts, float), np.asarray(goals, float), kind)
    rows, cols = linear_sum_assignment(C)
    owner = np.empty(len(rows), int)
    owner[rows] = cols
    return owner, float(C[rows, cols].sum())


def parse_groups(s: Any, names: list[str]) -> tuple[tuple[int, ...], ...]:
    """The ``groups`` key of the ``[assignment]`` Reader ``s``: "all" or lists of names."""
    raw = s.raw("groups", "all")
    if raw == "all":
        return (tuple(range(len(names))),)
    if not isinstance(raw, list) or not all(isinstance(g, list) for g in raw):
        raise s.error("groups", 'must be "all" or a list of lists of agent names',
                      fix='groups = "all" or groups = [["p1", "p2"], ["p3", "p4"]]')
    seen: set[str] = set()
    out = []
    for k, g in enumerate(raw):
        idx = []
        for nm in g:
            if nm not in names:
                raise s.error(f"groups[{k}]", f"'{nm}' is not an agent",
                              fix="use the agents' names: " + ", ".join(names[:8]))
            if nm in seen:
                raise s.error(f"groups[{k}]", f"'{nm}' is in two groups",
                              fix="put every agent in at most one group")
            seen.add(nm)
            idx.append(names.index(nm))
        if len(idx) >= 2:
            out.append(tuple(idx))
    return tuple(out)


def apply(r: Any, agents: tuple, waypoints: list[np.ndarray]
          ) -> tuple[tuple, list[np.ndarray], Assignment | None]:
    """Read the file's ``[assignment]`` (``r`` its Reader) and permute the goals and
    waypoints of ``agents`` accordingly; returns (agents, waypoints, assignment or None)."""
    if not r.has("assignment"):
        return agents, waypoints, None
    from trajopt.models.problem import frozen_array

    s = r.table("assignment")
    names = [a.name for a in agents]
    groups = parse_groups(s, names)
    kind = s.str("cost", "distance", choices=COSTS)
    s.finish()
    for g in groups:
        for i in g:
            if agents[i].goal is None:
                raise r.error(f"agents[{i}]", "has no 'goal' to assign",
                              fix="give every agent of an [assignment] group a goal")
            if agents[i].offset is not None:
                raise r.error(f"agents[{i}].offset", "cannot be combined with goal "
                              "assignment (the offset belongs to the vehicle, not the goal)",
                              fix="remove the offset, or the agent from the groups")
    n = len(agents)
    legs = [np.array([w[k] for w in waypoints]) for k in range(len(waypoints[0]))] \
        if waypoints and len(waypoints[0]) else []
    legs.append(np.array([a.goal for a in agents]))
    pos = np.array([a.start for a in agents], float)
    owners, new_legs = [], []
    total = total_file = 0.0
    for goals in legs:
        owner = np.arange(n)
        for g in groups:
            gi = np.array(g)
            o, _ = assign(pos[gi], goals[gi], kind)
            owner[gi] = gi[o]
        leg = goals[owner]
        total += float(_cost(pos, leg, kind).diagonal().sum())
        owners.append(owner)
        new_legs.append(leg)
        pos = leg
    pos = np.array([a.start for a in agents], float)
    for goals in legs:
        total_file += float(_cost(pos, goals, kind).diagonal().sum())
        pos = goals
    new_agents = tuple(replace(a, goal=frozen_array(new_legs[-1][i]))
                       for i, a in enumerate(agents))
    new_wp = [np.array([leg[i] for leg in new_legs[:-1]]).reshape(-1, pos.shape[1])
              for i in range(n)] if waypoints else waypoints
    return new_agents, new_wp, Assignment(cost_kind=kind, groups=groups,
                                          owners=tuple(owners), cost=total,
                                          cost_file=total_file)
