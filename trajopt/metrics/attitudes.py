"""Judging attitude trajectories (the ``attitudes`` family).

Family fields of the summary (besides the common ones, see :mod:`trajopt.metrics`):

``min_cone_margin_deg``
    Over the whole run, the smallest angle between a camera and an active obstacle vector
    minus the angle it must keep, degrees (negative = violation; None when no keep-out
    constraint was ever active). Measured at every sample and at
    :data:`SUBSAMPLES` - 1 points inside every interval (attitudes interpolated on the
    shorter arc, obstacle vectors recomputed from the interpolated attitudes).
``consensus_error_deg``
    Largest rotation angle between any two offset-removed final attitudes
    ``q^i ⊖ q_off^i``, degrees (None for protocol ``independent``).
``max_rate``, ``max_torque``
    Largest |w_j| (rad/s) and |τ_j| (N m) of the run, when the result holds them.
``unit_norm_error``
    Largest | |q| − 1 | over the samples.

Common fields: ``goal_error_max`` is the largest final rotation angle to the target, rad;
``path_length_total`` the summed rotation angle of all spacecraft, rad; ``max_violation``
the deepest cone violation, rad. Clearances and radii are None in this family. A rate or
torque above its bound is a violation (status ``collided``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import quaternion as qt
from ..formulations.attitude_cones import cone_margins
from ..formulations.attitude_consensus import consensus_error
from ..result import Result
from . import Measures

#: Points per interval at which the cone margins are evaluated (1 = samples only).
SUBSAMPLES = 4
#: Relative slack on the rate and torque bounds (solver tolerance).
_BOUND_SLACK = 1e-6


def min_cone_margin(result: Result, subsamples: int = SUBSAMPLES) -> float | None:
    """Smallest cone margin of the run, rad (None when no cone was ever active)."""
    p = result.problem
    if not p.cones:
        return None
    t = np.asarray(result.t, float)
    if len(t) > 1:
        # linspace(t[k], t[k + 1], subsamples, endpoint=False) for every k, at once
        step = ((t[1:] - t[:-1]) / subsamples)[:, None]
        fine = np.concatenate([(np.arange(subsamples) * step + t[:-1, None]).ravel(), t[-1:]])
        frames = result(fine)
    else:
        frames = np.asarray(result.q)
    best = float(cone_margins(p, frames).min())  # all frames at once, (F, cones)
    return None if not np.isfinite(best) else best


def measure(result: Result) -> Measures:
    """Family fields and tolerances for ``result`` (see the module docstring)."""
    p = result.problem
    q = np.asarray(result.q)
    targets = result.targets if result.targets is not None else p.targets()
    final = q[-1]
    goal_err = max(float(qt.angle_between(final[i], targets[i])) for i in range(p.n))
    path = float(np.sum(qt.angle_between(q[:-1], q[1:]))) if len(q) > 1 else 0.0
    margin = min_cone_margin(result)
    cons = None
    if p.protocol != "independent":
        pf = np.array([qt.difference(final[i], p.offsets[i]) for i in range(p.n)])
        cons = float(np.degrees(consensus_error(pf)))
    checks = []
    fields: dict[str, Any] = {
        "goal_error_max": goal_err,
        "path_length_total": path,
        "max_violation": max(0.0, -margin) if margin is not None else 0.0,
        "min_cone_margin_deg": float(np.degrees(margin)) if margin is not None else None,
        "consensus_error_deg": cons,
        "unit_norm_error": float(np.abs(np.linalg.norm(q, axis=-1) - 1).max()),
        "max_rate": None,
        "max_torque": None,
    }
    w, tau = result.arrays.get("w"), result.arrays.get("tau")
    for name, arr, limits, unit in (("rate", w, p.rate_limits, "rad/s"),
                                    ("torque", tau, p.torque_limits, "N m")):
        if arr is None:
            continue
        peak = np.abs(np.asarray(arr)).max(axis=(0, 2))  # per spacecraft
        fields[f"max_{name}"] = float(peak.max())
        over = peak - limits * (1 + _BOUND_SLACK) - 1e-9
        if (over > 0).any():
            i = int(np.argmax(over))
            checks.append(f"{name} bound of '{p.spacecraft[i].name}' exceeded "
                          f"({peak[i]:.4g} > {limits[i]:.4g} {unit})")
    return Measures(fields=fields, goal_tolerance=p.goal_tolerance, violation_tolerance=1e-6,
                    extra_status_checks=checks)
