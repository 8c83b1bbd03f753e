"""``formulations.positions_nlp.unreachable`` (the NLP's and scp's target check) finds its
candidate pairs with a k-d tree (issue 28: the n^2 / 2 loop took 15 s at 2000 vehicles,
before scp's first time-limit check); it must say exactly what the pairwise loop says."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt.formulations.positions_nlp import unreachable
from trajopt.models.problem import SphereObstacle


def _pairwise(targets: np.ndarray, radii: np.ndarray, obstacles: tuple) -> list[str]:
    """The definition: every pair (i < j) in order, then agent i's obstacles."""
    from trajopt.models.geometry import point_obstacle_distance

    out = []
    n = len(targets)
    for i in range(n):
        for j in range(i + 1, n):
            dist = float(np.linalg.norm(targets[i] - targets[j]))
            if dist < radii[i] + radii[j]:
                out.append(f"targets of agents {i} and {j} are {dist:.4g} m apart, less than "
                           f"their radii sum {radii[i] + radii[j]:.4g} m")
        for ob in obstacles:
            if point_obstacle_distance(targets[i], ob) < radii[i]:
                out.append(f"target of agent {i} lies inside obstacle '{ob.name}'")
    return out


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), dim=st.sampled_from([2, 3]),
       spread=st.floats(0.05, 3.0), obstacle=st.booleans())
def test_unreachable_says_what_the_pairwise_loop_says(seed: int, n: int, dim: int,
                                                      spread: float, obstacle: bool) -> None:
    rng = np.random.default_rng(seed)
    targets = rng.uniform(0.0, spread, (n, dim))
    if n > 2:
        targets[2] = targets[1]  # coincident targets: distance 0
    radii = rng.uniform(0.0, 0.2, n)
    obs = (SphereObstacle(name="ball", center=np.full(dim, spread / 2), radius=0.1),) \
        if obstacle else ()
    assert unreachable(targets, radii, obs) == _pairwise(targets, radii, obs)
