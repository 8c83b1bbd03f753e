"""Ctrl-C (SIGINT) ends a solve promptly with exit 130, saves nothing, prints no
traceback -- also when it arrives inside Ipopt, where CasADi would swallow the
KeyboardInterrupt and the planner retry with another barrier strategy (issue 11).

The child is ``trajopt solve`` run through :func:`trajopt.cli.console` (the script), with
the progress hooks wrapped to print a marker on stderr at the first Ipopt iteration (or
per-step update), so that the signal is sent while the solver is known to be iterating."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

#: Python leaves SIGINT ignored in a process started with it ignored, as every job a
#: non-interactive shell puts in the background is (``cmd &``, nohup): a test run from such
#: a job would see its Ctrl-C ignored. The children take Python's own handler, as in a
#: terminal's foreground.
FOREGROUND = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"

CHILD = FOREGROUND + textwrap.dedent("""
    import sys
    from trajopt.core import progress
    from trajopt.cli import console

    hook = sys.argv[1]
    original = getattr(progress.Progress, hook)
    seen = [0]

    def marked(self, *a, **k):
        seen[0] += 1
        if seen[0] == 3:  # a few iterations in: the solver is running
            print("ITERATING", file=sys.stderr, flush=True)
        return original(self, *a, **k)

    setattr(progress.Progress, hook, marked)
    sys.exit(console(sys.argv[2:]))
""")


def _interrupt(args: list[str], hook: str, tmp_path: Path, wait_s: float = 120.0, *,
               child: str = CHILD, settle_s: float = 0.2) -> tuple[int, float, str]:
    """Start the ``child`` script, SIGINT it ``settle_s`` after the marker; (exit code,
    seconds from the signal to its exit, stderr)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", child, hook, *args], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    err_lines = []
    t_end = time.monotonic() + wait_s
    assert proc.stderr is not None
    while time.monotonic() < t_end:
        line = proc.stderr.readline()
        if not line:
            break
        err_lines.append(line)
        if "ITERATING" in line:
            break
    else:  # pragma: no cover - a hung child
        proc.kill()
        pytest.fail("the solve never started iterating")
    assert any("ITERATING" in ln for ln in err_lines), "".join(err_lines)
    time.sleep(settle_s)  # well inside the solver's loop
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:  # pragma: no cover
        proc.kill()
        pytest.fail("the solve did not end within 30 s of SIGINT")
    return proc.returncode, time.monotonic() - t0, "".join(err_lines) + err


@pytest.mark.parametrize("problem,method,hook", [
    ("soccer_play_off", "nlp", "iteration"),  # one long Ipopt solve (~10 s)
    ("att_4_5_5_consensus_plumes", "nlp", "iteration"),  # many Ipopt solves
    ("crowd_antipodal_2d_100", "relax", "update"),  # per-step conic/QP solves
])
def test_sigint_ends_solve_with_130_and_saves_nothing(tmp_path: Path, problem: str,
                                                      method: str, hook: str) -> None:
    out = tmp_path / "out"
    code, dt, err = _interrupt(["solve", problem, "--method", method, "--out", str(out)],
                               hook, tmp_path)
    assert code == 130, err
    # How fast it ends is a benchmark (benchmarks/interrupts.py: within a second on a quiet
    # machine), not a timing assert; here the structure proves the interrupt was obeyed: a
    # swallowed Ctrl-C would let the planner retry and finish (exit 0, results saved, or
    # CasADi's WARNING), and a hang fails at the 30 s timeout above.
    assert dt < 30.0
    assert "Traceback" not in err and "internal error" not in err, err
    assert "WARNING" not in err, err  # CasADi did not see (and swallow) an exception
    assert "interrupted" in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


