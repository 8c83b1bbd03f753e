"""Signals and time limits on large generated teams (issue 28, deliverables 4 and 6):
SIGINT, SIGTERM and SIGKILL sent to ``trajopt solve`` while every method works on a team
of 1000 (the NLPs at the largest team they take), and ``--time-limit`` on the same runs.

What is asserted is what the process did, never how fast (benchmarks/interrupts.py
``--large`` measures the latencies and the overshoot past the limit):

- SIGINT: exit 130, ``interrupted``, no traceback, nothing at ``--out`` (the documented
  contract, docs/results.md "Time limits and Ctrl-C"). The signal is sent while the solve
  is known to be in its long part: a few steps in (per-step methods), or inside the
  program's construction (the NLPs: CasADi's derivatives, Python expression building),
  the parts that ignored Ctrl-C and time limits before.
- SIGTERM / SIGKILL: the process dies of the signal and leaves nothing at ``--out`` (a
  result folder is only ever moved into place whole).
- ``--time-limit``: exit 1, status ``stalled``, the message naming the limit, the result
  folder whole (it loads, its states are finite) -- for a run that would take minutes.

A hang fails at :data:`HANG_S`; these runs take 10-60 s each, so they are marked slow.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from trajopt.models.result import load_result_arrays

pytestmark = pytest.mark.slow

#: Seconds a child may take after a signal, or in all with a time limit, before the test
#: calls it a hang (a guard, not a speed goal).
HANG_S = 240.0
#: The time limit of the ``--time-limit`` runs, seconds (each needs minutes unlimited).
LIMIT_S = 4.0
#: Seconds from the marker to the signal for the NLPs: inside the program's construction.
BUILD_DELAY_S = 1.0

#: Team problems, written in the test's folder (generated: ``[generate]`` tables).
PROBLEMS = {
    "positions_1000": """family = "positions"
name = "crowd_random_2d_1000"
[generate]
kind = "random_swap"
n = 1000
dim = 2
radius = 0.09
safety = 0.01
spacing_radii = 3
max_step = 0.045
""",
    # the positions NLP takes at most 40 vehicles (its program holds every pair)
    "positions_40": """family = "positions"
name = "crowd_random_2d_40"
[generate]
kind = "random_swap"
n = 40
dim = 2
radius = 0.09
safety = 0.01
spacing_radii = 3
max_step = 0.045
""",
    "sphere_1000": """family = "sphere"
name = "airspace_1000"
units = { angle = "deg" }
[generate]
kind = "airspace"
n = 1000
cap_radius = 60.0
separation = 1.0
min_spacing = 1.5
[consensus]
max_steps = 250
""",
    # attitude teams: at most 100 spacecraft
    "attitudes_100": """family = "attitudes"
name = "ring_team_100"
units = { angle = "deg", length = "m", time = "s" }
[generate]
kind = "ring_team"
n = 100
keep_out = 10.0
seed = 1
""",
}

#: (problem, method, progress hook marking the long part, delay after it, seconds).
#: ``update``: the planner's per-step call (3 steps in); ``start``: the phase's start
#: (the NLP is building its program then).
CASES = [
    ("positions_1000", "relax", "update", 0.0),
    ("positions_1000", "crowd", "update", 0.0),
    ("positions_1000", "scp", "update", 0.0),
    ("positions_1000", "consensus", "update", 0.0),
    ("positions_40", "nlp", "start", BUILD_DELAY_S),
    ("sphere_1000", "relax", "update", 0.0),
    ("sphere_1000", "scp", "update", 0.0),  # the airspace horizon method (nlp declines it)
    ("attitudes_100", "relax", "update", 0.0),
    ("attitudes_100", "nlp", "start", BUILD_DELAY_S),
]
IDS = [f"{p}-{m}" for p, m, _, _ in CASES]
#: Methods that plan no avoidance (the consensus protocol alone).
NOT_AVOIDING = {"consensus"}

#: The child: ``trajopt solve`` through the CLI's console script, a marker printed on
#: stderr at the hook's third call (or first, for ``start``); SIGINT takes Python's own
#: handler, as in a terminal's foreground (a background job of a shell starts with it
#: ignored).
CHILD = textwrap.dedent("""
    import signal, sys
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from trajopt.core import progress
    from trajopt.cli import console

    hook, at = sys.argv[1], int(sys.argv[2])
    original = getattr(progress.Progress, hook)
    seen = [0]

    def marked(self, *a, **k):
        seen[0] += 1
        if seen[0] == at:
            print("MARKER", file=sys.stderr, flush=True)
        return original(self, *a, **k)

    setattr(progress.Progress, hook, marked)
    sys.exit(console(sys.argv[3:]))
