"""Load-time keep-out checks of the ``attitudes`` family (``trajopt check``).

A start attitude inside a keep-out cone leaves no admissible manoeuvre (the camera is in
the plume before the first step), so the file is rejected. The whole geometry is known at
the start (every ``q0`` and position is in the file). For goals only the fixed inertial
``[[keep_out]]`` directions are known at load time: where the other spacecraft's plumes
and cameras point when a spacecraft arrives depends on the run (in 4.5.4 the thesis lets
SC1's plume hold SC2 off its goal on purpose), so those are left to the planners.
The cones are measured with the judge's geometry (:mod:`trajopt.maths.keep_out`).
"""

from __future__ import annotations

import numpy as np

from trajopt.io.reader import Reader


def _what(p, spec) -> str:
    if spec.kind == "inertial":
        return f"the inertial keep-out direction {np.round(spec.vector, 4).tolist()}"
    other = p.spacecraft[spec.j].name
    if spec.kind == "attitude":
        return f"the attitude of '{other}'"
    return f"the {'plume of thruster' if spec.kind == 'plume' else 'camera'} {spec.source} " \
           f"of '{other}'"


def check_cones(r: Reader, p) -> None:
    """Raise a ProblemError naming ``spacecraft[i].q0`` (or ``.goal``) when a start (or a
    goal, against inertial keep-outs) lies inside a keep-out cone."""
    if not p.cones:
        return
    from trajopt.maths.keep_out import cones_of, margins

    cones = cones_of(p)
    m = margins(cones, p.q0[None])[0]
    if m.min() < 0:
        k = int(np.argmin(m))
        spec = p.cones[k]
        me = p.spacecraft[spec.i]
        part = "attitude" if spec.kind == "attitude" else f"camera {spec.camera}"
        raise r.error(f"spacecraft[{spec.i}].q0",
                      f"puts {part} of '{me.name}' {np.degrees(-m[k]):.3g} deg inside its "
                      f"{np.degrees(spec.angle):.3g} deg keep-out cone around "
                      f"{_what(p, spec)} at the start",
                      fix="turn the start attitude away from the cone, move the spacecraft "
                      "(position), or lower the keep-out angle")
    inertial = np.flatnonzero(cones.kind == 2)
    for i, s in enumerate(p.spacecraft):
        rows = inertial[cones.i[inertial] == i]
        if s.goal is None or not rows.size:
            continue
        q = np.array(p.q0)
        q[i] = s.goal
        mg = margins(cones, q[None])[0][rows]
        if mg.min() < 0:
            spec = p.cones[int(rows[int(np.argmin(mg))])]
            raise r.error(f"spacecraft[{i}].goal",
                          f"puts camera {spec.camera} of '{s.name}' "
                          f"{np.degrees(-mg.min()):.3g} deg inside its "
                          f"{np.degrees(spec.angle):.3g} deg keep-out cone around "
                          f"{_what(p, spec)}: the goal can never be reached",
                          fix="choose a goal whose cameras clear every [[keep_out]] direction")
