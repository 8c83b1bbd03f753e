"""trajopt sweep (issue 13): the sweep file's expansion, one run's isolation (raise, hang,
crash), and a real Dask cluster on loopback (a scheduler and two worker processes started
with the ``dask`` CLI): the same table as a serial run, a worker killed mid-sweep, a run
that kills its worker, an interrupted sweep that resumes."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from trajopt import cli
from trajopt.core.errors import ProblemError
from trajopt.models.result import load_result_arrays
from trajopt.sweep import (
    execute,
    load_sweep,
    read_table,
    run_key,
    run_sweep,
    same_table,
    set_field,
)

TINY = """
name = "tiny"
problems = ["head_on_2", "cross_path_2d_2"]
methods = ["relax", "crowd"]
seeds = [0, 1]
time_limit_s = 60

[[generate]]
family = "positions"
name = "antipodal"
kind = "antipodal"
n = 3

[grid]
"generate.n" = [3, 4]
"method.relax.phi_deg" = [90.0, 100.0]
"""


def _write(tmp: Path, text: str, name: str = "tiny.toml") -> Path:
    f = tmp / name
    f.write_text(text)
    return f


def test_expansion_applies_each_field_where_it_belongs_and_dedupes(tmp_path):
    sw = load_sweep(_write(tmp_path, TINY))
    # files: 2 problems x (relax: 2 phi values + crowd: 1) = 6 (seeds and generate.n do not
    # apply to them); generated: 2 n x 2 seeds x (relax 2 + crowd 1) = 12
    assert len(sw.runs) == 18
    assert len({r.key for r in sw.runs}) == 18
    files = [r for r in sw.runs if r.problem in ("head_on_2", "cross_path_2d_2")]
    assert all(r.seed is None and r.overrides["generate.n"] is None for r in files)
    crowd = [r for r in sw.runs if r.method == "crowd"]
    assert all(r.overrides["method.relax.phi_deg"] is None for r in crowd)
    gen = [r for r in sw.runs if r.problem == "antipodal"]
    assert {(r.document["generate"]["n"], r.document["generate"]["seed"]) for r in gen} == {
        (3, 0), (3, 1), (4, 0), (4, 1)}
    relax = [r for r in gen if r.method == "relax"]
    assert {r.document["method"]["relax"]["phi_deg"] for r in relax} == {90.0, 100.0}
    # the key is the hash of what is solved: the same run keys the same in a new load
    again = load_sweep(_write(tmp_path, TINY.replace("time_limit_s = 60", "")))
    assert [r.key for r in again.runs] == [r.key for r in sw.runs]
    assert run_key({"a": 1}, "relax", {}, 0, 0) != run_key({"a": 1}, "relax", {}, 0, 1)


def test_set_field_walks_tables_and_lists():
    doc = {"agents": [{"start": [0, 0]}, {"start": [1, 1]}]}
    set_field(doc, "agents.1.start", [2, 2])
    set_field(doc, "team.safety", 0.2)
    assert doc == {"agents": [{"start": [0, 0]}, {"start": [2, 2]}], "team": {"safety": 0.2}}
    with pytest.raises(KeyError):
        set_field(doc, "agents.5.start", 1)


@pytest.mark.parametrize("text, field, words", [
    ('problems = ["head_on_2"]\ngrdi = {}', "grdi", "did you mean 'grid'"),
    ('problems = ["no_such_problem"]', "problems[0]", "no bundled problem"),
    ('problems = ["head_on_2"]\nmethods = ["warp"]', "methods", "warp"),
    ('problems = ["head_on_2"]\n[grid]\n"team.safty" = [0.1]', None, "safty"),
    ('problems = ["head_on_2"]\n[grid]\n"method.relax.phi" = [1.0]', "method.relax.phi",
     "not an option"),
    ('problems = ["head_on_2"]\nseeds = -1', "seeds", "at least 1"),
    ('[[generate]]\nfamily = "positions"\nkind = "antipodal"', None, "n"),
])
def test_a_bad_sweep_file_is_a_problem_error_naming_the_file_and_field(tmp_path, text,
                                                                       field, words):
    f = _write(tmp_path, text, "bad.toml")
    with pytest.raises(ProblemError) as e:
        load_sweep(f)
    assert e.value.file == str(f)
    if field:
        assert e.value.field == field
    assert words in str(e.value)
    assert cli.main(["sweep", str(f), "--serial", "--out", str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("text, words", [
    ("a = " + "[" * 500 + "]" * 500, "levels deep"),
    ("a = ", "not valid TOML"),
    (b"a = '\xff'", "not UTF-8"),
])
def test_a_bad_problem_file_of_a_sweep_gets_the_loaders_input_limits(tmp_path, text, words):
    """The sweep reads its problem files through the loader's reader: deep nesting, bad
    TOML and bad bytes are input errors naming the problem file, never a traceback."""
    prob = tmp_path / "p.toml"
    if isinstance(text, bytes):
        prob.write_bytes(text)
    else:
        prob.write_text(text)
    f = _write(tmp_path, 'problems = ["p.toml"]\nmethods = ["relax"]', "s.toml")
    with pytest.raises(ProblemError) as e:
        load_sweep(f)
    assert e.value.file == str(prob) and words in str(e.value)
    assert cli.main(["sweep", str(f), "--serial", "--out", str(tmp_path / "o")]) == 2


def test_a_method_that_declines_the_problem_is_a_rejected_run(tmp_path, monkeypatch):
    f = _write(tmp_path, 'methods = ["nlp"]\n[[generate]]\nfamily = "positions"\n'
               'name = "big"\nkind = "antipodal"\nn = 60\n', "big.toml")
    monkeypatch.setenv("TRAJOPT_MAX_MEMORY_GB", "0.02")
    sw = load_sweep(f)  # nlp refuses a program estimated past the memory limit
    assert len(sw.runs) == 1 and "rejected" in (sw.runs[0].rejected or "")
    out = run_sweep(sw, tmp_path / "o", serial=True)
    assert out.rows[0]["status"] == "error" and "rejected" in out.rows[0]["message"]


def _faulty(problem, method):
    """A solver whose runs raise, hang or crash by the problem's name."""
    from trajopt import api

    if problem.name == "raiser":
        raise RuntimeError("boom")
    if problem.name == "hang":
        time.sleep(120)
    if problem.name == "crash":
        os._exit(3)
    if problem.name == "segv":
        os.kill(os.getpid(), signal.SIGKILL)  # as the OOM killer would
    return api.solve(problem, method)