#: The child of :func:`test_sigint_ends_every_registered_method`: at the first progress
#: call of the planner (a step or a solver iteration) it says so and waits there, inside
#: the planner's loop, for the signal (a fast method could otherwise finish first).
HELD = FOREGROUND + textwrap.dedent("""
    import sys, time
    from trajopt.core import deadline, progress
    from trajopt.cli import console

    def held(original):
        def call(self, *a, **k):
            if not getattr(progress, "_held", False):
                progress._held = True
                print("ITERATING", file=sys.stderr, flush=True)
                t_end = time.monotonic() + 20.0
                while time.monotonic() < t_end and not deadline.interrupted():
                    time.sleep(0.01)
            return original(self, *a, **k)
        return call

    for hook in ("update", "iteration", "report"):
        setattr(progress.Progress, hook, held(getattr(progress.Progress, hook)))
    sys.exit(console(sys.argv[2:]))  # argv[1]: the hook argument of CHILD, unused here
""")


def _registered() -> list[Any]:
    """(problem, method) for every registered method: the first of its family's standard
    problems that it takes (tests/test_method_contract.py, the contract every method
    keeps; a method declines the others before any work)."""
    from test_method_contract import STANDARD, _takers

    from trajopt import families, planners

    return [pytest.param(next(s for s in STANDARD[f] if m.name in _takers(s)), m.name,
                         id=f"{f}-{m.name}")
            for f in families.names() for m in planners.methods(f)]


@pytest.mark.parametrize("problem,method", _registered())
def test_sigint_ends_every_registered_method(tmp_path: Path, problem: str, method: str
                                             ) -> None:
    """The Ctrl-C clause of the method contract, for every method the registry holds:
    a signal that arrives inside the planner's loop ends the solve with 130, nothing
    saved, no traceback."""
    out = tmp_path / "out"
    code, _, err = _interrupt(["solve", problem, "--method", method, "--out", str(out)],
                              "held", tmp_path, child=HELD, settle_s=0.0)
    assert code == 130, err
    assert "Traceback" not in err and "internal error" not in err, err
    assert "interrupted" in err
    assert not out.exists()


BIG_PROGRAM = FOREGROUND + textwrap.dedent("""
    import sys, time
    import numpy as np, scipy.sparse as sp
    from trajopt.core import deadline
    from trajopt.backends import ConicProgram, solve_conic

    n = 2500
    rng = np.random.default_rng(0)
    A = sp.random(2 * n, n, density=0.02, random_state=0, format="csc") + sp.eye(2 * n, n)
    P = sp.random(n, n, density=0.01, random_state=1)
    prog = ConicProgram(q=rng.normal(size=n), A=A, b=rng.uniform(0.5, 1, 2 * n),
                        cones=[("nonneg", 2 * n)], P=(P @ P.T + sp.eye(n)).tocsc())
    with deadline.Deadline().activate():
        print("ITERATING", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        try:
            solve_conic(prog, sys.argv[1])
        except KeyboardInterrupt:
            deadline.exit_if_abandoned(130)  # as the CLI does
            sys.exit(130)
    print(f"solved in {time.monotonic() - t0:.1f} s", file=sys.stderr)
""")


@pytest.mark.parametrize("solver", ["clarabel"])
def test_sigint_inside_a_long_conic_solve(tmp_path: Path, solver: str) -> None:
    """Clarabel never looks at signals; a large program is solved in a worker thread so
    that the main thread sees the Ctrl-C at once (the solve takes seconds). (OSQP goes the
    same way, but its setup factorises holding the GIL, which delays the Ctrl-C until the
    setup ends: not tested here; the planners' OSQP programs are small.)"""
    proc = subprocess.Popen([sys.executable, "-c", BIG_PROGRAM, solver], cwd=tmp_path,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    assert "ITERATING" in proc.stderr.readline()
    time.sleep(0.5)  # into the factorisation / iterations
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=60)[1]
    dt = time.monotonic() - t0
    assert proc.returncode == 130, err
    # a hang guard, not a speed goal (benchmarks/interrupts.py measures the latency): the
    # main thread blocked in the solver would wait for the whole solve
    assert dt < 10.0, f"{dt:.2f} s from SIGINT to exit"
