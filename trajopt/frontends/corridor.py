"""Pull a collision-free polyline taut against static obstacles, exactly: a sequence of
convex programs over separating planes (the sampling front end's post-pass,
:mod:`trajopt.frontends.sampling`).

The polyline x_0 .. x_K (x_0, x_K fixed) keeps the clearance ``rho`` from every obstacle
on its continuous segments. One round:

1. for every segment k and every convex piece P near it (exact closest points, as the
   piece answers them: ``segments_separation``), the plane through
   the piece's closest point q with normal n = (p - q) / |p - q| towards the segment's
   closest point p separates the piece from the segment, at distance |p - q| >= rho;
2. the convex program (second-order cones, Clarabel)::

       minimise    sum_k |x_{k+1} - x_k|
       subject to  n^T x_k - n^T q >= rho',  n^T x_{k+1} - n^T q >= rho'   (every plane of
                                                                             segment k)
                   |x_k - x_k^old|_inf <= T                                (trust box)

   with rho' = rho + 1e-7. Both ends of a segment beyond a plane by rho' put the whole
   segment beyond it (a half-space is convex), hence at distance >= rho' from the piece.
   A piece that got no plane was farther than rho + sqrt(d) T + slack from the old
   segment, and a segment whose ends each move at most sqrt(d) T stays within sqrt(d) T of
   the old one, so it still keeps rho from that piece. The old polyline is feasible (its
   closest pairs give the planes), so the length never grows;
3. the new polyline is checked exactly (:class:`trajopt.frontends.sampling.Clearance`); a rejected
   round halves T, an accepted one re-linearises at the new polyline.

Every returned polyline is one that the exact check accepted, so the pass can only shorten
a valid path and never make it invalid. The optimum of the rounds is the shortest polyline
with the given vertices count in the homotopy class of the input (within the trust
rounds); the vertices are spread ``h`` apart first so that the polyline can bend around
the rounded edges of the grown obstacles (the front end's greedy shortcut,
:func:`trajopt.frontends.sampling.shortcut`, drops afterwards the vertices a straight
valid segment skips).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from trajopt.backends import ConicProgram, get_backend

#: Extra clearance the program asks for beyond rho, metres (above the solver's tolerance,
#: so that the exact check at rho accepts the solution).
RHO_SLACK = 1e-7
#: Pieces within rho + sqrt(d) T + NEAR_SLACK of a segment get a plane, metres.
NEAR_SLACK = 0.05
#: The conic backend of each round (second-order cones), from the registry.
SOLVER = "clarabel"


def convex_parts(obstacles: tuple) -> list[Any]:
    """The obstacles as convex parts (balls and exact polytopes -- boxes as polytopes, a
    2D polygon as the convex pieces of its triangulation, whose union is the polygon),
    each answering ``segments_separation`` (:func:`trajopt.models.geometry.convex_parts`)."""
    from trajopt.models.geometry import convex_parts as parts

    return parts(obstacles)


def subdivide(path: np.ndarray, h: float) -> np.ndarray:
    """``path`` (k, d) with every segment cut into equal pieces of at most ``h`` metres."""
    pts = [path[0]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        m = max(1, int(np.ceil(np.linalg.norm(b - a) / h)))
        pts.extend(a + (b - a) * (np.arange(1, m + 1)[:, None] / m))
    return np.array(pts)


def _length(x: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum())


def _round(x: np.ndarray, parts: list, rho: float, T: float) -> np.ndarray | None:
    """One convex program (module docstring, item 2): the new polyline, or None when
    the solver (:data:`SOLVER`, through the registry: vetted, counted, stoppable) gives
    no usable point."""
    K1, d = x.shape  # K + 1 points, K segments
    K = K1 - 1
    m = K1 - 2  # free points x_1 .. x_{K-1}
    a, b = x[:-1], x[1:]
    reach = rho + np.sqrt(d) * T + NEAR_SLACK
    ks, ns, offs = [], [], []  # planes: segment k, unit normal n, offset n.q + rho'
    for part in parts:
        dist, nrm, q = part.segments_separation(a, b)
        sel = np.flatnonzero(dist < reach)
        if sel.size:
            n = nrm[sel]  # dist >= rho > 0 (the path is valid): n = (p - q) / |p - q|
            ks.append(sel)
            ns.append(n)
            offs.append(np.einsum("md,md->m", n, q[sel]) + rho + RHO_SLACK)
    nv = m * d + K  # free coordinates x_1..x_{K-1}, then one epigraph t_k per segment
    blocks_r, blocks_c, blocks_v, rhs = [], [], [], []
    r = 0
    # nonnegative cone, s = b - A z >= 0: n.x_j - off >= 0 for the free ends j of the
    # planes' segments (A = -n, b = -off), then the trust box T +- (old - x) >= 0
    if ks:
        k, n, off = np.concatenate(ks), np.concatenate(ns), np.concatenate(offs)
        for j in (k, k + 1):
            free = (j >= 1) & (j <= K - 1)
            jj, nn = j[free], n[free]
            rr = r + np.arange(jj.size)
            blocks_r.append(np.repeat(rr, d))
            blocks_c.append(((jj - 1) * d)[:, None].repeat(d, 1).ravel()
                            + np.tile(np.arange(d), jj.size))
            blocks_v.append(-nn.ravel())
            rhs.append(-off[free])
            r += jj.size
    old = x[1:-1].ravel()
    for sign in (1.0, -1.0):
        blocks_r.append(r + np.arange(m * d))
        blocks_c.append(np.arange(m * d))
        blocks_v.append(np.full(m * d, sign))
        rhs.append(T + sign * old)
        r += m * d
    n_nonneg = r
    # second-order cones (t_k, x_{k+1} - x_k): rows r0 + (d+1) k (t) and + 1 + i (coords)
    base = r + (d + 1) * np.arange(K)
    blocks_r.append(base)
    blocks_c.append(m * d + np.arange(K))
    blocks_v.append(np.full(K, -1.0))
    cone_rhs = np.zeros((K, d + 1))
    for j, sgn, kk in ((np.arange(1, K + 1), 1.0, np.arange(K)),
                       (np.arange(K), -1.0, np.arange(K))):
        free = (j >= 1) & (j <= K - 1)
        jj, kf = j[free], kk[free]
        blocks_r.append((base[kf][:, None] + 1 + np.arange(d)).ravel())
        blocks_c.append(((jj - 1) * d)[:, None].repeat(d, 1).ravel()
                        + np.tile(np.arange(d), jj.size))
        blocks_v.append(np.full(jj.size * d, -sgn))
        fixed = ~free
        cone_rhs[kk[fixed], 1:] += sgn * x[j[fixed]]
    rhs.append(cone_rhs.ravel())
    r += (d + 1) * K
    rows, cols, vals = (np.concatenate(blocks_r), np.concatenate(blocks_c),
                        np.concatenate(blocks_v))
    A = sp.csc_matrix((vals, (rows, cols)), shape=(r, nv))
    P = sp.csc_matrix((nv, nv))
    q = np.concatenate([np.zeros(m * d), np.ones(K)])
    cones = [("nonneg", n_nonneg)] + [("soc", d + 1)] * K
    program = ConicProgram(q=q, A=A, b=np.concatenate(rhs), cones=cones, P=P)
    sol = get_backend(SOLVER, kind="conic", cones=("nonneg", "soc")).solve(program, {})
    if sol.x is None:
        return None
    out = x.copy()
    out[1:-1] = np.asarray(sol.x)[:m * d].reshape(m, d)
    return out


def taut(path: np.ndarray, obstacles: tuple, chk: Any, h: float, rounds: int = 12,
         trust: float = 1.0, rtol: float = 1e-4) -> tuple[np.ndarray, int]:
    """Shorten the valid polyline ``path`` (k, d) (module docstring): (the shortest
    accepted polyline, rounds solved). ``chk`` is the exact
    :class:`trajopt.frontends.sampling.Clearance` for the clearance ``chk.rho``; ``h`` the spacing
    of the vertices (metres), ``trust`` the first trust box T (metres), ``rtol`` the
    relative length gain below which the rounds stop."""
    parts = convex_parts(obstacles)
    x = subdivide(np.asarray(path, float), h)
    if len(x) < 3 or not parts:
        return x, 0
    L = _length(x)
    T, done = float(trust), 0
    for _ in range(rounds):
        y = _round(x, parts, chk.rho, T)
        done += 1
        if y is None or not chk.segments_ok(y[:-1], y[1:]).all():
            T /= 2.0  # rejected (cannot happen but for the solver's tolerance): smaller box
            if T < 1e-3:
                break
            continue
        Ly = _length(y)
        gain = L - Ly
        if gain < 0:
            break
        x, L = y, Ly
        if gain < rtol * L:
            break
    return x, done