FAULTS = "".join(f'[[generate]]\nfamily = "positions"\nname = "{n}"\nkind = "antipodal"\n'
                 f'n = 2\n' for n in ("ok", "raiser", "hang", "crash", "segv"))


def test_a_run_that_raises_hangs_or_crashes_is_recorded_and_the_sweep_goes_on(tmp_path,
                                                                            monkeypatch):
    import trajopt.sweep.isolation as sweep_mod

    monkeypatch.setattr(sweep_mod, "KILL_GRACE_S", 1.0)  # the kill 4 s after the start
    sw = load_sweep(_write(tmp_path, 'methods = ["relax"]\ntime_limit_s = 3\n' + FAULTS))
    t0 = time.perf_counter()
    out = run_sweep(sw, tmp_path / "o", serial=True, solver=_faulty)
    assert time.perf_counter() - t0 < 60  # the hang was stopped at its limit
    rows = {r["problem"]: r for r in out.rows}
    assert rows["ok"]["status"] == "reached"
    assert rows["raiser"]["status"] == "error"
    assert "RuntimeError: boom" in rows["raiser"]["message"]
    assert "timed out: killed still running 4 s after its start" in rows["hang"]["message"]
    assert "exited with code 3" in rows["crash"]["message"]
    assert "killed by signal SIGKILL" in rows["segv"]["message"]
    for r in out.rows:  # every run has its result folder, written whole
        summary, arrays = load_result_arrays(tmp_path / "o" / "runs" / r["key"])
        assert summary["status"] == r["status"] and "x" in arrays
    assert read_table(tmp_path / "o") == out.rows
    csv = (tmp_path / "o" / "results.csv").read_text().splitlines()
    assert len(csv) == 1 + len(out.rows) and csv[0].startswith('"run","key"')
    # rerun: nothing left to do; --retry-errors reruns exactly the four errors
    assert run_sweep(sw, tmp_path / "o", serial=True, solver=_faulty).executed == 0
    again = run_sweep(sw, tmp_path / "o", serial=True, retry_errors=True,
                      time_limit_s=1.0, solver=_faulty)
    assert again.executed == 4 and again.skipped == 1


