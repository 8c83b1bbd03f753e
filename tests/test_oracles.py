"""The test suite is self-contained: its oracles are in the repository, and the bundled
thesis problems hold the numbers the thesis prints."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from oracles import THESIS, thesis

import trajopt
from trajopt.maths import quaternion as qt
from trajopt.maths.sphere_geometry import normalize

ROOT = Path(__file__).resolve().parents[1]
#: what reads outside the repository: the reference folder beside it, or an absolute
#: path into the machine's work tree
OUTSIDE = re.compile(r"""(\.\./shared|["']shared["']|["']/work/|parent\.parent\s*/\s*["']shared)""")


def test_the_oracle_file_has_provenance_and_every_experiment():
    import json

    data = json.loads(THESIS.read_text())
    assert "Okoloko" in data["_provenance"]["source"]
    for key in ("4.5.1_attitude_rendezvous", "4.5.5_consensus_with_plume_avoidance",
                "5.6.1_sphere_rendezvous", "5.6.3_no_fly_zones", "A.6.1_waypoints",
                "3.5_soccer", "3.5.4_uavs"):
        assert thesis(key)


def test_a_missing_oracle_fails_loudly():
    with pytest.raises(KeyError, match="no thesis oracle 'nope'"):
        thesis("nope")


@pytest.mark.parametrize("sub", ["trajopt", "tests", "benchmarks", "examples", "docs"])
def test_nothing_reads_outside_the_repository(sub):
    me = Path(__file__).resolve()
    hits = []
    for f in (ROOT / sub).rglob("*"):
        if f.suffix not in (".py", ".md", ".toml", ".sh") or f.resolve() == me:
            continue
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{f.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_bundled_attitude_starts_are_the_thesis_quaternions():
    for name, key in (("att_4_5_1_rendezvous", "4.5.1_attitude_rendezvous"),
                      ("att_4_5_5_consensus_plumes", "4.5.5_consensus_with_plume_avoidance")):
        printed = np.array(thesis(key)["q0"], float)
        q0 = trajopt.load(name).q0
        assert np.allclose(q0, printed / np.linalg.norm(printed, axis=1, keepdims=True),
                           atol=1e-12)
        # and the published final is the normalised arithmetic mean of the printed starts
        mean = qt.arithmetic_mean(q0)
        assert np.abs(qt.canonical(mean) - np.array(thesis(key)["published_final"])).max() < 1e-3


def test_bundled_sphere_files_are_the_thesis_coordinates():
    ref = thesis("5.6.1_sphere_rendezvous")
    assert np.allclose(trajopt.load("sphere_rendezvous_t2").starts, normalize(np.array(ref["x0"])))
    ref = thesis("5.6.3_no_fly_zones")
    p = trajopt.load("sphere_no_fly_zones")
    assert np.allclose(p.starts, normalize(np.array(ref["x0"], float)), atol=1e-12)
    assert np.allclose(p.goals, normalize(np.array(ref["xf"], float)), atol=1e-12)


def test_bundled_waypoint_file_is_the_thesis_a61():
    ref = thesis("A.6.1_waypoints")
    p = trajopt.load("track_a61_waypoints")
    assert np.allclose(p.starts[0], ref["x0"])
    # the drone visits the printed waypoints in order, then returns to its start
    assert np.allclose(p.waypoints[0][:-1], ref["waypoints"])
    assert np.allclose(p.waypoints[0][-1], ref["x0"])
