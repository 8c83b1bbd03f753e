"""What a family's trajectory is made of: the kind of state each agent has at each sample.

A :class:`StateKind` says which :class:`~trajopt.models.result.Result` field holds the
samples (``key``: ``"x"`` or ``"q"``, also the array's name in ``trajectory.npz``), what
one sample is, and how a trajectory runs between two samples (:meth:`StateKind.interpolate`,
used by ``Result.__call__``). A family's :class:`~trajopt.models.problem.Problem` subclass
names its kind in the class attribute ``state``; the family's
:class:`~trajopt.families.Family` reports the same object. Three kinds cover the bundled
families:

=====================  =====  ==========================================  =================
kind                   key    one sample                                  between samples
=====================  =====  ==========================================  =================
:data:`POSITIONS`      ``x``  (n, d) positions, metres                    straight segment
:data:`UNIT_VECTORS`   ``x``  (n, 3) unit vectors (points on a sphere)    nlerp: a point of
                                                                          the great-circle arc
:data:`QUATERNIONS`    ``q``  (n, 4) unit quaternions, scalar-last        nlerp on the
                              ``[x, y, z, w]``                            shorter arc
=====================  =====  ==========================================  =================

"nlerp" is normalised linear interpolation: the chord point ``(1 - s) a + s b`` projected
back onto the sphere. It passes through the same points as the great-circle arc (slerp)
and equals it at ``s = 0`` and ``s = 1``, but not at a constant angular rate in between
(the two agree to second order in the step angle, which the planners keep small).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StateKind:
    """A kind of per-agent state; this base class is the Euclidean one (positions).

    Attributes
    ----------
    key
        The :class:`~trajopt.models.result.Result` field and ``trajectory.npz`` array that
        holds the samples: ``"x"`` or ``"q"``.
    name
        What one sample of one agent is, for messages and docs.
    width
        Components per agent, or None when the problem decides (positions: ``dim``).
    """

    key: str
    name: str
    width: int | None = None

    def interpolate(self, a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The state a fraction ``s`` of the way from sample ``a`` to sample ``b``.

        ``a``, ``b`` have shape (m, n, c) (m pairs of consecutive samples), ``s`` shape
        (m, 1, 1) in [0, 1]. Returns shape (m, n, c); ``s = 0`` gives ``a``, ``s = 1``
        gives ``b``. Positions: the straight segment."""
        return (1 - s) * a + s * b

    def check(self, states: np.ndarray, atol: float = 1e-6) -> None:
        """Raise ValueError unless ``states`` (..., n, c) are states of this kind (the
        right width; unit length for the unit kinds)."""
        states = np.asarray(states, float)
        if self.width is not None and states.shape[-1] != self.width:
            raise ValueError(f"{self.name} have {self.width} components, got "
                             f"shape {states.shape}")


@dataclass(frozen=True)
class UnitVectorKind(StateKind):
    """Unit vectors, e.g. points on the unit sphere; interpolated by nlerp (a point of
    the great-circle arc between two samples)."""

    def interpolate(self, a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Normalised linear interpolation between unit vectors ``a`` and ``b``."""
        out = (1 - s) * a + s * b
        return out / np.linalg.norm(out, axis=-1, keepdims=True)

    def check(self, states: np.ndarray, atol: float = 1e-6) -> None:
        """Also: every state has unit norm within ``atol``."""
        super().check(states, atol)
        err = np.abs(np.linalg.norm(np.asarray(states, float), axis=-1) - 1)
        if err.size and not err.max() <= atol:
            raise ValueError(f"{self.name} must have unit norm (off by {err.max():.3g})")


@dataclass(frozen=True)
class QuaternionKind(UnitVectorKind):
    """Unit quaternions, scalar-last ``[x, y, z, w]``; ``q`` and ``-q`` are one attitude,
    so interpolation takes the shorter arc (``b`` flipped when ``a . b < 0``) by nlerp.
    At ``s = 1`` it therefore returns ``b`` or ``-b``: the same attitude, not always the
    same four numbers (``Result(t)`` at the last sample of a trajectory whose last two
    samples lie in opposite hemispheres)."""

    def interpolate(self, a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
        """nlerp on the shorter arc between unit quaternions ``a`` and ``b``."""
        b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
        return super().interpolate(a, b, s)


#: Positions in metres, (n, d), d = the problem's ``dim``.
POSITIONS = StateKind("x", "positions (m)")
#: Unit vectors (n, 3): points on the unit sphere (the sphere family scales them to metres).
UNIT_VECTORS = UnitVectorKind("x", "unit vectors", 3)
#: Unit quaternions (n, 4), scalar-last ``[x, y, z, w]``.
QUATERNIONS = QuaternionKind("q", "unit quaternions (scalar-last)", 4)
