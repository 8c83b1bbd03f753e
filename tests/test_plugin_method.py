"""The method contract (docs/architecture.md, "How to add a method"): a method registered
as a declared ``planners.Method`` -- and nothing else edited -- is solved, judged, compared,
option-checked and composed like the built-in ones.

The toy method flies every vehicle straight at its goal at the step bound, with no
avoidance: on the head-on swap it collides, and the independent judge must say so
whatever the planner reported."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

import trajopt
from trajopt import planners
from trajopt.cli import main
from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.families.positions import PositionsProblem, consensus_targets
from trajopt.models.result import Outcome, Result


def _straight(p: PositionsProblem, options: dict[str, Any], progress: Progress) -> Result:
    t0 = time.perf_counter()
    target = consensus_targets(p)
    step = options["fraction"] * p.step_limits[:, None]
    xs = [p.starts.astype(float)]
    progress.start(p.max_steps, "toy")
    for _ in range(p.max_steps):
        d = target - xs[-1]
        n = np.linalg.norm(d, axis=1, keepdims=True)
        if n.max() <= p.goal_tolerance / 2:
            break
        xs.append(xs[-1] + d * np.minimum(1.0, step / np.maximum(n, 1e-12)))
        progress.update()
    x = np.array(xs)
    return Result(problem=p, method="toy", outcome=Outcome.CONVERGED,
                  t=np.arange(len(x)) * p.dt, x=x, targets=target, radii=p.radii,
                  safety_radii=p.safety_radii, solve_wall_s=time.perf_counter() - t0,
                  stats={"steps": len(x) - 1})


def _validate(p: PositionsProblem, options: dict[str, Any]) -> None:
    planners.check_range("toy", options, "fraction", lo=0.0, hi=1.0, lo_open=True)


@pytest.fixture
def toy(monkeypatch: pytest.MonkeyPatch) -> planners.Method:
    """The toy method, declared and registered for one test (then forgotten)."""
    method = planners.Method("positions", "toy", _straight, defaults={"fraction": 1.0},
                             validate=_validate, priority=900, avoids=False,
                             description="straight at the goal (test)")
    monkeypatch.setitem(planners.METHODS, ("positions", "toy"), method)
    return planners.get("positions", "toy")


def test_a_registered_method_is_solved_and_judged_independently(toy: planners.Method) -> None:
    r = trajopt.solve("head_on_2", "toy")
    assert r.outcome == Outcome.CONVERGED  # what the planner says ...
    assert r.summary["status"] == "collided"  # ... and what the judge sees: they met head-on
    assert r.summary["collisions"] > 0


def test_a_registered_method_joins_compare_and_its_options_are_checked(toy: planners.Method
                                                                        ) -> None:
    names = [r.method for r in trajopt.compare("head_on_2", ["consensus", "toy"])]
    assert names == ["consensus", "toy"]
    assert "toy" in trajopt.methods("positions")
    with pytest.raises(ProblemError) as e:
        trajopt.solve("head_on_2", "toy", fraction=2.0)
    assert e.value.field == "method.toy.fraction"
    with pytest.raises(ProblemError) as e:
        trajopt.solve("head_on_2", "toy", speed=2.0)
    assert e.value.field == "method.toy.speed"


def test_a_registered_method_is_composed_through_planners_run(toy: planners.Method) -> None:
    p = trajopt.load("head_on_2")
    r = planners.run(p, "toy", options={"fraction": 0.5})
    assert r.summary == {}  # unjudged: composing planners never read a verdict
    slow = r.stats["steps"]
    assert slow > planners.run(p, "toy").stats["steps"]  # half the step, more steps


def test_the_cli_lists_and_runs_a_registered_method(toy: planners.Method, tmp_path,
                                                     capsys) -> None:
    assert main(["check", "head_on_2"]) == 0
    assert "toy" in capsys.readouterr().out
    out = tmp_path / "out"
    code = main(["solve", "head_on_2", "--method", "toy", "--set", "toy.fraction=0.5",
                 "--out", str(out)])
    assert code != 2 and (out / "summary.json").exists()
