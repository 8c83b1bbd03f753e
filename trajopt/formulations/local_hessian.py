"""The Hessian of a Lagrangian assembled from small blocks, for CasADi ``nlpsol``'s
``hess_lag`` option.

A program whose constraints are many copies of a few small functions (one row function
of a handful of variables, applied at hundreds of (cone, knot) pairs) has a Hessian that
is a sum of small dense blocks. CasADi's own symbolic Hessian colours the whole
Lagrangian and sweeps it once per colour; where the rows couple many variable groups
(every spacecraft with every other at a knot) the colours and the build time grow with
the team. Here each row function's local Hessian ``Σ_r λ_r ∇²g_r(z)`` is derived once,
called on every block's variables (an inlined SX call), and the blocks are summed into
the upper triangle by one sparse matrix product: the build is linear in the rows.

Conventions: ``x`` the decision vector (n,), a block is (indices into ``x`` of its local
variables ``z``, the local Hessian's upper triangle as SX, shape (len(z), len(z))).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
import scipy.sparse as sp


def local_hessian(rows: ca.Function) -> ca.Function:
    """``(z, par, lam) -> triu(∇²_z Σ_r lam_r rows(z, par)_r)`` for a row function
    ``rows(z, par) -> g`` (SX, ``g`` of shape (m, 1)); ``lam`` of shape (m, 1)."""
    z = ca.SX.sym("z", rows.size1_in(0))
    par = ca.SX.sym("par", rows.size1_in(1))
    lam = ca.SX.sym("lam", rows.size1_out(0))
    g = rows(z, par)
    H = ca.hessian(ca.dot(lam, g), z)[0]
    return ca.Function(f"{rows.name()}_hess", [z, par, lam], [ca.triu(ca.densify(H))])
    # dense upper triangle: every block has the k (k + 1) / 2 entries assemble() expects


def mapped(F: ca.Function, inputs: Sequence[ca.SX | ca.DM | np.ndarray]) -> ca.SX:
    """``F`` applied to ``count`` instances at once (``F.map``), every input given with one
    column per instance; returns the outputs' columns stacked instance after instance
    (``vec`` of the mapped output: each instance's column-major nonzeros in turn)."""
    count = int(inputs[0].shape[1])
    out = F.map(count)(*[ca.DM(v) if isinstance(v, np.ndarray) else v for v in inputs])
    nz = ca.vec(out.nz[:])  # a one-row output gives its nonzeros as a row
    return nz if isinstance(nz, ca.SX) else ca.SX(nz)


def assemble(n: int, groups: Sequence[tuple[np.ndarray, ca.SX]]) -> ca.SX:
    """The (n, n) upper-triangular sum of blocks, given in ``groups`` of equal size: each
    (indices ``idx`` (count, k) into ``x``, the blocks' upper triangles' nonzeros ``nz``
    (count * k (k + 1) / 2, SX), block after block, each column-major as CasADi stores a
    dense upper triangle) adds block ``b``'s entry ``(a1, a2)`` at ``(idx[b, a1],
    idx[b, a2])`` (or its transpose position, so the entry lands in the upper triangle).
    Duplicate positions are summed; indices within one block must be distinct."""
    rows, cols, vals = [], [], []
    for idx, nz in groups:
        idx = np.asarray(idx, int)
        if idx.size == 0:
            continue
        b, a = np.tril_indices(idx.shape[1])  # (row a <= col b), column-major order
        i, j = idx[:, a].ravel(), idx[:, b].ravel()
        rows.append(np.minimum(i, j))
        cols.append(np.maximum(i, j))
        vals.append(nz)
    if not rows:
        return ca.SX(n, n)
    r, c = np.concatenate(rows), np.concatenate(cols)
    v = ca.vertcat(*vals)
    # the distinct positions, column-major as CasADi stores them, and each entry's slot
    key = c * n + r
    uniq, slot = np.unique(key, return_inverse=True)
    S = sp.csc_matrix((np.ones(len(key)), (slot, np.arange(len(key)))),
                      shape=(len(uniq), len(key)))
    S.sort_indices()
    nz = ca.mtimes(ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(),
                                     S.indices.tolist()), S.data), v)
    spars = ca.Sparsity.triplet(n, n, (uniq % n).tolist(), (uniq // n).tolist())
    return ca.SX(spars, nz)
