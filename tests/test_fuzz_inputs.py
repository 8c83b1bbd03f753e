"""Issues 11 and 28.6: malformed and adversarial problem files never escape.

Seeded mutations of the bundled problems (tests/fuzz_problems.py: wrong types, NaN/inf,
huge and tiny numbers, integers too large for a float, numbers written with units that
overflow once converted, dropped, added, duplicated and retyped keys, wrong tables, huge
arrays, arrays, inline tables, dotted keys and headers nested thousands deep, non-UTF-8
bytes, big files and teams, out-of-range method options) go through ``trajopt check``
in-process (several hundred), and through ``check``, ``solve`` and ``compare`` each in a
child under an address-space cap and a timeout (``fuzz_problems.CappedRunner``). Every
run must end in exit 0, 1 or 2 with no traceback: no internal error, no hang, no run out
of memory under the cap, no file lost, and no result judged ``reached`` whose trajectory
holds NaN or inf.

Seeds: under CI (``CI`` set) the same files every run (seed 0); elsewhere a fresh random
seed, printed, so a failure is replayed with ``TRAJOPT_FUZZ_SEED=<seed>`` (which also
fixes it anywhere); a failure's label, e.g. ``seed 7 #17: head_on_2: leaf ...``, is
rewritten to disk with ``python tests/fuzz_problems.py 17 7``. The larger run is behind
the ``slow`` marker (TRAJOPT_SLOW=1); benchmarks/fuzz.py runs thousands and writes the counts to
docs/BENCHMARKS.md.
"""

from __future__ import annotations

import contextlib
import io
import sys
import time
from pathlib import Path

import pytest

from trajopt.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fuzz_problems import (  # noqa: E402
    CappedRunner,
    _family_of,
    _method_options,
    drive,
    fuzz_seed,
    mutants,
)

SEED, SEED_FROM = fuzz_seed(default=0)
print(f"fuzz seed {SEED} ({SEED_FROM}); replay with TRAJOPT_FUZZ_SEED={SEED}")
#: files through ``check`` in-process per run (issue 11 asks for at least 500)
N_CHECK = 520
#: capped runs (check, then solve / compare of what check accepts) in the default test
N_CAPPED = 20
#: capped runs in the slow test
N_CAPPED_SLOW = 300
#: solves of small problems' option mutants (mostly accepted by check) per default run
N_SOLVE = 5
#: time limit of each method of the compare, s
COMPARE_LIMIT_S = 1.0
#: small problems whose mutants ``solve`` runs (each solves in a few seconds)
SMALL = ("head_on_2", "cross_path_2d_2", "cross_path_3d_3", "sphere_formation_4",
         "sphere_rendezvous_t2", "att_4_5_1_rendezvous", "att_4_5_2_avoid_same_frame",
         "track_a61_waypoints", "rendezvous_10", "formation_wedge_lf")


def run_check(path: Path) -> tuple[int, str, float]:
    """``trajopt check path`` in-process: (exit code, stderr, CPU seconds: wall time on a
    loaded machine says little)."""
    err, out = io.StringIO(), io.StringIO()
    t = time.process_time()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(["check", str(path)])
    return rc, err.getvalue(), time.process_time() - t


def escape(rc: int, err: str, path: Path) -> str | None:
    """Why an outcome is an escape (None when it is a proper end)."""
    if rc not in (0, 1, 2):
        return f"exit {rc}"
    if "Traceback" in err or "internal error" in err:
        return "traceback"
    if rc == 2 and str(path) not in err:
        return "an input error that does not name the file"
    return None


def _failures(runs: list) -> str:
    bad = [r for r in runs if r.verdict != "ok"]
    return (f"{len(bad)} of {len(runs)} runs failed (seed {SEED}, {SEED_FROM}; replay with "
            f"TRAJOPT_FUZZ_SEED={SEED}):\n" + "\n".join(
                f"{r.command} {r.verdict}: {r.label}: {r.detail[:300]}" for r in bad[:20]))


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    with CappedRunner(tmp_path_factory.mktemp("fuzz-runs")) as r:
        yield r


def test_fuzz_check_never_escapes(tmp_path):
    escapes, codes, slowest = [], {0: 0, 1: 0, 2: 0}, (0.0, "")
    path = tmp_path / "fuzz.toml"
    for label, raw in mutants(N_CHECK, SEED, big=False):
        path.write_bytes(raw)
        rc, err, dt = run_check(path)
        why = escape(rc, err, path)
        if why:
            escapes.append(f"{label}: {why}: {err.strip()[-300:]}")
        codes[rc] = codes.get(rc, 0) + 1
        slowest = max(slowest, (dt, label))
    assert not escapes, (f"{len(escapes)} of {N_CHECK} escaped (replay with "
                         f"TRAJOPT_FUZZ_SEED={SEED}):\n" + "\n".join(escapes[:20]))
    # the mutants reach every outcome of check: most are refused, some still pass
    assert codes[2] > N_CHECK // 2 and codes[0] > 0, codes
    assert slowest[0] < 20.0, f"check took {slowest[0]:.1f} CPU s on {slowest[1]}"


