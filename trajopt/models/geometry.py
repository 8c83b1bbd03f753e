"""Distances between points, straight segments and obstacles (NumPy, vectorised).

Every distance is exact: closed forms for spheres, boxes
(:func:`~trajopt.maths.obstacles.segment_box_distance`) and convex polytopes
(:mod:`trajopt.maths.obstacles`), shapely for polygons.

All lengths in metres. "Segment" means the straight path a vehicle follows between two
consecutive samples; clearances are checked on these continuous segments, not only at
the samples.
"""

from __future__ import annotations

import numpy as np

from trajopt.maths import obstacles as _poly
from trajopt.models.problem import (
    BoxObstacle,
    ConvexObstacle,
    Obstacle,
    PolygonObstacle,
    SphereObstacle,
)


def convex_pieces(ob: Obstacle) -> list[np.ndarray]:
    """Vertex arrays (m, d) of convex pieces whose union is the polygon or box ``ob``.

    A convex polygon is one piece; a non-convex one is split into the triangles of its
    constrained Delaunay triangulation; a box is the piece of its 2^d corners.
    """
    if isinstance(ob, ConvexObstacle):
        return [np.asarray(ob.vertices, float)]
    if isinstance(ob, BoxObstacle):
        d = ob.lo.size
        corners = np.array(np.meshgrid(*[[0, 1]] * d, indexing="ij")).reshape(d, -1).T
        return [np.where(corners == 1, ob.hi, ob.lo)]
    if isinstance(ob, PolygonObstacle):
        import shapely

        poly = shapely.Polygon(ob.vertices)
        if poly.convex_hull.area - poly.area <= 1e-12 * max(poly.area, 1e-300):
            return [np.asarray(ob.vertices, float)]
        tris = shapely.constrained_delaunay_triangles(poly)
        return [np.asarray(t.exterior.coords)[:-1] for t in tris.geoms]
    raise TypeError(f"{ob!r} is not a polygon or a box")


def min_norm_on_segments(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Minimum of ``|d0 + s (d1 - d0)|`` over ``s`` in [0, 1], for stacked vectors.

    Parameters
    ----------
    d0, d1
        Shape (..., d): the relative position of two linearly moving points at the start
        and the end of an interval.

    Returns
    -------
    ndarray, shape (...): the closest approach during the interval.
    """
    e = d1 - d0
    ee = np.einsum("...i,...i->...", e, e)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(ee > 0, -np.einsum("...i,...i->...", d0, e) / ee, 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(d0 + s[..., None] * e, axis=-1)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from fixed point(s) ``p`` to segments ``a``-``b`` (broadcast, shape (..., d))."""
    return min_norm_on_segments(a - p, b - p)


def point_obstacle_distance(p: np.ndarray, ob: Obstacle) -> float:
    """Distance from point ``p`` to the obstacle's surface (0 inside), metres."""
    p = np.asarray(p, float)
    if isinstance(ob, SphereObstacle):
        return max(0.0, float(np.linalg.norm(p - ob.center)) - ob.radius)
    if isinstance(ob, BoxObstacle):
        return float(np.linalg.norm(np.maximum(0.0, np.maximum(ob.lo - p, p - ob.hi))))
    if isinstance(ob, PolygonObstacle):
        import shapely

        return float(shapely.distance(shapely.Point(p), shapely.Polygon(ob.vertices)))
    if isinstance(ob, ConvexObstacle):
        return float(_poly.point_nearest(p[None], ob)[0][0])
    raise TypeError(f"unknown obstacle {ob!r}")


def segments_obstacle_distance(a: np.ndarray, b: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Distance from each segment ``a[k]``-``b[k]`` to the obstacle (0 where they meet).

    Parameters
    ----------
    a, b
        Shape (m, d): segment end points, metres.

    Returns
    -------
    ndarray, shape (m,), metres.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if isinstance(ob, SphereObstacle):
        return np.maximum(0.0, point_segment_distance(ob.center, a, b) - ob.radius)
    if isinstance(ob, PolygonObstacle):
        import shapely

        lines = shapely.linestrings(np.stack([a, b], axis=1))
        return shapely.distance(lines, shapely.Polygon(ob.vertices))
    if isinstance(ob, BoxObstacle):  # exact, closed form (trajopt.maths.obstacles)
        return _poly.segment_box_distance(a, b, ob.lo, ob.hi)
    if isinstance(ob, ConvexObstacle):
        return _poly.segment_nearest(a, b, ob)[0]
    raise TypeError(f"unknown obstacle {ob!r}")


def path_length(x: np.ndarray) -> np.ndarray:
    """Polyline length of each agent's samples ``x`` (K, n, d) -> (n,), metres."""
    if x.shape[0] < 2:
        return np.zeros(x.shape[1])
    return np.linalg.norm(np.diff(x, axis=0), axis=-1).sum(axis=0)


def nearest_point(p: np.ndarray, ob: Obstacle) -> tuple[np.ndarray, float]:
    """Nearest point of a convex obstacle region to ``p`` and its distance, metres.

    Spheres, boxes and convex polytopes are convex; a polygon is replaced by its convex
    hull (which holds it, so avoiding the hull avoids the polygon). For a convex region
    the half-space beyond the nearest point holds the whole obstacle, so moving with
    ``v . (q - p) <= 0`` cannot bring ``p`` closer (the Q-CAC obstacle vector).
    """
    p = np.asarray(p, float)
    if isinstance(ob, SphereObstacle):
        r = p - ob.center
        n = float(np.linalg.norm(r))
        q = ob.center + (r / n if n > 0 else np.eye(len(p))[0]) * ob.radius
        return q, max(0.0, n - ob.radius)
    if isinstance(ob, BoxObstacle):
        q = np.clip(p, ob.lo, ob.hi)
        return q, float(np.linalg.norm(p - q))
    if isinstance(ob, PolygonObstacle):
        import shapely
        from shapely.ops import nearest_points

        hull = shapely.Polygon(ob.vertices).convex_hull
        pt = shapely.Point(p)
        q = np.array(nearest_points(hull.exterior, pt)[0].coords[0])
        return q, float(hull.distance(pt))
    if isinstance(ob, ConvexObstacle):
        d, q = _poly.point_nearest(p[None], ob)
        return q[0], float(d[0])
    raise TypeError(f"unknown obstacle {ob!r}")
