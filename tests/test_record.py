"""Rerun recordings: every family records, and what is read back (with Rerun's own reader,
``rerun.chunk.RrdReader``, and its CLI ``rerun rrd verify`` / ``rerun rrd print``) is what
the results hold: positions, radii, obstacles, trails, clearances, cones, quaternions."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import trajopt
from trajopt import record
from trajopt.cli import main
from trajopt.core.progress import Progress, StepState
from trajopt.metrics import evaluate
from trajopt.models.result import Outcome, Result
from trajopt.record.live import LiveRecorder, check_listening
from trajopt.record.read import read_recording

#: Rerun stores positions as float32: relative tolerance of a read-back coordinate.
F32 = 2e-6

OBSTACLES_2D = """
    family = "positions"
    [team]
    radius = 0.1
    safety = 0.05
    [graph]
    topology = "complete"
    [consensus]
    protocol = "leaderless"
    dt = 0.1
    max_steps = 400
    [method]
    default = "consensus"
    [[agents]]
    name = "a"
    start = [0, 0]
    goal = [4, 0]
    [[agents]]
    name = "b"
    start = [4, 1]
    goal = [0, 1]
    [[agents]]
    name = "c"
    start = [2, -2]
    goal = [2, 3]
    [[obstacles]]
    type = "sphere"
    name = "rock"
    center = [6, 6]
    radius = 0.5
    [[obstacles]]
    type = "polygon"
    name = "tri"
    vertices = [[-3, -3], [-2, -3], [-2.5, -2]]
    [[obstacles]]
    type = "box"
    name = "wall"
    lo = [6, -3]
    hi = [7, -1]
