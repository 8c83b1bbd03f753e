"""trajopt: collision-free paths for teams of vehicles and keep-out-cone attitude
manoeuvres for teams of spacecraft (consensus + Q-CAC, and direct NLPs), on CasADi.

Quick start::

    import trajopt
    problem = trajopt.load("rendezvous_10")        # a bundled problem, or a path
    result = trajopt.solve(problem)                 # the family's default method
    print(result.summary["status"], result.summary["min_clearance"])
    result.save("out/rendezvous_10")

Conventions: SI units inside the code (m, rad, s); quaternions scalar-last [x, y, z, w].
"""

from trajopt.api import compare, methods, solve, track
from trajopt.core.errors import ProblemError, SolverError, SolverNotFound, TrajoptError
from trajopt.io.bundled import bundled_problems
from trajopt.io.loader import load
from trajopt.metrics import evaluate
from trajopt.models.problem import Problem
from trajopt.models.result import Result, Status

__version__ = "0.1.0"

__all__ = [
    "Problem", "ProblemError", "Result", "SolverError", "SolverNotFound", "Status",
    "TrajoptError", "bundled_problems", "compare", "evaluate", "load", "methods", "solve",
    "track",
]
