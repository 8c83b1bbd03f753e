"""The ``[generate]`` kinds of the positions family (:data:`GENERATORS`: ``antipodal`` and
``random_swap``, see docs/problem-format.md) and the team geometry they share with the
problems built in code (:mod:`trajopt.scenarios`): :func:`circle_points`,
:func:`fibonacci_points`, :func:`antipodal_radius`, :func:`sample_points` and the tables of
:func:`team_document`.

A generator returns the TOML-like data of a team (what a file would say), which the loader
then validates like any file. The crowd kinds differ from :mod:`trajopt.scenarios`' two
functions only where the crowd benchmark asks: closest starts exactly ``spacing`` apart,
speed and step bound given, and a goal-seeking gain.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from trajopt.core.units import UNIT_KINDS
from trajopt.io.reader import Reader
from trajopt.io.tables import to_file_units
from trajopt.models.problem import DETECTION, MARGIN


def sample_points(rng: np.random.Generator, n: int, dim: int, half: float, spacing: float,
                  tries: int = 200_000) -> np.ndarray:
    """``n`` points uniform in ``[-half, half]^dim`` at least ``spacing`` apart (sequential
    rejection: each draw is kept when it is more than ``spacing`` from every kept point),
    shape (n, dim), metres. Raises ``ValueError`` when ``tries`` draws do not suffice."""
    pts = np.empty((n, dim))
    m = 0
    for _ in range(tries):
        if m == n:
            break
        p = rng.uniform(-half, half, dim)
        if m == 0 or np.sqrt(((pts[:m] - p) ** 2).sum(axis=1)).min() > spacing:
            pts[m] = p
            m += 1
    if m < n:
        raise ValueError(f"could not place {n} points {spacing} m apart in a box of side "
                         f"{2 * half:g} m; lower the density")
    return pts


def circle_points(n: int, angles: np.ndarray | None = None) -> np.ndarray:
    """``n`` points evenly on the unit circle (angle ``2 pi k / n``; or at ``angles``,
    radians), shape (n, 2)."""
    ang = 2 * np.pi / n * np.arange(n) if angles is None else angles
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def fibonacci_points(n: int) -> np.ndarray:
    """``n`` Fibonacci points on the unit sphere (z = 1 - (2k + 1)/n, golden-angle
    azimuth), shape (n, 3). The set is symmetric under x -> -x only up to the azimuth
    sequence, so the antipodes (the swap's goals) are not starts in general."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    az = np.pi * (1 + 5 ** 0.5) * k
    return np.stack([np.sqrt(1 - z ** 2) * np.cos(az), np.sqrt(1 - z ** 2) * np.sin(az), z],
                    axis=1)


def nearest_neighbour_distance(points: np.ndarray) -> float:
    """The smallest distance between two of ``points`` (m, d) (k-d tree), in their unit."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=2)
    return float(d[:, 1].min())


def antipodal_radius(n: int, dim: int, spacing: float) -> float:
    """Radius of the circle (2D) or Fibonacci shell (3D) on which the closest two of ``n``
    starts are exactly ``spacing`` apart, metres: ``spacing / (2 sin(pi / n))`` in 2D;
    in 3D ``spacing / d_nn(n)``, with ``d_nn`` the nearest-neighbour distance of the
    unit-sphere Fibonacci points, measured with a k-d tree (about ``3.1 / sqrt(n)``)."""
    if dim == 2:
        return spacing / (2 * np.sin(np.pi / n))
    return spacing / nearest_neighbour_distance(fibonacci_points(n))


def team_document(starts: np.ndarray, goals: np.ndarray, *, radius: float, safety: float,
                  dt: float, max_steps: int, bias: float, gain: float | None = None,
                  max_step: float | None = None) -> dict[str, Any]:
    """The ``team``/``agents``/``graph``/``consensus`` tables (SI) of a reconfiguration:
    leaderless protocol (3.4.2) on the complete graph, every agent to its own goal."""
    team: dict[str, Any] = {"radius": radius, "safety": safety}
    if max_step is not None:
        team["max_step"] = max_step
    consensus: dict[str, Any] = {"protocol": "leaderless", "dt": dt, "bias": bias,
                                 "max_steps": max_steps}
    if gain is not None:
        consensus["gain"] = gain
    return {
        "team": team,
        "agents": [{"start": [float(v) for v in s], "goal": [float(v) for v in g]}
                   for s, g in zip(starts, goals, strict=True)],
        "graph": {"topology": "complete"},
        "consensus": consensus,
    }


# -- [generate] generators of the positions family (docs/problem-format.md) ---------------

#: Largest team a generator builds by default (the complete graph is dense: n^2 entries),
#: also the family's limit for a file's team (``PositionsFamily.max_agents``);
#: ``TRAJOPT_MAX_AGENTS`` raises both (:func:`trajopt.core.limits.max_agents`).
MAX_GENERATED = 2000


def _to_file(doc: dict[str, Any], r: Reader) -> dict[str, Any]:
    """The SI tables of :func:`team_document` in the file's units (lengths, dt)."""
    team = {k: to_file_units(r, v, "length") for k, v in doc["team"].items()}
    agents = [{k: to_file_units(r, v, "length") for k, v in a.items()} for a in doc["agents"]]
    consensus = dict(doc["consensus"], dt=to_file_units(r, doc["consensus"]["dt"], "time"))
    return {**doc, "team": team, "agents": agents, "consensus": consensus}


def _team_params(r: Reader) -> dict[str, Any]:
    """The parameters both generators share: n, dim, radius, safety, spacing, speed /
    max_step / dt, seed (SI)."""
    from trajopt.core.limits import max_agents

    n = r.int("n", min=2, max=max_agents(MAX_GENERATED))
    dim = r.int("dim", 2, min=2, max=3)
    radius = r.float("radius", 0.09, unit="length", positive=True)
    safety = r.float("safety", 0.1 * radius, unit="length", min=0.0)
    r.raw("spacing", None), r.raw("spacing_radii", None)  # both known, for typo hints
    if r.has("spacing") and r.has("spacing_radii"):
        raise r.error("spacing_radii", "cannot be given together with 'spacing'",
                      fix="keep one: spacing in metres (the file's length unit) or "
                      "spacing_radii as a multiple of radius")
    key = "spacing" if r.has("spacing") else "spacing_radii"
    spacing = (r.float("spacing", unit="length", positive=True) if key == "spacing"
               else r.float("spacing_radii", 3.0, positive=True) * radius)
    if spacing <= 2 * radius:
        raise r.error(key, f"gives {spacing:.4g} m between neighbouring vehicles, which is not "
                      f"more than 2 radius = {2 * radius:.4g} m: they would overlap",
                      fix="use spacing > 2 radius (spacing_radii > 2); the standard crowd "
                      "case is spacing_radii = 3")
    # the file's [team] safety_meaning (validated by the family's parser) decides what the
    # generated starts must clear: r* + E where E is a kept margin (the default), r* where
    # it is the thesis's detection width
    meaning = r.context.get("team", {}).get("safety_meaning", MARGIN)
    kept = radius + safety if meaning != DETECTION else radius
    if meaning != DETECTION and spacing < 2 * kept:
        raise r.error(key, f"gives {spacing:.4g} m between neighbouring vehicles, less than "
                      f"2 (radius + safety) = {2 * kept:.4g} m: their safety "
                      "radii r* + E, which every method keeps, would overlap at the start",
                      fix="use spacing >= 2 (radius + safety) (spacing_radii >= "
                      f"{2 * kept / radius:.4g}), a smaller safety, or [team] "
                      'safety_meaning = "detection" (E as the thesis\'s detection width)')
    given = [k for k in ("speed", "max_step", "dt") if r.has(k)]
    if len(given) == 3:
        raise r.error("dt", "speed, max_step and dt are all given, but max_step = speed dt "
                      "fixes one of them", fix="give at most two of speed, max_step and dt")
    time_unit = UNIT_KINDS["time"][r.units["time"]]
    speed = r.float("speed", None, unit="length", positive=True)
    speed = None if speed is None else speed / time_unit
    if speed is not None:
        r.check_si("speed", [speed])  # length / time: km / ms is 1e6 m/s per unit
    max_step = r.float("max_step", None, unit="length", positive=True)
    dt = r.float("dt", None, unit="time", positive=True)
    if dt is None:
        speed = 1.0 if speed is None else speed
        max_step = 0.5 * radius if max_step is None else max_step
        dt = max_step / speed
    elif speed is not None:
        max_step = speed * dt
    else:
        max_step = 0.5 * radius if max_step is None else max_step
        speed = max_step / dt
    seed = r.int("seed", 0, min=0)
    return dict(n=n, dim=dim, radius=radius, safety=safety, kept=kept, spacing=spacing,
                speed=speed, max_step=max_step, dt=dt, seed=seed)


def _crowd_document(r: Reader, q: dict[str, Any], starts: np.ndarray, goals: np.ndarray,
                    text: str) -> dict[str, Any]:
    """The generated tables: leaderless (3.4.2) on the complete graph with a small bias
    (0.1 / n), gain 1 / (2 dt) (the step stays saturated at max_step until the vehicle is
    within 2 max_step of its goal), a budget of 20 straight-line flights (at least 1000
    steps)."""
    n = len(starts)
    flight = float(np.linalg.norm(goals - starts, axis=1).max()) / q["max_step"]
    doc = team_document(starts, goals, radius=q["radius"], safety=q["safety"], dt=q["dt"],
                        max_steps=max(1000, int(np.ceil(20 * flight))), bias=0.1 / n,
                        gain=0.5 / q["dt"], max_step=q["max_step"])
    out = _to_file(doc, r)
    out["description"] = (f"{text}; r* = {q['radius']:.4g} m, E = {q['safety']:.4g} m, "
                          f"speed {q['speed']:.4g} m/s (max_step {q['max_step']:.4g} m per "
                          f"dt = {q['dt']:.4g} s)")
    return out


def generate_antipodal(r: Reader) -> dict[str, Any]:
    """``kind = "antipodal"``: ``n`` vehicles evenly on a circle (2D) or Fibonacci shell
    (3D) whose radius (:func:`antipodal_radius`) puts the closest starts exactly
    ``spacing`` apart, each flying to the opposite point. ``jitter`` (length, default 0)
    moves each start by a seeded random vector uniform in the ball of that radius (the
    goals stay the exact antipodes of the unjittered starts)."""
    q = _team_params(r)
    n, dim, spacing = q["n"], q["dim"], q["spacing"]
    jitter = r.float("jitter", 0.0, unit="length", min=0.0)
    gap = spacing - 2 * q["kept"]  # what two neighbours' kept radii leave between them
    if 2 * jitter >= gap:
        raise r.error("jitter", f"is {jitter:.4g} m: two jittered starts could enter each "
                      f"other's kept radii (the gap between neighbours' kept radii is "
                      f"{gap:.4g} m)", fix=f"use jitter < {gap / 2:.4g} m")
    ring = antipodal_radius(n, dim, spacing)
    unit = circle_points(n) if dim == 2 else fibonacci_points(n)
    goals = -ring * unit
    starts = ring * unit
    if jitter > 0:
        rng = np.random.default_rng(q["seed"])
        v = rng.normal(size=(n, dim))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        starts = starts + v * (jitter * rng.uniform(size=(n, 1)) ** (1.0 / dim))
    shape = "circle" if dim == 2 else "Fibonacci shell"
    return _crowd_document(r, q, starts, goals,
                           f"Antipodal swap: {n} vehicles on a {shape} of radius {ring:.4g} m "
                           f"(closest starts {spacing:.4g} m apart), each to the opposite "
                           f"point" + (f", starts jittered by up to {jitter:.3g} m"
                                       if jitter else ""))


def generate_random_swap(r: Reader) -> dict[str, Any]:
    """``kind = "random_swap"``: starts and goals drawn uniformly (seeded: starts first,
    then goals) in a square/cube of side ``box`` at least ``spacing`` apart. ``box``
    (length) or ``density`` (vehicles per unit length^dim of the file) sets the side;
    by default ``2 spacing n^(1/dim)``."""
    q = _team_params(r)
    n, dim, spacing = q["n"], q["dim"], q["spacing"]
    r.raw("box", None), r.raw("density", None)  # both known, for typo hints
    if r.has("box") and r.has("density"):
        raise r.error("density", "cannot be given together with 'box'", fix="keep one")
    key = "density" if r.has("density") else "box"
    if key == "density":
        f = UNIT_KINDS["length"][r.units["length"]]
        density = r.float("density", positive=True)
        r.check_si("density", [density], f ** -dim)  # per length^dim: per mm^3 is 1e9 per m^3
        side = (n / (density / f ** dim)) ** (1.0 / dim)
    else:
        side = r.float("box", 2 * spacing * n ** (1.0 / dim), unit="length", positive=True)
    rng = np.random.default_rng(q["seed"])
    ball = math.pi / 4 if dim == 2 else math.pi / 6  # volume of a ball of diameter 1
    try:
        # random sequential adsorption jams at a covered fraction of about 0.547 (2D) /
        # 0.38 (3D) of the box grown by the spacing: beyond that, do not even try
        if n * ball * spacing ** dim > (0.547 if dim == 2 else 0.38) * (side + spacing) ** dim:
            raise ValueError("too dense")
        starts = sample_points(rng, n, dim, side / 2, spacing, tries=2000 * n)
        goals = sample_points(rng, n, dim, side / 2, spacing, tries=2000 * n)
    except ValueError:
        raise r.error(key, f"gives a box of side {side:.4g} m, too small to place {n} "
                      f"vehicles {spacing:.4g} m apart by random draws",
                      fix=f"use a larger box (e.g. box >= {2 * spacing * n ** (1 / dim):.3g} "
                      "m) or a smaller spacing") from None
    return _crowd_document(r, q, starts, goals,
                           f"Random swap: {n} vehicles, starts and goals uniform in a "
                           f"{'square' if dim == 2 else 'cube'} of side {side:.4g} m, at least "
                           f"{spacing:.4g} m apart (seed {q['seed']})")


#: The positions family's [generate] kinds (trajopt.families.positions.GENERATORS).
GENERATORS = {"antipodal": generate_antipodal, "random_swap": generate_random_swap}
