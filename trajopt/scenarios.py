"""Positions problems built in code rather than read from a file: random reconfigurations
and antipodal swaps, validated exactly like a problem file (through
:func:`trajopt.io.loader.parse_data`). The ``[generate]`` tables of a file build the same
teams (:mod:`trajopt.families.positions.generate`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trajopt.families.positions import PositionsProblem
from trajopt.families.positions.generate import (
    circle_points,
    fibonacci_points,
    sample_points,
    team_document,
)
from trajopt.io.loader import parse_data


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
