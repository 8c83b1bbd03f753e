"""The generic NLP adapter: any CasADi ``nlpsol`` plugin behind the one backend interface.

:func:`register_plugin` makes a :class:`~trajopt.backends.Backend` of ``kind = "nlp"`` from
a plugin name, its default options and its status table; :mod:`trajopt.backends.ipopt`
registers Ipopt with it, and this module registers ``sqpmethod`` (CasADi's SQP with its
own ``qrqp`` QP solver, which ships in the CasADi wheel). A planner asks the registry
(``get_backend(name, kind="nlp")``) and calls ``backend.build(nlp, options)`` once, then
``solver.solve(x0=..., lbx=..., ubx=..., lbg=..., ubg=..., p=...)`` for every start and
parameter value, or ``backend.solve(NLPProgram(...), options)`` for a single solve.

Options given to ``build`` (merged over the plugin's defaults):

- solver-neutral keys, translated per plugin: ``max_iter`` (iterations), ``tol``
  (convergence tolerance), ``max_wall_s`` (the solver's own wall-time limit, s); a plugin
  without an equivalent ignores the key (the running solve's deadline still stops it, see
  below);
- keys prefixed by a registered NLP backend's name (``"ipopt.mu_strategy"``): read only by
  that backend, ignored by the others, so a planner can hand Ipopt its tuning and still run
  on any NLP backend. A plugin that takes its options nested (Ipopt: ``"ipopt.tol"``) keeps
  the prefix, one that takes them flat (``sqpmethod``) loses it;
- any other key goes to ``casadi.nlpsol`` as it is (its common options).

Stopping: the iteration callback of every solver built here returns "stop" to the plugin
as soon as the running solve must end (:func:`trajopt.core.deadline.should_stop`: a Ctrl-C
or the time limit), and the solve then raises (``KeyboardInterrupt`` or
:class:`~trajopt.core.deadline.TimeLimitReached`) instead of returning the stopped point, so
a planner never retries it (with another barrier strategy, say) as if it had failed. A
Ctrl-C during the call only sets the interrupt flag of :mod:`trajopt.core.deadline`
(:func:`trajopt.core.deadline.native`; an exception raised inside the callback would be
swallowed by CasADi), and the solve raises once the plugin has returned. The build (CasADi's
derivatives) and every solve run in a worker thread
(:func:`trajopt.core.deadline.run_interruptible`), so the main thread raises at a Ctrl-C
within 0.05 s and at the time limit within 0.5 s even when one iteration or the build takes
longer, leaving the worker to stop at its next callback. Every iteration
is reported to the running solve's progress (iteration, objective, largest violation of
the constraint bounds).

Every answer ends in :func:`trajopt.backends.finish` under the backend's name (vetting of
``inaccurate`` points against the bounds of ``g`` and ``x``, counting, fault injection).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.backends import Backend, NLPProgram, Solution, SolveStatus, finish, register
from trajopt.core import deadline

#: The solver-neutral option keys of every NLP backend.
NEUTRAL_OPTIONS = ("max_iter", "tol", "max_wall_s")


@dataclass(frozen=True)
class Plugin:
    """How one CasADi ``nlpsol`` plugin is driven.

    ``name`` is the backend's registry name, ``plugin`` CasADi's plugin name;
    ``defaults`` the options of every build unless overridden; ``status`` maps the
    plugin's ``return_status`` to :class:`~trajopt.backends.SolveStatus` (a string not in
    it: ``optimal`` when the plugin reports success, else ``error``); ``neutral`` maps
    each solver-neutral key to the plugin's option key(s); ``nested`` says whether the
    plugin's own options keep their ``"<name>."`` prefix (CasADi's Ipopt interface) or
    lose it."""

    name: str
    plugin: str
    defaults: Mapping[str, Any] = field(default_factory=dict)
    status: Mapping[str, SolveStatus] = field(default_factory=dict)
    neutral: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    nested: bool = False
    description: str = ""

    def available(self) -> bool:
        """Whether CasADi here has the plugin."""
        import casadi as ca

        return bool(ca.has_nlpsol(self.plugin))

    def options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        """The ``casadi.nlpsol`` options of one build: :attr:`defaults` updated by
        ``options`` translated (see the module docstring)."""
        from trajopt.backends import backends

        others = {b.name for b in backends("nlp", available_only=False)} | {self.name}
        out = dict(self.defaults)
        for k, v in (options or {}).items():
            head, dot, rest = k.partition(".")
            if k in NEUTRAL_OPTIONS:
                for key in self.neutral.get(k, ()):
                    out[key] = v
            elif dot and head == self.name:
                out[k if self.nested else rest] = v
            elif dot and head in others:
                continue  # another backend's option
            else:
                out[k] = v
        return out


def _iteration_callback(nlp: dict[str, Any], name: str) -> Any:
    """A CasADi callback that the plugin calls after every iteration; it reports the
    iteration to the :func:`trajopt.core.progress.active` progress of the running solve (if
    any) and returns 1 (stop) when the solve must end
    (:func:`trajopt.core.deadline.should_stop`)."""
    import casadi as ca

    sizes = {"x": nlp["x"].numel(), "g": nlp["g"].numel() if "g" in nlp else 0,
             "p": nlp["p"].numel() if "p" in nlp else 0}

    class _Iterations(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.k = 0
            self.stopped = False
            #: keep the best iterate whose constraint violation is at most this (None:
            #: keep none), as (objective, x) in ``best``
            self.keep_feasible: float | None = None
            self.best: tuple[float, np.ndarray] | None = None
            self.lbg: Any = -np.inf
            self.ubg: Any = np.inf
            self.construct(f"trajopt_{name}_iterations", {})

        def get_n_in(self) -> int:
            return ca.nlpsol_n_out()

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return ca.nlpsol_out(i)

        def get_name_out(self, i: int) -> str:
            return "ret"

        def get_sparsity_in(self, i: int) -> Any:
            out = ca.nlpsol_out(i)
            if out == "f":
                return ca.Sparsity.scalar()
            key = {"x": "x", "lam_x": "x", "g": "g", "lam_g": "g", "lam_p": "p"}[out]
            return ca.Sparsity.dense(sizes[key], 1)

        def eval(self, arg: list[Any]) -> list[Any]:
            from trajopt.core.progress import active

            if deadline.should_stop():
                self.stopped = True
                return [1]
            self.k += 1
            prog = active()
            if prog is not None or self.keep_feasible is not None:
                names = ca.nlpsol_out()
                g = np.asarray(arg[names.index("g")]).ravel()
                viol = np.maximum(np.asarray(self.lbg) - g, g - np.asarray(self.ubg))
                worst = float(max(0.0, np.max(viol))) if g.size else 0.0
                f = float(arg[names.index("f")])
                if prog is not None:
                    prog.iteration(self.k, f, worst)
                if self.keep_feasible is not None and worst <= self.keep_feasible and (
                        self.best is None or f < self.best[0]):
                    self.best = (f, np.asarray(arg[names.index("x")]).ravel().copy())
            return [0]

    return _Iterations()


class Solver:
    """A CasADi ``nlpsol`` function built once (:meth:`Plugin` options applied), solved
    by :meth:`solve` from any start, bounds and parameters; it holds the iteration
    callback (CasADi keeps only a pointer to it, so it must live as long as the
    function)."""

    def __init__(self, plugin: Plugin, function: Any, callback: Any) -> None:
        self.plugin, self.function, self.callback = plugin, function, callback

    def __call__(self, **args: Any) -> Any:
        """The raw CasADi call (resets the callback's iteration count and bounds)."""
        cb = self.callback
        cb.k, cb.lbg, cb.ubg = 0, args.get("lbg", -np.inf), args.get("ubg", np.inf)
        cb.stopped, cb.best = False, None
        return self.function(**args)

    def stats(self) -> dict[str, Any]:
        """The plugin's statistics of the last call."""
        return self.function.stats()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.function, name)

    def solve(self, *, x0: np.ndarray, lbx: Any = -np.inf, ubx: Any = np.inf,
              lbg: Any = -np.inf, ubg: Any = np.inf, p: Any = None) -> Solution:
        """Solve from ``x0`` within the bounds (scalars broadcast), with parameter values
        ``p``; the status mapped, the answer vetted and counted
        (:func:`trajopt.backends.finish`)."""
        plugin = self.plugin
        args: dict[str, Any] = {"x0": x0, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if p is not None:
            args["p"] = p
        deadline.check()  # a solve already out of time or interrupted does not start
        t0 = time.perf_counter()
        with deadline.native():  # in a worker: the main thread sees Ctrl-C and the limit
            out = deadline.run_interruptible(lambda: self(**args), 0, force=True)
        wall = time.perf_counter() - t0
        if deadline.interrupted():
            raise KeyboardInterrupt
        st = self.stats()
        raw = str(st.get("return_status", "unknown"))
        status = plugin.status.get(raw, SolveStatus.OPTIMAL if st.get("success")
                                   else SolveStatus.ERROR)
        sol = Solution(status=status, x=np.array(out["x"]).ravel(),
                       objective=float(out["f"]), g=np.array(out["g"]).ravel(),
                       lam_g=np.array(out["lam_g"]).ravel(),
                       iterations=int(st.get("iter_count", -1)), solve_time_s=wall,
                       raw_status=raw, solver=plugin.name,
                       info={k: v for k, v in st.items()
                             if isinstance(v, int | float | str | bool)})
        if self.callback.stopped and not status.ok:
            d = deadline.current()
            raise deadline.TimeLimitReached(d.message() if d is not None else
                                            "time limit reached")

        def violation(x: np.ndarray) -> float:
            g = sol.g
            bounds = [np.broadcast_to(np.asarray(b, float), v.shape)
                      for b, v in ((lbg, g), (ubg, g), (lbx, x), (ubx, x))]
            over = max(float(np.maximum(bounds[0] - g, g - bounds[1]).max(initial=0.0)),
                       float(np.maximum(bounds[2] - x, x - bounds[3]).max(initial=0.0)),
                       0.0)
            finite = [np.abs(b[np.abs(b) < 1e19]).max(initial=0.0)  # 1e19+: Ipopt's inf
                      for b in bounds]
            return over / (1.0 + float(max(finite)))

        return finish(plugin.name, sol, violation=violation,
                      start=np.broadcast_to(np.asarray(x0, float).ravel(), sol.x.shape))


def build(plugin: Plugin, nlp: dict[str, Any], options: Mapping[str, Any] | None = None
          ) -> Solver:
    """A :class:`Solver` for ``nlp = {"x": ..., "f": ..., "g": ..., "p": ...}`` (CasADi
    expressions) with the plugin's options (:meth:`Plugin.options`)."""
    import casadi as ca

    deadline.check()  # building costs about a solve on big programs: not past the limit
    opts = plugin.options(options)
    callback = _iteration_callback(nlp, plugin.name)
    opts.setdefault("iteration_callback", callback)
    # CasADi computes the Hessian and Jacobian here (tens of seconds for a large program,
    # in native code that never looks at signals): in a worker, as a solve is
    function = deadline.run_interruptible(
        lambda: ca.nlpsol("trajopt_nlp", plugin.plugin, nlp, opts), 0, force=True)
    return Solver(plugin, function, callback)


def register_plugin(plugin: Plugin) -> Backend:
    """Register ``plugin`` as the NLP backend ``plugin.name``."""

    def build_(nlp: dict[str, Any], options: dict[str, Any] | None = None) -> Solver:
        return build(plugin, nlp, options)

    def solve(program: NLPProgram, options: dict[str, Any] | None = None) -> Solution:
        return build(plugin, program.nlp, options).solve(**program.bounds())

    return register(Backend(name=plugin.name, kind="nlp", cones=frozenset(),
                            available=plugin.available, solve=solve,
                            description=plugin.description, build=build_))


#: ``sqpmethod`` statuses (CasADi's own SQP; Ipopt's names).
SQP_STATUS: dict[str, SolveStatus] = {
    "Solve_Succeeded": SolveStatus.OPTIMAL,
    # a step too small to go on: usable only where it meets the bounds (vetted by finish)
    "Search_Direction_Becomes_Too_Small": SolveStatus.INACCURATE,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
    "User_Requested_Stop": SolveStatus.ERROR,
}

#: ``sqpmethod`` with CasADi's bundled active-set QP solver ``qrqp``, silent; a failed QP
#: is a failed status, not an exception.
SQP_DEFAULTS: dict[str, Any] = {
    "print_header": False, "print_iteration": False, "print_status": False,
    "print_time": False, "error_on_fail": False, "max_iter": 3000,
    "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False,
                                       "print_info": False, "error_on_fail": False},
}

SQPMETHOD = Plugin(name="sqpmethod", plugin="sqpmethod", defaults=SQP_DEFAULTS,
                   status=SQP_STATUS, neutral={"max_iter": ("max_iter",),
                                               "tol": ("tol_pr", "tol_du")},
                   description="CasADi's SQP method (exact Hessian, qrqp QP solver)")

register_plugin(SQPMETHOD)

