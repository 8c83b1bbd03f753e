"""Solver-agnostic problem descriptions: frozen, validated data in SI units.

A ``Problem`` is what a problem file says, after unit conversion and validation; it holds
no solver objects and imports neither CasADi nor a solver. Every family subclasses
:class:`Problem` with its own fields (positions here; attitudes, sphere and tracking in
their own modules) and registers a parser with :mod:`trajopt.io.loader`.

Conventions: lengths in metres, angles in radians, times in seconds, quaternions
scalar-last ``[x, y, z, w]``; arrays are read-only NumPy arrays.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from trajopt.maths import graph as _graph
from trajopt.models.state import POSITIONS, StateKind


def frozen_array(values: Any, dtype: type = float) -> np.ndarray:
    """A read-only copy of ``values`` as a NumPy array."""
    a = np.array(values, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


def frozen_mapping(m: Mapping[str, Any] | None = None) -> Mapping[str, Any]:
    """A read-only view of a (copied) mapping; nested dicts are frozen too."""
    if m is None:
        return MappingProxyType({})
    return MappingProxyType(
        {k: frozen_mapping(v) if isinstance(v, Mapping) else v for k, v in m.items()}
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class GraphSpec:
    """A communication graph over the ``n`` agents of a problem.

    ``adjacency[i, j] = w > 0`` means agent ``i`` uses agent ``j``'s state
    (see :mod:`trajopt.maths.graph`). ``topology`` is the name it was built from, or ``None``
    for an edge list.
    """

    adjacency: np.ndarray
    topology: str | None = None
    directed: bool = True

    @property
    def n(self) -> int:
        """Number of agents."""
        return int(self.adjacency.shape[0])

    @property
    def laplacian(self) -> np.ndarray:
        """``L = D - A``, shape (n, n)."""
        return _graph.laplacian(self.adjacency)

    @property
    def lambda2(self) -> float:
        """Second smallest real part of the Laplacian's eigenvalues."""
        return _graph.algebraic_connectivity(self.adjacency)