""")


#: How much shorter the steps of the positions team are in the time-limit runs: crowd and
#: consensus now finish the team of 1000 within :data:`LIMIT_S` (the judge and the
#: breaker got faster), and a time-limit test needs a run the limit really cuts short;
#: ten times more steps of a tenth of the length take minutes.
SLOW_STEPS = 10
LONG_STEP = "max_step = 0.045"


def _problem(tmp_path: Path, name: str, long: bool = False) -> Path:
    text = PROBLEMS[name]
    if long and name == "positions_1000":
        assert LONG_STEP in text  # the slowed variant must really differ
        text = text.replace(LONG_STEP, f"max_step = {0.045 / SLOW_STEPS:g}")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _start(tmp_path: Path, problem: str, method: str, hook: str, *extra: str,
           long: bool = False) -> subprocess.Popen:
    args = ["solve", str(_problem(tmp_path, problem, long)), "--method", method,
            "--out", str(tmp_path / "out"), "--json", *extra]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-c", CHILD, hook, "1" if hook == "start" else "3",
                             *args], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _signal_at_marker(proc: subprocess.Popen, sig: int, delay: float) -> tuple[str, str]:
    """Wait for the marker, send ``sig`` ``delay`` s later; (stdout, stderr) at the exit."""
    assert proc.stderr is not None
    lines = []
    t_end = time.monotonic() + HANG_S
    while time.monotonic() < t_end:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if "MARKER" in line:
            break
    if not any("MARKER" in ln for ln in lines):  # pragma: no cover - the run failed early
        proc.kill()
        out, err = proc.communicate()
        pytest.fail("the solve never reached its long part:\n" + "".join(lines) + err)
    time.sleep(delay)
    proc.send_signal(sig)
    out, err = _wait(proc, f"the solve did not end within {HANG_S:g} s of signal {sig}")
    return out, "".join(lines) + err


def _wait(proc: subprocess.Popen, hang: str) -> tuple[str, str]:
    """The child's (stdout, stderr) once it ends; killed, and the test failed with
    ``hang``, when it has not ended within :data:`HANG_S`."""
    try:
        return proc.communicate(timeout=HANG_S)
    except subprocess.TimeoutExpired:  # pragma: no cover - a hang
        proc.kill()
        proc.communicate()
        pytest.fail(hang)


def _nothing_written(tmp_path: Path) -> None:
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


@pytest.mark.parametrize("problem,method,hook,delay", CASES, ids=IDS)
def test_sigint_ends_a_large_solve_with_130(tmp_path: Path, problem: str, method: str,
                                            hook: str, delay: float) -> None:
    proc = _start(tmp_path, problem, method, hook)
    _, err = _signal_at_marker(proc, signal.SIGINT, delay)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert "Traceback" not in err and "internal error" not in err, err
    assert "WARNING" not in err, err  # CasADi did not see (and swallow) an exception
    _nothing_written(tmp_path)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
@pytest.mark.parametrize("problem,method,hook,delay", CASES, ids=IDS)
def test_sigterm_and_sigkill_leave_nothing_half_written(tmp_path: Path, problem: str,
                                                        method: str, hook: str, delay: float,
                                                        sig: int) -> None:
    proc = _start(tmp_path, problem, method, hook)
    _, err = _signal_at_marker(proc, sig, delay)
    assert proc.returncode == -sig, err  # died of the signal: no result pretended
    _nothing_written(tmp_path)


@pytest.mark.parametrize("problem,method,hook,delay", CASES, ids=IDS)
def test_time_limit_ends_a_large_solve_stalled_and_saved_whole(
        tmp_path: Path, problem: str, method: str, hook: str, delay: float) -> None:
    proc = _start(tmp_path, problem, method, hook, "--time-limit", f"{LIMIT_S:g}", long=True)
    out, err = _wait(proc, f"a --time-limit {LIMIT_S:g} run did not end within {HANG_S:g} s")
    assert proc.returncode == 1, err
    summary = json.loads(out.strip().splitlines()[-1])
    # the bare protocol plans no avoidance: the judge finds its collisions first
    expected = "collided" if method in NOT_AVOIDING else "stalled"
    assert summary["status"] == expected, summary
    assert f"time limit of {LIMIT_S:g} s reached" in summary["message"], summary["message"]
    saved, arrays = load_result_arrays(tmp_path / "out")  # whole: it loads
    assert saved["status"] == expected
    states = arrays["x"] if "x" in arrays else arrays["q"]
    assert states.shape[0] == summary["steps"] + 1
    assert np.isfinite(states).all()
