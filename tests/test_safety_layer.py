"""The safety layer (trajopt.safety.positions): on adversarial dense teams -- touching
starts, random
and colliding desired steps, obstacles -- every returned step keeps every pair and every
vehicle-obstacle pair at least the radii sum apart on the whole segment, and within the
step bound. The checker is written here, independent of trajopt.metrics and
trajopt.models.geometry: the exact closed-form closest approach of two linearly moving points,
and shapely / an exact 1-D convex minimisation for obstacles."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trajopt.models.problem import BoxObstacle, PolygonObstacle, SphereObstacle
from trajopt.safety.positions import SafetyFilter, safe_replay, step_polytope


# -- the independent checker --------------------------------------------------------------
def closest_approach(p0: np.ndarray, p1: np.ndarray) -> float:
    """min over s in [0, 1] of |p0 + s (p1 - p0)| (relative positions at both ends)."""
    e = p1 - p0
    ee = float(e @ e)
    s = 0.0 if ee == 0 else min(1.0, max(0.0, -float(p0 @ e) / ee))
    return float(np.linalg.norm(p0 + s * e))


def segment_obstacle(a: np.ndarray, b: np.ndarray, ob) -> float:
    """Distance from the segment a-b to an obstacle (0 where they meet)."""
    if isinstance(ob, SphereObstacle):
        return max(0.0, closest_approach(a - ob.center, b - ob.center) - ob.radius)
    if isinstance(ob, PolygonObstacle):
        seg = shapely.LineString([a, b]) if np.any(a != b) else shapely.Point(a)
        return float(seg.distance(shapely.Polygon(ob.vertices)))
    # box: the distance is convex along the segment; ternary search to machine precision
    def f(s: float) -> float:
        p = a + s * (b - a)
        return float(np.linalg.norm(np.maximum(0.0, np.maximum(ob.lo - p, p - ob.hi))))
    lo, hi = 0.0, 1.0
    for _ in range(200):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        if f(m1) < f(m2):
            hi = m2
        else:
            lo = m1
    return min(f(0.0), f(1.0), f((lo + hi) / 2))


#: Round-off of this checker's own arithmetic (it is not the judge's formula, so two
#: vehicles in exact contact that both hold still may differ by an ulp), metres.
ROUND = 1e-12


def violations(x0: np.ndarray, x1: np.ndarray, radii: np.ndarray, obstacles=()) -> list:
    """Pairs / vehicle-obstacle pairs closer than their radii sum on the segment x0 -> x1
    (a pair that started closer may not get closer), beyond ``ROUND``."""
    out = []
    n = len(x0)
    for i in range(n):
        for j in range(i + 1, n):
            R = radii[i] + radii[j]
            if R <= 0:
                continue
            need = min(R, float(np.linalg.norm(x0[i] - x0[j])))
            if closest_approach(x0[i] - x0[j], x1[i] - x1[j]) < need - ROUND:
                out.append((i, j))
        for ob in obstacles:
            if radii[i] > 0 and segment_obstacle(x0[i], x1[i], ob) < radii[i] - ROUND:
                out.append((i, ob.name))
    return out


# -- adversarial teams ----------------------------------------------------------------------
def touching_team(rng: np.random.Generator, n: int, dim: int, radii: np.ndarray
                  ) -> np.ndarray:
    """Positions where many pairs touch exactly: a random chain, each new vehicle placed at
    distance exactly r_i + r_j of a random earlier one, in a random direction, when that
    keeps it clear of all others."""
    x = [np.zeros(dim)]
    idx = [0]
    tries = 0
    while len(x) < n and tries < 5000:
        tries += 1
        k = int(rng.integers(len(x)))
        i = len(x)
        d = rng.normal(size=dim)
        d /= np.linalg.norm(d)
        p = x[k] + (radii[i] + radii[idx[k]]) * d
        if all(np.linalg.norm(p - q) >= radii[i] + radii[m] for q, m in zip(x, idx,
                                                                             strict=True)):
            x.append(p)
            idx.append(i)
    return np.array(x)


OBSTACLES_2D = (SphereObstacle(name="disc", center=np.array([1.5, 0.0]), radius=0.4),
                BoxObstacle(name="box", lo=np.array([-2.0, -2.0]), hi=np.array([-1.2, -1.0])),
                PolygonObstacle(name="notch", vertices=np.array(
                    [[0.0, 1.2], [1.5, 1.2], [1.5, 2.5], [1.0, 2.5], [0.75, 1.6],
                     [0.5, 2.5], [0.0, 2.5]])))
OBSTACLES_3D = (SphereObstacle(name="ball", center=np.array([1.5, 0.0, 0.0]), radius=0.4),
                BoxObstacle(name="box", lo=np.array([-2.0, -2.0, -0.5]),
                            hi=np.array([-1.2, -1.0, 0.5])))


def free_of(x: np.ndarray, radii: np.ndarray, obstacles) -> np.ndarray:
    """Rows of ``x`` clear of every obstacle (a vehicle inside one is dropped)."""
    keep = [all(segment_obstacle(p, p, ob) >= r for ob in obstacles)
            for p, r in zip(x, radii, strict=True)]
    return np.array(keep, bool)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 14), dim=st.sampled_from([2, 3]),
       mode=st.sampled_from(["centralized", "decentralized"]),
       with_obstacles=st.booleans(), steps=st.integers(1, 12))
def test_dense_teams_never_collide(seed, n, dim, mode, with_obstacles, steps):
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.05, 0.2, n)
    radii[rng.random(n) < 0.1] = 0.0  # point vehicles too
    max_step = rng.uniform(0.01, 0.5, n)  # up to more than a radius
    x = touching_team(rng, n, dim, np.maximum(radii, 0.05)) + rng.uniform(-0.5, 0.5, dim)
    obstacles = (OBSTACLES_2D if dim == 2 else OBSTACLES_3D) if with_obstacles else ()
    keep = free_of(x, radii[:len(x)], obstacles)
    x, radii, max_step = x[keep], radii[:len(x)][keep], max_step[:len(x)][keep]
    if len(x) < 1:
        return
    f = SafetyFilter(radii, max_step, obstacles, mode=mode)
    centre = x.mean(axis=0)
    for k in range(steps):
        # adversarial desired steps: at the centroid, at a random other vehicle, or random,
        # with lengths up to twice the bound
        kind = k % 3
        if kind == 0:
            u_des = centre - x
        elif kind == 1:
            u_des = x[rng.integers(len(x), size=len(x))] - x
        else:
            u_des = rng.normal(size=x.shape)
        nrm = np.linalg.norm(u_des, axis=1, keepdims=True)
        u_des = u_des / np.where(nrm > 0, nrm, 1) * rng.uniform(0, 2, (len(x), 1)) * \
            max_step[:, None]
        u = f.filter(x, u_des)
        assert u.shape == x.shape
        assert (np.linalg.norm(u, axis=1) <= max_step).all()
        x1 = x + u
        assert violations(x, x1, radii, obstacles) == []
        x = x1


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_free_vehicles_keep_their_desired_step(mode):
    """Vehicles out of each other's reach get their desired step (clipped to the bound)."""
    x = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    u_des = np.array([[0.05, 0.0], [0.0, 0.3], [-0.01, 0.02]])
    f = SafetyFilter(np.full(3, 0.1), np.full(3, 0.1), mode=mode)
    u = f.filter(x, u_des)
    assert np.allclose(u, [[0.05, 0.0], [0.0, 0.1], [-0.01, 0.02]])


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_head_on_pair_stops_at_contact_and_slides(mode):
    """Two vehicles flying straight at each other close the gap to exactly the radii sum
    (up to the QP buffer) and no further; with a sideways component they slide past."""
    r, s = 0.1, 0.05
    x = np.array([[-0.3, 0.0], [0.3, 0.0]])
    f = SafetyFilter(np.full(2, r), np.full(2, s), mode=mode)
    for _ in range(20):
        u = f.filter(x, np.array([[s, 0.0], [-s, 0.0]]))
        assert violations(x, x + u, np.full(2, r)) == []
        x = x + u
    gap = np.linalg.norm(x[0] - x[1]) - 2 * r
    assert 0 <= gap < 1e-3
    # now desired steps with a lateral part: the pair passes (x of vehicle 0 grows)
    for _ in range(40):
        u = f.filter(x, np.array([[s, s], [-s, -s]]) / np.sqrt(2))
        assert violations(x, x + u, np.full(2, r)) == []
        x = x + u
    assert x[0, 0] > x[1, 0]