"""


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rerun_cli", *args], capture_output=True,
                          text=True, timeout=120)


def recorded(tmp_path: Path, results: list[Result], name: str = "r.rrd"
             ) -> tuple[Path, dict]:
    path = tmp_path / name
    record.record_results(results, path=str(path))
    return path, read_recording(path)


@pytest.fixture(scope="module")
def positions_2d(tmp_path_factory):
    d = tmp_path_factory.mktemp("p2d")
    f = d / "p.toml"
    import textwrap

    f.write_text(textwrap.dedent(OBSTACLES_2D))
    r = trajopt.solve(f)
    path, data = recorded(d, [r])
    return r, path, data


def test_positions_entities_and_values(positions_2d):
    r, path, data = positions_2d
    root = "/consensus"
    K, n, _ = r.x.shape
    for i in range(n):
        v = data[f"{root}/vehicles/{i}"]
        t, pos = v.values("Points3D:positions")
        np.testing.assert_allclose(t, r.t, atol=1e-9)
        got = np.array([p[0] for p in pos])
        np.testing.assert_allclose(got[:, :2], r.x[:, i], rtol=F32, atol=1e-6)
        np.testing.assert_array_equal(got[:, 2], 0.0)  # 2D lies in z = 0
        assert v.static["Points3D:radii"] == pytest.approx([r.radii[i]])
        assert v.static["Points3D:labels"] == [r.problem.agents[i].name]
        safety = data[f"{root}/vehicles/{i}/safety"]
        assert safety.static["Ellipsoids3D:half_sizes"][0] == pytest.approx(
            [r.safety_radii[i]] * 3)
        np.testing.assert_allclose(np.array([c[0] for c in safety.values(
            "Ellipsoids3D:centers")[1]])[:, :2], r.x[:, i], rtol=F32, atol=1e-6)
        goal = data[f"{root}/vehicles/{i}/goal"].static
        centre = np.mean(np.array(goal["Arrows3D:origins"]) + 0.5 * np.array(
            goal["Arrows3D:vectors"]), axis=0)
        np.testing.assert_allclose(centre[:2], r.targets[i], atol=1e-5)
        path_strip = np.array(data[f"{root}/vehicles/{i}/path"].static["LineStrips3D:strips"][0])
        np.testing.assert_allclose(path_strip[:, :2], r.x[:, i], rtol=F32, atol=1e-6)


def test_trails_grow_along_the_path(positions_2d):
    r, _, data = positions_2d
    K = len(r.t)
    for i in range(r.x.shape[1]):
        t, strips = data[f"/consensus/vehicles/{i}/trail"].values("LineStrips3D:strips")
        assert len(t) == min(K, record.scene.TRAIL_FRAMES)
        prev = -1.0
        for tk, s in zip(t, strips, strict=True):
            s = np.array(s[0])
            k = int(round(tk / r.problem.dt))
            # a trail starts at the start and ends where the vehicle is at that instant
            np.testing.assert_allclose(s[0, :2], r.x[0, i], atol=1e-6)
            np.testing.assert_allclose(s[-1, :2], r.x[k, i], atol=1e-5)
            assert len(s) <= record.scene.TRAIL_VERTICES + 1 and tk > prev
            prev = tk


def test_obstacles_as_in_the_problem(positions_2d):
    r, _, data = positions_2d
    sphere, poly, box = (data[f"/consensus/obstacles/{j}"].static for j in range(3))
    assert sphere["Ellipsoids3D:centers"][0] == pytest.approx([6, 6, 0])
    assert sphere["Ellipsoids3D:half_sizes"][0] == pytest.approx([0.5] * 3)
    assert sphere["Ellipsoids3D:labels"] == ["rock"]
    loop = np.array(poly["LineStrips3D:strips"][0])
    np.testing.assert_allclose(loop[:-1, :2], [[-3, -3], [-2, -3], [-2.5, -2]])
    np.testing.assert_allclose(loop[-1], loop[0])  # closed
    centres = np.array(box["Boxes3D:centers"][0]) if "Boxes3D:centers" in box else None
    half = np.array(box["Boxes3D:half_sizes"][0])
    np.testing.assert_allclose(centres[:2] - half[:2], [6, -3])
    np.testing.assert_allclose(centres[:2] + half[:2], [7, -1])


def test_clearance_series_match_the_metrics_and_a_hand_check(positions_2d):
    r, _, data = positions_2d
    t, mc = data["/consensus/metrics/min_clearance"].series()
    np.testing.assert_allclose(t, r.t)
    # the recorded series is the metrics' own continuous check, interval by interval
    assert mc.min() == pytest.approx(r.summary["min_clearance"], rel=1e-12)
    # first sample by hand: closest pair of starts minus the radii sum, or an obstacle
    x0 = r.x[0]
    pairs = [np.linalg.norm(x0[i] - x0[j]) - 0.2 for i in range(3) for j in range(i + 1, 3)]
    rock = [np.linalg.norm(x0[i] - [6, 6]) - 0.5 - 0.1 for i in range(3)]
    _, pc = data["/consensus/metrics/min_pair_clearance"].series()
    assert pc[0] == pytest.approx(min(pairs), rel=1e-9)
    _, oc = data["/consensus/metrics/min_obstacle_clearance"].series()
    assert oc[0] <= min(rock) + 1e-12
    np.testing.assert_allclose(mc, np.minimum(pc, oc))


def test_control_norms_are_the_saturated_steps(positions_2d):
    r, _, data = positions_2d
    limit = r.problem.step_limits / r.problem.dt
    for i in range(r.x.shape[1]):
        t, u = data[f"/consensus/metrics/control_norm/{i}"].series()
        np.testing.assert_allclose(t, r.t[:-1])
        np.testing.assert_allclose(u, np.linalg.norm(np.diff(r.x[:, i], axis=0), axis=1)
                                   / r.problem.dt, rtol=1e-9)
        assert u.max() <= limit[i] * (1 + 1e-9)  # every step saturated at r*/2


def test_rerun_cli_verifies_and_prints(positions_2d):
    _, path, _ = positions_2d
    v = rerun_cli("rrd", "verify", str(path))
    assert v.returncode == 0, v.stderr
    p = rerun_cli("rrd", "print", "--help")
    if p.returncode == 0:
        out = rerun_cli("rrd", "print", str(path))
        assert out.returncode == 0
        assert "/consensus/vehicles/0" in out.stdout + out.stderr


def test_one_timeline_no_wall_clock(positions_2d):
    import rerun as rr

    _, path, _ = positions_2d
    timelines = set()
    for chunk in rr.chunk.RrdReader(str(path)).stream().collect().stream():
        timelines.update(chunk.timeline_names)
    assert timelines == {record.TIMELINE}


def test_compare_has_one_tree_per_method_and_a_blueprint(tmp_path, positions_2d):
    import rerun as rr

    r, _, _ = positions_2d
    moved = dataclasses.replace(r, method="shifted", x=r.x + [0.0, 0.5])
    evaluate(moved)
    path, data = recorded(tmp_path, [r, moved])
    roots = {ep.split("/")[1] for ep in data}
    assert roots == {"consensus", "shifted"}
    _, a = data["/consensus/vehicles/1"].values("Points3D:positions")
    _, b = data["/shifted/vehicles/1"].values("Points3D:positions")
    np.testing.assert_allclose(np.array(b)[:, 0, 1] - np.array(a)[:, 0, 1], 0.5, atol=1e-5)
    assert "shifted" in data["/shifted/summary"].static["TextDocument:text"][0]
    assert rr.chunk.RrdReader(str(path)).blueprints(), "the layout travels with the file"
    # the same method twice gets distinct roots
    _, twice = recorded(tmp_path, [r, r], "twice.rrd")
    assert {ep.split("/")[1] for ep in twice} == {"consensus", "consensus_2"}


def test_3d_positions_keep_z(tmp_path):
    r = trajopt.solve("cross_path_3d_2", "consensus")
    _, data = recorded(tmp_path, [r])
    _, pos = data["/consensus/vehicles/0"].values("Points3D:positions")
    np.testing.assert_allclose(np.array(pos)[:, 0], r.x[:, 0], rtol=F32, atol=1e-6)


def test_a_failed_single_sample_result_records(tmp_path, positions_2d):
    r, _, _ = positions_2d
    bad = Result(problem=r.problem, method="broken", outcome=Outcome.ERROR, t=np.zeros(1),
                 x=r.x[:1], radii=r.radii, safety_radii=r.safety_radii, message="boom")
    evaluate(bad)
    _, data = recorded(tmp_path, [bad])
    assert len(data["/broken/vehicles/0"].times) == 1
    assert "error" in data["/broken/summary"].static["TextDocument:text"][0]


def test_sphere_family(tmp_path):
    from trajopt.record.sphere import cone_circle

    p = trajopt.load("sphere_rendezvous_t2")
    K = 20
    s = np.linspace(0, 1, K)[:, None, None]
    x = (1 - s) * p.starts[None] + s * p.target[None]
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    axis = np.array([0.0, 0.0, 1.0])
    cone = type("Cone", (), {"name": "nfz", "axis": axis, "half_angle": math.radians(10)})()
    prob = dataclasses.replace(p, obstacles=(cone,))
    r = Result(problem=prob, method="slerp", outcome=Outcome.CONVERGED, t=np.arange(K) * 0.1,
               x=x, targets=p.target)
    evaluate(r)
    _, data = recorded(tmp_path, [r])
    assert data["/slerp/sphere"].static["Ellipsoids3D:half_sizes"][0] == pytest.approx([1] * 3)
    _, pos = data["/slerp/vehicles/3"].values("Points3D:positions")
    np.testing.assert_allclose(np.array(pos)[:, 0], x[:, 3], rtol=F32, atol=1e-6)
    rim = np.array(data["/slerp/obstacles/0/boundary"].static["LineStrips3D:strips"][0])
    np.testing.assert_allclose(rim @ axis, math.cos(math.radians(10)), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rim, axis=1), 1.0, atol=1e-6)
    fan = data["/slerp/obstacles/0/fan"].static["LineStrips3D:strips"]
    assert all(np.allclose(seg[0], 0.0) for seg in fan) and len(fan) > 4
    t, m = data["/slerp/metrics/min_obstacle_margin"].series()
    angles = np.arccos(np.clip(x @ axis, -1, 1)) - math.radians(10)
    assert m[0] == pytest.approx(angles[0].min(), abs=1e-9)
    assert m.min() == pytest.approx(r.summary["min_obstacle_margin"], abs=1e-12)
    assert np.all(m <= angles[1:].min(axis=1).max() + 1e-9)
    assert cone_circle(axis, 0.3).shape == (record.sphere.CIRCLE_VERTICES + 1, 3)


ATTITUDES = """
    family = "attitudes"
    units = { angle = "deg", length = "m", time = "s" }
    [team]
    cameras = [[1, 0, 0]]
    sphere_radius = 1.0
    [consensus]
    protocol = "independent"
    dt = 0.2
    max_steps = 5
    [[spacecraft]]
    name = "A"
    q0 = [0, 0, 0.3826834, 0.9238795]
    goal = [0, 0, -0.3826834, 0.9238795]
    position = [0, 0, 0]
    [[spacecraft]]
    name = "B"
    q0 = [0, 0, 0, 1]
    goal = [0, 0, 0, 1]
    position = [3, 0, 0]
    [[spacecraft.thrusters]]
    direction = [-1, 0, 0]
    keep_out = 20
