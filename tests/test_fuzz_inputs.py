"""Issue 11, deliverable 5: malformed and adversarial problem files never escape.

Several hundred seeded mutations of the bundled problems (tests/fuzz_problems.py: wrong
types, NaN/inf, huge and tiny numbers, integers too large for a float, deep nesting,
non-UTF-8 bytes, big files and teams, out-of-range method options) go through
``trajopt check`` in-process; every one must end in exit 0, 1 or 2 with no traceback and
no "internal error", and an input error must name the file. A sample of the files that
pass ``check`` goes through ``trajopt solve --time-limit`` in a subprocess, which must
also end in 0, 1 or 2.

The seeds are fixed, so CI runs the same files every time; ``TRAJOPT_FUZZ_SEED=<n>``
explores others (a failure's label, e.g. ``seed 0 #17: head_on_2: leaf ...``, reruns
with ``python tests/fuzz_problems.py 17 0``).
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trajopt.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fuzz_problems import mutants  # noqa: E402

SEED = int(os.environ.get("TRAJOPT_FUZZ_SEED", "0"))
#: files through ``check`` per run (the issue asks for at least 500)
N_CHECK = 520
#: files through ``solve`` per run, and the time limit of each
N_SOLVE, SOLVE_LIMIT_S = 6, 3.0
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
    assert not escapes, f"{len(escapes)} of {N_CHECK} escaped:\n" + "\n".join(escapes[:20])
    # the mutants reach every outcome of check: most are refused, some still pass
    assert codes[2] > N_CHECK // 2 and codes[0] > 0, codes
    assert slowest[0] < 20.0, f"check took {slowest[0]:.1f} CPU s on {slowest[1]}"


def test_fuzz_check_big_inputs(tmp_path):
    """The slow kinds the main run leaves out: big files and big teams, a few of each."""
    path = tmp_path / "big.toml"
    seen = 0
    for label, raw in mutants(400, SEED + 1):
        if len(raw) <= 2 * 10**6 and "big_team" not in label and "generate.n" not in label:
            continue
        seen += 1
        path.write_bytes(raw)
        rc, err, dt = run_check(path)
        assert escape(rc, err, path) is None, f"{label}: {err[-300:]}"
        assert dt < 20.0, f"check took {dt:.1f} CPU s on {label}"
        if seen == 6:
            break
    assert seen >= 3


def test_fuzz_solve_sample_ends_in_0_1_or_2(tmp_path):
    """Mutated method options and step budgets of small problems that pass ``check``: the
    solve ends in 0, 1 or 2 within its time limit (plus start-up), never a crash or hang."""
    done, tried = 0, 0
    for label, raw in mutants(400, SEED + 2, options_only=True):
        if label.split(": ")[1] not in SMALL:
            continue
        path = tmp_path / f"solve{tried}.toml"
        tried += 1
        path.write_bytes(raw)
        if run_check(path)[0] != 0:
            continue
        cmd = [sys.executable, "-m", "trajopt.cli", "solve", "--time-limit",
               str(SOLVE_LIMIT_S), str(path)]
        try:
            cp = subprocess.run(cmd, capture_output=True, text=True, timeout=90,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        except subprocess.TimeoutExpired:
            pytest.fail(f"{label}: solve did not end within 90 s (time limit "
                        f"{SOLVE_LIMIT_S} s)")
        why = escape(cp.returncode, cp.stderr, path)
        assert why is None, f"{label}: {why}: {cp.stderr[-500:]}"
        done += 1
        if done == N_SOLVE:
            break
    assert done == N_SOLVE, f"only {done} of {tried} sampled files passed check"