@dataclass(frozen=True, kw_only=True, eq=False)
class SphereObstacle:
    """A static circle (2D) or ball (3D): centre (d,) in metres, radius in metres."""

    name: str
    center: np.ndarray
    radius: float

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest centred ball holding the obstacle, metres."""
        return self.radius

    def distance(self, p: np.ndarray) -> float:
        """Distance from point ``p`` (d,) to the surface (0 inside), metres."""
        return max(0.0, float(np.linalg.norm(np.asarray(p, float) - self.center))
                   - self.radius)

    def segments_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distance (m,) from each segment ``a[k]``-``b[k]`` (m, d) to it (0 where they
        meet), metres: the centre's distance to the segment less the radius."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        return np.maximum(0.0, _poly.min_norm_on_segments(a - self.center, b - self.center)
                          - self.radius)

    def nearest(self, p: np.ndarray) -> tuple[np.ndarray, float]:
        """Nearest point of the ball to ``p`` and its distance, metres."""
        p = np.asarray(p, float)
        r = p - self.center
        n = float(np.linalg.norm(r))
        q = self.center + (r / n if n > 0 else np.eye(len(p))[0]) * self.radius
        return q, max(0.0, n - self.radius)

    def pieces(self) -> list[np.ndarray]:
        """A ball has no vertex pieces (its guards are separations, not half-spaces)."""
        raise TypeError(f"{self!r} is not a polygon or a box")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners (lo, hi) (d,) of its axis-aligned bounding box, metres."""
        c = np.asarray(self.center, float)
        return c - self.radius, c + self.radius

    def as_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Its corners (lo, hi) if it is an axis-aligned box, else None (a ball is not)."""
        return None

    def convex_parts(self) -> list[SphereObstacle]:
        """Convex obstacles whose union it is: itself."""
        return [self]

    def segments_separation(self, a: np.ndarray, b: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A plane separating each segment ``a[k]``-``b[k]`` (m, d) from the ball, through
        its surface point nearest the segment (see
        :func:`trajopt.models.geometry.segments_separation`): signed distances (m,)
        (negative: the segment enters the ball that deep), unit normals (m, d) away
        from the ball and the surface points (m, d), metres."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        c, _ = _poly.closest_on_segments(a - self.center, b - self.center)
        nrm = _poly.unit_or(c, 0.5 * (a + b) - self.center)
        return (np.einsum("md,md->m", nrm, c) - self.radius, nrm,
                self.center + self.radius * nrm)

    def nearest_on_pieces(self, x: np.ndarray) -> np.ndarray:
        """Nearest points (n, 1, d) of the ball to each position of ``x`` (n, d) (the
        position itself inside), metres."""
        r = x[:, None, :] - np.asarray(self.center, float)[None, None]
        nr = np.linalg.norm(r, axis=-1, keepdims=True)
        return self.center + r / np.where(nr > 0, nr, 1.0) * np.minimum(nr, self.radius)


@dataclass(frozen=True, kw_only=True, eq=False)
class PolygonObstacle:
    """A static simple polygon in 2D: vertices (m, 2) in metres, in order."""

    name: str
    vertices: np.ndarray

    @property
    def center(self) -> np.ndarray:
        """Centroid of the vertices, metres, shape (2,)."""
        return self.vertices.mean(axis=0)

    @property
    def bounding_radius(self) -> float:
        """Largest distance from :attr:`center` to a vertex (thesis figure 3.5), metres."""
        return float(np.linalg.norm(self.vertices - self.center, axis=1).max())

    def distance(self, p: np.ndarray) -> float:
        """Distance from point ``p`` (2,) to the polygon (0 inside), metres (shapely)."""
        import shapely

        return float(shapely.distance(shapely.Point(np.asarray(p, float)),
                                      shapely.Polygon(self.vertices)))

    def segments_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distance (m,) from each segment ``a[k]``-``b[k]`` (m, 2) to the polygon (0 where
        they meet), metres (shapely)."""
        import shapely

        lines = shapely.linestrings(np.stack([np.asarray(a, float), np.asarray(b, float)],
                                             axis=1))
        return shapely.distance(lines, shapely.Polygon(self.vertices))

    def nearest(self, p: np.ndarray) -> tuple[np.ndarray, float]:
        """Nearest point of the polygon's convex hull to ``p`` and its distance, metres
        (the hull holds the polygon, so avoiding it avoids the polygon)."""
        import shapely
        from shapely.ops import nearest_points

        hull = shapely.Polygon(self.vertices).convex_hull
        pt = shapely.Point(np.asarray(p, float))
        q = np.array(nearest_points(hull.exterior, pt)[0].coords[0])
        return q, float(hull.distance(pt))

    def pieces(self) -> list[np.ndarray]:
        """Convex pieces whose union it is: itself when convex, else the triangles of its
        constrained Delaunay triangulation."""
        import shapely

        poly = shapely.Polygon(self.vertices)
        if poly.convex_hull.area - poly.area <= 1e-12 * max(poly.area, 1e-300):
            return [np.asarray(self.vertices, float)]
        tris = shapely.constrained_delaunay_triangles(poly)
        return [np.asarray(t.exterior.coords)[:-1] for t in tris.geoms]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners (lo, hi) (2,) of its axis-aligned bounding box, metres."""
        v = np.asarray(self.vertices, float)
        return v.min(axis=0), v.max(axis=0)

    def as_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Its corners (lo, hi) if it is an axis-aligned box, else None (a polygon is
        measured as a polygon)."""
        return None

    def convex_parts(self) -> list[ConvexObstacle]:
        """Convex polygons whose union it is (:meth:`pieces`), as exact
        :class:`~trajopt.maths.obstacles.ConvexObstacle` (cached per polygon)."""
        try:
            return _PARTS[self]
        except KeyError:
            pass
        out = [_poly.from_vertices(self.name, v, kind="polygon") for v in self.pieces()]
        _PARTS[self] = out
        return out

    def nearest_on_pieces(self, x: np.ndarray) -> np.ndarray:
        """Nearest points (n, m, d) of each of its m edges (the closed outline) to each
        position of ``x`` (n, d), metres (a point inside is not on an edge: the safety
        layer's pieces are the outline's segments)."""
        a = np.asarray(self.vertices, float)
        e = np.roll(a, -1, axis=0) - a
        t = np.einsum("nmd,md->nm", x[:, None, :] - a[None], e) / np.einsum(
            "md,md->m", e, e)[None]
        return a[None] + np.clip(t, 0.0, 1.0)[..., None] * e[None]


