"""The one clearance geometry (trajopt.models.geometry): the k-d tree candidate search on
swept segments misses no pair, and the judge's exact minimum equals brute force.

The brute force here is the test's own: every pair, every interval, the closest approach
of two linearly moving points minimised as a quadratic in the test (no trajopt code). The
teams are drawn to hit the hard cases: pairs that cross mid-interval, pairs exactly
touching (clearance 0), parallel segments, vehicles standing still (zero-length segments),
one fast vehicle among slow ones (the search's separate path), many windows of samples.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.metrics.positions import clearance_fields
from trajopt.models import geometry as g

#: Rounding allowance between the test's closed form and the module's, metres: both are
#: a handful of float operations on coordinates below 100 m (ulp ~1.4e-14 m).
ROUND = 1e-9


def brute(x: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Clearance (K-1 or 1, n, n) of every pair and interval, by the test's own closed
    form: |d0 + s e|^2 is a quadratic in s, minimised at s* = -d0.e / e.e clipped to [0, 1]
    (the sample itself when K = 1); +inf on the diagonal."""
    K, n, _ = x.shape
    a = x[:-1] if K > 1 else x
    b = x[1:] if K > 1 else x
    out = np.full((a.shape[0], n, n), np.inf)
    for k in range(a.shape[0]):
        for i in range(n):
            for j in range(n):
                if i == j:
                    continue
                d0 = a[k, i] - a[k, j]
                e = (b[k, i] - b[k, j]) - d0
                ee = float(e @ e)
                s = 0.0 if ee == 0.0 else min(1.0, max(0.0, -float(d0 @ e) / ee))
                out[k, i, j] = float(np.sqrt(np.sum((d0 + s * e) ** 2))) - radii[i] - radii[j]
    return out