"""


def test_attitudes_family(tmp_path, write_problem):
    from scipy.spatial.transform import Rotation, Slerp

    p = trajopt.load(write_problem(ATTITUDES))
    K = 11
    t = np.linspace(0, 2, K)
    rots = Rotation.from_quat(np.stack([p.q0[0], p.goals[0]]))
    q = np.stack([Slerp([0, 2], rots)(t).as_quat(), np.tile(p.q0[1], (K, 1))], axis=1)
    r = Result(problem=p, method="slerp", outcome=Outcome.CONVERGED, t=t, q=q,
               targets=p.goals, arrays={"w": np.zeros((K, 2, 3)), "tau": np.ones((K, 2, 3))})
    evaluate(r)
    _, data = recorded(tmp_path, [r])
    sc = data["/slerp/spacecraft/0"]
    _, quats = sc.values("Transform3D:quaternion")
    np.testing.assert_allclose(np.array(quats)[:, 0], q[:, 0], atol=1e-6)  # xyzw as ours
    _, trans = data["/slerp/spacecraft/1"].values("Transform3D:translation")
    np.testing.assert_allclose(np.array(trans)[:, 0], np.tile([3, 0, 0], (K, 1)))
    cam = np.array(data["/slerp/spacecraft/0/cameras"].static["Arrows3D:vectors"])
    np.testing.assert_allclose(cam[0] / np.linalg.norm(cam[0]), [1, 0, 0])
    thr = np.array(data["/slerp/spacecraft/1/thrusters"].static["Arrows3D:vectors"])
    np.testing.assert_allclose(thr[0] / np.linalg.norm(thr[0]), [-1, 0, 0])
    # B's plume points at A along -x: obstacle vector +x from A, A's camera swings through
    # it, so the margin is the camera's angle from +x minus 20 degrees
    yaw = Rotation.from_quat(q[:, 0]).apply([1, 0, 0])
    expect = np.arccos(np.clip(yaw @ [1, 0, 0], -1, 1)) - math.radians(20)
    tm, m = data["/slerp/metrics/cone_margin/0"].series()
    np.testing.assert_allclose(m, expect, atol=1e-9)
    _, mm = data["/slerp/metrics/min_cone_margin"].series()
    np.testing.assert_allclose(mm, expect, atol=1e-9)
    # the summary subsamples inside intervals, so it can only be lower
    assert math.radians(r.summary["min_cone_margin_deg"]) <= m.min() + 1e-12
    _, fans = data["/slerp/cones/0"].values("LineStrips3D:strips")
    first = np.array(fans[0][0])
    np.testing.assert_allclose(first[0], [0, 0, 0], atol=1e-9)  # drawn at A
    tip = first[1] / np.linalg.norm(first[1])
    assert math.degrees(math.acos(tip @ [1, 0, 0])) == pytest.approx(20, abs=1e-4)
    _, err = data["/slerp/metrics/attitude_error/0"].series()
    assert err[0] == pytest.approx(math.radians(90), abs=1e-6) and err[-1] < 1e-6
    _, tau = data["/slerp/metrics/control_norm/1"].series()
    np.testing.assert_allclose(tau, math.sqrt(3))


def test_tracking_family(tmp_path):
    p = trajopt.load("track_a61_waypoints")
    r = trajopt.solve(p)
    path, data = recorded(tmp_path, [r])
    root = f"/{r.method}"
    ref = np.asarray(r.arrays["x_ref"])
    _, err = data[f"{root}/metrics/tracking_error/0"].series()
    np.testing.assert_allclose(err, np.linalg.norm(r.x[:, 0] - ref[:, 0], axis=-1))
    strip = np.array(data[f"{root}/vehicles/0/reference"].static["LineStrips3D:strips"][0])
    np.testing.assert_allclose(strip[:, : ref.shape[-1]], ref[:, 0], rtol=F32, atol=1e-5)
    _, now = data[f"{root}/vehicles/0/reference/now"].values("Points3D:positions")
    assert len(now) == len(r.t)
    _, u = data[f"{root}/metrics/control_norm/0"].series()
    np.testing.assert_allclose(u, np.linalg.norm(r.arrays["u"][:, 0], axis=-1)[: len(u)])
    # the flight's u is the PID's acceleration command: its legend says m/s², not m/s
    legend = data[f"{root}/metrics/control_norm/0"].static["SeriesLines:names"]
    assert legend == [f"{root.strip('/')} |u| {p.agents[0].name} (m/s²)"], legend


def test_progress_report_contract():
    seen: list[StepState] = []
    prog = Progress(on_step=seen.append, method="m")
    assert prog.wants_states
    x = np.ones((2, 2))
    prog.report(0, 0.0, x=x)
    x[:] = 5  # the hook got a copy
    assert seen[0].values["x"][0, 0] == 1 and seen[0].method == "m"
    with pytest.raises(ValueError):
        seen[0].values["x"][0, 0] = 2  # read-only
    Progress().report(1, 0.1, x=x)  # no hook: nothing happens


def test_live_states_are_the_result(tmp_path):
    import rerun as rr

    p = trajopt.load("formation_wedge_lf")
    rec = record.new_recording()
    rec.save(tmp_path / "live.rrd")
    hook = LiveRecorder(p, rec, record.log_scene)
    states: list[StepState] = []

    def both(s: StepState) -> None:
        states.append(s)
        hook(s)

    r = trajopt.solve(p, "consensus", on_step=both)
    rec.flush()
    rec.disconnect()
    assert [s.k for s in states] == list(range(len(r.t)))
    np.testing.assert_allclose(np.array([s.values["x"] for s in states]), r.x)
    np.testing.assert_allclose([s.t for s in states], r.t)
    data = read_recording(tmp_path / "live.rrd")
    _, pos = data["/consensus/vehicles/2"].values("Points3D:positions")
    np.testing.assert_allclose(np.array(pos)[:, 0, :2], r.x[:, 2], rtol=F32, atol=1e-6)
    assert "Points3D:labels" in data["/consensus/vehicles/2"].static  # the scene came first
    assert hook.count == len(r.t)
    del rr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _end_process_group(proc: subprocess.Popen) -> None:
    """Stop ``proc`` and every process it started (``python -m rerun_cli`` runs the viewer
    binary as a child, which a plain ``terminate`` of the wrapper left running), and check
    that none is left."""
    pgid = proc.pid  # started with start_new_session=True: its own process group
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGTERM)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(pgid, signal.SIGKILL)
        proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while True:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        if time.monotonic() > deadline:
            os.killpg(pgid, signal.SIGKILL)
            raise AssertionError("a process of the viewer's group outlived the test")
        time.sleep(0.1)


def test_stream_to_a_running_viewer(tmp_path, monkeypatch, capsys):
    port = _free_port()
    out = tmp_path / "received.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "rerun_cli", "--serve-grpc", "--bind",
                             "127.0.0.1", "--port", str(port), "--save", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + 30
        while True:
            try:
                check_listening(url, 1.0)
                break
            except record.RecordingError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.2)
        monkeypatch.setenv(record.STREAM_URL_ENV, url)
        assert main(["solve", "formation_wedge_lf", "--method", "consensus", "--stream",
                     "--record", str(tmp_path / "file.rrd")]) == 0
        saved = read_recording(tmp_path / "file.rrd")
        t_file, _ = saved["/consensus/vehicles/0"].values("Points3D:positions")
        # the receiver writes what it gets as it arrives; on a loaded machine that lags,
        # so wait (bounded) for the whole stream before stopping it
        deadline = time.monotonic() + 30
        while True:
            try:
                streamed = read_recording(out)
                t_live, _ = streamed["/consensus/vehicles/0"].values("Points3D:positions")
                if len(t_live) >= 2 * len(t_file) or time.monotonic() > deadline:
                    break
            except Exception:  # a file still being written may not parse yet
                if time.monotonic() > deadline:
                    raise
            time.sleep(0.25)
    finally:
        _end_process_group(proc)
    # live states plus the final result, in one recording; the file has the final only
    assert len(t_live) == 2 * len(t_file)
    assert set(saved) <= set(streamed)


def test_stream_without_a_viewer_fails_before_solving(monkeypatch, capsys):
    monkeypatch.setenv(record.STREAM_URL_ENV, f"rerun+http://127.0.0.1:{_free_port()}/proxy")
    assert main(["solve", "formation_wedge_lf", "--stream"]) == 1
    err = capsys.readouterr().err
    assert "no Rerun viewer is listening" in err and "rerun" in err


def test_cli_record_and_view(tmp_path, monkeypatch, capsys):
    out = tmp_path / "c.rrd"
    assert main(["compare", "formation_wedge_lf", "--methods", "consensus", "--record",
                 str(out)]) == 0
    assert out.is_file() and not list(out.parent.glob(".*tmp"))
    capsys.readouterr()
    assert main(["view", str(out), "--print"]) == 0
    listing = capsys.readouterr().out
    assert "/consensus/vehicles/4/trail" in listing and "sim" not in listing.split()[0]
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["view", str(out)]) == 1
    assert "--web" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.rrd")]) == 2


def test_unwritable_path_and_empty_results(tmp_path, positions_2d):
    r, _, _ = positions_2d
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(record.RecordingError):
        record.record_results([r], path=str(blocker / "x.rrd"))
    with pytest.raises(record.RecordingError):
        record.record_results([], path=str(tmp_path / "y.rrd"))
    assert not (tmp_path / "y.rrd").exists()


def test_an_unknown_family_gets_its_trajectory_logged(tmp_path):
    from trajopt.models.problem import Problem

    p = Problem(name="odd", family="unknown")
    t = np.arange(4) * 0.5
    x = np.random.default_rng(1).normal(size=(4, 2, 3))
    q = np.tile([0.0, 0.0, math.sin(0.3), math.cos(0.3)], (4, 3, 1))
    rx = Result(problem=p, method="mx", outcome=Outcome.CONVERGED, t=t, x=x)
    rq = Result(problem=p, method="mq", outcome=Outcome.CONVERGED, t=t, q=q)
    _, data = recorded(tmp_path, [rx, rq])
    _, pos = data["/mx/vehicles/1"].values("Points3D:positions")
    np.testing.assert_allclose(np.array(pos)[:, 0], x[:, 1], rtol=F32, atol=1e-6)
    assert len(data["/mx/vehicles/1/trail"].times) == 4
    _, quats = data["/mq/spacecraft/2"].values("Transform3D:quaternion")
    np.testing.assert_allclose(np.array(quats)[:, 0], q[:, 2], atol=1e-7)


def test_live_attitudes_log_frames(tmp_path, write_problem):
    p = trajopt.load(write_problem(ATTITUDES))
    rec = record.new_recording()
    rec.save(tmp_path / "att_live.rrd")
    hook = LiveRecorder(p, rec, record.log_scene)
    prog = Progress(on_step=hook, method="live_att")
    for k in range(3):
        prog.report(k, 0.2 * k, q=p.q0)
    rec.flush()
    rec.disconnect()
    data = read_recording(tmp_path / "att_live.rrd")
    t, quats = data["/live_att/spacecraft/0"].values("Transform3D:quaternion")
    np.testing.assert_allclose(t, [0, 0.2, 0.4])
    np.testing.assert_allclose(np.array(quats)[:, 0], np.tile(p.q0[0], (3, 1)), atol=1e-7)
    assert "/live_att/spacecraft/1/thrusters" in data  # the static scene came first


def test_sphere_solve_records_the_metrics_margins(tmp_path):
    r = trajopt.solve("sphere_formation_t2")
    _, data = recorded(tmp_path, [r])
    t, m = data[f"/{r.method}/metrics/min_clearance"].series()
    np.testing.assert_allclose(t, r.t)
    assert m.min() == pytest.approx(r.summary["min_clearance"], rel=1e-12)
    _, pos = data[f"/{r.method}/vehicles/0"].values("Points3D:positions")
    np.testing.assert_allclose(np.linalg.norm(np.array(pos)[:, 0], axis=1), 1.0, atol=1e-6)
