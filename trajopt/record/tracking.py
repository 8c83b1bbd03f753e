"""Recording a tracked flight: the positions the tracker flew (``x``) against the
reference it was given (``arrays["x_ref"]``, same shape (K, n, d), metres).

Entities under ``/<method>`` besides those of :mod:`.positions`::

    vehicles/<i>/reference        the reference path, static, faint
    vehicles/<i>/reference/now    where the reference is at the current time
    metrics/tracking_error/<i>    |x_i(k) - x_ref_i(k)|, metres
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from ..result import Result
from .positions import (
    agent_names,
    line_width,
    log_paths,
    log_positions_result,
)
from .positions import log_scene as log_positions_scene
from .scene import (
    GHOST_ALPHA,
    POINT_UI_RADIUS,
    entity,
    log_points_over_time,
    log_scalar_series,
    pad3,
    palette,
    with_alpha,
)

#: Arrays that hold a reference trajectory, in order of preference.
REFERENCE_ARRAYS = ("x_ref",)


def reference_of(result: Result) -> np.ndarray | None:
    """The reference trajectory (K, n, d) metres of a tracked result, or None."""
    if result.x is None:
        return None
    for name in REFERENCE_ARRAYS:
        ref = result.arrays.get(name)
        if ref is not None and np.shape(ref) == np.shape(result.x):
            return np.asarray(ref, float)
    return None


def log_reference(rec: rr.RecordingStream, root: str, t: np.ndarray, x: np.ndarray,
                  x_ref: np.ndarray, names: list[str]) -> None:
    """The reference paths, the moving reference points and the tracking errors."""
    ref3 = pad3(x_ref)
    colors = palette(x.shape[1])
    log_paths(rec, root, ref3, colors, line_width(ref3), name="reference", alpha=GHOST_ALPHA)
    for i in range(x.shape[1]):
        now = entity(root, "vehicles", i, "reference", "now")
        log_points_over_time(rec, now, t, ref3[:, i])
        rec.log(now, rr.Points3D.from_fields(radii=[POINT_UI_RADIUS / 2],
                                             colors=[with_alpha(colors[i], 160)]), static=True)
        err = np.linalg.norm(x[:, i] - x_ref[:, i], axis=-1)
        log_scalar_series(rec, entity(root, "metrics", "tracking_error", i), t, err,
                          f"tracking error {names[i]}", colors[i])


def log_tracking_result(rec: rr.RecordingStream, result: Result, root: str) -> None:
    """A tracked flight: everything :func:`.positions.log_positions_result` logs for the
    flown path, plus the reference (when the result carries one)."""
    log_positions_result(rec, result, root)


def log_scene(rec: rr.RecordingStream, root: str, problem: object) -> None:
    """The static scene before a tracking result exists (same as a positions scene)."""
    log_positions_scene(rec, root, problem)


__all__ = ["agent_names", "log_reference", "log_scene", "log_tracking_result", "reference_of"]