@st.composite
def teams(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x (K, n, d), radii (n,), kept (n,)): quarter-metre grid coordinates (exact
    touching and parallel cases are common on a grid), some vehicles still, some pairs
    swapping through each other, sometimes one fast vehicle."""
    d = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(2, 10))
    K = draw(st.integers(1, 20))
    q = st.integers(-12, 12)
    start = np.array(draw(st.lists(st.lists(q, min_size=d, max_size=d), min_size=n,
                                   max_size=n)), float) / 4
    steps = np.array(draw(st.lists(st.lists(st.integers(-2, 2), min_size=d, max_size=d),
                                   min_size=n, max_size=n)), float) / 4
    still = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    steps[np.array(still)] = 0.0  # zero-length segments
    x = start[None] + np.arange(K)[:, None, None] * steps[None]
    if K > 1 and n >= 2 and draw(st.booleans()):  # a crossing pair: 0 and 1 swap places
        s = np.linspace(0.0, 1.0, K)[:, None]
        x[:, 0], x[:, 1] = (1 - s) * start[0] + s * start[1], (1 - s) * start[1] + s * start[0]
    if draw(st.booleans()):  # one fast vehicle
        f = draw(st.integers(0, n - 1))
        x[:, f] = start[f] + np.arange(K)[:, None] * draw(st.sampled_from([3.0, -5.0]))
    radii = np.array(draw(st.lists(st.sampled_from([0.0, 0.125, 0.25, 0.5]), min_size=n,
                                   max_size=n)))
    kept = radii + np.array(draw(st.lists(st.sampled_from([0.0, 0.125]), min_size=n,
                                          max_size=n)))
    return x, radii, kept


@settings(max_examples=300, deadline=None)
@given(teams(), st.sampled_from([0.0, 0.1, 0.5, 2.0]))
def test_candidate_search_misses_no_pair(team, within) -> None:
    x, radii, _ = team
    ref = brute(x, radii)
    k, i, j, d = g.close_pair_intervals(x, radii, within)
    assert (i < j).all()
    found = set(zip(k.tolist(), i.tolist(), j.tolist(), strict=True))
    kk, ii, jj = np.nonzero(ref <= within - ROUND)
    for key in zip(kk.tolist(), ii.tolist(), jj.tolist(), strict=True):
        if key[1] < key[2]:
            assert key in found, f"pair {key[1:]} at interval {key[0]} missed"
    # what it returns is measured right and is within the threshold
    np.testing.assert_allclose(d - radii[i] - radii[j], ref[k, i, j], atol=ROUND)
    assert (ref[k, i, j] <= within + ROUND).all()


@settings(max_examples=300, deadline=None)
@given(teams())
def test_judge_minimum_equals_brute_force(team) -> None:
    x, radii, kept = team
    ref = brute(x, radii)
    ref_kept = brute(x, kept)
    f = clearance_fields(x, radii, kept, ())
    assert f["min_clearance"] == pytest.approx(ref.min(), abs=ROUND)
    assert f["min_safety_clearance"] == pytest.approx(ref_kept.min(), abs=ROUND)
    upper = np.triu(np.ones(ref.shape[1:], bool), 1)[None]
    surely = int(((ref < -ROUND) & upper).sum())
    maybe = int(((ref < ROUND) & upper).sum())  # touching pairs: rounding decides
    assert surely <= f["collisions"] <= maybe
    per = g.pair_clearance_minima(x, radii)
    np.testing.assert_allclose(per, ref.min(axis=(1, 2)), atol=ROUND)


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 40), st.integers(0, 2**32 - 1))
def test_ball_pairs_is_exactly_the_meeting_balls(n, seed) -> None:
    rng = np.random.default_rng(seed)
    c = rng.uniform(-5, 5, (n, rng.integers(2, 4)))
    ext = rng.exponential(0.3, n) * rng.choice([1.0, 20.0], n, p=[0.9, 0.1])  # some huge
    got = {tuple(p) for p in g.ball_pairs(c, ext).tolist()}
    gap = np.linalg.norm(c[:, None] - c[None], axis=-1) - ext[:, None] - ext[None]
    for i in range(n):
        for j in range(i + 1, n):
            if gap[i, j] <= -ROUND:
                assert (i, j) in got
            elif gap[i, j] > ROUND:
                assert (i, j) not in got


def test_touching_pair_is_found_and_not_a_collision() -> None:
    # two vehicles of radius 0.25 m whose centres pass exactly 0.5 m apart mid-interval
    x = np.array([[[-1.0, 0.0], [1.0, 0.5]], [[1.0, 0.0], [-1.0, 0.5]]])
    f = clearance_fields(x, np.array([0.25, 0.25]), np.array([0.25, 0.25]), ())
    assert f["min_clearance"] == 0.0 and f["collisions"] == 0
    k, i, j, d = g.close_pair_intervals(x, np.array([0.25, 0.25]), 0.0)
    assert (k.tolist(), i.tolist(), j.tolist(), d.tolist()) == ([0], [0], [1], [0.5])


def test_far_team_reports_its_true_minimum() -> None:
    # nobody comes near: the threshold widens until the true (large) minimum is found
    x = np.array([[[0.0, 0.0], [100.0, 0.0], [0.0, 300.0]]])
    f = clearance_fields(x, np.full(3, 0.1), np.full(3, 0.2), ())
    assert f["min_clearance"] == pytest.approx(100.0 - 0.2)
    assert f["min_safety_clearance"] == pytest.approx(100.0 - 0.4)


def test_big_team_is_not_judged_pair_by_pair(monkeypatch) -> None:
    # 3000 vehicles on a grid 1 m apart, radius 0.1: the search measures only neighbours
    side = 55
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    x = np.stack([grid, grid + 0.01], 0).astype(float)
    seen = []
    real = g.pair_approach

    def spy(x, k, i, j):
        seen.append(k.size)
        return real(x, k, i, j)

    monkeypatch.setattr(g, "pair_approach", spy)
    f = clearance_fields(x, np.full(len(grid), 0.1), np.full(len(grid), 0.1), ())
    assert f["min_clearance"] == pytest.approx(0.8)
    n = len(grid)
    # a vehicle's neighbours within 2 m of it: at most 12 on this grid
    assert sum(seen) <= 2 * 12 * n < n * (n - 1) // 2


def test_non_finite_positions_give_nan_not_an_error() -> None:
    x = np.zeros((2, 3, 2))
    x[:, 1, 0] = 1.0
    x[1, 2] = np.nan
    f = clearance_fields(x, np.full(3, 0.1), np.full(3, 0.1), ())
    assert np.isnan(f["min_clearance"])


def _obstacles_2d() -> list:
    from trajopt.maths.obstacles import oriented_box, rotation_2d
    from trajopt.models.problem import BoxObstacle, PolygonObstacle, SphereObstacle

    return [
        SphereObstacle(name="ball", center=np.array([0.5, -0.25]), radius=0.75),
        BoxObstacle(name="box", lo=np.array([-1.0, 0.5]), hi=np.array([0.5, 1.25])),
        PolygonObstacle(name="L", vertices=np.array(  # non-convex: two convex parts
            [[1.0, 0.0], [3.0, 0.0], [3.0, 0.5], [1.5, 0.5], [1.5, 2.0], [1.0, 2.0]])),
        oriented_box("turned", np.array([-2.0, -1.0]), np.array([0.5, 0.25]),
                     rotation_2d(0.6)),
    ]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(st.integers(-16, 16), min_size=4, max_size=4), min_size=1,
                max_size=6))
def test_obstacles_answer_for_themselves(segs) -> None:
    """Each obstacle's own answers agree: the bounding box holds every nearest point,
    the convex parts' separating planes give the obstacle's exact segment distance (the
    least over its parts) and hold a segment clear of the part on their near side."""
    s = np.array(segs, float) / 4
    a, b = s[:, :2], s[:, 2:]
    for ob in _obstacles_2d():
        lo, hi = ob.bounds()
        exact = ob.segments_distance(a, b)
        seps = []
        for part in ob.convex_parts():
            dist, nrm, q = part.segments_separation(a, b)
            np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
            plo, phi = part.bounds()
            assert ((q >= plo - ROUND) & (q <= phi + ROUND)).all()
            # apart (dist > 0): both segment ends lie at least dist beyond the plane, so
            # the whole segment does
            apart = dist > ROUND
            for end in (a, b):
                assert (np.einsum("md,md->m", nrm, end - q) >= dist - ROUND)[apart].all()
            seps.append(np.maximum(dist, 0.0))
        np.testing.assert_allclose(np.min(seps, axis=0), exact, atol=ROUND)
        near = ob.nearest_on_pieces(a)
        assert ((near >= lo - ROUND) & (near <= hi + ROUND)).all()
        assert ob.as_box() is None or np.allclose(ob.as_box(), (lo, hi))
