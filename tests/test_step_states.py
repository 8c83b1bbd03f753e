"""Planners that build their trajectory step by step report every sample as they go
(the ``on_step`` contract of trajopt.core.progress, used by ``--stream``), and what they report
is exactly what the final result holds."""

from __future__ import annotations

import numpy as np
import pytest

import trajopt

CASES = [
    ("formation_wedge_lf", "consensus", "x"),
    ("cross_path_2d_4", "relax", "x"),
    ("sphere_no_fly_zones", "relax", "x"),
    ("sphere_rendezvous_t2", "relax", "x"),
    ("att_4_5_1_rendezvous", "relax", "q"),
]


@pytest.mark.parametrize("name,method,key", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_reported_states_are_the_result_samples(name, method, key):
    got = []
    r = trajopt.solve(name, method, on_step=got.append)
    states = getattr(r, key)
    assert [s.k for s in got] == list(range(len(got)))  # each sample once, in order
    assert len(got) >= states.shape[0] - 1 >= 1  # (a final rigid rotation may be unreported)
    np.testing.assert_allclose([s.t for s in got], r.t[: len(got)])
    np.testing.assert_allclose(np.array([s.values[key] for s in got]), states[: len(got)])
    assert {s.method for s in got} == {method}
