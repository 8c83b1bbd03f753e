"""Boundary following of the ``relax`` positions method (2D): the state and rules of a
vehicle trapped in a concave pocket of static safety regions (see
:meth:`trajopt.planners.positions_relax._Planner.direct` for when it starts).

A following vehicle keeps the nearest static thing -- an obstacle, or a vehicle that barely
moved in the last step -- on its right, heading ``_HUG_DEG`` into it, and the Q-CAC cones
turn that heading into an admissible one (with the counter-clockwise rule). It leaves when
its desired direction is admissible at a point closer to its target than where it began
(Bug2), when the contact is lost, or -- once its heading has turned a full circle -- within
a step of the closest point of that circuit (Bug1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajopt.maths import conflicts as cf
from trajopt.maths import qcac
from trajopt.models.geometry import nearest_point

#: Boundary following ends when the nearest safety region is further than this many
#: step bounds (contact lost).
_CONTACT_BAND = 4.0
#: Boundary following heads this far (degrees) into the followed region, to keep contact.
_HUG_DEG = 20.0
#: A vehicle whose last step was at most this fraction of its step bound is static for
#: boundary following (see BoundaryFollowing.contact).
_SLOW = 0.25
#: A step shorter than this fraction of the step bound counts as "no motion".
_STILL = 1e-9


def _unit_or_none(s: np.ndarray, limit: float) -> np.ndarray | None:
    n = float(np.linalg.norm(s))
    return None if n <= _STILL * max(limit, 1e-300) else s / n


class BoundaryFollowing:
    """Mixin of the relax planner: boundary-following state (per vehicle) and rules.

    The planner provides ``p`` (the problem), ``o`` (options), ``x`` (n, d) and ``last``
    (n, d) (positions and last steps, metres), ``r`` (safety radii), ``limits`` (step
    bounds), ``target`` (n, d) and ``stats``.
    """

    p: Any
    o: dict[str, Any]
    x: np.ndarray
    last: np.ndarray
    r: np.ndarray
    limits: np.ndarray
    target: np.ndarray
    stats: dict[str, Any]

    def init_following(self, n: int, d: int) -> None:
        """Nobody follows: turning sense (0: off), leave threshold (distance to the
        target), closest distance in this circuit, last heading, its total turn (rad)."""
        self.sense = np.zeros(n, int)
        self.hit = np.full(n, np.inf)
        self.best = np.full(n, np.inf)
        self.heading = np.full((n, d), np.nan)
        self.turn = np.zeros(n)

    def contact(self, i: int) -> tuple[np.ndarray | None, float]:
        """Unit vector to the nearest static thing -- an obstacle or a vehicle that moved
        at most ``_SLOW`` step bounds in the last step (parked at or near its target, held,
        or drifting with the consensus coupling) -- and the clearance between their safety
        regions, metres (None when there is nothing). Moving vehicles are not followed."""
        best, w = np.inf, None
        xi = self.x[i]
        static = np.linalg.norm(self.last, axis=1) <= _SLOW * self.limits
        static[i] = False
        if static.any():
            rel = self.x[static] - xi
            d = np.linalg.norm(rel, axis=1)
            c = np.where(d > 0, d - self.r[i] - self.r[static], np.inf)
            k = int(np.argmin(c))
            if np.isfinite(c[k]):
                best, w = float(c[k]), rel[k] / d[k]
        for ob in self.p.obstacles:
            q, d = nearest_point(xi, ob)
            if d - self.r[i] < best and d > 0:
                best, w = d - self.r[i], (q - xi) / d
        return w, best

    def keep_or_leave(self, av: cf.Avoidance, i: int, gap: float) -> None:
        """For a following vehicle ``i`` at ``gap`` metres from its target: stop following
        (Bug2 leave point reached with the desired direction admissible, or contact lost),
        or replace its desired direction ``av.v`` by the boundary-following heading."""
        w_near, clear = self.contact(i)
        admissible = av.v is None or qcac.feasible(
            av.v, np.array(av.ws).reshape(-1, len(self.x[i])), np.array(av.phis))
        if (gap < self.hit[i] and admissible) or w_near is None or (
                clear > _CONTACT_BAND * self.limits[i] + self.o["margin"]):
            self.sense[i] = 0
        elif av.v is not None:
            # follow the boundary: keep the nearest safety region on the right
            av.v = cf.evasive_rotation(w_near, np.pi / 2 - np.deg2rad(_HUG_DEG))

    def _start_following(self, i: int, gap: float) -> None:
        self.sense[i] = 1
        self.hit[i] = self.best[i] = gap
        self.heading[i] = np.nan
        self.turn[i] = 0.0
        self.stats["boundary_following"] += 1

    def _circuit(self, i: int, out: np.ndarray) -> None:
        """Track a following vehicle's closest distance and total turn (see direct)."""
        self.best[i] = min(self.best[i], float(np.linalg.norm(self.x[i] - self.target[i])))
        u = _unit_or_none(out, self.limits[i])
        if u is None:
            return
        if not np.isnan(self.heading[i, 0]):
            self.turn[i] += cf.signed_angle(self.heading[i], u)
        self.heading[i] = u
        if abs(self.turn[i]) >= 2 * np.pi:  # one circuit: leave near its closest point
            self.hit[i] = self.best[i] + self.limits[i]
            self.best[i] = np.inf
            self.turn[i] = 0.0
