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
from trajopt.models.problem import Obstacle

#: Closest approach of two linearly moving points over an interval (closed form):
#: :func:`trajopt.maths.obstacles.min_norm_on_segments`, the one implementation.
min_norm_on_segments = _poly.min_norm_on_segments


def convex_pieces(ob: Obstacle) -> list[np.ndarray]:
    """Vertex arrays (m, d) of convex pieces whose union is the polygon or box ``ob``
    (``ob.pieces()``): a convex polygon or polytope is one piece; a non-convex polygon is
    split into the triangles of its constrained Delaunay triangulation; a box is the
    piece of its 2^d corners. A ball raises ``TypeError``."""
    return ob.pieces()


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from fixed point(s) ``p`` to segments ``a``-``b`` (broadcast, shape (..., d))."""
    return min_norm_on_segments(a - p, b - p)


def point_obstacle_distance(p: np.ndarray, ob: Obstacle) -> float:
    """Distance from point ``p`` to the obstacle's surface (0 inside), metres
    (``ob.distance(p)``)."""
    return ob.distance(p)


def segments_obstacle_distance(a: np.ndarray, b: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Distance from each segment ``a[k]``-``b[k]`` to the obstacle (0 where they meet)
    (``ob.segments_distance(a, b)``).

    Parameters
    ----------
    a, b
        Shape (m, d): segment end points, metres.

    Returns
    -------
    ndarray, shape (m,), metres.
    """
    return ob.segments_distance(a, b)


def path_length(x: np.ndarray) -> np.ndarray:
    """Polyline length of each agent's samples ``x`` (K, n, d) -> (n,), metres."""
    if x.shape[0] < 2:
        return np.zeros(x.shape[1])
    return np.linalg.norm(np.diff(x, axis=0), axis=-1).sum(axis=0)


def nearest_point(p: np.ndarray, ob: Obstacle) -> tuple[np.ndarray, float]:
    """Nearest point of a convex obstacle region to ``p`` and its distance, metres
    (``ob.nearest(p)``).

    Spheres, boxes and convex polytopes are convex; a polygon is replaced by its convex
    hull (which holds it, so avoiding the hull avoids the polygon). For a convex region
    the half-space beyond the nearest point holds the whole obstacle, so moving with
    ``v . (q - p) <= 0`` cannot bring ``p`` closer (the Q-CAC obstacle vector).
    """
    return ob.nearest(p)
