"""The Family contract (trajopt.families): every bundled family keeps it, and a family
defined here, outside the package, flows through load -> solve -> metrics -> record ->
CLI by registering itself, with no edit anywhere else."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import trajopt
from trajopt import families, metrics, planners, record
from trajopt.cli import main
from trajopt.core.errors import ProblemError, SolverError, TrajoptError
from trajopt.metrics import Measures
from trajopt.models.problem import Problem, frozen_array
from trajopt.models.result import Outcome, Result
from trajopt.models.state import POSITIONS, QUATERNIONS, UNIT_VECTORS, StateKind
from trajopt.record.read import read_recording

BUNDLED = ("attitudes", "positions", "sphere", "tracking")


@pytest.fixture(scope="module")
def bundled_by_family() -> dict[str, list[Problem]]:
    out: dict[str, list[Problem]] = {}
    for name in trajopt.bundled_problems():
        p = trajopt.load(name)
        out.setdefault(p.family, []).append(p)
    return out


# -- every bundled family keeps the contract -----------------------------------------------

def test_the_registry_finds_every_bundled_family_in_its_package():
    assert set(BUNDLED) <= set(families.names())
    for name in BUNDLED:
        fam = families.get(name)
        assert isinstance(fam, families.Family) and fam.name == name
        assert fam is importlib.import_module(f"trajopt.families.{name}").FAMILY
        assert issubclass(fam.problem_type, Problem)
        assert fam.state is fam.problem_type.state
        assert fam.max_agents >= 1
        # the judge and the recorder of the family are found by the same name
        assert callable(metrics.measure_for(name))
        assert record.recorder_for(name) is not None
    assert families.find("no_such_family") is None
    with pytest.raises(KeyError, match="no_such_family"):
        families.get("no_such_family")


def test_state_kinds_of_the_bundled_families():
    assert families.get("positions").state is POSITIONS
    assert families.get("tracking").state is POSITIONS
    assert families.get("sphere").state is UNIT_VECTORS
    assert families.get("attitudes").state is QUATERNIONS
    assert (POSITIONS.key, UNIT_VECTORS.key, QUATERNIONS.key) == ("x", "x", "q")


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_problem_has_an_initial_state_of_its_kind(name, bundled_by_family):
    fam = families.get(name)
    assert bundled_by_family[name], f"no bundled {name} problem"
    for p in bundled_by_family[name]:
        assert families.of(p) is fam and isinstance(p, fam.problem_type)
        s = fam.initial_state(p)
        n = p.n
        width = fam.state.width or p.dim
        assert s.key == fam.state.key
        assert s.states.shape == (n, width), p.name
        fam.state.check(s.states)  # unit vectors / quaternions have unit norm
        for radii in (s.radii, s.safety_radii):
            assert radii is None or np.shape(radii) == (n,)
        if s.radii is not None:
            assert (np.asarray(s.safety_radii) >= np.asarray(s.radii)).all()
        assert fam.state_floats(p) >= width
        # a failed solve's result starts there and is judged like any other
        r = Result(problem=p, method="none", outcome=Outcome.ERROR, t=np.zeros(1),
                   radii=s.radii, safety_radii=s.safety_radii, **{s.key: s.states[None]})
        assert r.state_kind is fam.state
        np.testing.assert_array_equal(r(0.0), s.states)


def _random_states(kind: StateKind, raw: np.ndarray) -> np.ndarray:
    """States of ``kind`` from raw numbers (K, n, 4)."""
    if kind is POSITIONS:
        return raw[..., :3] * 10.0
    v = raw if kind is QUATERNIONS else raw[..., :3]
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / norm if (norm >= 1e-3).all() else None  # None: too short to normalise


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(BUNDLED),
       raw=arrays(float, (5, 3, 4), elements=st.floats(-1, 1, allow_nan=False)),
       dt=st.floats(0.01, 10.0), frac=st.floats(0.0, 1.0))
def test_interpolation_keeps_samples_and_stays_on_the_manifold(name, raw, dt, frac):
    kind = families.get(name).state
    x = _random_states(kind, raw)
    if x is None:
        return
    t = np.arange(x.shape[0]) * dt
    cls = families.get(name).problem_type
    problem = cls.__new__(cls)  # no fields needed: Result reads the class's state kind
    r = Result(problem=problem, method="m", outcome=Outcome.CONVERGED, t=t, **{kind.key: x})
    assert r.state_kind is kind
    at = r(t)
    if kind is QUATERNIONS:  # the last sample ends a segment whose end was sign-aligned:
        at = at * np.sign(np.sum(at * x, axis=-1, keepdims=True))  # q or -q, one attitude
    np.testing.assert_allclose(at, x, atol=1e-12)  # the samples themselves
    tq = t[:-1] + frac * dt  # between consecutive samples
    y = r(tq)
    assert y.shape == x[:-1].shape
    if kind is POSITIONS:
        np.testing.assert_allclose(y, (1 - frac) * x[:-1] + frac * x[1:], atol=1e-9)
        return
    np.testing.assert_allclose(np.linalg.norm(y, axis=-1), 1.0, atol=1e-12)
    a, b = x[:-1], x[1:]
    if kind is QUATERNIONS:  # q and -q are one attitude: the shorter arc
        b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    far = _angle(a, b) > 3.0  # (anti)podal pairs: the arc is ill-defined
    # on the great-circle arc from a to b: the two angles add up to the whole
    gap = _angle(a, y) + _angle(y, b) - _angle(a, b)
    assert np.all(np.abs(gap[~far]) < 1e-6)


def test_the_memory_estimate_and_team_limit_come_from_the_family(bundled_by_family):
    p = bundled_by_family["attitudes"][0]
    assert families.of(p).state_floats(p) == 10  # q, w, torques
    p = bundled_by_family["positions"][0]
    assert families.of(p).state_floats(p) == p.dim
    assert [families.get(n).max_agents for n in BUNDLED] == [100, 2000, 1000, 500]


# -- a family from outside the package ------------------------------------------------------

TOY = "toy_points"


@dataclass(frozen=True, kw_only=True, eq=False)
class ToyProblem(Problem):
    """Points on the unit sphere, each flying the great circle to its goal."""

    state: ClassVar[StateKind] = UNIT_VECTORS

    starts: np.ndarray
    goals: np.ndarray
    steps: int = 8

    @property
    def n(self) -> int:
        return len(self.starts)


class ToyFamily(families.Family):
    name = TOY
    problem_type = ToyProblem
    max_agents = 3

    def parse(self, reader: Any, common: dict[str, Any]) -> ToyProblem:
        pts = reader.tables("points", required=True, min_count=1)
        starts, goals = [], []
        for t in pts:
            starts.append(t.unit_vector("start"))
            goals.append(t.unit_vector("goal"))
            t.finish()
        return ToyProblem(**common, starts=frozen_array(starts), goals=frozen_array(goals),
                          steps=reader.int("steps", 8, min=1))

    def initial_state(self, problem: ToyProblem) -> families.InitialState:
        return families.InitialState(np.asarray(problem.starts), "x", None, None)


def _toy_run(p: ToyProblem, options: dict[str, Any], progress: Any) -> Result:
    s = np.linspace(0.0, 1.0, p.steps + 1)[:, None, None]
    x = (1 - s) * p.starts + s * p.goals
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    for k in range(len(x)):
        progress.report(k, float(k), x=x[k])
    return Result(problem=p, method="straight", outcome=Outcome.CONVERGED,
                  t=np.arange(len(x), dtype=float), x=x, targets=np.asarray(p.goals),
                  stats={"steps": p.steps})


def _toy_broken(p: ToyProblem, options: dict[str, Any], progress: Any) -> Result:
    raise SolverError("the toy solver gave up")


def _toy_measure(result: Result) -> Measures:
    err = _angle(result.x[-1], np.asarray(result.problem.goals))
    return Measures(fields={"goal_error_max": float(err.max())}, goal_tolerance=1e-9)


def _toy_log(rec: Any, result: Result, root: str) -> None:
    import rerun as rr

    from trajopt.record.scene import entity, set_time

    for k, tk in enumerate(result.t):
        set_time(rec, float(tk))
        rec.log(entity(root, "toy", "points"), rr.Points3D(result.x[k]))


@pytest.fixture
def toy(tmp_path):
    """The toy family, its methods, judge and recorder, registered for one test."""
    families.register(ToyFamily())
    planners.register(planners.Method(TOY, "straight", _toy_run, priority=10))
    planners.register(planners.Method(TOY, "broken", _toy_broken, priority=20))
    metrics.register(TOY, _toy_measure)
    record.register(TOY, _toy_log)
    path = tmp_path / "toy.toml"
    path.write_text(f'family = "{TOY}"\nname = "toy"\nsteps = 4\n'
                    "[[points]]\nstart = [1, 0, 0]\ngoal = [0, 1, 0]\n"
                    "[[points]]\nstart = [0, 0, 1]\ngoal = [0, -1, 0]\n")
    try:
        yield path
    finally:
        families.unregister(TOY)
        for m in ("straight", "broken"):
            planners.unregister(TOY, m)
        metrics.unregister(TOY)
        record.unregister(TOY)


def test_a_registered_family_flows_through_load_solve_metrics_and_record(toy, tmp_path):
    assert TOY in families.names()
    p = trajopt.load(toy)
    assert isinstance(p, ToyProblem) and p.family == TOY and families.of(p).name == TOY
    assert trajopt.methods(TOY) == ["straight", "broken"]
    rec = record.new_recording()
    rec.save(tmp_path / "live.rrd")
    r = trajopt.solve(p, on_step=record.live_hook(p, rec=rec))  # the default: straight
    rec.flush()
    rec.disconnect()
    assert r.summary["status"] == "reached" and r.summary["family"] == TOY
    assert r.summary["goal_error_max"] < 1e-12 and r.summary["n_agents"] == 2
    # Result samples the toy's kind: between samples a point stays on the unit sphere
    # (a straight chord would cut inside it)
    mid = r(np.arange(4) + 0.5)
    np.testing.assert_allclose(np.linalg.norm(mid, axis=-1), 1.0, atol=1e-12)
    # a failed solve holds the family's initial state
    bad = trajopt.solve(p, "broken")
    assert bad.summary["status"] == "error" and "gave up" in bad.summary["message"]
    np.testing.assert_array_equal(bad.x, np.asarray(p.starts)[None])
    # the recording has what the toy's recorder logged; the live stream its states
    record.record_results([r, bad], path=str(tmp_path / "toy.rrd"))
    data = read_recording(tmp_path / "toy.rrd")
    t, pts = data["/straight/toy/points"].values("Points3D:positions")
    np.testing.assert_allclose(t, r.t)
    np.testing.assert_allclose(np.array(pts)[-1], r.x[-1], atol=1e-6)
    assert "/broken/summary" in data
    live = read_recording(tmp_path / "live.rrd")
    t, _ = live["/straight/vehicles/1"].values("Points3D:positions")
    np.testing.assert_allclose(t, r.t)


def test_a_registered_family_in_the_cli(toy, capsys):
    assert main(["check", str(toy)]) == 0
    assert f"({TOY}, 2 agents; methods: straight, broken" in capsys.readouterr().out
    assert main(["solve", str(toy), "--json"]) == 0
    assert '"status": "reached"' in capsys.readouterr().out


def test_a_registered_family_keeps_its_team_limit_and_needs_a_judge(toy, tmp_path):
    big = tmp_path / "big.toml"
    big.write_text(f'family = "{TOY}"\n' + "[[points]]\nstart = [1, 0, 0]\ngoal = [0, 1, 0]\n"
                   * 4)
    with pytest.raises(ProblemError, match=rf"family '{TOY}' \(at most 3\)"):
        trajopt.load(big)
    metrics.unregister(TOY)
    with pytest.raises(TrajoptError, match=r"has no judge.*trajopt.metrics.register"):
        metrics.measure_for(TOY)


def test_an_unregistered_family_is_a_problem_error_naming_the_known_ones(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text(f'family = "{TOY}"\n')
    with pytest.raises(ProblemError, match="not a known family") as e:
        trajopt.load(f)
    assert "positions" in (e.value.fix or "") and TOY not in (e.value.fix or "")
    assert record.recorder_for(TOY) is None


def test_a_family_must_be_a_family():
    with pytest.raises(TypeError):
        families.register(object())  # type: ignore[arg-type]
