"""The taut pass of the sampling front end (trajopt.frontends.corridor): it never returns an invalid
or a longer path (exact check and an independent dense check, on random scenes of every
convex obstacle kind), and on the fig. 3.28 room it comes within a fraction of a percent
of the lower bound of the shortest path (an independent convex program over the windows'
faces, the benchmark's)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from trajopt.frontends import corridor, sampling
from trajopt.maths.obstacles import oriented_box, rotation_2d
from trajopt.models.geometry import point_obstacle_distance
from trajopt.models.problem import BoxObstacle, PolygonObstacle, SphereObstacle

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def _length(x: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum())


def _dense_clearance(path: np.ndarray, obstacles: tuple) -> float:
    """Independent check: the least obstacle distance at 200 samples per segment."""
    s = np.linspace(0.0, 1.0, 200)[:, None]
    pts = np.vstack([a + s * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)])
    return min(point_obstacle_distance(p, ob) for p in pts for ob in obstacles)


def _scene(rng: np.random.Generator) -> tuple:
    """A 2D scene in the box 0..10 with a sphere, an axis box, a turned box and an
    L-shaped (non-convex) polygon at random places."""
    c = rng.uniform(2.5, 7.5, size=(4, 2))
    return (SphereObstacle(name="s", center=c[0], radius=float(rng.uniform(0.4, 1.0))),
            BoxObstacle(name="b", lo=c[1] - 0.6, hi=c[1] + np.array([0.4, 0.9])),
            oriented_box("o", c[2], np.array([0.8, 0.3]), rotation_2d(rng.uniform(0, 3))),
            PolygonObstacle(name="L", vertices=c[3] + np.array(
                [[0, 0], [1.2, 0], [1.2, 0.3], [0.3, 0.3], [0.3, 1.2], [0, 1.2]])))


def _valid_polyline(rng: np.random.Generator, chk: sampling.Clearance, k: int
                    ) -> np.ndarray | None:
    """A random polyline from (0.5, 0.5) to (9.5, 9.5) with k interior points that keeps
    chk.rho (None when the draw does not)."""
    pts = np.vstack([[0.5, 0.5], rng.uniform(0.3, 9.7, size=(k, 2)), [9.5, 9.5]])
    return pts if chk.segments_ok(pts[:-1], pts[1:]).all() else None


@pytest.mark.parametrize("seed", range(6))
def test_taut_never_returns_an_invalid_or_longer_path(seed):
    rng = np.random.default_rng(seed)
    obstacles = _scene(rng)
    rho = 0.15
    chk = sampling.Clearance(obstacles, rho)
    tried, gains = 0, []
    for _ in range(400):
        path = _valid_polyline(rng, chk, int(rng.integers(2, 5)))
        if path is None:
            continue
        tried += 1
        out, rounds = corridor.taut(path, obstacles, chk, h=0.5)
        np.testing.assert_allclose(out[0], path[0])
        np.testing.assert_allclose(out[-1], path[-1])
        assert chk.segments_ok(out[:-1], out[1:]).all()
        assert _dense_clearance(out, obstacles) >= rho - 1e-7
        assert _length(out) <= _length(path) + 1e-9
        gains.append(1 - _length(out) / _length(path))
        if tried == 3:
            break
    assert tried == 3
    assert max(gains) > 0.01  # random zig-zags: the pass does shorten them


def test_taut_pulls_a_detour_tight_around_a_sphere():
    # exact answer: start and goal at distance D from the centre of a disc of radius R
    # (grown by rho), on opposite sides: two tangents and the arc between them
    R, rho, D = 1.0, 0.1, 4.0
    ob = SphereObstacle(name="s", center=np.zeros(2), radius=R)
    chk = sampling.Clearance((ob,), rho)
    a, b = np.array([-D, 0.0]), np.array([D, 0.0])
    path = np.array([a, [0.0, 3.0], b])  # a valid, loose detour
    assert chk.segments_ok(path[:-1], path[1:]).all()
    out, _ = corridor.taut(path, (ob,), chk, h=0.05, rounds=60, rtol=1e-10)
    Rg = R + rho
    tangent = np.sqrt(D**2 - Rg**2)
    arc = Rg * (np.pi - 2 * np.arccos(Rg / D))
    exact = 2 * tangent + arc
    assert chk.segments_ok(out[:-1], out[1:]).all()
    assert exact <= _length(out) < exact * 1.002
    assert _length(path) > exact * 1.2  # the input was far from it


def test_room_paths_come_close_to_the_lower_bound():
    pytest.importorskip("ompl")
    from cluttered import ROOM_WALLS, shortest_through_walls

    from trajopt.io.loader import load

    p = load("room_windows_4")
    g = sampling.guide_paths(p)
    walls = list(ROOM_WALLS.values())
    for a, q, rho in zip(p.agents, g.paths, g.rho, strict=True):
        low = shortest_through_walls(a.start, a.goal, walls, rho)  # for its clearance
        # RRT-Connect + OMPL's simplification alone are 10-14 % above it
        assert low <= _length(q) < 1.01 * low
