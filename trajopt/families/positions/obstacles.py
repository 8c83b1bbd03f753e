"""The positions family's ``[[obstacles]]`` of the exact convex kinds (oriented boxes,
polyhedra, walls with windows): a file's entry -> obstacles of
:mod:`trajopt.maths.obstacles` (the geometry) or axis-aligned boxes."""

from __future__ import annotations

import numpy as np

from trajopt.maths import obstacles as _convex
from trajopt.maths.quaternion import rotation_matrix
from trajopt.models.problem import BoxObstacle, frozen_array

#: Obstacle types this module reads (``parse``).
KINDS = ("oriented_box", "polyhedron", "wall")


def parse(o: object, kind: str, name: str, dim: int) -> list[object]:
    """One ``[[obstacles]]`` entry of a kind in :data:`KINDS` (``o`` a
    :class:`trajopt.io.reader.Reader`) -> obstacles; see docs/problem-format.md.

    - ``oriented_box``: ``center``, ``size`` (full side lengths), and ``angle_deg`` (2D,
      counter-clockwise) or ``quaternion`` (3D, scalar-last ``[x, y, z, w]``, body to world).
    - ``polyhedron``: ``vertices`` (their convex hull) or ``normals`` and ``offsets``
      (``normals @ y <= offsets``); 2D or 3D.
    - ``wall``: the slab ``lo``-``hi`` and ``windows = [{lo = [...], hi = [...]}, ...]``;
      expands to axis-aligned boxes named ``<name>[k]`` (:func:`wall_boxes`).
    """
    if kind == "oriented_box":
        center = o.vector("center", dim, unit="length")
        size = o.vector("size", dim, unit="length")
        if not (size > 0).all():
            raise o.error("size", "must be positive in every coordinate")
        if dim == 2:
            R = _convex.rotation_2d(np.deg2rad(o.float("angle_deg", 0.0)))
        else:
            R = rotation_matrix(o.quaternion("quaternion", np.array([0.0, 0, 0, 1])))
        try:
            return [_convex.oriented_box(name, center, size / 2, R)]
        except ValueError as e:  # sides so thin the box has no volume (size = 1e-300)
            raise o.error("size", str(e), fix="give the box sides of a visible size "
                          "(an obstacle thinner than that is no obstacle)") from None
    if kind == "polyhedron":
        if o.has("vertices") == (o.has("normals") or o.has("offsets")):
            raise o.error("vertices", "give either 'vertices' or 'normals' and 'offsets'",
                          fix="vertices = [[x, y, z], ...] (their convex hull is used)")
        try:
            if o.has("vertices"):
                return [_convex.from_vertices(name, o.matrix("vertices", dim, unit="length",
                                                     min_rows=dim + 1))]
            A = o.matrix("normals", dim, min_rows=dim + 1)
            c = o.vector("offsets", A.shape[0], unit="length")
            return [_convex.from_halfspaces(name, A, c)]
        except ValueError as e:
            raise o.error("vertices" if o.has("vertices") else "normals", str(e),
                          fix="give a bounded, full-dimensional convex set") from None
    if kind == "wall":
        lo, hi = o.vector("lo", dim, unit="length"), o.vector("hi", dim, unit="length")
        if not (hi > lo).all():
            raise o.error("hi", "must be greater than 'lo' in every coordinate")
        wins = []
        plane = np.arange(dim) != int(np.argmin(hi - lo))  # the normal's entry is ignored
        for w in o.tables("windows"):
            wlo, whi = w.vector("lo", dim, unit="length"), w.vector("hi", dim, unit="length")
            if not (whi > wlo)[plane].all():
                raise w.error("hi", "must be greater than 'lo' in the wall's plane (the "
                              "coordinate along the wall's normal, its thinnest axis, is "
                              "ignored)")
            w.finish()
            wins.append((wlo, whi))
        return [BoxObstacle(name=f"{name}[{k}]", lo=frozen_array(a), hi=frozen_array(b))
                for k, (a, b) in enumerate(_convex.wall_boxes(lo, hi, wins))]
    raise ValueError(f"unknown kind {kind}")
