"""The time limit's backstop and workers (trajopt/core/deadline.py, issue 28): a solve's
time limit stops Python code that never reaches a check point (SIGALRM), and a native call
run through ``run_interruptible`` (CasADi's derivative build, an Ipopt solve) is left at
the limit, not waited for.

Each case runs in a child process: pytest-timeout's own SIGALRM timer is running inside
the test process, and the backstop rightly stays off there (a caller's timer wins)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from trajopt.core import deadline

#: A hang guard for the children, seconds (each ends well within a second of its limit).
HANG_S = 60.0

BUSY = textwrap.dedent("""
    import signal, sys, time
    from trajopt.core import deadline

    t0 = time.monotonic()
    with deadline.Deadline(0.3).activate():
        try:
            while True:  # Python code with no check point
                pass
        except deadline.TimeLimitReached as e:
            print("STOPPED", e, time.monotonic() - t0 >= 0.3)
    # the timer and the handler are put back once the solve ends
    print("RESTORED", signal.getitimer(signal.ITIMER_REAL)[0] == 0,
          signal.getsignal(signal.SIGALRM) is signal.SIG_DFL)
""")

WORKER = textwrap.dedent("""
    import sys, time
    from trajopt.core import deadline

    with deadline.Deadline(0.3).activate():
        try:
            deadline.run_interruptible(lambda: time.sleep(3 * 60), 0, force=True)
        except deadline.TimeLimitReached as e:
            print("LEFT", e)
    deadline.exit_if_abandoned(7)  # a worker was left: the process ends at once
    print("not reached")
""")

NO_LIMIT = textwrap.dedent("""
    import signal
    from trajopt.core import deadline

    with deadline.Deadline(None).activate():
        print("ARMED", signal.getitimer(signal.ITIMER_REAL)[0] > 0)
