"""Generated positions problems for stress tests and scale benchmarks.

Two kinds of team reconfiguration, built as ordinary :class:`PositionsProblem` objects (the
same validation as a problem file, through :func:`trajopt.io.loader.parse_data`):

- :func:`random_reconfiguration`: starts and goals sampled uniformly, with a minimum
  spacing, in a square (2D) or cube (3D) whose side grows with the team so that the density
  stays the same (side ``density * n^(1/d)``, metres);
- :func:`antipodal_swap`: vehicles evenly on a circle (2D) or a sphere (3D, Fibonacci
  points), each flying to the diametrically opposite point -- every path passes through
  the centre, the classic hard case for reactive avoidance.

Both use the leaderless protocol (3.4.2) on the complete graph with bias ``0.5 / n`` (so the
Laplacian term does not grow with the team), r* = 0.1 m and E = 0.1 m by default.

The same geometry (:func:`circle_points`, :func:`fibonacci_points`,
:func:`antipodal_radius`, :func:`sample_points`) and tables (:func:`team_document`) build
the ``[generate]`` kinds of the positions family (:data:`GENERATORS`: ``antipodal`` and
``random_swap``, see docs/problem-format.md), which differ from the two functions above
only where the crowd benchmark asks: closest starts exactly ``spacing`` apart, speed and
step bound given, and a goal-seeking gain.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trajopt.core.units import UNIT_KINDS
from trajopt.io.loader import parse_data
from trajopt.io.reader import Reader
from trajopt.io.tables import to_file_units

if TYPE_CHECKING:
    from trajopt.families.positions import PositionsProblem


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


def _problem(name: str, starts: np.ndarray, goals: np.ndarray, *, radius: float,
             safety: float, dt: float, max_steps: int, bias: float | None) -> PositionsProblem:
    n = len(starts)
    doc: dict[str, Any] = {"family": "positions", "name": name, **team_document(
        starts, goals, radius=radius, safety=safety, dt=dt, max_steps=max_steps,
        bias=0.5 / n if bias is None else bias)}
    return parse_data(doc, Path(f"{name}.toml"))


def random_reconfiguration(n: int, dim: int = 2, seed: int = 0, *, spacing: float = 0.6,
                           density: float = 1.2, radius: float = 0.1, safety: float = 0.1,
                           dt: float = 0.1, max_steps: int = 3000, bias: float | None = None
                           ) -> PositionsProblem:
    """Random starts and goals of ``n`` vehicles in 2D or 3D.

    Parameters
    ----------
    n, dim
        Team size and dimension (2 or 3).
    seed
        Seed of ``numpy.random.default_rng``; starts are drawn first, then goals.
    spacing
        Minimum distance between two starts and between two goals, metres (must exceed
        the avoidance distance ``2 (radius + safety)``).
    density
        The box has side ``density * n^(1/dim)`` metres (2D: ``1.2 sqrt(n)``).
    radius, safety
        r* and E of every vehicle, metres.
    dt, max_steps, bias
        Consensus step (s), step budget and Laplacian bias (1/s; default ``0.5 / n``).
    """
    rng = np.random.default_rng(seed)
    half = 0.5 * density * n ** (1.0 / dim)
    starts = sample_points(rng, n, dim, half, spacing)
    goals = sample_points(rng, n, dim, half, spacing)
    return _problem(f"random_{dim}d_{n}_s{seed}", starts, goals, radius=radius,
                    safety=safety, dt=dt, max_steps=max_steps, bias=bias)


def antipodal_swap(n: int, dim: int = 2, *, spacing: float = 0.6, radius: float = 0.1,
                   safety: float = 0.1, dt: float = 0.1, max_steps: int = 3000,
                   bias: float | None = None, jitter: float = 0.0, seed: int = 0
                   ) -> PositionsProblem:
    """``n`` vehicles on a circle (2D) or sphere (3D) flying to the antipodal points.

    The circle's radius is the smallest that keeps neighbouring starts ``spacing`` apart
    (at least 1 m); the sphere's is ``spacing sqrt(n / 3)`` (at least 1 m), which keeps
    the Fibonacci points about 1.8 ``spacing`` apart. ``jitter`` (2D only, a fraction in
    [0, 1)) moves each vehicle along the circle by up to that fraction of half the angular
    gap (uniform, seeded), which breaks the exact symmetry; the circle grows to keep the
    spacing.
    """
    if not 0.0 <= jitter < 1.0 or (jitter and dim != 2):
        raise ValueError("jitter is a fraction in [0, 1), for 2D teams only")
    rng = np.random.default_rng(seed)
    if dim == 2:
        gap = 2 * np.pi / n
        unit = circle_points(n, gap * np.arange(n) + rng.uniform(-jitter, jitter, n) * gap / 2)
        ring = max(1.0, spacing / (2 * np.sin(np.pi / n * (1 - jitter))) * 1.05)
    else:
        unit = fibonacci_points(n)
        ring = max(1.0, spacing * np.sqrt(n / 3.0))
    starts = ring * unit
    return _problem(f"antipodal_{dim}d_{n}", starts, -starts, radius=radius, safety=safety,
                    dt=dt, max_steps=max_steps, bias=bias)


# -- [generate] generators of the positions family (docs/problem-format.md) ---------------

#: Largest team a generator builds by default (the complete graph is dense: n^2 entries);
#: ``TRAJOPT_MAX_AGENTS`` raises it (:func:`trajopt.core.limits.max_agents`).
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

    n = r.int("n", min=2, max=max_agents("positions"))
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
    given = [k for k in ("speed", "max_step", "dt") if r.has(k)]
    if len(given) == 3:
        raise r.error("dt", "speed, max_step and dt are all given, but max_step = speed dt "
                      "fixes one of them", fix="give at most two of speed, max_step and dt")
    time_unit = UNIT_KINDS["time"][r.units["time"]]
    speed = r.float("speed", None, unit="length", positive=True)
    speed = None if speed is None else speed / time_unit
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
    return dict(n=n, dim=dim, radius=radius, safety=safety, spacing=spacing, speed=speed,
                max_step=max_step, dt=dt, seed=seed)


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
    if 2 * jitter >= spacing - 2 * q["radius"]:
        raise r.error("jitter", f"is {jitter:.4g} m: two jittered starts could overlap (the "
                      f"gap between neighbours is {spacing - 2 * q['radius']:.4g} m)",
                      fix=f"use jitter < {(spacing - 2 * q['radius']) / 2:.4g} m")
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
        side = (n / (r.float("density", positive=True) / f ** dim)) ** (1.0 / dim)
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
