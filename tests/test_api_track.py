"""trajopt.api.track and check_track (issue 29, deliverable 5): the whole ``trajopt track``
flow as one public entry: the flight is the ``pid`` solve of the problem's tracking form
(or an attitude plan flown as free bodies), every argument is checked before any work,
and an argument's error names it the way its caller spells it."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt import api
from trajopt.core.errors import ProblemError
from trajopt.tracking.mujoco_sim import available

#: Summary fields that measure wall-clock time, the only ones two equal runs may differ in.
WALL_FIELDS = ("solve_wall_s", "plan_wall_s", "sim_wall_s", "sim_real_time_factor")


def _judged(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in WALL_FIELDS}


def test_track_is_the_pid_solve_of_the_tracking_problem():
    """A positions file: its plan flown with the defaults, the same flight (seeded) as the
    ``pid`` method's solve of its tracking form."""
    r = api.track("head_on_2")
    flight = api.check_track("head_on_2")
    assert not flight.bodies and flight.problem.family == "tracking"
    ref = api.solve(flight.problem, "pid")
    assert r.method == "pid" and r.summary["status"] == "reached"
    np.testing.assert_array_equal(r.x, ref.x)
    assert _judged(r.summary) == _judged(ref.summary)
    assert r.parts["plan"].method == flight.problem.plan_methods[0]


def test_a_checked_flight_is_trusted_and_flown_as_checked():
    flight = api.check_track("track_a61_waypoints", seed=3)
    assert flight.options["seed"] == 3
    a, b = api.track(flight), api.track("track_a61_waypoints", seed=3)
    np.testing.assert_array_equal(a.x, b.x)
    with pytest.raises(ValueError, match="as it was checked"):
        api.track(flight, seed=4)


@pytest.mark.parametrize("problem, kwargs, field, words", [
    ("head_on_2", {"method": "relax"}, "method", "picks the attitude planner"),
    ("head_on_2", {"seed": -5}, "seed", "is -5"),
    ("head_on_2", {"sim": "warp"}, "sim", "is not an engine"),
    ("att_4_5_1_rendezvous", {}, "sim", "flown only on free rigid bodies"),
    ("att_4_5_1_rendezvous", {"sim": "mujoco", "seed": 1}, "seed", "quadrotor flights only"),
    ("att_4_5_1_rendezvous", {"sim": "mujoco", "airframe": "crazyflie21"}, "airframe",
     "quadrotor flights only"),
    ("sphere_formation_4", {}, "family", "flies tracking or positions problems"),
])
def test_a_bad_argument_is_an_error_on_it_before_any_work(monkeypatch, problem, kwargs,
                                                         field, words):
    def no_work(*a, **k):
        raise AssertionError("the work started on a bad argument")

    monkeypatch.setattr("trajopt.planners.run", no_work)  # every solve runs through it
    with pytest.raises(ProblemError) as e:
        api.track(problem, **kwargs)
    assert e.value.field == field and words in e.value.message
    assert e.value.file is not None


def test_errors_spell_the_arguments_as_the_caller_does():
    """The default spelling is a Python call's; the CLI passes its flags."""
    with pytest.raises(ProblemError) as e:
        api.check_track("att_4_5_1_rendezvous")
    assert e.value.fix.startswith("add sim='mujoco'")

    def flag(name, value=None):
        return f"--{name}" if value is None else f"--{name} {value}"

    with pytest.raises(ProblemError) as e:
        api.check_track("att_4_5_1_rendezvous", spell=flag)
    assert e.value.field == "--sim" and e.value.fix.startswith("add --sim mujoco")
    with pytest.raises(ProblemError) as e:
        api.check_track("head_on_2", seed=-5, spell=flag)
    assert e.value.field == "--seed" and e.value.file == "head_on_2"


@pytest.mark.skipif(not available(), reason="MuJoCo is not installed (the [sim] extra)")
def test_an_attitude_plan_is_flown_as_free_bodies():
    """An attitudes file: its plan (the family's default method) solved and judged, its
    torques flown in MuJoCo, the flight judged; the plan is kept as ``parts["plan"]``."""
    from trajopt.tracking.mujoco_bodies import fly_plan

    r = api.track("att_4_5_1_rendezvous", sim="mujoco")
    plan = r.parts["plan"]
    assert r.method == f"{plan.method}-mujoco" and plan.method == api.methods("attitudes")[0]
    assert plan.summary["status"] == "reached"  # the plan was judged
    ref = fly_plan(api.solve("att_4_5_1_rendezvous"))
    np.testing.assert_array_equal(r.q, ref.q)
    np.testing.assert_array_equal(plan.q, ref.parts["plan"].q)
    assert "status" in r.summary and r.summary["family"] == "attitudes"