""")


def _child(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=HANG_S)


def test_time_limit_stops_python_code_without_a_check_point() -> None:
    r = _child(BUSY)
    assert r.returncode == 0, r.stderr
    assert "STOPPED time limit of 0.3 s reached True" in r.stdout, r.stdout + r.stderr
    assert "RESTORED True True" in r.stdout


def test_time_limit_leaves_a_long_native_call_in_its_worker() -> None:
    r = _child(WORKER)
    assert "LEFT time limit of 0.3 s reached" in r.stdout, r.stdout + r.stderr
    assert r.returncode == 7, r.stderr  # exit_if_abandoned ended it (no 3-minute wait)
    assert "not reached" not in r.stdout


def test_main_returns_with_a_worker_left_behind(capsys: pytest.CaptureFixture,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """Called from Python (a test, a notebook), :func:`trajopt.cli.main` returns its exit
    code even when an earlier time-limited solve left a worker running: only the console
    script may end the process (it did ``os._exit`` here once and took a pytest worker
    with it). The console script ends at once (``WORKER`` above)."""
    import threading

    from trajopt.cli import main

    release = threading.Event()
    worker = threading.Thread(target=release.wait, daemon=True)
    worker.start()
    monkeypatch.setattr(deadline, "_ABANDONED", [worker])
    try:
        assert main(["list"]) == 0
        assert "head_on_2" in capsys.readouterr().out
    finally:
        release.set()
        worker.join()


def test_no_limit_arms_no_timer() -> None:
    r = _child(NO_LIMIT)
    assert r.returncode == 0, r.stderr
    assert "ARMED False" in r.stdout


def test_a_callers_alarm_handler_is_left_alone() -> None:
    """With a SIGALRM handler of the caller's in place, the backstop is not armed: the
    handler stays, and the check points still stop the solve."""
    seen = []

    def mine(signum: int, frame: object) -> None:  # pragma: no cover - never fires
        seen.append(signum)

    previous = signal.signal(signal.SIGALRM, mine)
    try:
        with deadline.Deadline(0.05).activate():
            assert signal.getsignal(signal.SIGALRM) is mine
            while not deadline.should_stop():
                pass
            with pytest.raises(deadline.TimeLimitReached):
                deadline.check()
        assert signal.getsignal(signal.SIGALRM) is mine
    finally:
        signal.signal(signal.SIGALRM, previous)
    assert not seen


def test_clock_from_counts_an_outermost_limit_from_the_given_start() -> None:
    """``trajopt solve`` counts ``--time-limit`` from the command's start
    (:func:`deadline.clock_from`): a budget whose start lies before the limit has expired
    from the first check, and a solve without a limit or outside the block is unaffected."""
    import time

    with deadline.clock_from(time.monotonic() - 3600.0):
        with deadline.Deadline(60.0).activate() as d:
            assert d.expired()
            with pytest.raises(deadline.TimeLimitReached):
                deadline.check()
        with deadline.Deadline(None).activate() as d:
            assert not d.expired()
    planner_s = 60.0 * (1.0 - deadline.FINISH_SHARE)
    with deadline.clock_from(None), deadline.Deadline(60.0).activate() as d:
        assert planner_s - 1.0 < d.remaining() <= planner_s
    with deadline.Deadline(60.0).activate() as d:
        assert planner_s - 1.0 < d.remaining() <= planner_s


def test_the_planner_gets_its_share_and_the_judge_the_rest() -> None:
    """An outermost solve's planner stops at (1 - FINISH_SHARE) of the limit (the rest is
    for the judge and the save); a nested solve (the NLP's warm start) shares its parent's
    end and takes no second share; the stop message names the limit the user set."""
    assert 0.0 < deadline.FINISH_SHARE <= 0.2
    with deadline.Deadline(100.0).activate() as d:
        assert d.expires - d.t0 == pytest.approx(100.0 * (1.0 - deadline.FINISH_SHARE))
        with deadline.Deadline(1000.0).activate() as inner:
            assert inner.expires == d.expires
        with deadline.Deadline(1.0).activate() as short:  # a nested limit of its own
            assert short.expires == pytest.approx(short.t0 + 1.0)
        assert d.message() == "time limit of 100 s reached"


def test_process_started_is_the_processes_start() -> None:
    """``trajopt`` counts ``--time-limit`` from its process's start (start-up and imports
    included): a child that sleeps 0.5 s after its imports is at least 0.5 s old (and
    not older than the hang guard)."""
    import os

    assert deadline.process_started() <= time.monotonic()
    if os.path.exists("/proc/self/stat"):
        child = subprocess.run([sys.executable, "-c",
                                "import time\nfrom trajopt.core import deadline\n"
                                "time.sleep(0.5)\n"
                                "print(time.monotonic() - deadline.process_started())"],
                               capture_output=True, text=True, timeout=HANG_S, check=True)
        assert 0.5 <= float(child.stdout) < HANG_S


@pytest.mark.parametrize("raw", ["interrupted", "Interrupted by user", "SCS interrupted"])
def test_a_ctrl_c_a_native_solver_caught_itself_stops_the_solve(raw: str) -> None:
    """OSQP and SCS install their own SIGINT handler while they iterate and return
    'interrupted': Python's handler never sees that Ctrl-C. The answer's status must stop
    the solve as any Ctrl-C does (crowd at N = 2000 went on for 49 s after it, taking the
    interrupted QP for a failed one and its fallback)."""
    import numpy as np

    from trajopt.backends import Solution, SolveStatus, finish

    with deadline.Deadline(None).activate():
        with pytest.raises(KeyboardInterrupt):
            finish("osqp", Solution(status=SolveStatus.ERROR, x=None, raw_status=raw))
        assert deadline.interrupted()
    with deadline.Deadline(None).activate():  # a new solve starts clear
        sol = finish("osqp", Solution(status=SolveStatus.OPTIMAL, x=np.zeros(1),
                                      raw_status="solved"))
        assert sol.status.ok and not deadline.interrupted()