def test_fuzz_big_and_deep_inputs_under_a_memory_cap(runner):
    """The kinds that once grew without bound (dotted keys 100 000 deep: tomllib past
    23 GB), big files and big teams, each ``check``-ed under the cap."""
    runs = []
    for label, raw in mutants(3000, SEED + 1):
        if not (len(raw) > 2 * 10**6 or "big_team" in label or "nesting" in label
                or "huge_array" in label):
            continue
        runs.append(runner.fuzz("check", label, raw))
        if len(runs) == 8:
            break
    assert len(runs) >= 4
    assert all(r.verdict == "ok" for r in runs), _failures(runs)


def test_fuzz_check_solve_compare_under_caps(runner):
    """Capped runs of the grammar-aware mutants (check, and solve / compare of what check
    accepts), and solves of mutated options of small problems (what reaches a planner)."""
    runs = drive(runner, N_CAPPED, SEED + 2, out_existing_share=0.0, big=False)
    solved = 0
    for label, raw in mutants(400, SEED + 3, options_only=True):
        if label.split(": ")[1] not in SMALL:
            continue
        check = runner.fuzz("check", label, raw)
        runs.append(check)
        if check.rc != 0:
            continue
        runs.append(runner.fuzz("solve", label, raw))
        solved += 1
        if solved == N_SOLVE:
            break
    methods = sorted(_method_options()[_family_of(raw)])
    if len(methods) >= 2:  # a compare of two methods, cheaply, on the last accepted mutant
        runs.append(runner.fuzz("compare", label, raw, time_limit_s=COMPARE_LIMIT_S,
                                methods=",".join(methods[:2])))
    assert solved == N_SOLVE, f"only {solved} mutants of small problems passed check"
    assert all(r.verdict == "ok" for r in runs), _failures(runs)


@pytest.mark.slow
def test_fuzz_many_capped_runs(runner):
    runs = drive(runner, N_CAPPED_SLOW, SEED + 4, out_existing_share=0.0)
    assert all(r.verdict == "ok" for r in runs), _failures(runs)


#: The time limit of the over-memory run below, seconds (it dies at the cap in about one).
LONG_LIMIT_S = 60.0


def test_the_runner_sees_each_kind_of_failure(tmp_path):
    """The capped runner and its judge catch what the fuzz tests fail on: a run past its
    timeout is a hang, a run that allocates past the cap is over the limit, a user's file
    gone is a lost file, a ``reached`` result with inf in its trajectory is non-finite."""
    import json

    import numpy as np
    from fuzz_problems import KEEP, Run, judge_run, non_finite_reached

    raw = (Path(__file__).resolve().parent.parent / "problems" / "head_on_2.toml").read_bytes()
    with CappedRunner(tmp_path / "small", memory_bytes=300_000_000) as small:
        small.env["TRAJOPT_MAX_MEMORY_GB"] = "1000"  # let the estimate through: the cap acts
        # a limit the run never comes near: the memory cap must act, not the time limit
        # (at 3 s a loaded machine can stop the plan before the flight allocates)
        run = small.fuzz("solve", "long flight", long_flight(), time_limit_s=LONG_LIMIT_S)
        assert run.verdict == "over_limit", (run.rc, run.stderr[-300:])
        job = small.job()
        (job / "p.toml").write_bytes(raw)
        # a run that cannot finish within its timeout: the soccer NLP takes seconds (head-on
        # at 0.05 s was a race a pre-imported fork server could win: CI saw rc 0)
        rc, _, _, wall = small.run(["solve", "soccer_play_off", "--method", "nlp", "--out",
                                    str(job / "o")], job, timeout_s=0.5)
        assert rc is None  # killed at its timeout
    run = Run("solve", "x", None, "", "", 0.05, 3.0)
    judge_run(run, job / "p.toml", raw, job, job / "o", False)
    assert run.verdict == "hang"
    run = Run("solve", "x", 3, "", "internal error: KeyError", 1.0, 3.0)
    judge_run(run, job / "p.toml", raw, job, job / "o", False)
    assert run.verdict == "internal"
    out = tmp_path / "out"
    out.mkdir()
    run = Run("solve", "x", 0, "", "", 1.0, 3.0)
    (tmp_path / "p.toml").write_bytes(raw)
    judge_run(run, tmp_path / "p.toml", raw, tmp_path, out, True)  # no keep.txt anywhere
    assert run.verdict == "lost_files"
    (tmp_path / KEEP).write_text("x")
    (out / KEEP).write_text("x")
    (out / "summary.json").write_text(json.dumps({"status": "reached"}))
    np.savez(out / "trajectory.npz", x=np.array([[0.0, np.inf]]))
    assert non_finite_reached(out) == ["out: x"]
    run = Run("solve", "x", 0, "", "", 1.0, 3.0)
    judge_run(run, tmp_path / "p.toml", raw, tmp_path, out, True)
    assert run.verdict == "non_finite_reached"
    (out / "summary.json").write_text(json.dumps({"status": "stalled"}))
    assert non_finite_reached(out) == []


def long_flight() -> bytes:
    """A tracking file whose flight is 3e9 samples (settle_time 1e8 s at 30 Hz): 24 GB for
    its times alone, far past a 300 MB cap once its estimate is let through."""
    import tomllib

    from fuzz_problems import dumps

    root = Path(__file__).resolve().parent.parent
    doc = tomllib.loads((root / "problems" / "track_a61_waypoints.toml").read_text())
    doc.setdefault("sim", {})["settle_time"] = 1e8
    return dumps(doc).encode()
