"""The default viewer layout (Rerun blueprint) of a trajopt recording.

Top row: one 3D view per method (its own entity tree ``/<method>``); bottom row: the
safety series (``min_clearance``, ``min_cone_margin`` of every method, one plot, so methods
compare at a glance), the other series (control norms ...) and the summaries.
2D problems are looked at from above (+z), with +y up on the screen.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun.blueprint as rrb

from trajopt.models.result import Result
from trajopt.record.scene import TIMELINE, entity, pad3

#: Series drawn together in the "safety" plot (entity names under ``<method>/metrics``).
SAFETY_SERIES = ("min_clearance", "min_cone_margin")
#: Parts of the safety series, left out of the other plot (they would repeat it).
SAFETY_PARTS = ("min_pair_clearance", "min_obstacle_clearance", "min_pair_margin",
                "min_obstacle_margin")
#: Height of the eye above a 2D scene, as a multiple of the scene's extent.
EYE_HEIGHT = 1.1


def _eye_2d(results: Sequence[Result]) -> rrb.EyeControls3D | None:
    """A top-down eye for 2D position results (None for other results)."""
    xs = [np.asarray(r.x) for r in results if r.x is not None]
    if not xs or any(x.shape[-1] != 2 for x in xs):
        return None
    pts = np.vstack([x.reshape(-1, 2) for x in xs])
    for r in results:
        for ob in getattr(r.problem, "obstacles", ()) or ():
            if hasattr(ob, "center"):
                c = np.asarray(ob.center, float)
                if c.shape == (2,):
                    pts = np.vstack([pts, c[None]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = pad3((lo + hi) / 2)
    extent = max(float(np.max(hi - lo)), 1e-3)
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=center + [0, 0, EYE_HEIGHT
                                                                            * extent],
                             look_target=center, eye_up=[0.0, 1.0, 0.0])


def blueprint(results: Sequence[Result], roots: Sequence[str] | None = None
              ) -> rrb.Blueprint:
    """The default layout for ``results`` logged under ``roots`` (default: method names).

    The time cursor follows the newest data: a file opens at the end of the run (whole
    trails), a live stream shows the state that just arrived. The side panels start
    collapsed and the time panel small (its play bar stays).
    """
    roots = list(roots or [r.method for r in results])
    eye = _eye_2d(results)
    scenes = [rrb.Spatial3DView(origin=entity(root), name=root,
                                contents=["$origin/**", "- $origin/metrics/**",
                                          "- $origin/summary"],
                                eye_controls=eye)
              for root in roots]
    safety = [f"{entity(root, 'metrics', s)}" for root in roots for s in SAFETY_SERIES]
    others = [f"{entity(root, 'metrics')}/**" for root in roots] + [
        f"- {entity(root, 'metrics', s)}" for root in roots for s in SAFETY_SERIES + SAFETY_PARTS]
    docs = [rrb.TextDocumentView(origin=entity(root, "summary"), name=f"{root} summary")
            for root in roots]
    bottom = rrb.Horizontal(
        rrb.TimeSeriesView(name="safety (min clearance, cone margin)", contents=safety),
        rrb.TimeSeriesView(name="controls and other series", contents=others),
        rrb.Tabs(*docs) if len(docs) > 1 else docs[0],
        column_shares=[2, 2, 1],
    )
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*scenes), bottom, row_shares=[3, 2]),
                         rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE))
