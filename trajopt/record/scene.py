"""Helpers every family's recorder shares: the timeline, colours, padding, sampling.

Conventions of a trajopt recording (see docs/recordings.md):

- one timeline, :data:`TIMELINE` (``sim_time``), a duration in seconds of simulated time;
  no wall-clock or log-tick timelines, so a recording is a pure function of the results;
- one entity tree per method, rooted at ``/<method>``; inside it ``vehicles/<i>``,
  ``obstacles/<j>``, ``spacecraft/<i>``, ``sphere``, ``metrics/...`` (the family modules
  say which);
- the world is right-handed with z up, metres; 2D problems lie in the plane z = 0;
- things that do not change (obstacles, goals, radii, colours, labels) are logged static.
"""

from __future__ import annotations

import colorsys
from collections.abc import Iterable

import numpy as np
import rerun as rr

from trajopt.core.errors import TrajoptError


class RecordingError(TrajoptError):
    """A recording could not be written or streamed (no viewer, unwritable path)."""

#: Name of the simulation timeline (a duration, seconds).
TIMELINE = "sim_time"
#: Most instants at which a growing trail is re-logged (trail strips cost O(frames x length)).
TRAIL_FRAMES = 200
#: Most vertices of one trail strip (older parts are subsampled evenly).
TRAIL_VERTICES = 256
#: Fewest vertices of one trail strip, however large the team.
TRAIL_MIN_VERTICES = 16
#: Budget of trail vertices in one recording, summed over vehicles and frames.
TRAIL_BUDGET = 2_000_000
#: On-screen radius of a point vehicle (physical radius 0), UI points (Rerun: negative).
POINT_UI_RADIUS = -5.0
#: Width of trails and outlines as a fraction of the scene size.
LINE_FRACTION = 0.003
#: Alpha (0..255) of safety spheres and other see-through shapes.
GHOST_ALPHA = 70
#: Colour of static obstacles, RGBA.
OBSTACLE_COLOR = (140, 140, 150, 255)
#: Colour of goals, RGBA (the vehicle's own colour is used when known).
GOAL_ALPHA = 200


def entity(*parts: object) -> str:
    """An entity path from parts, each escaped (``entity("relax", "vehicles", 3)``)."""
    return "/" + "/".join(rr.escape_entity_path_part(str(p)) for p in parts)


def palette(n: int) -> np.ndarray:
    """``n`` well-separated colours (golden-ratio hues), shape (n, 4) uint8 RGBA."""
    golden = 0.618033988749895
    rows = []
    for i in range(n):
        r, g, b = colorsys.hsv_to_rgb((0.07 + i * golden) % 1.0, 0.75, 0.95)
        rows.append((int(255 * r), int(255 * g), int(255 * b), 255))
    return np.array(rows, dtype=np.uint8).reshape(n, 4)


def with_alpha(color: Iterable[int], alpha: int) -> list[int]:
    """``color`` (RGB or RGBA) with its alpha replaced."""
    c = list(color)[:3]
    return [int(v) for v in c] + [int(alpha)]


def pad3(x: np.ndarray) -> np.ndarray:
    """Points of dimension 1, 2 or 3 (last axis) as 3D points, zeros appended, float64."""
    x = np.asarray(x, float)
    d = x.shape[-1]
    if d == 3:
        return x
    if d > 3:
        raise ValueError(f"cannot place {d}-dimensional points in 3D")
    pad = np.zeros(x.shape[:-1] + (3 - d,))
    return np.concatenate([x, pad], axis=-1)


def time_column(t: np.ndarray) -> rr.TimeColumn:
    """The :data:`TIMELINE` column for sample times ``t`` (seconds)."""
    return rr.TimeColumn(TIMELINE, duration=np.asarray(t, float))


def set_time(rec: rr.RecordingStream, t: float) -> None:
    """Set ``rec``'s cursor on :data:`TIMELINE` to ``t`` seconds."""
    rec.set_time(TIMELINE, duration=float(t))


def scene_scale(points: np.ndarray) -> float:
    """A length that sizes lines and markers: the diagonal of the points' bounding box
    (metres), at least 1e-3."""
    p = np.asarray(points, float).reshape(-1, points.shape[-1])
    if p.size == 0:
        return 1.0
    return max(float(np.linalg.norm(p.max(axis=0) - p.min(axis=0))), 1e-3)


def frame_indices(K: int, frames: int = TRAIL_FRAMES) -> np.ndarray:
    """At most ``frames`` sample indices spread over ``0..K-1``, always with the last."""
    if K <= frames:
        return np.arange(K)
    return np.unique(np.r_[np.linspace(0, K - 1, frames).round().astype(int), K - 1])


def trail_vertices(n: int, frames: int) -> int:
    """Vertices per trail strip so that ``n`` vehicles x ``frames`` stay in the budget."""
    v = TRAIL_BUDGET // max(1, n * frames)
    return int(np.clip(v, TRAIL_MIN_VERTICES, TRAIL_VERTICES))


def trail_indices(k: int, vertices: int) -> np.ndarray:
    """Sample indices of the trail up to sample ``k``: ``0..k`` evenly subsampled to at most
    ``vertices``, keeping the first and the current sample."""
    if k + 1 <= vertices:
        return np.arange(k + 1)
    return np.unique(np.r_[np.linspace(0, k, vertices).round().astype(int), k])


def trail_strip(path: np.ndarray, k: int, vertices: int) -> np.ndarray:
    """The path travelled up to sample ``k``: ``path[trail_indices(k, vertices)]``, from a
    path of shape (K, 3)."""
    return path[trail_indices(k, vertices)]


def log_scalar_series(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray,
                      name: str, color: Iterable[int] | None = None) -> None:
    """A time series: ``values`` (K,) at times ``t`` (K,) seconds, with a static legend name.

    Non-finite values are dropped (Rerun would draw them as gaps anyway).
    """
    t = np.asarray(t, float)
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    if not ok.any():
        return
    rec.send_columns(path, indexes=[time_column(t[ok])], columns=rr.Scalars.columns(scalars=v[ok]))
    style = {"names": [name]}
    if color is not None:
        style["colors"] = [with_alpha(color, 255)]
    rec.log(path, rr.SeriesLines(**style), static=True)


def log_points_over_time(rec: rr.RecordingStream, path: str, t: np.ndarray, p: np.ndarray
                         ) -> None:
    """One moving point: positions ``p`` (K, 3) metres at times ``t`` (K,) seconds."""
    p = np.asarray(p, float).reshape(len(t), 3)
    rec.send_columns(path, indexes=[time_column(t)],
                     columns=rr.Points3D.columns(positions=p).partition([1] * len(t)))
