"""Reading a recording back with Rerun's own reader (:class:`rerun.chunk.RrdReader`).

Used by the tests, by ``trajopt view --print`` and by the README picture: what is read
here is exactly what the viewer gets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trajopt.record.scene import TIMELINE

#: Entity paths Rerun adds itself (recording properties).
_INTERNAL_PREFIX = "/__"
#: The first bytes of every Rerun recording file (``RRF`` and a format version digit).
RRD_MAGIC = b"RRF"


def not_a_recording(path: str | Path) -> str | None:
    """Why the existing file ``path`` is not a Rerun recording (None when its first bytes
    are Rerun's file magic); read without Rerun, so it is cheap and never raises for a
    readable file."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(RRD_MAGIC))
    except OSError as e:
        return f"cannot be read ({e.strerror or e})"
    if head != RRD_MAGIC:
        return ("is empty, not a Rerun recording" if not head else
                "is not a Rerun recording (its first bytes are not Rerun's 'RRF')")
    return None


@dataclass
class EntityData:
    """What one entity holds.

    Attributes
    ----------
    static
        Static components by name (``"Points3D:radii"``): the logged batch, as a list.
    times
        Sample times on ``sim_time`` of the temporal rows, seconds, sorted, shape (R,).
    temporal
        Temporal components by name: one batch (a list) per row, in ``times`` order.
    """

    static: dict[str, list] = field(default_factory=dict)
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    temporal: dict[str, list] = field(default_factory=dict)

    def series(self, component: str = "Scalars:scalars") -> tuple[np.ndarray, np.ndarray]:
        """A scalar series: (times (R,) s, values (R,)), rows lacking it skipped."""
        rows = self.temporal.get(component, [])
        keep = [i for i, v in enumerate(rows) if v is not None and len(v)]
        return self.times[keep], np.array([rows[i][0] for i in keep], float)

    def values(self, component: str) -> tuple[np.ndarray, list]:
        """(times (R,) s, batches) of a temporal component, rows lacking it skipped."""
        rows = self.temporal.get(component, [])
        keep = [i for i, v in enumerate(rows) if v is not None]
        return self.times[keep], [rows[i] for i in keep]


def read_recording(path: str | Path) -> dict[str, EntityData]:
    """Every entity of the first recording in the ``.rrd`` file ``path``.

    Returns
    -------
    dict from entity path (``"/consensus/vehicles/3"``) to :class:`EntityData`. Rerun's
    own property entities (``/__properties``) are left out.
    """
    import warnings

    import rerun as rr

    with warnings.catch_warnings():  # a streamed (--save) file has no footer: fine here
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        store = rr.chunk.RrdReader(str(path)).stream().collect()
    rows: dict[str, list[tuple[float, dict]]] = {}
    out: dict[str, EntityData] = {}
    for chunk in store.stream():
        ep = chunk.entity_path
        if ep.startswith(_INTERNAL_PREFIX):
            continue
        data = out.setdefault(ep, EntityData())
        batch = chunk.to_record_batch()
        comps = [n for n in batch.schema.names if ":" in n]
        cols = {n: batch.column(n).to_pylist() for n in comps}
        if chunk.is_static:
            for n in comps:
                data.static[n] = cols[n][-1]
            continue
        if TIMELINE not in batch.schema.names:
            continue
        t = batch.column(TIMELINE).cast("int64").to_numpy() / 1e9
        for r in range(batch.num_rows):
            rows.setdefault(ep, []).append((float(t[r]), {n: cols[n][r] for n in comps}))
    for ep, entries in rows.items():
        entries.sort(key=lambda e: e[0])
        data = out[ep]
        data.times = np.array([e[0] for e in entries])
        names = sorted({n for _, d in entries for n in d})
        data.temporal = {n: [d.get(n) for _, d in entries] for n in names}
    return out
