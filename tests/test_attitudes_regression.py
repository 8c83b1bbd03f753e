"""The attitudes ``relax`` method's answers, pinned: trajectories equal a stored reference.

``tests/attitudes_relax_reference.npz`` holds short runs of the relax method recorded with
the code *before* the speed work of issue #5 (commit d1b59ec): plumes with the braking /
margin fall-backs (4.5.4, SOC and LMI cone forms), the consensus SDP with plume cones
(4.5.5), attitude separations (4.5.2) and the norm-constraint SDP mode (4.5.1). Any change
that alters what the method computes (beyond round-off) fails here. Regenerate only for an
intended change of the answers: ``python tests/test_attitudes_regression.py --write``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt.io.loader import load

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(__file__).with_name("attitudes_relax_reference.npz")

#: (problem, steps, relax options); short runs that still exercise every branch.
CASES = {
    "plumes_soc": ("att_4_5_4_dynamic_avoidance", 100, {}),
    "plumes_lmi": ("att_4_5_4_dynamic_avoidance", 100, {"cone_form": "lmi"}),
    "consensus_plumes": ("att_4_5_5_consensus_plumes", 40, {}),
    "separation": ("att_4_5_2_avoid_same_frame", 60, {}),
    "norm_constraint": ("att_4_5_1_rendezvous", 30, {"mode": "norm_constraint"}),
}
#: Absolute tolerance per case. The LMI case goes through the PSD cone of an iterative
#: conic solver, whose answers are not bit-identical across CPUs: on an AMD EPYC they
#: differ from the reference (recorded on an Intel Xeon) by up to 2e-7 in q and 1.9e-6 in
#: the torques after 100 steps, with the same packages (the lock file). A changed method
#: moves them by orders of magnitude more; every other case stays within 1e-9.
ATOL = {"plumes_lmi": 1e-5}
ARRAYS = ("q", "w", "tau", "guidance")
COUNTS = ("steps", "qcac_solves", "sdp_solves", "max_active_cones")
SUMMARY = ("min_cone_margin_deg", "path_length_total", "goal_error_max", "max_rate",
           "max_torque")


def run_case(name: str) -> dict[str, np.ndarray]:
    """The arrays, counts and summary values of case ``name`` (keys ``<name>/<field>``)."""
    problem, steps, options = CASES[name]
    p = dataclasses.replace(load(ROOT / "problems" / f"{problem}.toml"), max_steps=steps)
    r = trajopt.solve(p, "relax", **options)
    out = {f"{name}/{k}": np.asarray(r.q if k == "q" else r.arrays[k]) for k in ARRAYS}
    out[f"{name}/counts"] = np.array([r.stats[k] for k in COUNTS])
    out[f"{name}/summary"] = np.array([np.nan if r.summary[k] is None else r.summary[k]
                                       for k in SUMMARY], float)
    out[f"{name}/outcome"] = np.array(str(r.outcome))
    return out


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as f:
        return dict(f)


@pytest.mark.parametrize("name", sorted(CASES))
def test_relax_run_equals_the_recorded_reference(name, reference):
    got = run_case(name)
    assert str(got[f"{name}/outcome"]) == str(reference[f"{name}/outcome"])
    np.testing.assert_array_equal(got[f"{name}/counts"], reference[f"{name}/counts"],
                                  err_msg=f"{COUNTS}")
    for k in ARRAYS:
        ref = reference[f"{name}/{k}"]
        assert got[f"{name}/{k}"].shape == ref.shape, k
        np.testing.assert_allclose(got[f"{name}/{k}"], ref, rtol=0,
                                   atol=ATOL.get(name, 1e-9), err_msg=k)
    np.testing.assert_allclose(got[f"{name}/summary"], reference[f"{name}/summary"],
                               rtol=0, atol=ATOL.get(name, 1e-9), equal_nan=True,
                               err_msg=f"{SUMMARY}")


def test_the_reference_moves_so_the_comparison_can_fail(reference):
    # the pinned runs really turn (a stored trajectory at rest would prove nothing)
    for name in CASES:
        q = reference[f"{name}/q"]
        assert np.abs(q[-1] - q[0]).max() > 0.05, name
        assert q.shape[0] > 20


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_attitudes_regression.py --write  (only for an "
                 "intended change of the relax method's answers)")
    data: dict[str, np.ndarray] = {}
    for case in CASES:
        data.update(run_case(case))
    np.savez_compressed(REFERENCE, **data)
    print(f"wrote {REFERENCE} ({len(data)} arrays)")
