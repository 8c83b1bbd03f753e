"""The per-vehicle, per-step Q-CAC avoidance program of the ``relax`` positions method.

Given a vehicle's desired unit motion vector ``v_des`` (the consensus direction) and the
unit vectors ``w_k`` it must keep at least ``phi_k`` from, find the unit direction ``v``
nearest to ``v_des``. The convex program posed at a unit anchor ``a`` is (thesis 3.4.2 with
the norm-preserving step of SPEC item 4)::

    minimise    1/2 |v - v_des|^2
    subject to  a^T v = 1                                  (tangent plane, v^T vdot = 0)
                [2 (mu + cos phi_k), [v; w_k]^T;
                 [v; w_k],           M          ] >= 0     (3.4.9)-(3.4.11), each k

with the LMI posed either as the equivalent second-order cone
``|R [v; w_k]| <= sqrt(2 (mu + cos phi_k))`` (``form = "soc"``, what SuperSCS takes through
casadi.conic) or as a PSD cone (``form = "lmi"``, Clarabel/SCS). ``decode`` returns
``v / |v|``, which meets every (3.4.4) exactly (see :mod:`trajopt.maths.qcac`).

:func:`choose_direction` tries the closed forms first (fast path): with one cone, the
smallest rotation; with several, the best single-cone answer that happens to satisfy all
(then it is optimal: it solves a relaxation); in 2D, the arc intersection; in 3D, the
nearest of the single-cone answers and the pairwise intersections of the cone boundaries
(:func:`best_direction_3d`), or the 2D arc intersection when the desired direction and all
cones are level (the same-altitude case). Otherwise (``fast_path = False``, or d > 3) the
conic program is solved at anchors taken from the single-cone answers and the escape
direction ``-sum w_k``; None means no admissible direction (the vehicle holds still).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trajopt.backends import ConicProgram, solve_conic, svec, svec_operator
from trajopt.maths import qcac

#: Accepted violation of cos-constraints after decoding a conic solution.
DECODE_TOL = 1e-6
#: Vertical components below this make a 3D step "level" (the same-altitude case).
_LEVEL = 1e-12


def tangent_program(v_des: np.ndarray, anchor: np.ndarray, ws: np.ndarray,
                    phis: np.ndarray, mu: float = qcac.DEFAULT_MU, form: str = "soc"
                    ) -> ConicProgram:
    """The conic program of the module docstring in standard form (variables ``v`` (d,)).

    Parameters
    ----------
    v_des, anchor
        Unit vectors, shape (d,).
    ws, phis
        Shape (m, d) unit vectors and (m,) angles, radians.
    form
        ``"soc"`` or ``"lmi"``.
    """
    d = len(v_des)
    A_rows = [np.asarray(anchor, float)[None, :]]
    b_rows = [np.ones(1)]
    cones: list[tuple[str, int]] = [("zero", 1)]
    for w, phi in zip(ws, phis, strict=True):
        if form == "soc":
            A, b = qcac.soc_rows(w, phi, mu)
            cones.append(("soc", 2 * d + 1))
        elif form == "lmi":
            F0, Fs = qcac.lmi_terms(w, phi, mu)
            A = -svec_operator([(F, k) for k, F in enumerate(Fs)], d, 2 * d + 1)
            b = svec(F0)
            cones.append(("psd", 2 * d + 1))
        else:
            raise ValueError(f"unknown form '{form}' (soc or lmi)")
        A_rows.append(A)
        b_rows.append(b)
    return ConicProgram(P=np.eye(d), q=-np.asarray(v_des, float), A=np.vstack(A_rows),
                        b=np.concatenate(b_rows), cones=cones)


def decode(x: np.ndarray | None) -> np.ndarray | None:
    """The unit direction ``v / |v|`` from a solution (None passes through)."""
    if x is None:
        return None
    n = float(np.linalg.norm(x))
    return None if n < 1e-12 else np.asarray(x, float) / n


def single_rotations(v: np.ndarray, ws: np.ndarray, phis: np.ndarray) -> np.ndarray:
    """:func:`trajopt.maths.qcac.smallest_rotation` of unit ``v`` (d,) for every cone at once,
    with :func:`trajopt.maths.qcac.perpendicular` as the fallback of a cone (anti)parallel to
    ``v``: shape (m, d), row k the nearest direction to ``v`` meeting cone k alone."""
    c = ws @ v
    e = v[None, :] - c[:, None] * ws
    ne = np.linalg.norm(e, axis=1)
    flat = ne < 1e-9
    if flat.any():
        e[flat] = [qcac.perpendicular(w) for w in ws[flat]]
        ne[flat] = 1.0
    out = np.cos(phis)[:, None] * ws + np.sin(phis)[:, None] * (e / ne[:, None])
    out[c <= np.cos(phis)] = v
    return out


def best_direction_3d(v: np.ndarray, ws: np.ndarray, phis: np.ndarray, tol: float = 1e-9
                      ) -> np.ndarray | None:
    """Closed form in 3D for any number of cones: the feasible unit direction nearest in
    angle to ``v``, or None when there is none.

    The feasible set is an intersection of spherical caps (cone ``k`` allows the cap of
    angular radius ``pi - phi_k`` about ``-w_k``). The point of it nearest to ``v`` is
    ``v`` itself, or lies on the boundary circle of one cap (then it is that cone's
    :func:`~trajopt.maths.qcac.smallest_rotation` of ``v``: the only local maximum of ``v . u``
    on the circle), or where two boundary circles meet (a vertex). So the candidates are
    the single-cone rotations and the (at most two) intersection points of every pair of
    circles, each moved ``1e-9`` inside both caps; the answer is the feasible candidate
    nearest to ``v``. Exact up to that shrink, O(m^2) candidates for m cones.

    Parameters
    ----------
    v
        Desired unit direction, shape (3,).
    ws, phis
        Obstacle unit vectors, shape (m, 3), and their angles, shape (m,), radians.
    """
    v = np.asarray(v, float)
    ws = np.asarray(ws, float).reshape(-1, 3)
    phis = np.broadcast_to(np.asarray(phis, float), (len(ws),))
    if qcac.feasible(v, ws, phis, tol):
        return v
    c = np.cos(phis) - 1e-9  # aim slightly inside every cap
    cand = list(single_rotations(v, ws, phis))
    ia, ib = np.triu_indices(len(ws), 1)
    if ia.size:
        wa, wb, ca, cb = ws[ia], ws[ib], c[ia], c[ib]
        g = np.einsum("ij,ij->i", wa, wb)
        det = 1.0 - g ** 2
        ok = det > 1e-12
        wa, wb, ca, cb, g, det = wa[ok], wb[ok], ca[ok], cb[ok], g[ok], det[ok]
        # u = alpha wa + beta wb + gamma (wa x wb)/|wa x wb| with wa.u = ca, wb.u = cb
        alpha = (ca - g * cb) / det
        beta = (cb - g * ca) / det
        base = alpha[:, None] * wa + beta[:, None] * wb
        rest = 1.0 - np.einsum("ij,ij->i", base, base)
        meet = rest >= 0.0
        nrm = np.cross(wa[meet], wb[meet]) / np.sqrt(det[meet])[:, None]
        gamma = np.sqrt(rest[meet])[:, None]
        cand += list(base[meet] + gamma * nrm) + list(base[meet] - gamma * nrm)
    u = np.array(cand)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    good = (u @ ws.T - np.cos(phis)[None, :] <= tol).all(axis=1)
    if not good.any():
        return None
    u = u[good]
    return u[int(np.argmax(u @ v))]


@dataclass
class Choice:
    """A chosen direction (None: blocked) and how it was found (``free``,
    ``closed_form``, ``closed_form_2d``, ``conic``, ``blocked``), with the number of
    conic solves spent."""

    v: np.ndarray | None
    how: str
    conic_solves: int = 0


def choose_direction(v_des: np.ndarray, ws: list[np.ndarray] | np.ndarray,
                     phis: list[float] | np.ndarray, *, fast_path: bool = True,
                     solver: str = "superscs", mu: float = qcac.DEFAULT_MU,
                     form: str = "soc", sense: int = 0,
                     solver_options: dict | None = None) -> Choice:
    """The admissible unit direction nearest to ``v_des`` (see the module docstring).

    ``sense`` (+1 / -1) asks the 2D closed form for the first admissible direction turning
    counter-clockwise / clockwise (the counter-clockwise rule); 0 for the nearest.
    """
    v_des = np.asarray(v_des, float)
    ws = np.asarray(ws, float).reshape(-1, len(v_des))
    phis = np.asarray(phis, float).reshape(-1)
    if qcac.feasible(v_des, ws, phis):
        return Choice(v_des, "free")
    singles = single_rotations(v_des, ws, phis)
    order = np.argsort(-(singles @ v_des))
    if fast_path:
        if len(ws) == 1 and sense == 0:
            return Choice(singles[0], "closed_form")
        if sense == 0:
            ok = (singles[order] @ ws.T - np.cos(phis)[None, :] <= 1e-9).all(axis=1)
            if ok.any():  # the nearest single-cone answer that meets every cone
                return Choice(singles[order[int(np.argmax(ok))]], "closed_form")
        if len(v_des) == 2:
            v = qcac.best_direction_2d(v_des, ws, phis, sense=sense)
            return Choice(v, "closed_form_2d" if v is not None else "blocked")
        if len(v_des) == 3:
            if abs(v_des[2]) <= _LEVEL and np.abs(ws[:, 2]).max() <= _LEVEL:
                # the same-altitude case: solved as in 2D (end of thesis 3.4.3.4), which is
                # also what the tangent-plane program gives by the symmetry in z; the exact
                # 3D optimum of a pocket would be straight up or down, which a whole level
                # team then takes together, step after step
                h = qcac.best_direction_2d(v_des[:2], ws[:, :2], phis, sense=sense)
                v = None if h is None else np.array([h[0], h[1], 0.0])
                return Choice(v, "closed_form_2d" if v is not None else "blocked")
            v = best_direction_3d(v_des, ws, phis)
            return Choice(v, "closed_form_3d" if v is not None else "blocked")
    anchors = [singles[k] for k in order]
    escape = decode(-ws.sum(axis=0))
    if escape is not None:
        anchors.append(escape)
    solves = 0
    for a in anchors:
        prog = tangent_program(v_des, a, ws, phis, mu, form)
        sol = solve_conic(prog, solver, solver_options)
        solves += 1
        v = decode(sol.x) if sol.status.ok else None
        if v is not None and qcac.feasible(v, ws, phis, DECODE_TOL):
            return Choice(v, "conic", solves)
    return Choice(None, "blocked", solves)