def test_obstacle_is_never_entered_and_concave_pocket_is_respected():
    """A vehicle pushed into the notch of a concave polygon, and into a box, stays out."""
    ob = OBSTACLES_2D[2]
    x = np.array([[0.75, 0.9], [-1.6, -0.7]])
    r = np.array([0.1, 0.1])
    f = SafetyFilter(r, np.full(2, 0.08), OBSTACLES_2D)
    for _ in range(60):
        u_des = np.array([[0.0, 0.08], [0.0, -0.08]])
        u = f.filter(x, u_des)
        assert violations(x, x + u, r, OBSTACLES_2D) == []
        x = x + u
    assert shapely.Point(x[0]).distance(shapely.Polygon(ob.vertices)) < 1e-3 + 0.1


@pytest.mark.parametrize("dim", [2, 3])
def test_step_polytope_is_inside_the_ball_with_a_vertex_on_the_desired_direction(dim):
    rng = np.random.default_rng(1)
    e = rng.normal(size=(6, dim))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    C, h = step_polytope(e)
    assert np.allclose(np.linalg.norm(C, axis=-1), 1.0)
    assert np.allclose(np.einsum("nmd,nd->nm", C, e).max(axis=1), h)  # e is on the boundary
    # every point of the ball's surface outside the polytope: random unit directions y
    # with all c . y <= h must have norm <= 1 -- check that the vertices (points of the
    # polytope farthest out) lie on the unit sphere: h / (max_k c_k . y) <= 1
    y = rng.normal(size=(2000, dim))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    for i in range(len(e)):
        reach = h / (y @ C[i].T).max(axis=1)  # how far along y the polytope extends
        assert (reach <= 1 + 1e-12).all()


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_safe_replay_of_a_colliding_reference_is_collision_free(mode):
    """A reference that drives four vehicles straight through each other is replayed
    without collision; a collision-free reference is replayed as it is."""
    K, r, s = 60, 0.1, 0.05
    t = np.linspace(0, 1, K)[:, None]
    starts = np.array([[-1.0, 0.05], [1.0, -0.05], [0.05, 1.0], [-0.05, -1.0]])
    ref = starts[None] * (1 - 2 * t[..., None])
    out = safe_replay(ref, np.full(4, r), np.full(4, s), mode=mode)
    for k in range(len(out) - 1):
        assert violations(out[k], out[k + 1], np.full(4, r)) == []
    assert (np.linalg.norm(np.diff(out, axis=0), axis=-1) <= s).all()
    far = np.array([[0.0, 0.0], [3.0, 0.0]])
    ref2 = far[None] + np.linspace(0, 1, 20)[:, None, None] * np.array([0.0, 0.5])
    out2 = safe_replay(ref2, np.full(2, r), np.full(2, s), mode=mode)
    assert np.allclose(out2[-1], ref2[-1], atol=1e-9)
    assert len(out2) <= 2 * len(ref2)
