"""SCS (first-order splitting; zero, nonnegative, second-order and PSD cones)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from trajopt.backends import (
    Backend,
    ConicProgram,
    Solution,
    SolveStatus,
    finish_conic,
    installed,
    register,
    svec_indices,
    time_capped,
    upper_triangle,
)

_STATUS = {
    "solved": SolveStatus.OPTIMAL,
    "solved_inaccurate": SolveStatus.INACCURATE,
    "infeasible": SolveStatus.INFEASIBLE,
    "infeasible_inaccurate": SolveStatus.INFEASIBLE,
    "unbounded": SolveStatus.UNBOUNDED,
    "unbounded_inaccurate": SolveStatus.UNBOUNDED,
}


def _scs_psd_permutation(n: int) -> np.ndarray:
    """SCS stacks the *lower* triangle by columns; ours is the upper triangle by columns.
    Returns, for each SCS row, the index of our row holding the same entry."""
    r, c = svec_indices(n)
    ours = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(r, c, strict=True))}
    perm = []
    for j in range(n):
        for i in range(j, n):  # lower triangle, column j: entries (i, j), i >= j
            perm.append(ours[(j, i)])
    return np.array(perm)


def solve(program: ConicProgram, options: dict[str, Any]) -> Solution:
    """Solve with SCS; ``options`` are SCS settings (eps_abs, max_iters, ...)."""
    import scs

    # SCS wants the cones in the order zero, nonneg, soc, psd: permute the rows.
    order = {"zero": 0, "nonneg": 1, "soc": 2, "psd": 3}
    blocks = []
    start = 0
    for k, s in program.cones:
        rows = s * (s + 1) // 2 if k == "psd" else s
        idx = np.arange(start, start + rows)
        if k == "psd":
            idx = idx[_scs_psd_permutation(s)]
        blocks.append((order[k], k, s, idx))
        start += rows
    blocks.sort(key=lambda b: b[0])
    perm = np.concatenate([b[3] for b in blocks]) if blocks else np.zeros(0, int)
    A = sp.csc_matrix(program.A, dtype=float)[perm]
    b = program.b[perm]
    cone: dict[str, Any] = {"z": 0, "l": 0, "q": [], "s": []}
    for _, k, s, _ in blocks:
        if k == "zero":
            cone["z"] += s
        elif k == "nonneg":
            cone["l"] += s
        elif k == "soc":
            cone["q"].append(s)
        else:
            cone["s"].append(s)
    settings = {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7}
    settings.update(options)
    cap = time_capped(settings.get("time_limit_secs") or None)
    if cap is not None:
        settings["time_limit_secs"] = cap
    data = {"P": upper_triangle(program.P), "A": A, "b": b, "c": program.q}
    solver = scs.SCS(data, cone, **settings)
    sol = solver.solve()
    raw = sol["info"]["status"]
    status = _STATUS.get(raw, SolveStatus.MAX_ITER if "iter" in raw else SolveStatus.ERROR)
    ok = status.ok
    return finish_conic("scs", program, Solution(
        status=status, x=np.array(sol["x"]) if ok else None,
        objective=float(sol["info"]["pobj"]) if ok else None,
        iterations=int(sol["info"]["iter"]),
        solve_time_s=float(sol["info"]["solve_time"]) / 1e3, raw_status=raw))


register(Backend(name="scs", kind="conic", cones=frozenset({"zero", "nonneg", "soc", "psd"}),
                 available=installed("scs"), solve=solve,
                 description="SCS splitting conic solver (PSD cones)"))
