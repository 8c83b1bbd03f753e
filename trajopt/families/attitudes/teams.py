"""Generated attitude teams (``[generate] kind = "ring_team"``, see docs/attitudes.md).

``n`` spacecraft sit on a ring of radius ``ring_radius`` in the inertial x-y plane
(spacecraft ``i`` at angle ``2π i / n``); each has one camera along body x and one rear
thruster along body −x whose plume every other spacecraft's camera keeps ``keep_out`` from
(4.4.3, ray-sphere intersection with ``sphere_radius``); the team seeks rendezvous on the
complete graph from random start attitudes (uniform on SO(3), from ``seed``).

With ``admissible = true`` (the default) a draw is kept only when every camera clears
every plume by at least ``clearance``, both at the start and at the rendezvous attitude
(the sign-aware mean of the starts, where the team is asked to go); otherwise the
quaternions are drawn again from the same random stream, so a seed always gives the same
team. ``draws`` in the description tells how many draws it took. A team whose consensus
attitude lies inside a cone can never be ``reached`` (the cones are hard, the target is
soft): ``admissible = false`` keeps such teams.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajopt.io.reader import Reader
from trajopt.maths import quaternion as qt

#: Defaults: the inertia and limits of problems/att_4_5_5_consensus_plumes.toml.
INERTIA = (1.2, 1.0, 0.8)
MAX_DRAWS = 10_000


def ring_positions(n: int, radius: float) -> np.ndarray:
    """Positions (n, 3) m on the ring of ``radius`` in the x-y plane."""
    a = 2 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], axis=1)


def random_attitudes(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` attitudes uniform on SO(3) (normalised Gaussian 4-vectors), (n, 4),
    scalar-last with a non-negative scalar part."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:] < 0, -q, q)


def team_cones(positions: np.ndarray, sphere_radius: float, keep_out: float):
    """The plume constraints of a ring team (camera +x against every other rear
    thruster −x) as the judge's :class:`~trajopt.maths.keep_out.Cones`."""
    from trajopt.maths.keep_out import Cones

    n = len(positions)
    pairs = [(i, j) for i in range(n) for j in range(n) if j != i]
    m = len(pairs)
    i = np.array([a for a, _ in pairs], int)
    j = np.array([b for _, b in pairs], int)
    return Cones(kind=np.zeros(m, int), i=i, j=j, camera=np.tile([1.0, 0, 0], (m, 1)),
                 source=np.tile([-1.0, 0, 0], (m, 1)), origin=positions[j],
                 centre=positions[i], radius=np.full(m, sphere_radius),
                 angle=np.full(m, keep_out))


def draw_team(n: int, positions: np.ndarray, sphere_radius: float, keep_out: float,
              seed: int, admissible: bool, clearance: float) -> tuple[np.ndarray, int]:
    """Start attitudes (n, 4) for ``seed`` and the number of draws it took (see the
    module docstring). Raises ValueError when no admissible draw is found."""
    from trajopt.maths.keep_out import margins

    rng = np.random.default_rng(seed)
    cones = team_cones(positions, sphere_radius, keep_out)
    for draw in range(1, MAX_DRAWS + 1):
        q0 = random_attitudes(rng, n)
        if not admissible:
            return q0, draw
        target = np.tile(qt.sign_aware_mean(q0), (n, 1))
        m = margins(cones, np.stack([q0, target]))
        if m.min() >= clearance:
            return q0, draw
    raise ValueError(f"no admissible team in {MAX_DRAWS} draws")


def ring_team(r: Reader) -> dict[str, Any]:
    """The ``ring_team`` generator: TOML-like data in the file's units (module docstring).

    Parameters read from ``[generate]``: ``n`` (>= 2), ``ring_radius`` (length, default
    ``n / 2`` m: neighbours about 3 m apart), ``keep_out`` (angle, default 30 deg),
    ``seed`` (default 0), ``sphere_radius`` (length, default 1 m), ``inertia`` (kg m²),
    ``max_rate`` (angle/s, default 6 deg/s), ``max_torque`` (N m, default 0.1),
    ``dt`` (time, default 0.2 s), ``max_steps`` (default 600), ``goal_tolerance``
    (angle, default 0.25 deg), ``average`` (default ``sign_aware``), ``admissible``
    (default true), ``clearance`` (angle, default 5 deg).
    """
    from trajopt.io.tables import to_file_units

    n = r.int("n", min=2)
    ring = r.float("ring_radius", n / 2.0, unit="length", positive=True)
    keep = r.float("keep_out", float(np.radians(30.0)), unit="angle", positive=True)
    if keep >= np.pi / 2:
        raise r.error("keep_out", "must be below 90 deg (a plume is a cone around a ray)",
                      fix="use e.g. keep_out = 45")
    seed = r.int("seed", 0, min=0)
    radius = r.float("sphere_radius", 1.0, unit="length", positive=True)
    if 2 * ring * np.sin(np.pi / n) <= 2 * radius:
        raise r.error("ring_radius", f"puts neighbours {2 * ring * np.sin(np.pi / n):.3g} m "
                      f"apart, inside each other's spheres of radius {radius:.3g} m",
                      fix=f"use ring_radius > {radius / np.sin(np.pi / n):.3g} m")
    inertia = r.vector("inertia", 3, np.array(INERTIA))
    rate = r.float("max_rate", float(np.radians(6.0)), unit="angle", positive=True)
    torque = r.float("max_torque", 0.1, positive=True)
    dt = r.float("dt", 0.2, unit="time", positive=True)
    steps = r.int("max_steps", 600, min=1)
    tol = r.float("goal_tolerance", float(np.radians(0.25)), unit="angle", positive=True)
    average = r.str("average", "sign_aware", choices=["sign_aware", "arithmetic"])
    admissible = r.bool("admissible", True)
    clearance = r.float("clearance", float(np.radians(5.0)), unit="angle", min=0.0)
    pos = ring_positions(n, ring)
    try:
        q0, draws = draw_team(n, pos, radius, keep, seed, admissible, clearance)
    except ValueError as e:
        raise r.error("keep_out", str(e), fix="use a smaller keep_out or a larger "
                      "ring_radius, or admissible = false") from None
    ang = lambda v: to_file_units(r, v, "angle")  # noqa: E731
    length = lambda v: to_file_units(r, v, "length")  # noqa: E731
    return {
        "description": f"ring_team: {n} spacecraft on a ring of radius {ring:.4g} m, "
                       f"keep-out {np.degrees(keep):.4g} deg, seed {seed}, {draws} draw(s).",
        "quaternion_order": "xyzw",
        "team": {"inertia": [float(v) for v in inertia], "max_rate": ang(rate),
                 "max_torque": float(torque), "sphere_radius": length(radius),
                 "cameras": [[1.0, 0.0, 0.0]]},
        "graph": {"topology": "complete"},
        "consensus": {"protocol": "rendezvous", "average": average,
                      "dt": to_file_units(r, dt, "time"), "max_steps": steps,
                      "goal_tolerance": ang(tol)},
        "spacecraft": [{"name": f"S{i}", "q0": [float(v) for v in q0[i]],
                        "position": length(pos[i]),
                        "thrusters": [{"direction": [-1.0, 0.0, 0.0], "keep_out": ang(keep)}]}
                       for i in range(n)],
    }


GENERATORS = {"ring_team": ring_team}