def test_execute_returns_the_saved_summary(tmp_path):
    sw = load_sweep(_write(tmp_path, 'problems = ["head_on_2"]\n'))
    s = execute(sw.runs[0], tmp_path)
    saved, arrays = load_result_arrays(tmp_path / "runs" / sw.runs[0].key)
    assert s == saved and s["status"] == "reached"
    assert np.asarray(arrays["x"]).shape[1:] == (2, 2)


# -- a real cluster on loopback --------------------------------------------------------------

SMALL = """
name = "small"
methods = ["relax"]
seeds = [0, 1, 2, 3]
[[generate]]
family = "positions"
name = "antipodal"
kind = "antipodal"
n = 2
jitter = 0.03
[grid]
"generate.dim" = [2, 3]
"""


def _slow(problem, method):
    """Sleeps first, so that a kill or an interruption lands mid-sweep."""
    from trajopt import api

    time.sleep(0.3)
    return api.solve(problem, method)


def _killer(problem, method):
    """The run named "killer" kills the worker executing it (the parent of its process)."""
    from trajopt import api

    if problem.name == "killer":
        os.kill(os.getppid(), signal.SIGKILL)
        time.sleep(30)
    return api.solve(problem, method)


#: An interrupted sweep: the client in its own process, stopped with Ctrl-C (SIGINT).
SCRIPT = """
import signal, sys, time
# Python's own Ctrl-C handler even when this test runs in a background job (which starts
# its children with SIGINT ignored): the sweep below is interrupted with SIGINT
signal.signal(signal.SIGINT, signal.default_int_handler)
from trajopt import api
from trajopt.sweep import load_sweep, run_sweep

def slow(problem, method):
    time.sleep(0.3)
    return api.solve(problem, method)

run_sweep(load_sweep(sys.argv[1]), sys.argv[2], scheduler=sys.argv[3], solver=slow)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_workers(addr: str, n: int, timeout: float = 90) -> dict[str, int]:
    """The worker processes' pids once ``n`` workers are connected."""
    from distributed import Client

    with Client(addr, timeout=timeout) as c:
        c.wait_for_workers(n, timeout=timeout)
        return c.run(os.getpid)


def _runs_done(out: Path) -> int:
    return len(list((out / "runs").glob("*/summary.json"))) if (out / "runs").is_dir() else 0


def _when_done(out: Path, n: int, timeout: float = 60) -> int:
    t0 = time.time()
    while _runs_done(out) < n and time.time() - t0 < timeout:
        time.sleep(0.05)
    return _runs_done(out)


@pytest.fixture
def cluster(tmp_path):
    """``dask scheduler`` and ``dask worker --nworkers 2`` on 127.0.0.1 (with the sweep's
    scheduler settings, trajopt.sweep.SCHEDULER_CONFIG, in the environment); yields the
    scheduler's address."""
    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1",
               DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION="1.0")
    log = open(tmp_path / "dask.log", "w")  # noqa: SIM115
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=log,
                              stderr=subprocess.STDOUT)]
    procs.append(subprocess.Popen([dask, "worker", addr, "--nworkers", "2", "--nthreads",
                                   "1", "--host", "127.0.0.1", "--no-dashboard"], env=env,
                                  stdout=log, stderr=subprocess.STDOUT))
    try:
        _wait_workers(addr, 2)
        yield addr
    finally:
        from distributed import Client

        with contextlib.suppress(Exception), Client(addr, timeout=10) as c:
            c.shutdown()  # the scheduler and its workers stop
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()


