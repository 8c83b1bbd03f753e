"""Random airspaces for the sphere family: the ``[generate] kind = "airspace"`` generator.

Starts and goals are drawn uniformly (by area) in a spherical cap of the Earth, each set
at least ``min_spacing`` apart (dart throwing: starts first, then goals, with one
``numpy.random.default_rng(seed)``), one virtual leader per aircraft at its goal (protocol
``reconfigure``, topology ``virtual_leaders``)::

    family = "sphere"
    name = "airspace_100"
    units = { angle = "deg" }
    [generate]
    kind = "airspace"
    n = 100
    cap_radius = 46.55          # angle; 25 deg for 30 aircraft at the same density
    separation = 3.0            # angle (or separation_distance = "5 nmi")
    min_spacing = 4.0           # angle between any two starts (any two goals)
    center_latlon = [0.0, 0.0]  # the cap's centre
    altitude = "35000 ft"
    max_step = 0.5              # angle per step
    seed = 0

:func:`cap_radius_for_density` gives the cap holding ``n`` aircraft at the density of a
reference (30 aircraft in 25°: the caps of 100 and 200 are 46.55° and 67.95°).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from trajopt.io.reader import Reader
from trajopt.io.tables import read_length, to_file_units
from trajopt.maths.sphere_geometry import EARTH_RADIUS_M, latlon_to_unit, unit_to_latlon

#: Consecutive rejected darts after which the generator gives up.
MAX_REJECTIONS = 20_000


def cap_radius_for_density(n: int, n_ref: int = 30, radius_ref: float = math.radians(25.0)
                           ) -> float:
    """Cap radius (rad) holding ``n`` aircraft at the density of ``n_ref`` in a cap of
    ``radius_ref`` (rad): cap area 2π(1 - cos R) in proportion to n."""
    one_minus = (n / n_ref) * (1.0 - math.cos(radius_ref))
    if one_minus > 2.0:
        raise ValueError(f"{n} aircraft at that density need more than the whole sphere")
    return math.acos(1.0 - one_minus)


def sample_cap(rng: np.random.Generator, n: int, center: np.ndarray, radius: float,
               spacing: float) -> np.ndarray | None:
    """``n`` unit vectors (n, 3) uniform in the cap of ``radius`` (rad) about the unit
    ``center``, pairwise more than ``spacing`` (rad) apart; None if dart throwing fails."""
    z = np.asarray(center, float)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(z, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(z, e1)
    cos_s = math.cos(spacing)
    pts: list[np.ndarray] = []
    rejected = 0
    while rejected < MAX_REJECTIONS:
        c = 1.0 - rng.uniform() * (1.0 - math.cos(radius))  # uniform by area
        phi = rng.uniform(0.0, 2 * math.pi)
        s = math.sqrt(max(0.0, 1.0 - c * c))
        q = c * z + s * (math.cos(phi) * e1 + math.sin(phi) * e2)
        if not pts or float(np.max(np.array(pts) @ q)) < cos_s:
            pts.append(q)
            rejected = 0
            if len(pts) == n:
                return np.array(pts)
        else:
            rejected += 1
    return None


def generate_airspace(r: Reader) -> dict[str, Any]:
    """The ``airspace`` generator (module docstring): TOML-like data in the file's units."""
    n = r.int("n", min=1)
    cap = r.float("cap_radius", unit="angle", positive=True)
    if cap > math.radians(90.0):
        raise r.error("cap_radius", f"is {math.degrees(cap):g}°, at most 90° (a hemisphere)",
                      fix="lower it")
    if r.has("separation") and r.has("separation_distance"):
        raise r.error("separation_distance", "cannot be given with 'separation'",
                      fix="keep one of them")

    if r.has("separation_distance"):
        dist = read_length(r, "separation_distance", min=0.0)
        beta = dist / EARTH_RADIUS_M
        team: dict[str, Any] = {"separation_distance": to_file_units(r, dist, "length")}
    else:
        beta = r.float("separation", math.radians(3.0), unit="angle", min=0.0)
        team = {"separation": to_file_units(r, beta, "angle")}
    step = r.float("max_step", math.radians(0.5), unit="angle", positive=True)
    spacing = r.float("min_spacing", beta + step + math.radians(0.5), unit="angle",
                      positive=True)
    if spacing < beta + step:
        raise r.error("min_spacing", f"is {math.degrees(spacing):.4g}°, below the separation "
                      f"plus one step ({math.degrees(beta + step):.4g}°) the loader demands",
                      fix="raise min_spacing or lower separation / max_step")
    lat, lon = r.vector("center_latlon", 2, unit="angle", default=[0.0, 0.0])
    if abs(lat) > math.pi / 2:
        raise r.error("center_latlon", "latitude outside [-90°, 90°]",
                      fix="write [latitude, longitude]")
    altitude = read_length(r, "altitude", 10668.0, min=0.0)
    seed = r.int("seed", 0, min=0)
    rng = np.random.default_rng(seed)
    center = latlon_to_unit(lat, lon)
    starts = sample_cap(rng, n, center, cap, spacing)
    goals = sample_cap(rng, n, center, cap, spacing) if starts is not None else None
    if goals is None:
        raise r.error("n", f"cannot place {n} aircraft {math.degrees(spacing):.4g}° apart in "
                      f"a cap of {math.degrees(cap):.4g}°",
                      fix="lower n or min_spacing, or widen cap_radius")
    agents = []
    for i in range(n):
        (sl, so), (gl, go) = unit_to_latlon(starts[i]), unit_to_latlon(goals[i])
        agents.append({"name": f"AC{i + 1:03d}",
                       "start_latlon": to_file_units(r, [float(sl), float(so)], "angle"),
                       "goal_latlon": to_file_units(r, [float(gl), float(go)], "angle")})
    # a jet at ~250 m/s covers max_step of arc in about dt; gain * dt = 0.5 (stable < 2)
    dt = step * EARTH_RADIUS_M / 250.0
    return {
        "description": (f"A random airspace: {n} aircraft, starts and goals uniform in a "
                        f"{math.degrees(cap):.4g}° cap, {math.degrees(spacing):.4g}° apart, "
                        f"separation {math.degrees(beta):.4g}°."),
        "sphere": {"earth": True},
        "team": {**team, "altitude": to_file_units(r, altitude, "length")},
        "graph": {"topology": "virtual_leaders"},
        "consensus": {"protocol": "reconfigure", "gain": 0.5 / dt,
                      "dt": to_file_units(r, dt, "time"),
                      "max_step": to_file_units(r, step, "angle"),
                      "max_steps": int(math.ceil(4 * 2 * cap / step)) + 500},
        "agents": agents,
    }


