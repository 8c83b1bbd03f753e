"""Geometry on the sphere: closed forms, scipy/haversine cross-checks and property tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from trajopt.maths.sphere_geometry import (
    EARTH_RADIUS_M,
    angle,
    arc_min_angle_to,
    great_circle_distance,
    latlon_to_unit,
    normalize,
    pair_arc_min_angles,
    separation_angle,
    slerp,
    unit_to_latlon,
)

lat_s = st.floats(-89.9, 89.9)
lon_s = st.floats(-179.9, 179.9)
comp = st.floats(-1, 1, allow_nan=False)
vec = st.tuples(comp, comp, comp).map(np.array).filter(lambda v: np.linalg.norm(v) > 0.1)
unit = vec.map(normalize)


def dense_arc(a, b, m=4001):
    return slerp(a, b, np.linspace(0, 1, m)[:, None])


@settings(max_examples=200, deadline=None)
@given(lat_s, lon_s)
def test_latlon_round_trip(lat, lon):
    x = latlon_to_unit(np.radians(lat), np.radians(lon))
    assert np.linalg.norm(x) == pytest.approx(1.0)
    la, lo = np.degrees(unit_to_latlon(x))
    assert la == pytest.approx(lat, abs=1e-9) and lo == pytest.approx(lon, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(lat_s, lon_s, lat_s, lon_s)
def test_great_circle_distance_matches_haversine(la1, lo1, la2, lo2):
    p1, l1, p2, l2 = np.radians([la1, lo1, la2, lo2])
    h = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin((l2 - l1) / 2) ** 2
    hav = 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(min(1.0, h)))
    d = great_circle_distance(latlon_to_unit(p1, l1), latlon_to_unit(p2, l2))
    assert d == pytest.approx(hav, rel=1e-9, abs=1e-3)


def test_known_distances_and_separation_angle():
    # one degree of longitude on the equator, and London Heathrow - Paris CDG (~348 km)
    d = great_circle_distance(latlon_to_unit(0, 0), latlon_to_unit(0, np.radians(1)))
    assert d == pytest.approx(EARTH_RADIUS_M * np.pi / 180)
    lhr = latlon_to_unit(*np.radians([51.4700, -0.4543]))
    cdg = latlon_to_unit(*np.radians([49.0097, 2.5479]))
    assert great_circle_distance(lhr, cdg) / 1e3 == pytest.approx(347.5, abs=1.0)
    assert separation_angle(5 * 1852.0) == pytest.approx(9260 / 6371008.8)


@settings(max_examples=200, deadline=None)
@given(unit, unit, st.floats(0, 1))
def test_slerp_is_unit_and_uniform(a, b, s):
    assume(angle(a, b) < np.pi - 1e-3)
    x = slerp(a, b, s)
    assert np.linalg.norm(x) == pytest.approx(1.0)
    assert angle(a, x) == pytest.approx(s * angle(a, b), abs=1e-9)
    assert angle(x, b) == pytest.approx((1 - s) * angle(a, b), abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(unit, unit, unit)
def test_arc_cone_closed_form_matches_dense_sampling(a, b, c):
    assume(angle(a, b) < np.pi - 1e-2)
    exact = float(arc_min_angle_to(a[None], b[None], c)[0])
    dense = float(angle(dense_arc(a, b), c).min())
    # exact up to rounding (~1e-8 rad for arcs and angles near 0)
    assert exact <= dense + 3e-8
    assert exact >= dense - angle(a, b) / 4000 - 3e-8


def test_arc_cone_catches_a_crossing_between_samples():
    # both ends 20 deg from the zone's axis, the arc passes straight over it
    c = np.array([0.0, 0.0, 1.0])
    a = latlon_to_unit(np.radians(70), 0.0)
    b = latlon_to_unit(np.radians(70), np.pi)
    assert angle(a, c) == pytest.approx(np.radians(20))
    assert float(arc_min_angle_to(a[None], b[None], c)[0]) == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=150, deadline=None)
@given(unit, st.tuples(comp, comp, comp), unit, st.tuples(comp, comp, comp))
def test_pair_bound_is_certified_and_tight(a0, da, b0, db):
    # two vehicles each moving up to ~0.3 rad in the interval
    a1 = normalize(a0 + 0.3 * np.array(da))
    b1 = normalize(b0 + 0.3 * np.array(db))
    lower, sampled = pair_arc_min_angles(a0[None], a1[None], b0[None], b1[None])
    s = np.linspace(0, 1, 20001)[:, None]
    dense = float(angle(slerp(a0, a1, s), slerp(b0, b1, s)).min())
    # certified up to rounding: arccos near 1 resolves ~sqrt(2 eps) = 2e-8 rad
    assert lower[0] <= dense + 3e-8
    assert sampled[0] >= dense - 3e-8
    # refined: within the dot tolerance (1e-8 on the cosine) plus the dense grid's error
    assert lower[0] >= dense - 1e-3 * max(1e-3, dense) - 2e-4


def test_pair_bound_catches_a_swap_between_samples():
    # two vehicles swap places through each other: far apart at the samples, coincident
    # half-way (the sampled angle is 60 deg, the true minimum 0)
    a0, a1 = latlon_to_unit(0, -np.radians(30)), latlon_to_unit(0, np.radians(30))
    lower, sampled = pair_arc_min_angles(a0[None], a1[None], a1[None], a0[None])
    assert sampled[0] == pytest.approx(0.0, abs=1e-6)  # refined samples hit the meeting
    assert lower[0] == pytest.approx(0.0, abs=1e-6)
    coarse, ends = pair_arc_min_angles(a0[None], a1[None], a1[None], a0[None],
                                       refine_below=-np.inf)
    assert ends[0] == pytest.approx(np.radians(60)) and coarse[0] <= 1e-12