@dataclass(frozen=True, kw_only=True, eq=False)
class BoxObstacle:
    """A static axis-aligned box (2D rectangle or 3D cuboid): corners ``lo``, ``hi`` (d,)."""

    name: str
    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        """Centre of the box, metres."""
        return (self.lo + self.hi) / 2

    @property
    def bounding_radius(self) -> float:
        """Half the diagonal, metres."""
        return float(np.linalg.norm(self.hi - self.lo) / 2)

    def distance(self, p: np.ndarray) -> float:
        """Distance from point ``p`` (d,) to the box (0 inside), metres."""
        p = np.asarray(p, float)
        return float(np.linalg.norm(np.maximum(0.0, np.maximum(self.lo - p, p - self.hi))))

    def segments_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distance (m,) from each segment ``a[k]``-``b[k]`` (m, d) to the box (0 where they
        meet), metres, in closed form (:func:`trajopt.maths.obstacles.segment_box_distance`)."""
        return _poly.segment_box_distance(np.asarray(a, float), np.asarray(b, float),
                                          self.lo, self.hi)

    def nearest(self, p: np.ndarray) -> tuple[np.ndarray, float]:
        """Nearest point of the box to ``p`` and its distance, metres."""
        p = np.asarray(p, float)
        q = np.clip(p, self.lo, self.hi)
        return q, float(np.linalg.norm(p - q))

    def pieces(self) -> list[np.ndarray]:
        """The one convex piece: its 2^d corners."""
        d = self.lo.size
        corners = np.array(np.meshgrid(*[[0, 1]] * d, indexing="ij")).reshape(d, -1).T
        return [np.where(corners == 1, self.hi, self.lo)]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Its corners (lo, hi) (d,), metres."""
        return np.asarray(self.lo, float), np.asarray(self.hi, float)

    def as_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Its corners (lo, hi): it is an axis-aligned box (the front ends test boxes
        together, vectorised)."""
        return self.bounds()

    def convex_parts(self) -> list[ConvexObstacle]:
        """The box as one exact :class:`~trajopt.maths.obstacles.ConvexObstacle`."""
        return [_poly.box_polytope(self)]

    def nearest_on_pieces(self, x: np.ndarray) -> np.ndarray:
        """Nearest points (n, 1, d) of the box to each position of ``x`` (n, d), metres."""
        return np.clip(x[:, None, :], self.lo[None], self.hi[None])


from trajopt.maths import obstacles as _poly  # noqa: E402
from trajopt.maths.obstacles import ConvexObstacle  # noqa: E402  (oriented boxes, convex polytopes)

#: A polygon's convex parts, computed once per polygon object.
_PARTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

#: A static obstacle. Every kind answers for itself (no ``isinstance`` chains in the
#: geometry): ``distance(p) -> float``, ``segments_distance(a, b) -> (m,)``,
#: ``nearest(p) -> (point, distance)``, ``pieces() -> [vertices (k, d)]`` (its convex
#: pieces; a ball has none), ``bounds() -> (lo, hi)`` (its axis-aligned bounding box),
#: ``as_box()`` (its corners if it is that box, else None),
#: ``convex_parts()`` (convex obstacles -- balls and polytopes -- whose union it is; each
#: answers ``segments_separation(a, b) -> (distance, normal, point)``, the plane through
#: its nearest point) and ``nearest_on_pieces(x) -> (n, k, d)`` (the safety layer's
#: nearest points), all exact, metres (:mod:`trajopt.models.geometry`).
Obstacle = SphereObstacle | PolygonObstacle | BoxObstacle | ConvexObstacle


@dataclass(frozen=True)
class Expectation:
    """What a problem file declares its default method's run ends as (``[expect]``).

    Attributes
    ----------
    status
        The verdict a run is expected to get: ``reached``, ``stalled``, ``infeasible``,
        ``collided``, ``unsafe`` or ``error`` (:class:`trajopt.models.result.Status`).
    why
        Why, in words: required for every status but ``reached`` (a problem that ends
        short of its goals by design says what holds it back, as the thesis's results do).
    """

    status: str
    why: str = ""


@dataclass(frozen=True, kw_only=True, eq=False)
class Problem:
    """Fields every family shares.

    Attributes
    ----------
    name
        Identifier (the file's stem unless the file sets ``name``).
    family
        The family's name (``"positions"``, ``"attitudes"``, ``"sphere"``, ``"tracking"``
        or any registered one: :func:`trajopt.families.names`).
    title, description
        Human text.
    source
        The file it was loaded from, if any.
    method
        Default method name for :func:`trajopt.solve`.
    time_limit
        The file's ``[method] time_limit``: wall-clock budget of a solve, seconds, or
        None (no limit); ``--time-limit`` and ``trajopt.solve(time_limit=...)`` override it.
    expect
        The file's ``[expect]`` table (:class:`Expectation`): the verdict its default
        method's run is expected to get, and why; None when the file declares none.
    options
        Per-method parameter tables, ``options["relax"]["look_ahead"]`` etc., as the
        file's ``[method.<name>]`` tables give them (validated by the method).
    network
        The file's ``[network]`` table (:class:`trajopt.models.network.NetworkSpec`: switching
        graphs, range, message loss), or None: every link of the graph works at every step.
    state
        Class attribute: the kind of state the family's trajectories hold
        (:mod:`trajopt.models.state`; positions ``x`` in metres unless a subclass says
        otherwise). :class:`~trajopt.models.result.Result` samples and interpolates by it.
    """

    state: ClassVar[StateKind] = POSITIONS

    name: str
    family: str
    title: str = ""
    description: str = ""
    source: Path | None = None
    method: str = ""
    time_limit: float | None = None
    expect: Expectation | None = None
    options: Mapping[str, Mapping[str, Any]] = field(default_factory=frozen_mapping)
    network: Any = None

    def method_options(self, method: str) -> Mapping[str, Any]:
        """The parameter table for ``method`` (empty when the file gives none)."""
        return self.options.get(method, MappingProxyType({}))


#: ``safety_meaning`` values: E is a margin every method keeps (default), or the thesis's
#: conflict-detection width (its guarantee is physical contact only).
MARGIN = "margin"
DETECTION = "detection"
SAFETY_MEANINGS = (MARGIN, DETECTION)


@dataclass(frozen=True, kw_only=True, eq=False)
class Agent:
    """One vehicle of a positions (or tracking) problem.

    ``radius`` is the physical radius r* and ``safety`` the safety width E, both metres;
    ``safety_radius = radius + safety`` is the thesis's r = r* + E. ``safety_meaning`` says
    what E promises (the file's ``[team] safety_meaning``): ``"margin"`` (the default) — E
    is a kept margin, every avoiding method keeps the vehicle r* + E from every other
    vehicle's safety radius and from every obstacle, and the verdict checks it; or
    ``"detection"`` — E is the thesis's conflict-detection width (section 3.4.3, its
    guarantee is physical: no collision, safety regions may overlap), so the kept radius
    is r*. :attr:`kept_radius` is the one every method keeps. ``goal`` (d,) is the
    desired final position x_d; ``offset`` (d,) the formation offset x_off. ``max_step``
    bounds the displacement per step (default r*/2, thesis section 3.4.4).
    """

    name: str
    start: np.ndarray
    goal: np.ndarray | None = None
    offset: np.ndarray | None = None
    radius: float = 0.0
    safety: float = 0.0
    max_step: float | None = None
    safety_meaning: str = MARGIN

    @property
    def safety_radius(self) -> float:
        """r* + E, metres."""
        return self.radius + self.safety

    @property
    def kept_radius(self) -> float:
        """The radius every avoiding method keeps and the verdict checks, metres: r* + E
        when E is a kept margin, r* when it is the thesis's detection width."""
        return self.safety_radius if self.safety_meaning == MARGIN else self.radius

    @property
    def step_limit(self) -> float:
        """Largest displacement per step, metres (r*/2 unless the file says otherwise)."""
        return self.max_step if self.max_step is not None else self.radius / 2