def enclosed_goal_document(patience: int = 60) -> dict[str, Any]:
    """A problem document (for :func:`trajopt.io.loader.parse_data`) that cannot be solved:
    aircraft "A" must reach a goal ringed by six parked aircraft 3.6° from it (gaps of
    3.6° < 2β between neighbours, β = 3°), with ten other flights so that the relax
    method runs its filter mode; ``patience`` is the filter's stall horizon (steps)."""
    ring = [(3.6 * math.cos(a), 3.6 * math.sin(a))
            for a in np.radians(np.arange(0, 360, 60))]
    agents: list[dict[str, Any]] = [{"name": "A", "start_latlon": [12.0, 0.0],
                                     "goal_latlon": [0.0, 0.0]}]
    agents += [{"name": f"R{i}", "start_latlon": [la, lo], "goal_latlon": [la, lo]}
               for i, (la, lo) in enumerate(ring)]
    agents += [{"name": f"F{i}", "start_latlon": [-10.0, 6.0 * i - 30],
                "goal_latlon": [-20.0, 6.0 * i - 30]} for i in range(10)]
    return {"family": "sphere", "name": "enclosed_goal",
            "units": {"angle": "deg", "length": "km"},
            "sphere": {"earth": True}, "team": {"separation": 3.0},
            "graph": {"topology": "virtual_leaders"},
            "consensus": {"protocol": "reconfigure", "gain": 0.5, "dt": 1.0,
                          "max_step": 0.5, "max_steps": 5000},
            "method": {"relax": {"patience": patience}}, "agents": agents}


#: ``[generate]`` kinds of the sphere family (trajopt.io.loader).
GENERATORS: dict[str, Callable[[Reader], dict[str, Any]]] = {"airspace": generate_airspace}