@pytest.mark.slow  # ~25 s quiet; the 2-worker CLI test covers the cluster path fast
def test_cluster_same_table_as_serial_worker_killed_and_resume(tmp_path, cluster):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # _slow, _killer to workers
    small = load_sweep(_write(tmp_path, SMALL, "small.toml"))
    n = len(small.runs)
    assert n == 8
    ref = run_sweep(small, tmp_path / "serial", serial=True).rows
    assert {r["status"] for r in ref} == {"reached"}

    # 1. the same table on the cluster as serially
    on = run_sweep(small, tmp_path / "cluster", scheduler=cluster)
    assert on.executed == n
    assert same_table(ref, read_table(tmp_path / "cluster")) == []

    # 2. a worker process killed mid-sweep: its run is rescheduled, none is lost
    pids = _wait_workers(cluster, 2)
    pool = ThreadPoolExecutor(1)
    job = pool.submit(run_sweep, small, tmp_path / "killed", scheduler=cluster, solver=_slow)
    _when_done(tmp_path / "killed", 2)
    victim = sorted(pids.values())[0]
    os.kill(victim, signal.SIGKILL)
    at_kill = _runs_done(tmp_path / "killed")
    assert job.result(timeout=120).executed == n
    assert at_kill < n  # the kill landed mid-sweep
    assert same_table(ref, read_table(tmp_path / "killed")) == []

    # 3. interrupted (Ctrl-C) and restarted: the runs done are skipped, none is lost
    f = tmp_path / "interrupted.py"
    f.write_text(SCRIPT)
    p = subprocess.Popen([sys.executable, str(f), str(small.file), str(tmp_path / "resumed"),
                          cluster], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _when_done(tmp_path / "resumed", 2, timeout=90)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode != 0 and "KeyboardInterrupt" in stderr
    time.sleep(1.0)  # runs still executing on the workers finish and are kept
    before = _runs_done(tmp_path / "resumed")
    assert 2 <= before < n
    again = run_sweep(small, tmp_path / "resumed", scheduler=cluster)
    assert again.skipped == before and again.executed == n - before
    assert same_table(ref, read_table(tmp_path / "resumed")) == []

    # 4. a run that kills its worker (each time): recorded as error, the others done
    assert victim not in _wait_workers(cluster, 2).values()  # the nanny restarted it
    kill = load_sweep(_write(tmp_path, 'methods = ["relax"]\n' + "".join(
        f'[[generate]]\nfamily = "positions"\nname = "{n}"\nkind = "antipodal"\nn = 2\n'
        for n in ("ok", "killer", "fine")), "kill.toml"))
    rows = {r["problem"]: r for r in run_sweep(kill, tmp_path / "killer", scheduler=cluster,
                                               solver=_killer).rows}
    assert rows["ok"]["status"] == rows["fine"]["status"] == "reached"
    assert rows["killer"]["status"] == "error"
    assert "killed its worker" in rows["killer"]["message"]


def test_the_cli_on_a_local_cluster_of_two_workers_gives_the_serial_table(tmp_path, capsys):
    f = _write(tmp_path, 'problems = ["head_on_2", "cross_path_2d_2"]\n', "two.toml")
    assert cli.main(["sweep", str(f), "--serial", "--out", str(tmp_path / "serial")]) == 0
    assert cli.main(["sweep", str(f), "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    out = capsys.readouterr().out
    assert "2 runs (2 run now, 0 already done): 2 reached" in out
    assert same_table(read_table(tmp_path / "serial"), read_table(tmp_path / "local")) == []


def test_an_unreachable_scheduler_is_an_input_error(tmp_path, capsys, monkeypatch):
    import trajopt.sweep.scheduler as sweep_mod

    monkeypatch.setattr(sweep_mod, "CONNECT_TIMEOUT_S", 1)
    f = _write(tmp_path, 'problems = ["head_on_2"]\n', "one.toml")
    port = _free_port()  # nothing listens there
    assert cli.main(["sweep", str(f), "--scheduler", f"tcp://127.0.0.1:{port}",
                     "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler" in err and str(f) in err


def test_a_run_that_uses_up_its_time_limit_stops_at_it_with_its_states(tmp_path):
    sw = load_sweep(_write(tmp_path, 'problems = ["crowd_antipodal_2d_100"]\n'
                           'methods = ["relax"]\ntime_limit_s = 0.5\n', "limit.toml"))
    row = run_sweep(sw, tmp_path / "o", serial=True).rows[0]
    # trajopt.solve's own budget (not the kill, 10.5 s after the start): stalled, the
    # states computed until then kept in the result folder
    assert row["status"] == "stalled" and "time limit" in row["message"], row["message"]
    _, arrays = load_result_arrays(tmp_path / "o" / "runs" / row["key"])
    assert arrays["x"].shape[1] == 100


# -- the sweep folder: owned by its sweep, resumed only from whole runs (issue 28) ----------

ONE = 'problems = ["head_on_2"]\nmethods = ["relax"]\n'


def test_one_sweeps_folder_is_never_taken_over_by_another(tmp_path, capsys):
    a = _write(tmp_path, ONE, "a.toml")
    b = _write(tmp_path, ONE.replace("head_on_2", "cross_path_2d_2"), "b.toml")
    out = tmp_path / "o"
    assert cli.main(["sweep", str(a), "--serial", "--out", str(out)]) == 0
    table = (out / "results.parquet").read_bytes()
    capsys.readouterr()
    assert cli.main(["sweep", str(b), "--serial", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out}: field '--out'" in err and "holds the sweep 'a'" in err and "fix:" in err
    assert (out / "results.parquet").read_bytes() == table  # untouched
    with pytest.raises(ProblemError, match="holds the sweep 'a'"):
        run_sweep(load_sweep(b), out, serial=True)  # the API refuses it too
    # the same file edited (a seed more) still owns its folder; so does a copy of its text
    a.write_text(ONE + "seeds = [0, 1]\n")
    assert cli.main(["sweep", str(a), "--serial", "--out", str(out)]) == 0
    copy = _write(tmp_path, a.read_text(), "copy.toml")
    assert run_sweep(load_sweep(copy), out, serial=True).skipped == 1


def test_a_folder_of_other_files_is_not_a_sweep_folder(tmp_path, capsys):
    f = _write(tmp_path, ONE, "a.toml")
    d = tmp_path / "d"
    d.mkdir()
    (d / "notes.txt").write_text("keep")
    assert cli.main(["sweep", str(f), "--serial", "--out", str(d)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"]
    assert cli.main(["sweep", str(f), "--serial", "--out", str(d / "notes.txt")]) == 2
    assert cli.main(["sweep", str(f), "--serial", "--out", str(d / "notes.txt" / "x")]) == 2


@pytest.mark.parametrize("damage", ["summary_list", "summary_no_status", "npz_missing",
                                    "npz_cut", "summary_missing"])
def test_resume_runs_again_a_run_folder_that_holds_no_whole_result(tmp_path, damage):
    f = _write(tmp_path, ONE.replace('"head_on_2"', '"head_on_2", "cross_path_2d_2"'),
               "two.toml")
    sw = load_sweep(f)
    out = tmp_path / "o"
    first = run_sweep(sw, out, serial=True)
    assert first.executed == 2
    folder = out / "runs" / sw.runs[0].key
    npz = folder / "trajectory.npz"
    if damage == "summary_list":
        (folder / "summary.json").write_text("[]")
    elif damage == "summary_no_status":
        (folder / "summary.json").write_text('{"method": "relax"}')
    elif damage == "npz_missing":
        npz.unlink()
    elif damage == "npz_cut":
        npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    else:
        (folder / "summary.json").unlink()
    again = run_sweep(sw, out, serial=True)
    assert (again.executed, again.skipped) == (1, 1)
    assert same_table(first.rows, again.rows) == []
    summary, arrays = load_result_arrays(folder)
    assert summary["status"] == "reached" and arrays["x"].shape[1:] == (2, 2)


def test_a_grid_too_large_is_refused_by_its_count_before_it_is_expanded(tmp_path, capsys,
                                                                        monkeypatch):
    values = "[" + ", ".join(f"{0.001 * i:.3f}" for i in range(1000)) + "]"
    text = ('[[generate]]\nfamily = "positions"\nkind = "antipodal"\nn = 2\n[grid]\n'
            + "".join(f'"{k}" = {values}\n' for k in ("generate.jitter", "team.safety",
                                                       "team.radius")))
    f = _write(tmp_path, text, "big.toml")
    with pytest.raises(ProblemError) as e:  # 10^9 runs: expanding them would need ~TBs
        load_sweep(f)
    assert e.value.field == "grid" and "1,000,000,000 runs" in str(e.value)
    assert "TRAJOPT_MAX_SWEEP_RUNS" in str(e.value)
    assert cli.main(["sweep", str(f), "--serial", "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
    # the limit is the stated one: a sweep of exactly the limit loads, one more does not
    monkeypatch.setenv("TRAJOPT_MAX_SWEEP_RUNS", "4")
    four = _write(tmp_path, ONE + "repetitions = 4\n", "four.toml")
    assert len(load_sweep(four).runs) == 4
    with pytest.raises(ProblemError, match="up to 5 runs"):
        load_sweep(_write(tmp_path, ONE + "repetitions = 5\n", "five.toml"))


@pytest.mark.parametrize("text, field, words", [
    ("time_limit_s = nan", "time_limit_s", "finite"),
    ("time_limit_s = inf", "time_limit_s", "finite"),
    ("time_limit_s = -3", "time_limit_s", "positive"),
    ("time_limit_s = 1e308", "time_limit_s", "at most"),
    ("methods = []", "methods", "names no method"),
    ("workers = 0", "workers", "positive"),
    ("workers = true", "workers", "positive"),
    ('[grid]\n"method.warp.phi_deg" = [90.0]', "method.warp.phi_deg", "no problem of the"),
    ('[grid]\n"method.nlp.tol" = [1e-6]', "method.nlp.tol", "does not run in this sweep"),
    ('[[cases]]\n"method.nlp.tol" = 1e-6', "method.nlp.tol", "does not run in this sweep"),
    ('[grid]\n"generate.n" = [3, 4]', "generate.n", "applies to no run"),
])
def test_sweep_values_that_would_be_ignored_or_run_away_are_input_errors(tmp_path, text,
                                                                         field, words):
    base = ONE if not text.startswith("methods") else 'problems = ["head_on_2"]\n'
    f = _write(tmp_path, base + text + "\n", "bad.toml")
    with pytest.raises(ProblemError) as e:
        load_sweep(f)
    assert e.value.field == field and words in str(e.value), str(e.value)
    assert e.value.file == str(f)


@pytest.mark.parametrize("flags", [["--workers", "0"], ["--workers", "-1"],
                                   ["--time-limit", "-3"], ["--time-limit", "nan"],
                                   ["--time-limit", "inf"], ["--time-limit", "0"]])
def test_sweep_command_line_values_out_of_range_are_exit_2(tmp_path, capsys, flags):
    f = _write(tmp_path, ONE, "a.toml")
    with pytest.raises(SystemExit) as e:
        cli.main(["sweep", str(f), "--serial", "--out", str(tmp_path / "o"), *flags])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flags[0]}: '{flags[1]}' is not a" in err
    assert not (tmp_path / "o").exists()


def test_a_time_limit_past_the_platforms_clock_is_waited_for_in_slices(tmp_path):
    """``select`` takes no timeout past ``time_t``: a limit of 1e308 s must still run."""
    sw = load_sweep(_write(tmp_path, ONE, "a.toml"))
    assert run_sweep(sw, tmp_path / "o", serial=True, time_limit_s=1e308).rows[0][
        "status"] == "reached"


def test_open_says_where_the_page_is_when_no_browser_opens(tmp_path, capsys, monkeypatch):
    import webbrowser

    f = _write(tmp_path, ONE, "a.toml")
    out = tmp_path / "o"
    assert cli.main(["sweep", str(f), "--serial", "--out", str(out)]) == 0
    page = (out / "report.html").resolve()
    for answer in (False, webbrowser.Error("could not locate runnable browser")):
        def no_browser(url, answer=answer):
            if isinstance(answer, Exception):
                raise answer
            return answer

        monkeypatch.setattr(webbrowser, "open", no_browser)
        capsys.readouterr()
        assert cli.main(["report", str(out), "--open"]) == 0
        err = capsys.readouterr().err
        assert "no browser opens here" in err and page.as_uri() in err, err
    monkeypatch.setattr(webbrowser, "open", lambda url: True)
    assert cli.main(["sweep", str(f), "--serial", "--out", str(out), "--open"]) == 0
    assert f"opened {page.as_uri()}" in capsys.readouterr().err