class TeamMixin:
    """Shared views of a problem whose ``agents`` tuple holds items with ``start`` and
    ``goal`` arrays (positions, sphere, tracking)."""

    agents: tuple

    @property
    def n(self) -> int:
        """Number of agents."""
        return len(self.agents)

    @property
    def starts(self) -> np.ndarray:
        """Initial states x(0), shape (n, d)."""
        return np.array([a.start for a in self.agents])

    @property
    def goals(self) -> np.ndarray | None:
        """Goals x_d, shape (n, d), or None when some agent has none."""
        if any(getattr(a, "goal", None) is None for a in self.agents):
            return None
        return np.array([a.goal for a in self.agents])


class RadiiMixin(TeamMixin):
    """Radii views of a team of :class:`Agent` (physical r* and safety r* + E)."""

    @property
    def radii(self) -> np.ndarray:
        """Physical radii r*, shape (n,), metres."""
        return np.array([a.radius for a in self.agents])

    @property
    def safety_radii(self) -> np.ndarray:
        """Safety radii r* + E, shape (n,), metres."""
        return np.array([a.safety_radius for a in self.agents])


    @property
    def kept_radii(self) -> np.ndarray:
        """The radii every avoiding method keeps and the verdict checks, shape (n,),
        metres (:attr:`Agent.kept_radius`: r* + E, or r* where E is a detection width)."""
        return np.array([a.kept_radius for a in self.agents])
